import numpy as np
import torch

from course_lib import checks


def test_unsolved_exercise_is_reported_not_failed(capsys):
    assert checks.compare("demo", None, np.ones(3)) is None
    assert "not solved yet" in capsys.readouterr().out


def test_correct_answer_passes_and_prints_both(capsys):
    reference = torch.arange(6.0).reshape(2, 3)
    assert checks.compare("demo", reference.numpy() * (1 + 1e-7), reference) is True
    out = capsys.readouterr().out
    assert "your result" in out and "reference" in out and "relative error" in out


def test_wrong_answer_fails():
    assert checks.compare("demo", np.zeros(4), np.ones(4)) is False


def test_wrong_shape_fails_with_message(capsys):
    assert checks.compare("demo", np.zeros(3), np.ones(4)) is False
    assert "wrong shape" in capsys.readouterr().out


def test_relative_error_matches_the_definition():
    yours, reference = np.array([1.0, 2.0, 2.0]), np.array([1.0, 2.0, 3.0])
    expected = 1.0 / np.sqrt(1 + 4 + 9)
    assert abs(checks.relative_error(yours, reference) - expected) < 1e-15


def test_a_wrong_array_names_where_it_differs_most(capsys):
    reference = np.arange(12.0).reshape(3, 4)
    yours = reference.copy()
    yours[2, 1] += 5
    assert checks.compare("demo", yours, reference) is False
    assert "largest difference at index (2, 1): yours 14, reference 9" in capsys.readouterr().out


def test_an_answer_that_is_no_number_is_refused_with_its_type(capsys):
    assert checks.compare("demo", "abc", np.ones(3)) is False
    assert checks.compare("demo", {"u": 1}, np.ones(3)) is False
    out = capsys.readouterr().out
    assert "got str: 'abc'" in out and "got dict" in out and "wrong shape" not in out
