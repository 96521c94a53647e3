"""Helpers of the tests that train a notebook's runs and reload them from the cache."""

import ast
import inspect
from pathlib import Path

import torch

from course_lib import fingerprint

from course_lib import distributed


def trap_training(monkeypatch, planning: bool = False) -> None:
    """Make any backward pass fail: what runs afterwards must load from the cache, not train.

    ``planning=True`` lets through the one step that ``course_lib.estimates`` times on a copy
    of each model while ``train.dry_run()`` lists the runs.
    (Patching ``Adam.step`` instead would change the cache key of a run whose loss function
    holds its scheduler, and so its optimizer: notebook 05's DispNet.)
    """
    backward = torch.Tensor.backward

    def must_not_train(self, *args, **kwargs):
        if planning and any(Path(frame.filename).name == "estimates.py"
                            and Path(frame.filename).parent.name == "course_lib"
                            for frame in inspect.stack(context=0)):
            return backward(self, *args, **kwargs)
        raise AssertionError("trained instead of loading from the cache")

    monkeypatch.setattr(torch.Tensor, "backward", must_not_train)


def as_rank_0_of(processes: int, monkeypatch) -> None:
    """Make ``fit`` see itself as rank 0 of ``processes`` torchrun processes, without a process
    group: enough for what it checks and plans before it trains."""
    monkeypatch.setattr(distributed, "context",
                        lambda device: (distributed.Context(processes, 0, 0), device))


def cached_names(folder) -> list[str]:
    """The run names of the cache files in ``folder`` (``<name>-<preset>-<key>.pt``), sorted."""
    return sorted(path.name.rsplit("-", 2)[0] for path in folder.glob("*.pt"))


def same_weights(first: torch.nn.Module, second: torch.nn.Module) -> bool:
    """Whether the two models hold exactly the same parameters and buffers."""
    a, b = first.state_dict(), second.state_dict()
    return a.keys() == b.keys() and all(torch.equal(a[key], b[key]) for key in a)


def edited_checkout(monkeypatch):
    """``edit(module, change)``: from now on the cache key reads course_lib's ``module`` as
    ``change(source)``, as if the checkout held that edit (the running code is unchanged)."""
    real, edits = fingerprint._read_source, {}
    monkeypatch.setattr(fingerprint, "_read_source",
                        lambda path: edits.get(Path(path).resolve()) or real(path))

    def edit(module, change):
        path = Path(fingerprint._module_file(module)).resolve()
        edits[path] = change(real(path))
        assert edits[path] != real(path)
        fingerprint.forget_code()

    fingerprint.forget_code()
    return edit


def in_function(name, change):
    """A source edit that applies ``change`` to the definition of function ``name``; the
    module is written back by ``ast.unparse`` (other line breaks, quotes and no comments)."""
    def edit(source):
        tree = ast.parse(source)
        change(next(node for node in ast.walk(tree)
                    if isinstance(node, ast.FunctionDef) and node.name == name))
        return ast.unparse(tree)
    return edit


def new_statement(function):
    """A change of what the function computes (a stand-in for a bug fix)."""
    function.body.insert(1, ast.parse("_edited = 1").body[0])


def new_docstring(function):
    function.body[0].value.value = "Reworded: " + function.body[0].value.value


def new_comment(source):
    return source.replace("\n\n\n", "\n\n\n# a comment of the kind a reviewer adds\n\n\n", 1)
