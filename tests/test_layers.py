"""The layers of course_lib, as one table, checked against every import in the library.

A part of the library may import only the groups that the table lists for its own. Reading upwards (a loss that needs a model, the checkpoint files
that need the notebooks' runs) is how a library grows circles that nobody can test alone.
Notebooks sit above everything; they use the subpackages' faces and their own experiments.
"""

import ast
import json
import re
from pathlib import Path

import pytest

LIBRARY = Path(__file__).resolve().parents[1] / "course_lib"
NOTEBOOKS = LIBRARY.parent / "notebooks"

GROUPS = {
    # conventions and plumbing: files, settings, hashing, text tables
    "base": {"_lazy", "conventions", "config", "io", "image_headers", "geometry", "fingerprint",
             "distributed", "checkpoints", "checks", "tables", "environment"},
    "synthetic": {"synthetic"},         # procedural scenes with exact ground truth
    "data": {"datasets", "transforms"},  # samples, and what augments them
    "methods": {"models", "losses", "metrics", "classical", "detection", "planning", "speed"},
    "training": {"train", "estimates"},  # the loop and what it costs
    "experiments": {"experiments"},     # each notebook's runs: wiring only
    "figures": {"viz"},
    "exercises": {"exercises"},         # the notebooks' exercises: inputs and references
    "teaching": {"instructor"},         # student notebooks, autograding, the course's site
}
"""The top-level parts of course_lib (modules or packages), in groups."""

MAY_IMPORT = {
    "base": {"base"},
    "synthetic": {"base"},
    "data": {"base", "synthetic"},
    "methods": {"base"},  # a model, a loss or an algorithm knows no dataset and no other method
    "training": {"base", "training"},
    "experiments": {"base", "synthetic", "data", "methods", "training", "experiments"},
    "figures": {"base", "methods", "figures"},
    "exercises": {"base", "synthetic", "data", "methods", "exercises"},
    "teaching": {"base", "exercises", "teaching"},
}
"""The layer table: which groups each group may import (a group not listed is an inversion)."""

BETWEEN_METHODS = {("models", "detection"): "a detector is built from the box operations"}
"""The imports between two methods that are allowed."""


def group_of(part: str) -> str:
    for group, parts in GROUPS.items():
        if part in parts:
            return group
    raise AssertionError(f"course_lib.{part} is in no group of the layer table: add it")


def allowed(source: str, target: str) -> bool:
    """Whether part ``source`` (``"models"``) may import part ``target`` (``"detection"``)."""
    if source == target:
        return True
    if group_of(source) == group_of(target) == "methods":
        return (source, target) in BETWEEN_METHODS
    return group_of(target) in MAY_IMPORT[group_of(source)]


def part_of(module: str) -> str:
    """``course_lib.models.flownet`` -> ``models``."""
    return module.split(".")[1]


def modules():
    for path in sorted(LIBRARY.rglob("*.py")):
        parts = path.relative_to(LIBRARY.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        yield name, path


def imports_of(name: str, path: Path) -> list[str]:
    """Every course_lib module that ``name`` imports, anywhere in its code (also deferred)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{parent}.{base}" if base else parent
            found += ([f"{base}.{alias.name}" for alias in node.names] if base == "course_lib"
                      else [base])
    return [module for module in found if module.startswith("course_lib.")]


def part_graph() -> dict[str, set[str]]:
    graph = {}
    for name, path in modules():
        if name == "course_lib":
            continue
        for target in imports_of(name, path):
            if part_of(target) != part_of(name):
                graph.setdefault(part_of(name), set()).add(part_of(target))
    return graph


def test_every_part_of_course_lib_is_in_the_table_and_the_face_names_real_parts():
    import course_lib

    parts = {part_of(name) for name, _ in modules() if name != "course_lib"}
    for part in sorted(parts):
        group_of(part)
    assert set(course_lib.__all__) <= parts
    assert not {"fingerprint", "distributed", "estimates", "_lazy"} & set(course_lib.__all__)


def test_no_import_reads_upwards_or_sideways():
    inversions = [f"{source} -> {target}" for source, targets in sorted(part_graph().items())
                  for target in sorted(targets) if not allowed(source, target)]
    assert inversions == [], "\n".join(inversions)


@pytest.mark.parametrize("source, target", [
    ("checkpoints", "experiments"),   # export/import re-running the notebooks' runs
    ("metrics", "losses"),            # a metric reusing a loss's shape check
    ("train", "experiments"), ("models", "datasets"), ("losses", "models"),
    ("classical", "datasets"), ("datasets", "models"), ("experiments", "viz"),
])
def test_the_table_rejects_the_inversions_the_library_had(source, target):
    assert not allowed(source, target)


def code_cells(notebook: Path) -> list[str]:
    cells = json.loads(notebook.read_text(encoding="utf-8"))["cells"]
    return ["".join(cell["source"]) for cell in cells if cell["cell_type"] == "code"]


LAZY_PACKAGES = ("datasets", "models", "losses", "metrics", "synthetic", "viz", "planning",
                 "detection", "classical")


@pytest.mark.parametrize("notebook", sorted(NOTEBOOKS.glob("*.ipynb")), ids=lambda p: p.stem)
def test_notebooks_use_the_faces_of_the_subpackages_and_their_own_experiments(notebook):
    from course_lib.experiments import NOTEBOOKS as RUNS_OF

    own = {module for name, module in RUNS_OF.values() if name == notebook.stem}
    source = "\n".join(code_cells(notebook))
    reached = sorted(set(re.findall(r"course_lib\.((?:%s)\.\w+)" % "|".join(LAZY_PACKAGES),
                                    source)))
    assert reached == [], f"import these from the subpackage itself: {reached}"
    through = sorted(set(re.findall(r"\b((?:%s)\.[a-z_]+\.\w+)" % "|".join(LAZY_PACKAGES),
                                    source)))
    assert through == [], f"reached past the subpackage's __all__: {through}"
    assert not re.search(r"course_lib\.experiments\.\w+", source), \
        "import the notebook's runs as: from course_lib.experiments import <module> as experiment"
    imported = re.findall(r"from course_lib\.experiments import (\w+)(?: as (\w+))?", source)
    assert all(alias == "experiment" for _, alias in imported), imported
    used = {f"course_lib.experiments.{module}" for module, _ in imported}
    assert used <= own, f"{notebook.name} uses another notebook's runs: {sorted(used - own)}"
