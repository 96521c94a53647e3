"""Notebook 02's exercises: a Horn-Schunck iteration, Lucas-Kanade in one window, the EPE."""

from __future__ import annotations

import numpy as np
import torch

from course_lib.classical import horn_schunck_step
from course_lib.exercises.core import Case, Exercise
from course_lib.metrics import epe

__all__ = ["EXERCISES"]

NOTEBOOK = "02_optical_flow_equations"


def _size(rng: np.random.Generator, hidden: bool) -> tuple[int, int]:
    return tuple(int(n) for n in rng.integers(9, 24, size=2)) if hidden else (16, 20)


def draw_horn_schunck(rng: np.random.Generator, hidden: bool) -> Case:
    shape = _size(rng, hidden)
    ix, iy, it = (rng.normal(size=shape).astype(np.float32) for _ in range(3))
    flow, flow0 = rng.normal(size=(2, 2, *shape)).astype(np.float32)
    alpha = float(rng.uniform(0.2, 3.0)) if hidden else 0.5
    arguments = (flow, flow0, ix, iy, it, alpha)
    return Case(arguments, horn_schunck_step(*arguments))


def draw_window(rng: np.random.Generator, hidden: bool) -> Case:
    """A window of ``n`` pixels moving by about ``(u, v)``: ``I_t = -(I_x u + I_y v) + noise``."""
    n = int(rng.integers(9, 60)) if hidden else 25
    motion = rng.uniform(-2, 2, size=2) if hidden else np.array([0.7, -0.3])
    ix, iy = rng.normal(size=(2, n))
    it = -(motion[0] * ix + motion[1] * iy) + 0.01 * rng.normal(size=n)
    solution = np.linalg.lstsq(np.stack([ix, iy], axis=1), -it, rcond=None)[0]
    return Case((ix, iy, it), solution)


def draw_flows(rng: np.random.Generator, hidden: bool) -> Case:
    shape = _size(rng, hidden)
    generator = torch.Generator().manual_seed(int(rng.integers(2 ** 31)))
    pred, target = torch.randn(2, 2, *shape, generator=generator)
    valid = torch.rand(shape, generator=generator) > 0.3
    return Case((pred, target, valid), epe(pred, target, valid).item())


EXERCISES = [
    Exercise("Horn-Schunck step", NOTEBOOK, draw_horn_schunck),
    Exercise("Lucas-Kanade window", NOTEBOOK, draw_window),
    Exercise("endpoint error", NOTEBOOK, draw_flows),
]
