"""The import surface: every public name imports, the top level stays lazy, the layers stay clean.

Independent truths: Python's own import machinery (a fresh interpreter for what ``import
course_lib`` loads), and the source files' syntax trees (``ast``) for what defines or imports what.
"""

import ast
import functools
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import course_lib

LIBRARY = Path(course_lib.__file__).parent
MODULES = sorted(info.name for info in pkgutil.walk_packages([str(LIBRARY)], "course_lib."))
SUBPACKAGES = ("datasets", "models", "losses", "metrics", "viz", "synthetic", "detection", "planning",
               "classical")


def source_path(module: str) -> Path:
    path = LIBRARY.joinpath(*module.split(".")[1:])
    return path / "__init__.py" if path.is_dir() else path.with_suffix(".py")


@functools.lru_cache(maxsize=None)
def syntax_tree(module: str) -> ast.Module:
    return ast.parse(source_path(module).read_text())


@pytest.mark.parametrize("module", MODULES)
def test_every_name_in_every_all_imports(module):
    imported = importlib.import_module(module)
    names = getattr(imported, "__all__", None)
    if module.endswith(".__main__"):
        pytest.skip("a command-line entry point exports nothing")
    assert names is not None, f"{module} has no __all__"
    assert len(names) == len(set(names)), f"{module}.__all__ lists a name twice"
    for name in names:
        assert getattr(imported, name, None) is not None, f"{module}.{name}"


@pytest.mark.parametrize("package", SUBPACKAGES)
def test_subpackages_have_all_and_re_export_from_submodules(package):
    imported = importlib.import_module(f"course_lib.{package}")
    assert imported.__all__, f"course_lib.{package} exports nothing"
    for name in imported.__all__:
        value = getattr(imported, name)
        home = getattr(value, "__module__", None)
        if home is not None and not isinstance(value, type(sys)):
            assert home.startswith("course_lib."), (package, name, home)
    assert set(imported.__all__) <= set(dir(imported))


def test_the_issue_short_imports_work():
    from course_lib.datasets import FlyingShapes
    from course_lib.losses import multiscale_epe
    from course_lib.metrics import epe
    from course_lib.models import FlowNetS
    from course_lib.viz import flow_to_color
    from course_lib.datasets import flying_shapes
    from course_lib.losses.flow import multiscale_epe as original
    from course_lib.metrics.flow import epe as original_epe
    assert FlyingShapes is flying_shapes.FlyingShapes and multiscale_epe is original
    assert epe is original_epe and FlowNetS.__name__ == "FlowNetS" and callable(flow_to_color)


def test_a_function_named_like_its_module_stays_the_function():
    # importing the submodule first used to leave the module object under the package name
    import course_lib.models.correlation  # noqa: F401
    from course_lib.models import correlation
    from course_lib.losses import ssim
    assert callable(correlation) and not isinstance(correlation, type(sys))
    assert callable(ssim) and not isinstance(ssim, type(sys))


def test_import_course_lib_is_lazy_and_reaches_every_submodule():
    script = ("import sys, course_lib\n"
              "heavy = sorted(m for m in ('torch', 'numpy', 'cv2', 'matplotlib', 'h5py') "
              "if m in sys.modules)\n"
              "loaded = sorted(m for m in sys.modules if m.startswith('course_lib.'))\n"
              "print(heavy, loaded)\n"
              "print(course_lib.datasets.sample_index.__name__, course_lib.conventions.DIV_FLOW)\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            cwd=LIBRARY.parent, check=True)
    first, second = result.stdout.splitlines()
    assert first == "[] []", first  # nothing heavy and no submodule before first use
    assert second == "sample_index 20.0"  # a subpackage and a module, reached as attributes
    assert set(course_lib.__all__) >= {"datasets", "models", "losses", "metrics", "viz", "train"}
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        course_lib.nothing


def top_level_names(module: str) -> set[str]:
    """The names that ``module``'s top level defines (def, class or assignment)."""
    names = set()
    for node in syntax_tree(module).body:
        names.update([node.name] if isinstance(node, (ast.FunctionDef, ast.ClassDef)) else
                     [t.id for t in getattr(node, "targets", []) if isinstance(t, ast.Name)])
    return names


def top_level_definitions(name: str) -> list[str]:
    """The modules whose top level defines ``name``."""
    return [module for module in MODULES if name in top_level_names(module)]


@pytest.mark.parametrize("name", ["DEPTH_KEYS", "LUMA_WEIGHTS", "render", "DIV_FLOW"])
def test_names_that_clashed_are_defined_once(name):
    assert len(top_level_definitions(name)) == 1, top_level_definitions(name)


MODEL_MODULES = [m for m in MODULES if m.startswith("course_lib.models.")]


def test_a_public_name_means_one_thing_in_course_lib_models():
    # FlowNet's and DispNet's SCALES differed, and ``from course_lib.models import SCALES``
    # silently gave FlowNet's: every public name of the models is defined in one module only.
    defined_in = {}
    for module in MODEL_MODULES:
        for name in top_level_names(module):
            if not name.startswith("_"):
                defined_in.setdefault(name, []).append(module)
    twice = {name: modules for name, modules in defined_in.items() if len(modules) > 1}
    assert twice == {}, f"public names defined in more than one model module: {twice}"
    exported = importlib.import_module("course_lib.models").__all__
    assert [name for name in exported if name not in defined_in] == []
    assert {"FLOWNET_SCALES", "DISPNET_SCALES"} <= set(exported) and "SCALES" not in exported


def is_private(name: str) -> bool:
    return name.startswith("_") and not name.endswith("__")


def private_names_taken(tree: ast.Module) -> list[str]:
    """A source's uses of another ``course_lib`` module's underscore names: ``from m import _x``,
    or ``m._x`` on a name that a ``course_lib`` import bound."""
    private, imported = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level or
                                                 (node.module or "").startswith("course_lib")):
            for alias in node.names:
                if is_private(alias.name):
                    private.append(f"{node.module}.{alias.name}")
                imported.add(alias.asname or alias.name)
        elif isinstance(node, ast.Import):
            imported.update(alias.asname or alias.name.split(".")[0] for alias in node.names
                            if alias.name.startswith("course_lib"))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and is_private(node.attr)
                and isinstance(node.value, ast.Name) and node.value.id in imported):
            private.append(f"{node.value.id}.{node.attr}")
    return private


def test_private_names_taken_finds_both_ways_of_taking_them():
    source = ("from course_lib.models.flownet import _lower_encoder, conv\n"
              "from course_lib.models import flownet\n"
              "layer = flownet._channels(64, 0.5)\n")
    assert private_names_taken(ast.parse(source)) == ["course_lib.models.flownet._lower_encoder",
                                                      "flownet._channels"]


@pytest.mark.parametrize("module", [m for m in MODULES
                                    if m.startswith(("course_lib.models", "course_lib.classical"))])
def test_no_model_or_classical_module_takes_another_modules_private_names(module):
    # the blocks that DispNet, PWC-Net and the speed nets share live in models.blocks, public
    assert private_names_taken(syntax_tree(module)) == []


def test_docstrings_point_to_files_the_repository_has():
    mentions = [module for module in MODULES if "DESIGN" in source_path(module).read_text()]
    assert mentions == [], f"these modules cite DESIGN.md, which the repository lacks: {mentions}"
