"""Canonical descriptions of what a training run is made of, for the checkpoint cache.

A cached run may only be reloaded when nothing that changes its result has changed. The cache
key is therefore the SHA-256 of a *description*: plain JSON data built from the model, the
optimiser, the loss and metric functions, the scheduler, the data and the loop's settings.
:func:`describe` turns any such object into that plain data, by these rules:

* numbers, strings, ``None``, lists, tuples and dicts stay themselves (floats by ``repr``, so
  ``0.1`` and ``0.1000001`` differ); tensors and numpy arrays become their dtype, shape and the
  SHA-256 of their bytes;
* code is described by what it *does*, not how it is written. A function or class of
  course_lib becomes its qualified name plus :func:`code_digest` of its module: the SHA-256 of
  the normalised code (the syntax tree without docstrings, comments or formatting) of that
  module and of every course_lib module it imports, directly or not. Editing ``epe`` therefore
  changes the key of every loss that can reach it, editing a docstring changes no key, and
  editing a module the run cannot import (the path planners, for a flow run) changes none.
  A function of your own (a notebook cell) becomes its normalised source, the values it closes
  over and the globals it reads: plain values, and the functions, classes and modules it can
  call, described by these same rules (so ``lambda step: min(1, step / warmup)`` changes when
  ``warmup`` does, and a notebook loss changes when the ``epe`` it calls does). A
  ``functools.partial`` becomes its function and arguments;
* an object with a ``describe()`` method (the course's datasets) becomes what it returns and
  the code of its class (so a fix in the renderer of a procedural dataset renders anew); any
  other object becomes its class and its attributes;
* code from PyTorch, NumPy and the other installed libraries is described by name only, so a
  class can share checkpoints across library versions.

A ``repr`` that contains a memory address (``<... at 0x7f...>``) never enters a description:
it would change on every run and the cache would never hit.

Datasets are described by :func:`describe_data`: ``describe()`` where the dataset has one,
torch's ``Subset`` by its indices and ``ConcatDataset`` by its parts, a plain list or tuple of
sample dicts by the content of every tensor, and anything else by its class, length and the
content of three samples (first, middle, last).
"""

from __future__ import annotations

import ast
import dataclasses
import enum
import functools
import hashlib
import importlib
import importlib.util
import inspect
import json
import re
import sys
import sysconfig
import textwrap
import types
import weakref
from pathlib import Path, PurePath

import numpy as np
import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, Subset, TensorDataset

__all__ = ["code_digest", "describe", "describe_data", "describe_loader", "key_of",
           "weights_digest"]

MAX_DEPTH = 8
"""Nesting depth after which an object is described by its class only (guards against cycles)."""

_MEMORY_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_LIBRARY_FOLDERS = tuple(str(Path(p)) for p in {sysconfig.get_paths()["purelib"],
                                                   sysconfig.get_paths()["platlib"],
                                                   sysconfig.get_paths()["stdlib"]})


def key_of(description) -> str:
    """SHA-256 (hex) of a description's canonical JSON (sorted keys, no whitespace)."""
    text = json.dumps(description, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def weights_digest(module: torch.nn.Module) -> str:
    """A short name for a module's weights: the first 12 hex digits of the SHA-256 over its
    state dict, entry by entry in sorted order (the entry's name, then its tensor's bytes).
    Equal weights give equal digests whatever the device or memory layout."""
    digest = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:12]


