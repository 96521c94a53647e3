"""The notebooks' exercises: each draws its own inputs and knows the library's answer.

In a notebook::

    from course_lib import exercises
    exercises.check("max pooling", max_pool_2x2)   # prints the verdict, True / False / None
    exercises.grade("max pooling", max_pool_2x2)   # the autograder's test: raises unless right

``EXERCISES`` maps each check's name to its :class:`~course_lib.exercises.core.Exercise`; the
reference solutions are in the instructor notebooks (``instructor/``), not here.
"""

from __future__ import annotations

from typing import Callable

from course_lib.exercises import (capstone, cnn_basics, flow_equations, flownet,
                                  monocular_depth, object_detection, path_planning, scene_flow,
                                  speed, stereo)
from course_lib.exercises.core import HIDDEN_SEED, VISIBLE_SEED, Case, Exercise, ExerciseFailed

__all__ = ["EXERCISES", "Case", "Exercise", "ExerciseFailed", "check", "grade", "VISIBLE_SEED",
           "HIDDEN_SEED"]

EXERCISES: dict[str, Exercise] = {
    exercise.name: exercise
    for module in (cnn_basics, flow_equations, flownet, monocular_depth, stereo, speed,
                   scene_flow, path_planning, object_detection, capstone)
    for exercise in module.EXERCISES}


def _exercise(name: str) -> Exercise:
    if name not in EXERCISES:
        raise KeyError(f"no exercise is called {name!r}; the exercises are: {sorted(EXERCISES)}")
    return EXERCISES[name]


def check(name: str, function: Callable, hidden: bool = False) -> bool | None:
    """Check ``function`` on exercise ``name``'s visible (or hidden) case and print the verdict:
    ``None`` while it returns ``None`` (not solved yet), else whether it is right."""
    return _exercise(name).check(function, hidden)


def grade(name: str, function: Callable) -> None:
    """The autograder's test: raise :class:`ExerciseFailed` unless ``function`` is right on the
    visible and the hidden case."""
    _exercise(name).grade(function)
