"""What an exercise is, and how a notebook checks and grades one.

An exercise asks for a function with a contract (shapes, units). Its check draws the function's
arguments from a seeded generator, calls the student's function on them and compares the
answer with the library's (:func:`course_lib.checks.compare`, relative error at most ``rtol``).
Drawing its own arguments makes a check independent of what the notebook computed before (a
trained network, a rendered set), so it runs in a second, and the autograder can run the
exercises without running the notebook.

Two draws exist: the *visible* case, which the notebook's check cell shows, and the *hidden*
case (another seed, and where it matters other sizes and parameters), which the autograder
also requires, so that an answer tuned to the visible case does not pass.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from course_lib import checks

__all__ = ["Case", "Exercise", "ExerciseFailed", "VISIBLE_SEED", "HIDDEN_SEED"]

VISIBLE_SEED, HIDDEN_SEED = 20260, 90417
"""The seeds of the visible and of the hidden case."""


@dataclass(frozen=True)
class Case:
    """The arguments of one call and the answer the library gives for them."""

    arguments: tuple
    expected: Any


def call_with_arguments(function: Callable, arguments: tuple):
    """The default way to ask for an answer: ``function(*arguments)``."""
    return function(*arguments)


def keep_as_is(value):
    return value


class ExerciseFailed(AssertionError):
    """Raised by :meth:`Exercise.grade` when an answer is missing or wrong."""


@dataclass(frozen=True)
class Exercise:
    """One exercise of one notebook.

    Attributes:
        name: the name its check prints, ``"max pooling"``.
        notebook: the notebook's file stem, ``"01_cnn_basics"``.
        draw: ``draw(rng, hidden) -> Case``: the arguments and the library's answer.
        ask: ``ask(function, arguments)``: the student's answer (default ``function(*arguments)``;
            an exercise that calls the function on several inputs says how).
        comparable: applied to both answers before they are compared (``inf`` -> ``-1``, say),
            not to ``None``.
        rtol: the largest relative error that counts as correct.
    """

    name: str
    notebook: str
    draw: Callable[[np.random.Generator, bool], Case]
    ask: Callable[[Callable, tuple], Any] = field(default=call_with_arguments)
    comparable: Callable[[Any], Any] = field(default=keep_as_is)
    rtol: float = 1e-4

    def case(self, hidden: bool = False) -> Case:
        """The visible or the hidden case, the same in every run."""
        return self.draw(np.random.default_rng(HIDDEN_SEED if hidden else VISIBLE_SEED), hidden)

    def check(self, function: Callable, hidden: bool = False) -> bool | None:
        """Call ``function`` on the case, print the verdict; ``None`` while it returns ``None``.

        The function gets copies of the arguments (an answer that writes into its inputs
        cannot change the reference), and an exception it raises is reported as a wrong answer.
        """
        case = self.case(hidden)
        label = f"{self.name}, hidden case" if hidden else self.name
        if not callable(function):
            print(f"[{label}] expected your function, got {type(function).__name__}: "
                  f"{function!r:.60}")
            return False
        try:
            yours = self.ask(function, copy.deepcopy(case.arguments))
        except Exception as error:  # the student's code: any error is a wrong answer
            print(f"[{label}] your function raised {type(error).__name__}: {error}")
            return False
        if yours is None:
            return checks.compare(label, None, None)
        return checks.compare(label, self.comparable(yours), self.comparable(case.expected),
                              rtol=self.rtol)

    def grade(self, function: Callable) -> None:
        """Raise :class:`ExerciseFailed` unless ``function`` is right on both cases."""
        verdicts = {"visible": self.check(function), "hidden": self.check(function, hidden=True)}
        failed = [which for which, verdict in verdicts.items() if verdict is not True]
        if failed:
            reason = "not solved" if None in verdicts.values() else "wrong on the " + \
                " and the ".join(failed) + " case"
            raise ExerciseFailed(f"{self.name}: {reason} (see the messages above)")
