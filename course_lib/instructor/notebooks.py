"""Instructor notebooks and what is made from them, in nbgrader's conventions.

Each notebook has one source, ``instructor/NN_topic.ipynb``, holding the reference solutions.
Its exercise cells carry nbgrader's cell metadata (``metadata.nbgrader``: ``solution: true``
for the cell a student writes in, ``grade: true`` with ``points`` for the cell that tests it,
and a ``grade_id`` naming each), and its code marks two kinds of regions::

    def max_pool_2x2(feature):                      exercises.check("max pooling", max_pool_2x2)
        # your code here                            ### BEGIN HIDDEN TESTS
        ### BEGIN SOLUTION                          exercises.grade("max pooling", max_pool_2x2)
        ...                                         ### END HIDDEN TESTS
        ### END SOLUTION

The student version (``notebooks/``) replaces each solution region by ``return None`` at the
region's indentation (the course's stubs return ``None`` so that an unsolved notebook still runs
to the end; nbgrader's default stub raises ``NotImplementedError``), drops the hidden tests and
every output. Because the metadata and markers are nbgrader's, nbgrader itself can also be
pointed at ``instructor/`` (with ``ClearSolutions.code_stub = {"python": "return None"}``).
"""

from __future__ import annotations

import copy
import json
import os
import tempfile
from pathlib import Path

__all__ = ["BEGIN_SOLUTION", "END_SOLUTION", "BEGIN_HIDDEN", "END_HIDDEN", "STUB",
           "NotebookSourceError", "read_notebook", "write_notebook", "cell_text", "grade_id",
           "is_solution", "is_test", "student_version", "setup_cell"]

BEGIN_SOLUTION, END_SOLUTION = "### BEGIN SOLUTION", "### END SOLUTION"
BEGIN_HIDDEN, END_HIDDEN = "### BEGIN HIDDEN TESTS", "### END HIDDEN TESTS"
STUB = "return None"
"""What a solution region becomes in the student version."""


class NotebookSourceError(ValueError):
    """An instructor notebook whose markers or metadata do not fit together."""


def read_notebook(path) -> dict:
    """The notebook at ``path`` as a dict (its JSON), with a clear error for anything else."""
    path = Path(path)
    try:
        notebook = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise NotebookSourceError(f"{path}: not a readable notebook ({error})") from None
    if not isinstance(notebook, dict) or not isinstance(notebook.get("cells"), list):
        raise NotebookSourceError(f"{path}: expected a Jupyter notebook (a JSON object with "
                                  f"'cells'), got {type(notebook).__name__}")
    return notebook


def notebook_json(notebook: dict) -> str:
    """The notebook as the course commits it: JSON indented by 1, UTF-8, a final newline."""
    return json.dumps(notebook, indent=1, sort_keys=True, ensure_ascii=False) + "\n"


def write_notebook(path, notebook: dict) -> None:
    """Write ``notebook`` atomically (a temporary file in the same folder, then a rename)."""
    path = Path(path)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as file:
            file.write(notebook_json(notebook))
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def cell_text(cell: dict) -> str:
    source = cell.get("source", "")
    return "".join(source) if isinstance(source, list) else source


def as_source(text: str) -> list[str]:
    """Jupyter's list-of-lines form of a cell's text."""
    return text.splitlines(keepends=True)


def _nbgrader(cell: dict) -> dict:
    return cell.get("metadata", {}).get("nbgrader", {})


def is_solution(cell: dict) -> bool:
    return cell["cell_type"] == "code" and bool(_nbgrader(cell).get("solution"))


def is_test(cell: dict) -> bool:
    return cell["cell_type"] == "code" and bool(_nbgrader(cell).get("grade"))


def grade_id(cell: dict) -> str | None:
    return _nbgrader(cell).get("grade_id")


def setup_cell(notebook: dict) -> dict:
    """The notebook's first code cell: its imports and sizes (the autograder runs it)."""
    return next(cell for cell in notebook["cells"] if cell["cell_type"] == "code")


def _replace_regions(text: str, begin: str, end: str, stub: str | None, where: str) -> str:
    """``text`` with every ``begin`` ... ``end`` region replaced by ``stub`` (indented like
    ``begin``) or removed (``stub=None``); a marker without its partner is an error."""
    kept, inside = [], None
    for number, line in enumerate(text.splitlines(keepends=True), start=1):
        marker = line.strip()
        if marker == begin:
            if inside is not None:
                raise NotebookSourceError(f"{where}: line {number} opens {begin!r} inside the "
                                          f"region opened on line {inside}")
            inside = number
            if stub is not None:
                kept.append(line[:len(line) - len(line.lstrip())] + stub + "\n")
        elif marker == end:
            if inside is None:
                raise NotebookSourceError(f"{where}: line {number} closes {end!r} that was "
                                          f"never opened")
            inside = None
        elif inside is None:
            kept.append(line)
    if inside is not None:
        raise NotebookSourceError(f"{where}: {begin!r} on line {inside} is never closed")
    return "".join(kept).rstrip("\n")


def _check_metadata(cell: dict, text: str, where: str) -> None:
    marks_solution, marks_hidden = BEGIN_SOLUTION in text, BEGIN_HIDDEN in text
    if marks_solution and not is_solution(cell):
        raise NotebookSourceError(f"{where}: {BEGIN_SOLUTION!r} in a cell without nbgrader's "
                                  f"'solution: true' metadata")
    if marks_hidden and not is_test(cell):
        raise NotebookSourceError(f"{where}: {BEGIN_HIDDEN!r} in a cell without nbgrader's "
                                  f"'grade: true' metadata")
    if (is_solution(cell) or is_test(cell)) and not grade_id(cell):
        raise NotebookSourceError(f"{where}: an nbgrader cell without a grade_id")


def student_version(source: dict, name: str = "notebook") -> dict:
    """The student notebook made from the instructor's ``source`` (see the module docstring).

    Solution regions become :data:`STUB`, hidden tests are dropped, outputs and execution
    counts are cleared; the cells' metadata (nbgrader's included) is kept, so that the
    autograder can find the student's cells again. ``name`` labels the errors.
    """
    student = copy.deepcopy(source)
    seen = {}
    for index, cell in enumerate(student["cells"]):
        where = f"{name}, cell {index}"
        text = cell_text(cell)
        if cell["cell_type"] == "code":
            _check_metadata(cell, text, where)
        identifier = grade_id(cell)
        if identifier is not None:
            if identifier in seen:
                raise NotebookSourceError(f"{where}: grade_id {identifier!r} is also cell "
                                          f"{seen[identifier]}'s")
            seen[identifier] = index
        if cell["cell_type"] == "code":
            text = _replace_regions(text, BEGIN_SOLUTION, END_SOLUTION, STUB, where)
            text = _replace_regions(text, BEGIN_HIDDEN, END_HIDDEN, None, where)
            cell["source"] = as_source(text)
            cell["outputs"], cell["execution_count"] = [], None
    return student
