"""What the synthetic (procedural) datasets share: checked arguments, seeded samples, describe().

Every synthetic dataset of the course takes ``(num_samples, size=(H, W), seed=0, *,
transform=None, **options)`` and draws sample ``i`` from ``np.random.default_rng([seed, i])``,
so a sample is a pure function of ``(seed, i)``: the same in every run, in any order of access
and in any DataLoader worker. Its transform is called as ``transform(sample, rng)`` with that
same generator (the course's one transform protocol, see :mod:`course_lib.transforms`).

``describe()`` returns what the dataset is made of, so that the checkpoint cache of
:func:`course_lib.train.fit` trains again when any of it changes::

    {"class": "course_lib.datasets.flying_shapes.FlyingShapes",
     "arguments": {"num_samples": 64, "size": (48, 64)},   # the positional arguments
     "seed": 0,
     "options": {"max_translation": 8.0, ...},             # keyword-only arguments and **options
     "transform": <the transform object itself>}

It is built from the constructor's own signature (recorded when the object is created, in
``__new__``), so an option that a subclass adds later is described without extra code.
"""

from __future__ import annotations

import inspect
import math
import numbers
import operator
from typing import Callable

import numpy as np
from torch.utils.data import Dataset

from course_lib.datasets.base import sample_index

__all__ = ["ProceduralDataset", "HardShare", "check_count", "check_size", "check_real",
           "spread_share"]


def check_count(name: str, argument: str, value, minimum: int = 0) -> int:
    """``value`` as an int ``>= minimum``; a TypeError for a non-integer (``2.0``, ``True``)."""
    try:
        if isinstance(value, (bool, np.bool_)):
            raise TypeError
        count = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} expects {argument} to be an integer >= {minimum}, got "
                        f"{value!r} ({type(value).__name__})") from None
    if count < minimum:
        raise ValueError(f"{name} expects {argument} >= {minimum}, got {count}")
    return count


def check_size(name: str, size, minimum: int = 8) -> tuple[int, int]:
    """``size`` as ``(H, W)``, two integers ``>= minimum`` pixels."""
    expected = f"size = (H, W), two integers >= {minimum}"
    if not isinstance(size, (tuple, list)) or len(size) != 2:
        hint = f" (for a square image write ({size}, {size}))" if isinstance(size, int) else ""
        raise TypeError(f"{name} expects {expected}, got {size!r} "
                        f"({type(size).__name__}){hint}")
    if any(isinstance(n, (bool, np.bool_)) or not isinstance(n, numbers.Integral) for n in size):
        raise TypeError(f"{name} expects {expected}, got {tuple(size)!r}")
    height, width = int(size[0]), int(size[1])
    if min(height, width) < minimum:
        raise ValueError(f"{name} expects {expected}, got {tuple(size)}")
    return height, width


