"""Grade a student's notebook against its instructor source, as ``nbgrader autograde`` does.

The graded notebook is made of the source's setup cell (its first code cell: imports and the
preset's sizes), then, in the source's order, every nbgrader cell: a *solution* cell is taken
from the student's notebook (found by its ``grade_id``), a *test* cell from the source, hidden
tests included, so that a student cannot weaken a test. A test cell earns its ``points`` when it
runs without an error. The exercises draw their own inputs (:mod:`course_lib.exercises`), so
the rest of the notebook (its training runs) is not executed: a notebook grades in seconds.

Cells run in a fresh Jupyter kernel (:func:`run_in_kernel`, the default: the student's code
cannot reach the grader, and a cell that hangs is stopped by the timeout) in the tiny preset.
:func:`run_in_process` runs them in this process instead; the tests use it for speed, on
notebooks they trust.
"""

from __future__ import annotations

import contextlib
import io
import os
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from course_lib.environment import environment_set
from course_lib.instructor.generate import SOURCES
from course_lib.instructor.notebooks import (NotebookSourceError, as_source, cell_text, grade_id,
                                             is_solution, is_test, read_notebook, setup_cell)

__all__ = ["CellResult", "Score", "Report", "grading_cells", "run_in_kernel", "run_in_process",
           "autograde"]


@dataclass(frozen=True)
class CellResult:
    """What one cell did: its printed text, and its error (``None`` when it ran through)."""

    output: str
    error: str | None


@dataclass(frozen=True)
class Score:
    grade_id: str
    points: float
    earned: float
    output: str


@dataclass(frozen=True)
class Report:
    """The scores of one notebook's test cells."""

    notebook: str
    scores: list[Score]

    @property
    def earned(self) -> float:
        return sum(score.earned for score in self.scores)

    @property
    def points(self) -> float:
        return sum(score.points for score in self.scores)

    def text(self, details: bool = False) -> str:
        """One line per test (``details``: with what it printed), and the total."""
        lines = [f"{self.notebook}: {self.earned:g} / {self.points:g} points"]
        for score in self.scores:
            lines.append(f"  {score.grade_id}: {score.earned:g} / {score.points:g}")
            if details and score.output.strip():
                lines += ["      " + line for line in score.output.strip().splitlines()]
        return "\n".join(lines)


def grading_cells(source: dict, submission: dict) -> list[dict]:
    """The cells to run (see the module docstring). A solution cell that the student deleted
    is left out, so its test fails on the missing function."""
    answers = {grade_id(cell): cell for cell in submission.get("cells", [])
               if isinstance(cell, dict) and cell.get("cell_type") == "code" and grade_id(cell)}
    cells = [setup_cell(source)]
    for cell in source["cells"]:
        if is_solution(cell):
            if grade_id(cell) in answers:
                cells.append({**cell, "source": as_source(cell_text(answers[grade_id(cell)]))})
        elif is_test(cell):
            cells.append(cell)
    return cells


def run_in_kernel(cells: list[dict], *, workdir=None, preset: str = "tiny", timeout: int = 120,
                  setup_timeout: int = 600) -> list[CellResult]:
    """Run ``cells`` in a fresh ``python3`` kernel (``COURSE_PRESET=preset``), errors recorded
    instead of raised. The first cell (the imports) may take ``setup_timeout`` seconds, every
    other cell ``timeout``; a cell that takes longer stops the kernel, and the cells after it
    count as not run."""
    import nbformat
    from nbclient import NotebookClient
    from nbclient.exceptions import CellTimeoutError, DeadKernelError

    notebook = nbformat.from_dict({"cells": [{**cell, "source": cell_text(cell), "outputs": [],
                                              "execution_count": None}
                                             for cell in cells],
                                   "metadata": {"kernelspec": {"name": "python3",
                                                               "display_name": "Python 3",
                                                               "language": "python"}},
                                   "nbformat": 4, "nbformat_minor": 5})
    client = NotebookClient(notebook, allow_errors=True, kernel_name="python3",
                            timeout_func=lambda cell: setup_timeout if cell is notebook.cells[0]
                            else timeout,
                            resources={"metadata": {"path": str(workdir or Path.cwd())}})
    stopped = None
    try:
        client.execute(env=dict(os.environ, COURSE_PRESET=preset))
    except (CellTimeoutError, DeadKernelError) as error:  # later cells did not run
        stopped = f"{type(error).__name__}: {error}"
    results = []
    for cell in notebook.cells:
        text = "".join(output.get("text", "") for output in cell.get("outputs", [])
                       if output.get("output_type") == "stream")
        errors = [f"{output['ename']}: {output['evalue']}" for output in cell.get("outputs", [])
                  if output.get("output_type") == "error"]
        ran = cell.get("execution_count") is not None
        results.append(CellResult(text, errors[0] if errors else
                                  (None if ran else stopped or "not run")))
    return results


def run_in_process(cells: list[dict], *, preset: str = "tiny") -> list[CellResult]:
    """Run ``cells`` with ``exec`` in one fresh namespace of this process (trusted code only:
    nothing isolates it, and nothing stops a cell that hangs)."""
    namespace = {"__name__": "__main__"}
    results = []
    with environment_set(COURSE_PRESET=preset):
        for index, cell in enumerate(cells):
            printed = io.StringIO()
            error = None
            with contextlib.redirect_stdout(printed):
                try:
                    exec(compile(cell_text(cell), f"<cell {index}>", "exec"), namespace)
                except Exception as raised:  # the student's code: record any error
                    error = f"{type(raised).__name__}: {raised}"
                    print(traceback.format_exc(limit=-1))
            results.append(CellResult(printed.getvalue(), error))
    return results


def autograde(submission, *, source_dir=SOURCES,
              run: Callable[[list[dict]], list[CellResult]] = run_in_kernel) -> Report:
    """Grade the notebook at ``submission`` against the source of the same name."""
    submission = Path(submission)
    source_path = Path(source_dir) / submission.name
    if not source_path.exists():
        raise NotebookSourceError(f"{submission}: no instructor source {source_path} (the file "
                                  f"name must be the notebook's, e.g. 01_cnn_basics.ipynb)")
    source = read_notebook(source_path)
    cells = grading_cells(source, read_notebook(submission))
    results = run(cells)
    if results[0].error is not None:
        raise RuntimeError(f"{source_path}: its setup cell failed, nothing can be graded: "
                           f"{results[0].error}")
    scores = []
    for cell, result in zip(cells, results):
        if is_test(cell):
            points = float(cell["metadata"]["nbgrader"].get("points", 0))
            message = result.output + (f"\n{result.error}" if result.error else "")
            scores.append(Score(grade_id(cell), points, points if result.error is None else 0.0,
                                message))
    return Report(submission.stem, scores)
