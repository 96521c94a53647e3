"""The student notebooks are generated from the instructor sources, and the autograder grades
the reference solutions at full marks, the stubs at zero and a mixed notebook in between."""

import copy
import json

import pytest

from course_lib.instructor import generate as generating
from course_lib.instructor.__main__ import main
from course_lib.instructor.autograde import autograde, run_in_kernel, run_in_process
from course_lib.instructor.notebooks import (NotebookSourceError, cell_text, grade_id,
                                             is_solution, read_notebook, student_version,
                                             write_notebook)

SOURCES = generating.sources()


def code_cell(text, **nbgrader):
    metadata = {"nbgrader": {"schema_version": 3, **nbgrader}} if nbgrader else {}
    return {"cell_type": "code", "execution_count": 3, "id": "x", "metadata": metadata,
            "outputs": [{"output_type": "stream", "name": "stdout", "text": "old\n"}],
            "source": text.splitlines(keepends=True)}


def notebook_of(*cells):
    return {"cells": list(cells), "metadata": {}, "nbformat": 4, "nbformat_minor": 5}


def test_every_committed_student_notebook_is_the_generated_one():
    assert generating.stale() == []
    assert [path.name for path in SOURCES] == \
        [path.name for path in sorted(generating.STUDENT_NOTEBOOKS.glob("*.ipynb"))]


def test_a_hand_edited_student_notebook_is_reported(tmp_path):
    out = tmp_path / "notebooks"
    generating.generate(generating.SOURCES, out)
    edited = out / SOURCES[0].name
    edited.write_text(edited.read_text().replace("return None", "return 24"))
    (out / SOURCES[1].name).unlink()
    (out / "99_extra.ipynb").write_text("{}")
    problems = generating.stale(generating.SOURCES, out)
    assert any("differs" in p and SOURCES[0].name in p for p in problems)
    assert any("missing" in p and SOURCES[1].name in p for p in problems)
    assert any("99_extra.ipynb: has no instructor source" in p for p in problems)
    assert main(["generate", "--check", "--out", str(out)]) == 1


def test_solutions_become_stubs_at_their_indentation_and_hidden_tests_vanish():
    source = notebook_of(
        code_cell("def f(x):\n    # a hint\n    ### BEGIN SOLUTION\n    y = 2 * x\n"
                  "    return y\n    ### END SOLUTION", solution=True, grade_id="f"),
        code_cell('exercises.check("f", f)\n### BEGIN HIDDEN TESTS\nexercises.grade("f", f)\n'
                  "### END HIDDEN TESTS", grade=True, grade_id="check_f", points=1),
        {"cell_type": "markdown", "id": "m", "metadata": {}, "source": ["### BEGIN SOLUTION"]})
    student = student_version(source)
    solution, test, prose = student["cells"]
    assert cell_text(solution) == "def f(x):\n    # a hint\n    return None"
    assert cell_text(test) == 'exercises.check("f", f)'
    assert solution["outputs"] == [] and solution["execution_count"] is None
    assert grade_id(solution) == "f" and is_solution(solution)  # metadata kept for grading
    assert cell_text(prose) == "### BEGIN SOLUTION"  # markdown is left alone
    assert "2 * x" in cell_text(source["cells"][0])  # the source is not changed


@pytest.mark.parametrize("text, metadata, message", [
    ("### BEGIN SOLUTION\nx = 1", {"solution": True, "grade_id": "a"}, "never closed"),
    ("x = 1\n### END SOLUTION", {"solution": True, "grade_id": "a"}, "never opened"),
    ("### BEGIN SOLUTION\n### BEGIN SOLUTION\n### END SOLUTION",
     {"solution": True, "grade_id": "a"}, "inside"),
    ("### BEGIN SOLUTION\nx = 1\n### END SOLUTION", {}, "without nbgrader's 'solution: true'"),
    ("### BEGIN HIDDEN TESTS\nx = 1\n### END HIDDEN TESTS", {"solution": True, "grade_id": "a"},
     "without nbgrader's 'grade: true'"),
    ("x = 1", {"solution": True}, "without a grade_id"),
])
def test_a_source_with_broken_markers_is_refused_naming_the_cell(text, metadata, message):
    with pytest.raises(NotebookSourceError, match=message) as raised:
        student_version(notebook_of(code_cell("y = 0"), code_cell(text, **metadata)), "07.ipynb")
    assert "07.ipynb, cell 1" in str(raised.value)


