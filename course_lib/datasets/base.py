"""What every dataset of the course shares: how an index is checked, and how many samples a
split can give.

Indices follow Python and torch: an ``int`` (or anything with ``__index__``, such as a numpy
integer or a 0-d integer tensor), negative from the end. A float such as ``1.5`` is an error,
not sample 1.
"""

from __future__ import annotations

import operator
import warnings

__all__ = ["sample_index", "capped_count"]


def sample_index(index, length: int, name: str) -> int:
    """Return ``index`` as an int in ``[0, length)``; TypeError or IndexError with ``name``."""
    try:
        position = operator.index(index)
    except TypeError:
        raise TypeError(f"{name} indices must be integers, got {index!r} "
                        f"({type(index).__name__})") from None
    if not -length <= position < length:
        raise IndexError(f"{name} has {length} samples, asked for {index}")
    return position % length


def capped_count(requested: int, available: int, what: str) -> int:
    """``min(requested, available)``: how many samples to take of a set that holds ``available``.

    A preset's sizes are requests; a real dataset's split holds what it holds (NYU Depth v2's
    official train split: 795 images). Taking ``range(capped_count(...))`` of it never indexes
    past its end. When the request is larger, one ``UserWarning`` line says so, naming ``what``
    (the dataset and the set, e.g. ``"NYU Depth v2 training rooms"``), the request and the count
    used.
    """
    if requested > available:
        warnings.warn(f"{what}: {requested} requested, only {available} available; "
                      f"using {available}", stacklevel=2)
        return available
    return requested