def _bytes_hash(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


_digests: dict[int, tuple[weakref.ref, int, str]] = {}
"""id(tensor) -> (weak reference, version, SHA-256): a tensor is hashed again only when changed."""


def _tensor_digest(value: torch.Tensor) -> str:
    """SHA-256 of a tensor's bytes, remembered while the tensor lives and is not modified.

    A training set kept in memory (notebook 03's 1,600 pairs, about 900 MB) is then hashed
    once per session, not once per run. The memo is valid only for the same live object (a
    weak reference) at the same ``_version`` (PyTorch counts every in-place change).
    """
    entry = _digests.get(id(value))
    if entry is not None and entry[0]() is value and entry[1] == value._version:
        return entry[2]
    flat = value.detach().to("cpu").contiguous().reshape(-1)
    digest = _bytes_hash(flat.view(torch.uint8).numpy().tobytes() if flat.numel() else b"")
    key = id(value)
    _digests[key] = (weakref.ref(value, lambda _, key=key: _digests.pop(key, None)),
                     value._version, digest)
    return digest


def _tensor(value: torch.Tensor) -> dict:
    return {"tensor": str(value.dtype), "shape": list(value.shape),
            "sha256": _tensor_digest(value)}


def _array(value: np.ndarray) -> dict:
    value = np.ascontiguousarray(value)
    if value.dtype == object:
        return {"array": "object", "items": describe(value.tolist())}
    return {"array": str(value.dtype), "shape": list(value.shape),
            "sha256": _bytes_hash(value.tobytes())}


def _is_library_code(obj) -> bool:
    """True for code of PyTorch, NumPy, the standard library and other installed packages.

    course_lib itself counts as *your* code even when it is installed, so that an edit to one
    of its losses or models changes the key.
    """
    module = getattr(obj, "__module__", None) or ""
    if _is_course_module(module) or module.split(".")[0] == "__main__":
        return False
    if module == "builtins" or module.split(".")[0] in sys.stdlib_module_names:
        return True
    file = getattr(sys.modules.get(module), "__file__", None)
    return bool(file) and str(Path(file)).startswith(_LIBRARY_FOLDERS)


def _is_course_module(name: str) -> bool:
    return name == "course_lib" or name.startswith("course_lib.")


# ----------------------------------------------------------------------------- normalised code

def _without_docstrings(tree: ast.AST) -> ast.AST:
    """The tree with the docstring of every module, class and function removed."""
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return tree


def normalised_code(source: str) -> str:
    """``source`` as its syntax tree without docstrings (``ast.dump``, no line numbers).

    Comments, blank lines, line breaks and docstrings leave it unchanged; any change to what
    the code computes (a name, a constant, an operator) changes it.
    """
    return ast.dump(_without_docstrings(ast.parse(textwrap.dedent(source))))


def _read_source(path: str) -> str:
    return Path(path).read_text(encoding="utf-8")


def _module_file(name: str) -> str | None:
    """The source file of module ``name`` (``None`` if it has none or does not exist)."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):  # a parent that is a module, not a package
        return None
    origin = getattr(spec, "origin", None)
    return origin if origin and origin.endswith(".py") else None


def _submodules(package: str) -> list[str]:
    """Every course_lib module inside ``package`` (a package's lazy re-exports hide them)."""
    file = _module_file(package)
    if file is None or Path(file).name != "__init__.py":
        return []
    folder = Path(file).parent
    return [".".join((package, *p.relative_to(folder).with_suffix("").parts[:-1]))
            if p.name == "__init__.py" else
            ".".join((package, *p.relative_to(folder).with_suffix("").parts))
            for p in sorted(folder.rglob("*.py")) if p != Path(file)]


def _imported_name(base: str, name: str) -> str:
    """The module that ``from base import name`` reads: ``base.name`` when that is a module,
    else the course_lib module that defines the function or class ``name`` (a re-export points
    to its definition), else, for a constant that a package re-exports, the first of its
    submodules whose code assigns ``name``, else ``base`` itself."""
    if _module_file(f"{base}.{name}") is not None:
        return f"{base}.{name}"
    value = getattr(importlib.import_module(base), name, None)
    defined_in = getattr(value, "__module__", None) if callable(value) else None
    if defined_in and _is_course_module(defined_in):
        return defined_in
    assigning = [module for module in _submodules(base) if name in _assigned_names(module)]
    return assigning[0] if assigning else base


@functools.lru_cache(maxsize=None)
def _assigned_names(module: str) -> frozenset[str]:
    """The names that the top level of ``module``'s code assigns (its constants)."""
    file = _module_file(module)
    if file is None:
        return frozenset()
    names = set()
    for node in ast.parse(_read_source(file)).body:
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) else [])
        for target in targets:
            names |= {n.id for n in ast.walk(target) if isinstance(n, ast.Name)}
    return frozenset(names)


