"""Notebook 04's exercises: the absolute relative error, Eigen's scale-invariant loss and the
smooth-L1 loss, each for one image over its valid pixels."""

from __future__ import annotations

import numpy as np
import torch

from course_lib.exercises.core import Case, Exercise
from course_lib.losses import PAPER_BETA, masked_smooth_l1, scale_invariant_log_loss
from course_lib.metrics import depth_metrics

__all__ = ["EXERCISES"]

NOTEBOOK = "04_monocular_depth"


def depth_pair(rng: np.random.Generator, hidden: bool):
    """A true depth map (1-8 m), a prediction off by a log-normal factor and by errors of a few
    decimetres to metres (both sides of smooth-L1's beta), and a mask with holes."""
    size = tuple(int(n) for n in rng.integers(8, 24, size=2)) if hidden else (12, 16)
    target = rng.uniform(1.0, 8.0, size=size)
    pred = np.clip(target * np.exp(rng.normal(0.1, 0.2, size=size))
                   + rng.normal(0.0, 1.0, size=size), 0.3, None)
    valid = rng.random(size) > 0.25
    maps = (pred.astype(np.float32), target.astype(np.float32), valid)
    return tuple(torch.from_numpy(array) for array in maps)


def _batched(pred, target, valid):
    return pred[None], target[None], valid[None]


def draw_abs_rel(rng: np.random.Generator, hidden: bool) -> Case:
    maps = depth_pair(rng, hidden)
    return Case(maps, depth_metrics(*_batched(*maps))["abs_rel"])


def draw_scale_invariant(rng: np.random.Generator, hidden: bool) -> Case:
    maps = depth_pair(rng, hidden)
    return Case(maps, scale_invariant_log_loss(*_batched(*maps), lam=0.5))


def draw_smooth_l1(rng: np.random.Generator, hidden: bool) -> Case:
    maps = depth_pair(rng, hidden)
    beta = 0.5 if hidden else PAPER_BETA  # beta = 1 would hide a forgotten 1 / beta
    return Case((*maps, beta), masked_smooth_l1(*_batched(*maps), beta=beta))


EXERCISES = [
    Exercise("abs rel", NOTEBOOK, draw_abs_rel),
    Exercise("scale-invariant loss", NOTEBOOK, draw_scale_invariant),
    Exercise("smooth-L1", NOTEBOOK, draw_smooth_l1),
]
