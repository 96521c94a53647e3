"""Self-checks for notebook exercises: "your function agrees with the reference".

An exercise in a notebook is a function stub that returns ``None`` until the student
solves it. The check then says "not solved yet" instead of failing, so that executing the
notebook (and pytest) still passes; once solved, it prints the student's result next to the
reference with the relative error

.. math:: e = \\frac{\\lVert y - y_{\\mathrm{ref}} \\rVert_2}{\\max(\\lVert y_{\\mathrm{ref}} \\rVert_2, \\epsilon)}
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["relative_error", "compare"]


def _as_array(value) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().double().numpy()
    return np.asarray(value, dtype=np.float64)


def relative_error(yours, reference, eps: float = 1e-12) -> float:
    """``||yours - reference|| / max(||reference||, eps)`` over all elements, in float64."""
    yours, reference = _as_array(yours), _as_array(reference)
    if yours.shape != reference.shape:
        raise ValueError(f"shape {yours.shape} differs from the reference's {reference.shape}")
    return float(np.linalg.norm(yours - reference) / max(np.linalg.norm(reference), eps))


def _summary(value) -> str:
    array = _as_array(value)
    if array.size <= 6:
        return np.array2string(array.ravel(), precision=5)
    return f"shape {array.shape}, mean {array.mean():.5g}, std {array.std():.5g}"


def _largest_difference(yours, reference) -> str:
    """Where the two answers differ most, for an answer with several numbers."""
    yours, reference = _as_array(yours), _as_array(reference)
    difference = np.abs(np.nan_to_num(yours - reference, nan=np.inf))
    where = np.unravel_index(int(np.argmax(difference)), difference.shape)
    return (f"\n  largest difference at index {tuple(int(i) for i in where)}: yours "
            f"{yours[where]:.5g}, reference {reference[where]:.5g}")


def compare(name: str, yours, reference, rtol: float = 1e-4) -> bool | None:
    """Compare an exercise's answer with the reference and print the verdict.

    Returns ``None`` when ``yours`` is ``None`` (not solved yet), ``True`` when the relative
    error is at most ``rtol``, ``False`` otherwise (also for a wrong shape, or an answer that
    is not a number or an array of numbers). A wrong answer with several numbers also gets the
    index where it differs most from the reference.
    """
    if yours is None:
        print(f"[{name}] not solved yet: the stub returns None.")
        return None
    try:
        _as_array(yours)
    except (TypeError, ValueError):
        print(f"[{name}] expected a number or an array of numbers, got "
              f"{type(yours).__name__}: {yours!r:.80}")
        return False
    try:
        error = relative_error(yours, reference)
    except ValueError as problem:
        print(f"[{name}] wrong shape: {problem}")
        return False
    correct = bool(error <= rtol)
    verdict = "correct" if correct else "not yet correct"
    several = _as_array(reference).size > 1
    where = _largest_difference(yours, reference) if several and not correct else ""
    print(f"[{name}] {verdict}\n  your result: {_summary(yours)}\n  reference:   "
          f"{_summary(reference)}\n  relative error: {error:.2e} (tolerance {rtol:.0e}){where}")
    return correct