def _course_imports(name: str, tree: ast.AST, is_package: bool) -> set[str]:
    """The course_lib modules that module ``name`` imports anywhere in its code (also inside
    functions: a deferred import is still a dependency)."""
    package = name if is_package else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if _is_course_module(alias.name)}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{parent}.{base}" if base else parent
            if _is_course_module(base):
                found |= {_imported_name(base, alias.name) for alias in node.names}
    return found


@functools.lru_cache(maxsize=None)
def _module_code(name: str) -> tuple[str, frozenset[str]]:
    """(SHA-256 of the normalised code of module ``name``, the course_lib modules it imports)."""
    file = _module_file(name)
    if file is None:
        return "no source", frozenset()
    tree = ast.parse(_read_source(file))
    is_package = Path(file).name == "__init__.py"
    imports = _course_imports(name, tree, is_package)
    if is_package:
        imports |= set(_submodules(name))
    digest = _bytes_hash(ast.dump(_without_docstrings(tree)).encode())
    return digest, frozenset(imports - {name})


@functools.lru_cache(maxsize=None)
def code_digest(module: str) -> str:
    """SHA-256 of the normalised code of ``module`` and of every course_lib module it imports,
    directly or through others (its import closure).

    The code is read once per session (editing course_lib while a notebook runs needs a
    kernel restart anyway). :func:`import_closure` lists the modules.
    """
    lines = [f"{name}:{_module_code(name)[0]}" for name in import_closure(module)]
    return _bytes_hash("\n".join(lines).encode())


def import_closure(module: str) -> list[str]:
    """``module`` and every course_lib module it imports, directly or not, sorted."""
    seen, todo = set(), [module]
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo.extend(_module_code(name)[1] - seen)
    return sorted(seen)


def forget_code() -> None:
    """Read course_lib's code again at the next :func:`code_digest` (after editing it)."""
    _module_code.cache_clear()
    _assigned_names.cache_clear()
    code_digest.cache_clear()


def _user_code_hash(obj) -> str:
    """SHA-256 of the normalised source of a function or class of your own; of its compiled
    code where there is no source (a function made by ``exec``) or it does not parse alone
    (a lambda in the middle of a line)."""
    try:
        return _bytes_hash(normalised_code(inspect.getsource(obj)).encode())
    except (OSError, TypeError, SyntaxError):
        code = getattr(obj, "__code__", None)
        if code is None:
            return "no source"
        return _bytes_hash(repr((code.co_code, _code_constants(code), code.co_names)).encode())


def _code_constants(code: types.CodeType) -> list:
    return [_code_constants(c) if isinstance(c, types.CodeType) else repr(c)
            for c in code.co_consts]


def _code_of(obj, depth: int) -> dict:
    """What a function's or class's code is: :func:`code_digest` of its course_lib module, or
    the normalised source of your own code; with the globals it reads (:func:`_globals_read`)."""
    module = getattr(obj, "__module__", None) or ""
    own = not _is_course_module(module)
    description = {"source": _user_code_hash(obj)} if own else {"code": code_digest(module)}
    reads = _globals_read(obj, depth, plain_only=not own)
    if reads:
        description["globals"] = reads
    return description


def _qualified_name(obj) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', type(obj).__name__)}"


def _is_plain(value) -> bool:
    if isinstance(value, (bool, int, float, str, type(None))):
        return True
    if isinstance(value, (list, tuple)):
        return all(_is_plain(v) for v in value)
    return False


def _function(fn, depth: int) -> dict:
    """A function: its name and code (:func:`_code_of`) and the cells it closes over."""
    description = {"function": _qualified_name(fn)}
    if _is_library_code(fn):
        return description
    description.update(_code_of(fn, depth))
    code = getattr(fn, "__code__", None)
    if code is not None and fn.__closure__:
        description["closure"] = {name: describe(cell.cell_contents, depth + 1)
                                  for name, cell in zip(code.co_freevars, fn.__closure__)
                                  if _cell_is_set(cell)}
    return description


