"""Notebook 03's exercises: the correlation by its definition, the brightness error, the
learning-rate factor of a warm-up times a cosine decay."""

from __future__ import annotations

import numpy as np
import torch

from course_lib.exercises.core import Case, Exercise
from course_lib.models import correlation, stacked_input

__all__ = ["EXERCISES"]

NOTEBOOK = "03_flownet"


def _generator(rng: np.random.Generator) -> torch.Generator:
    return torch.Generator().manual_seed(int(rng.integers(2 ** 31)))


def draw_features(rng: np.random.Generator, hidden: bool) -> Case:
    """Feature maps ``(B, C, H, W)``; the hidden case strides over its displacements."""
    shape, max_displacement, stride = ((2, 3, 9, 11), 4, 2) if hidden else ((1, 8, 6, 7), 2, 1)
    f1, f2 = torch.randn(2, *shape, generator=_generator(rng)).unbind(0)
    return Case((f1, f2, max_displacement, stride), correlation(f1, f2, max_displacement, stride))


def draw_warped_pair(rng: np.random.Generator, hidden: bool) -> Case:
    """Frame 1, and frame 2 warped by a random flow, from FlowNet2's stacked input: its channels
    6-8 are the warped frame, channel 11 the brightness error."""
    generator = _generator(rng)
    batch, size = (2, (10, 14)) if hidden else (1, (12, 16))
    image1, image2 = torch.rand(2, batch, 3, *size, generator=generator)
    flow = torch.randn(batch, 2, *size, generator=generator)
    stacked = stacked_input(image1, image2, flow)
    return Case((image1, stacked[:, 6:9]), stacked[:, 11:12])


def draw_schedule(rng: np.random.Generator, hidden: bool) -> Case:
    """The factor ``min(1, (t + 1) / T_warm) * (1 + cos(pi t / T)) / 2`` of the exercise."""
    warmup, total = (int(rng.integers(3, 20)), int(rng.integers(40, 200))) if hidden else (10, 100)
    steps = np.arange(total)
    factor = np.minimum(1.0, (steps + 1) / warmup) * 0.5 * (1 + np.cos(np.pi * steps / total))
    return Case((steps, warmup, total), factor)


EXERCISES = [
    Exercise("correlation", NOTEBOOK, draw_features),
    Exercise("brightness error", NOTEBOOK, draw_warped_pair),
    Exercise("warm-up + cosine", NOTEBOOK, draw_schedule),
]