def test_a_grade_id_used_twice_is_refused():
    twice = notebook_of(code_cell("x", solution=True, grade_id="a"),
                        code_cell("y", solution=True, grade_id="a"))
    with pytest.raises(NotebookSourceError, match="grade_id 'a' is also cell 0's"):
        student_version(twice)


def test_notebooks_are_written_atomically_and_unreadable_ones_named(tmp_path):
    path = tmp_path / "n.ipynb"
    write_notebook(path, notebook_of(code_cell("x = 1")))
    assert json.loads(path.read_text())["cells"][0]["source"] == ["x = 1"]
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left
    path.write_text("{not json")
    with pytest.raises(NotebookSourceError, match="n.ipynb: not a readable notebook"):
        read_notebook(path)


@pytest.mark.parametrize("source", SOURCES, ids=lambda p: p.stem)
def test_the_reference_solutions_get_full_marks_and_the_stubs_zero(source):
    reference = autograde(source, run=run_in_process)
    stubs = autograde(generating.STUDENT_NOTEBOOKS / source.name, run=run_in_process)
    assert reference.points == len(reference.scores) >= 2
    assert reference.earned == reference.points, reference.text(details=True)
    assert stubs.earned == 0 and stubs.points == reference.points


def test_a_partly_solved_notebook_gets_the_points_of_what_it_solved(tmp_path):
    source = read_notebook(SOURCES[0])
    submission = student_version(source)
    solved = [cell for cell in source["cells"] if is_solution(cell)]
    answers = [cell for cell in submission["cells"] if is_solution(cell)]
    answers[0]["source"] = solved[0]["source"]                 # right
    answers[1]["source"] = ["def my_output_size(n, k, s, p):\n", "    return (n + 2 * p - k) // s"]
    submission["cells"].remove(answers[2])                      # deleted by the student
    path = tmp_path / SOURCES[0].name
    write_notebook(path, submission)
    report = autograde(path, run=run_in_process)
    assert [score.earned for score in report.scores] == [1, 0, 0]
    assert "not yet correct" in report.scores[1].output


def test_a_student_cannot_weaken_the_test_cells(tmp_path):
    submission = student_version(read_notebook(SOURCES[0]))
    for cell in submission["cells"]:
        if cell["cell_type"] == "code" and "exercises.check" in cell_text(cell):
            cell["source"] = ["pass"]
    path = tmp_path / SOURCES[0].name
    write_notebook(path, submission)
    assert autograde(path, run=run_in_process).earned == 0


def test_grading_in_a_kernel_stops_a_cell_that_hangs(tmp_path):
    source = read_notebook(SOURCES[0])
    submission = copy.deepcopy(source)
    last = [cell for cell in submission["cells"] if is_solution(cell)][-1]
    last["source"] = ["while True:\n", "    pass"]
    path = tmp_path / SOURCES[0].name
    write_notebook(path, submission)
    report = autograde(path, run=lambda cells: run_in_kernel(cells, timeout=5))
    assert [score.earned for score in report.scores] == [1, 1, 0]  # the kernel was stopped
    assert "CellTimeoutError" in report.scores[2].output


def test_the_command_line_grades_and_writes_the_scores(tmp_path):
    student = generating.STUDENT_NOTEBOOKS / SOURCES[0].name
    assert main(["autograde", "--in-process", str(student)]) == 1
    assert main(["autograde", "--in-process", str(SOURCES[0]),
                 "--json", str(tmp_path / "scores.json")]) == 0
    scores = json.loads((tmp_path / "scores.json").read_text())
    assert scores[0]["earned"] == scores[0]["points"] == 3


def test_a_submission_without_a_source_is_refused(tmp_path):
    path = tmp_path / "homework.ipynb"
    write_notebook(path, notebook_of())
    with pytest.raises(NotebookSourceError, match="no instructor source"):
        autograde(path, run=run_in_process)