def check_real(name: str, argument: str, value) -> float:
    """``value`` as a finite float; a TypeError naming the argument for anything else (a
    string), a ValueError for NaN and infinities (no scene has an infinite noise or motion)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} expects {argument} to be a real number, got {value!r} "
                        f"({type(value).__name__})")
    if not math.isfinite(value):
        raise ValueError(f"{name} expects {argument} to be a finite number, got {value}")
    return float(value)


def spread_share(count: int, share: float) -> list[int]:
    """The indices ``i`` of ``0 ... count - 1`` with ``floor((i + 1) s) > floor(i s)``: a share
    ``s`` of them, spread evenly (every second one for ``s = 1/2``, all for ``s = 1``). The
    splits of notebooks 03 and 05 render these samples with their hard cameras."""
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"share must be a fraction in [0, 1], got {share}")
    return [i for i in range(count) if math.floor((i + 1) * share) > math.floor(i * share)]


class HardShare(Dataset):
    """The samples of ``clean``, except that those of ``spread_share(len(clean), share)`` come
    from ``hard``: the same scenes (same class, count, size and seed) seen through imperfect
    cameras. Their nuisances change the pixels only, so the labels of sample ``i`` are the
    same in both, and the order of the scenes is kept.

    The training splits of notebooks 03, 05 and 07 mix their clean and hard cameras this way."""

    def __init__(self, clean: Dataset, hard: Dataset, share: float):
        if len(clean) != len(hard):
            raise ValueError(f"clean and hard must hold the same scenes, got {len(clean)} and "
                             f"{len(hard)} samples")
        self.clean, self.hard = clean, hard
        self.hard_indices = frozenset(spread_share(len(clean), share))

    def __len__(self) -> int:
        return len(self.clean)

    def __getitem__(self, index: int):
        return (self.hard if index in self.hard_indices else self.clean)[index]


class ProceduralDataset(Dataset):
    """Base class: ``num_samples`` seeded samples of ``size = (H, W)``, an optional transform.

    A subclass calls ``super().__init__(num_samples, size, seed, transform)`` and implements
    ``__getitem__`` as ``rng = self._rng(index)``, then builds the sample from ``rng`` and
    returns ``self._finish(sample, rng)``.
    """

    def __new__(cls, *args, **kwargs):
        self = super().__new__(cls)
        try:  # record the constructor's arguments (with defaults) for describe()
            bound = inspect.signature(cls.__init__).bind(self, *args, **kwargs)
        except TypeError:  # a wrong call: __init__ raises its own clear error
            return self
        bound.apply_defaults()
        self._arguments = {key: value for key, value in list(bound.arguments.items())[1:]}
        return self

    def __init__(self, num_samples: int, size: tuple[int, int], seed: int,
                 transform: Callable | None):
        name = type(self).__name__
        self.num_samples = check_count(name, "num_samples", num_samples)
        self.size = check_size(name, size)
        self.seed = check_count(name, "seed", seed)
        if transform is not None and not callable(transform):
            raise TypeError(f"{name} expects transform to be None or a callable "
                            f"transform(sample, rng), got {transform!r}")
        self.transform = transform

    def __len__(self) -> int:
        return self.num_samples

    def _position(self, index) -> int:
        """``index`` checked like torch's datasets do, as a position in ``[0, len)``."""
        return sample_index(index, len(self), type(self).__name__)

    def _rng(self, index) -> np.random.Generator:
        """The sample's generator ``np.random.default_rng([seed, position])``."""
        return np.random.default_rng([self.seed, self._position(index)])

    def _finish(self, sample: dict, rng: np.random.Generator) -> dict:
        return sample if self.transform is None else self.transform(sample, rng)

    def describe(self) -> dict:
        """``{"class", "arguments", "seed", "options", "transform"}`` (see the module docstring)."""
        cls = type(self)
        recorded = dict(getattr(self, "_arguments", {}))
        arguments, options = {}, {}
        for name, parameter in list(inspect.signature(cls.__init__).parameters.items())[1:]:
            if name not in recorded or name in ("seed", "transform"):
                continue
            if parameter.kind is parameter.VAR_KEYWORD:
                options.update(recorded[name])
            elif parameter.kind is parameter.KEYWORD_ONLY:
                options[name] = recorded[name]
            else:
                arguments[name] = recorded[name]
        return {"class": f"{cls.__module__}.{cls.__qualname__}", "arguments": arguments,
                "seed": self.seed, "options": options, "transform": self.transform}

    def __repr__(self) -> str:
        """The constructor call, arguments in the signature's order (no memory address)."""
        recorded, values = getattr(self, "_arguments", {}), {}
        for name, parameter in list(inspect.signature(type(self).__init__).parameters.items())[1:]:
            if name not in recorded or (name == "transform" and recorded[name] is None):
                continue
            if parameter.kind is parameter.VAR_KEYWORD:
                values.update(recorded[name])
            else:
                values[name] = recorded[name]
        listed = ", ".join(f"{key}={value!r}" for key, value in values.items())
        return f"{type(self).__name__}({listed})"
