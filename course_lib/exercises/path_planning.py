"""Notebook 08's exercises: the octile heuristic, a floor point drawn on the image, and the
moves on which a heuristic is inconsistent."""

from __future__ import annotations

import numpy as np

from course_lib.exercises.core import Case, Exercise
from course_lib.geometry import PinholeCamera
from course_lib.planning import consistency_violations, ground_to_image, manhattan, octile

__all__ = ["EXERCISES"]

NOTEBOOK = "08_path_planning"


def draw_offsets(rng: np.random.Generator, hidden: bool) -> Case:
    """Row and column offsets of every cell of a window around a cell."""
    shape, centre = ((11, 6), (4, 1)) if hidden else ((7, 9), (3, 4))
    offsets = np.indices(shape) - np.array(centre)[:, None, None]
    return Case(tuple(offsets), octile(*offsets))


def tilted_rotation(pitch: float, roll: float) -> np.ndarray:
    """Camera -> level frame: a camera pitched down by ``pitch`` and rolled by ``roll`` (rad)."""
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    about_x = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    about_z = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return about_x @ about_z


def draw_floor_point(rng: np.random.Generator, hidden: bool) -> Case:
    """A floor point in front of a tilted camera, the camera's pose and its intrinsics."""
    camera = PinholeCamera(fx=70.0, fy=72.0, cx=40.3, cy=31.8) if hidden else \
        PinholeCamera(fx=55.4, fy=55.4, cx=39.5, cy=31.5)
    rotation = tilted_rotation(*(rng.uniform(0.05, 0.4), rng.uniform(-0.1, 0.1)))
    height = float(rng.uniform(1.0, 1.7))
    x, z = float(rng.uniform(-1.0, 1.0)), float(rng.uniform(2.0, 5.0))
    pixels, _ = ground_to_image(np.array([[x, z]]), camera, {"rotation": rotation,
                                                             "height": height})
    return Case((x, z, rotation, height, camera.matrix().numpy()), pixels[0])


def draw_grid_and_heuristic(rng: np.random.Generator, hidden: bool) -> Case:
    """A grid with random obstacles and the Manhattan heuristic towards a goal cell."""
    shape = (14, 17) if hidden else (10, 12)
    grid = rng.random(shape) < 0.25
    goal = (int(rng.integers(shape[0])), int(rng.integers(shape[1])))
    grid[goal] = False
    rows, cols = np.indices(shape)
    h_map = manhattan(rows - goal[0], cols - goal[1]).astype(np.float64)
    return Case((h_map, grid), consistency_violations(h_map, grid))


EXERCISES = [
    Exercise("octile heuristic", NOTEBOOK, draw_offsets),
    Exercise("ground point to pixel", NOTEBOOK, draw_floor_point),
    Exercise("inconsistent moves", NOTEBOOK, draw_grid_and_heuristic),
]
