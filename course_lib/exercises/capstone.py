"""Notebook 10's exercises: a track's velocity by least squares, and the rectangles an object
sweeps under constant velocity."""

from __future__ import annotations

import numpy as np

from course_lib.exercises.core import Case, Exercise
from course_lib.planning import Track, swept_rectangles

__all__ = ["EXERCISES"]

NOTEBOOK = "10_capstone"


def draw_track(rng: np.random.Generator, hidden: bool) -> Case:
    """Noisy centres of an object moving at constant velocity, at unevenly spaced times."""
    count = 6 if hidden else 5
    times = np.cumsum(rng.uniform(0.15, 0.35, count))
    velocity, start = rng.uniform(-6, 6, 2), rng.uniform(-10, 10, 2)
    centres = start + times[:, None] * velocity + rng.normal(0, 0.2, (count, 2))
    half = np.array([2.2, 0.9])
    track = Track(list(times), [np.concatenate([c - half, c + half]) for c in centres],
                  window=count)
    return Case((times, centres), track.velocity)


def draw_motion(rng: np.random.Generator, hidden: bool) -> Case:
    """An object's centre, velocity and half size, and a horizon with its time step."""
    centre, velocity = rng.uniform(-10, 10, 2), rng.uniform(-6, 6, 2)
    half = rng.uniform(0.5, 2.5, 2)
    horizon, step = (1.5, 0.25) if hidden else (1.0, 0.5)
    return Case((centre, velocity, half, horizon, step),
                swept_rectangles([centre], [velocity], [half], horizon, step))


EXERCISES = [
    Exercise("track velocity", NOTEBOOK, draw_track),
    Exercise("swept rectangles", NOTEBOOK, draw_motion),
]
