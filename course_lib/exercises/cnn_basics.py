"""Notebook 01's exercises: max pooling by hand, the output-size formula, a receptive field."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from course_lib.exercises.core import Case, Exercise
from course_lib.models import conv_output_size, receptive_field

__all__ = ["EXERCISES"]

NOTEBOOK = "01_cnn_basics"
VGG_LIKE = [(3, 1), (3, 1), (2, 2), (3, 1), (3, 1), (2, 2), (3, 1)]
"""(kernel, stride) of conv 3, conv 3, pool 2, conv 3, conv 3, pool 2, conv 3."""

NOTEBOOK_LAYERS = [(32, 5, 1, 0), (224, 7, 2, 3), (33, 3, 2, 1), (64, 4, 2, 1)]
"""(n, k, s, p) of the layers that the visible case checks."""


def draw_feature_map(rng: np.random.Generator, hidden: bool) -> Case:
    height, width = (2 * rng.integers(2, 8, size=2)) if hidden else (6, 8)
    feature = rng.standard_normal((height, width))
    return Case((feature,), F.max_pool2d(torch.from_numpy(feature)[None, None], 2)[0, 0].numpy())


def draw_layers(rng: np.random.Generator, hidden: bool) -> Case:
    layers = NOTEBOOK_LAYERS
    if hidden:  # kernels, strides and paddings for which the floor matters
        layers = [(int(rng.integers(9, 300)), int(rng.integers(1, 8)), int(rng.integers(1, 4)),
                   int(rng.integers(0, 4))) for _ in range(12)]
    return Case((layers,), [conv_output_size(*layer) for layer in layers])


def ask_each_layer(function, arguments):
    """``[function(n, k, s, p) for every layer]``, or ``None`` while the stub returns ``None``."""
    (layers,) = arguments
    sizes = [function(*layer) for layer in layers]
    return None if any(size is None for size in sizes) else sizes


def draw_nothing(rng: np.random.Generator, hidden: bool) -> Case:
    return Case((), receptive_field(VGG_LIKE))


EXERCISES = [
    Exercise("max pooling", NOTEBOOK, draw_feature_map),
    Exercise("output size", NOTEBOOK, draw_layers, ask=ask_each_layer),
    Exercise("VGG receptive field", NOTEBOOK, draw_nothing),
]
