"""Helpers of the tests that train a notebook's runs and reload them from the cache."""

import inspect
from pathlib import Path

import torch


def trap_training(monkeypatch, planning: bool = False) -> None:
    """Make any backward pass fail: what runs afterwards must load from the cache, not train.

    ``planning=True`` lets through the one step that ``course_lib.estimates`` times on a copy
    of each model while ``train.planning()`` lists the runs.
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


def cached_names(folder) -> list[str]:
    """The run names of the cache files in ``folder`` (``<name>-<preset>-<key>.pt``), sorted."""
    return sorted(path.name.rsplit("-", 2)[0] for path in folder.glob("*.pt"))


def same_weights(first: torch.nn.Module, second: torch.nn.Module) -> bool:
    """Whether the two models hold exactly the same parameters and buffers."""
    a, b = first.state_dict(), second.state_dict()
    return a.keys() == b.keys() and all(torch.equal(a[key], b[key]) for key in a)
