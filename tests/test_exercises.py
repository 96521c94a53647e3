"""Every exercise's check accepts its reference solution, reports the stub as not solved, and
rejects plausible wrong answers (``exercise_wrong_answers.py``) with a message that helps.

The reference solutions are read from the instructor notebooks and the stubs from the student
notebooks, so these tests check what the course ships, not copies of it.
"""

import ast
import io
from contextlib import redirect_stdout
from pathlib import Path

import pytest

from course_lib.exercises import EXERCISES, ExerciseFailed, check, grade
from course_lib.instructor.notebooks import (cell_text, grade_id, is_solution, is_test,
                                             read_notebook, setup_cell)
from exercise_wrong_answers import WRONG_ANSWERS

ROOT = Path(__file__).resolve().parents[1]


def import_namespace(notebook: dict) -> dict:
    """The names that the notebook's setup cell imports (its other statements are not run)."""
    tree = ast.parse(cell_text(setup_cell(notebook)))
    imports = ast.Module([node for node in tree.body
                          if isinstance(node, (ast.Import, ast.ImportFrom))], type_ignores=[])
    namespace = {}
    exec(compile(imports, "<setup imports>", "exec"), namespace)
    return namespace


def exercise_cells(folder: str):
    """``{exercise name: (namespace, solution cell text, function name)}`` from ``folder``."""
    found = {}
    for path in sorted((ROOT / folder).glob("*.ipynb")):
        notebook = read_notebook(path)
        cells = notebook["cells"]
        for index, cell in enumerate(cells):
            if is_test(cell):
                call = ast.parse(cell_text(cell)).body[0].value  # exercises.check("name", fn)
                name, function = call.args[0].value, call.args[1].id
                solution = cells[index - 1]
                assert is_solution(solution), f"{path.name}: the cell before {grade_id(cell)}"
                found[name] = (path.stem, import_namespace(notebook), cell_text(solution),
                               function)
    return found


INSTRUCTOR, STUDENT = exercise_cells("instructor"), exercise_cells("notebooks")


def defined(namespace: dict, source: str, function: str):
    namespace = dict(namespace)
    exec(source, namespace)
    return namespace[function]


def quietly(function, *arguments, **keywords):
    printed = io.StringIO()
    with redirect_stdout(printed):
        result = function(*arguments, **keywords)
    return result, printed.getvalue()


def test_every_exercise_is_in_its_notebook_once_with_a_solution_and_wrong_answers():
    assert set(INSTRUCTOR) == set(STUDENT) == set(EXERCISES) == set(WRONG_ANSWERS)
    for name, (notebook, *_) in INSTRUCTOR.items():
        assert EXERCISES[name].notebook == notebook, name
    assert min(len(wrong) for wrong in WRONG_ANSWERS.values()) >= 2


@pytest.mark.parametrize("name", sorted(EXERCISES))
def test_the_reference_solution_passes_the_visible_and_the_hidden_case(name):
    _, namespace, source, function = INSTRUCTOR[name]
    solution = defined(namespace, source, function)
    (visible, printed), (hidden, _) = quietly(check, name, solution), \
        quietly(check, name, solution, hidden=True)
    assert visible is True and hidden is True, printed
    quietly(grade, name, solution)


@pytest.mark.parametrize("name", sorted(EXERCISES))
def test_the_stub_is_reported_as_not_solved_and_grades_zero(name):
    _, namespace, source, function = STUDENT[name]
    stub = defined(namespace, source, function)
    verdict, printed = quietly(check, name, stub)
    assert verdict is None and "not solved yet" in printed
    with pytest.raises(ExerciseFailed, match="not solved"):
        quietly(grade, name, stub)


WRONG = [(name, label) for name in sorted(WRONG_ANSWERS) for label in WRONG_ANSWERS[name]]


@pytest.mark.parametrize("name, label", WRONG, ids=[f"{n}: {label}" for n, label in WRONG])
def test_a_plausible_wrong_answer_fails_the_visible_check_with_a_message(name, label):
    _, namespace, _, _ = INSTRUCTOR[name]
    answer = defined({**namespace, "math": __import__("math")}, WRONG_ANSWERS[name][label],
                     "answer")
    verdict, printed = quietly(check, name, answer)
    assert verdict is False, f"{name}: the check accepts '{label}'"
    assert any(hint in printed for hint in ("not yet correct", "wrong shape", "raised")), printed
    assert "reference" in printed or "wrong shape" in printed or "raised" in printed


@pytest.mark.parametrize("name", sorted(n for n in EXERCISES if EXERCISES[n].case().arguments))
def test_an_answer_that_memorised_the_visible_case_fails_the_hidden_one(name):
    visible = EXERCISES[name].case()
    verdict, _ = quietly(check, name, lambda *arguments: visible.expected, hidden=True)
    assert verdict is False


def test_an_answer_that_raises_or_writes_into_its_inputs_is_reported_not_crashed():
    def raises(feature):
        raise IndexError("index 9 is out of bounds")

    def writes_into_its_input(feature):
        feature[:] = 0
        return feature[::2, ::2]

    verdict, printed = quietly(check, "max pooling", raises)
    assert verdict is False and "raised IndexError: index 9 is out of bounds" in printed
    assert quietly(check, "max pooling", writes_into_its_input)[0] is False
    assert EXERCISES["max pooling"].case().arguments[0].any()  # the case is drawn afresh
    with pytest.raises(KeyError, match="no exercise is called 'max-pooling'"):
        check("max-pooling", raises)