def _is_code(value) -> bool:
    return isinstance(value, (types.FunctionType, type, functools.partial, types.ModuleType))


def _functions_of(obj) -> list:
    """``obj`` itself if a function; a class's own methods (also static, class and property)."""
    if not isinstance(obj, type):
        return [obj] if getattr(obj, "__code__", None) is not None else []
    found = []
    for member in vars(obj).values():
        member = getattr(member, "__func__", member)
        for fn in (member, getattr(member, "fget", None)):
            if isinstance(fn, types.FunctionType):
                found.append(fn)
    return found


def _globals_read(obj, depth: int, plain_only: bool = False) -> dict:
    """The globals that the code of ``obj`` reads: plain values, and (for your own code) the
    functions, classes and modules it can call, each described by its own code."""
    reads = {}
    for fn in _functions_of(obj):
        names = _names_read(fn.__code__)
        for name in sorted(names & fn.__globals__.keys()):
            value = fn.__globals__[name]
            if value is obj or value is fn:
                continue  # a recursive function, a class naming itself
            if _is_plain(value) or (not plain_only and _is_code(value)):
                reads[name] = value
    return {name: describe(value, depth + 1) for name, value in sorted(reads.items())}


def _cell_is_set(cell) -> bool:
    try:
        cell.cell_contents
    except ValueError:  # an empty cell: the variable was not assigned yet
        return False
    return True


def _names_read(code: types.CodeType) -> set[str]:
    names = set(code.co_names)
    for constant in code.co_consts:
        if isinstance(constant, types.CodeType):
            names |= _names_read(constant)
    return names


def _module(module: torch.nn.Module) -> dict:
    """An ``nn.Module``: its printed architecture, its weights and the source of its classes."""
    own_classes = sorted({type(m) for m in module.modules() if not _is_library_code(type(m))},
                         key=_qualified_name)
    return {"module": _qualified_name(type(module)),
            "repr": _MEMORY_ADDRESS.sub("", repr(module)),
            "state": {name: _tensor(value) for name, value in module.state_dict().items()},
            "classes": {_qualified_name(c): _code_of(c, 0) for c in own_classes}}


def _object(value, depth: int) -> dict:
    """Any other object: its class, and its attributes where it has any."""
    cls = type(value)
    description = {"object": _qualified_name(cls)}
    if not _is_library_code(cls):
        description.update(_code_of(cls, depth))
    attributes = getattr(value, "__dict__", None)
    if attributes is not None:
        description["attributes"] = describe(
            {k: v for k, v in attributes.items() if not k.startswith("__")}, depth + 1)
    elif not _MEMORY_ADDRESS.search(repr(value)):
        description["repr"] = repr(value)
    return description


def describe(value, depth: int = 0):
    """Plain JSON data that changes exactly when ``value`` would change a training result."""
    if depth > MAX_DEPTH:
        return {"object": _qualified_name(type(value)), "depth": "limit"}
    if isinstance(value, (bool, int, str, type(None))):
        return value
    if isinstance(value, float):
        return {"float": repr(value)}
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return describe(value.item(), depth)
    if isinstance(value, enum.Enum):
        return {"enum": f"{_qualified_name(type(value))}.{value.name}"}
    if isinstance(value, (list, tuple)):
        return {type(value).__name__: [describe(v, depth + 1) for v in value]}
    if isinstance(value, dict):
        return {"dict": {str(k): describe(v, depth + 1)
                         for k, v in sorted(value.items(), key=lambda item: str(item[0]))}}
    if isinstance(value, (set, frozenset)):
        return {"set": sorted(json.dumps(describe(v, depth + 1), sort_keys=True) for v in value)}
    if isinstance(value, torch.Tensor):
        return _tensor(value)
    if isinstance(value, np.ndarray):
        return _array(value)
    if isinstance(value, (torch.dtype, torch.device, PurePath)):
        return {type(value).__name__: str(value)}
    if isinstance(value, torch.Generator):
        return {"generator": value.initial_seed()}
    if isinstance(value, functools.partial):
        return {"partial": describe(value.func, depth + 1),
                "args": describe(list(value.args), depth + 1),
                "keywords": describe(dict(value.keywords), depth + 1)}
    if isinstance(value, types.MethodType):
        return {"method": describe(value.__func__, depth + 1),
                "of": describe(value.__self__, depth + 1)}
    if isinstance(value, (types.FunctionType, types.BuiltinFunctionType)):
        return _function(value, depth)
    if isinstance(value, type):
        return ({"class": _qualified_name(value)} if _is_library_code(value)
                else {"class": _qualified_name(value), **_code_of(value, depth)})
    if isinstance(value, types.ModuleType):
        if _is_course_module(value.__name__):
            return {"python_module": value.__name__, "code": code_digest(value.__name__)}
        return {"python_module": value.__name__}
    if isinstance(value, torch.nn.Module):
        return _module(value)
    if isinstance(value, (Dataset, DataLoader)):
        return describe_data(value, depth)
    if callable(getattr(value, "describe", None)):
        return {"described": _qualified_name(type(value)), **_class_code(type(value), depth),
                "as": describe(value.describe(), depth + 1)}
    if dataclasses.is_dataclass(value):
        return {"dataclass": _qualified_name(type(value)),
                "fields": describe({f.name: getattr(value, f.name)
                                    for f in dataclasses.fields(value)}, depth + 1)}
    return _object(value, depth)


def _samples_hash(samples) -> str:
    """SHA-256 over the content of samples: each tensor's bytes, each other value's description."""
    digest = hashlib.sha256()
    for sample in samples:
        digest.update(json.dumps(describe(sample), sort_keys=True).encode())
    return digest.hexdigest()


def _class_code(cls: type, depth: int) -> dict:
    """The code of a class of course_lib or of your own (``{}`` for a library's class)."""
    return {} if _is_library_code(cls) else _code_of(cls, depth)


def describe_data(data, depth: int = 0):
    """A dataset, a dataset wrapper, a DataLoader or a plain list of samples, as plain data."""
    if isinstance(data, DataLoader):
        return describe_loader(data)
    if callable(getattr(data, "describe", None)):
        return {"dataset": _qualified_name(type(data)), **_class_code(type(data), depth),
                "as": describe(data.describe(), depth + 1)}
    if isinstance(data, Subset):
        return {"subset": describe_data(data.dataset, depth + 1),
                "indices": describe([int(i) for i in data.indices])}
    if isinstance(data, ConcatDataset):
        return {"concat": [describe_data(part, depth + 1) for part in data.datasets]}
    if isinstance(data, TensorDataset):
        return {"tensors": [_tensor(t) for t in data.tensors]}
    if isinstance(data, (list, tuple)):
        return {"samples": len(data), "content": _samples_hash(data)}
    length = len(data) if hasattr(data, "__len__") else None
    description = {"dataset": _qualified_name(type(data)), **_class_code(type(data), depth),
                   "length": length}
    if length:
        probes = sorted({0, length // 2, length - 1})
        description["probes"] = probes
        description["content"] = _samples_hash(data[i] for i in probes)
    return description


def describe_loader(loader):
    """A DataLoader: its data, its batch (the global batch: under torchrun each process loads
    a share of it, :func:`course_lib.distributed.shard_for_training`) and its order.

    Anything else that is iterated as the training data (a list of batches) is described by
    content, like a list of samples.
    """
    if not isinstance(loader, DataLoader):
        return describe_data(loader)
    return {"data": describe_data(loader.dataset),
            "global_batch": loader.batch_size,
            "sampler": _qualified_name(type(loader.sampler)),
            "drop_last": loader.drop_last,
            "generator": loader.generator.initial_seed() if loader.generator is not None else None,
            "collate_fn": describe(loader.collate_fn)}
