"""``environment_set`` sets variables inside its block and restores them after, errors too."""

import os

import pytest

from course_lib.environment import environment_set


def test_variables_are_set_inside_and_restored_or_unset_after(monkeypatch):
    monkeypatch.setenv("COURSE_TEST_KEPT", "before")
    monkeypatch.delenv("COURSE_TEST_NEW", raising=False)
    with pytest.raises(RuntimeError):
        with environment_set(COURSE_TEST_KEPT="inside", COURSE_TEST_NEW="new"):
            assert os.environ["COURSE_TEST_KEPT"] == "inside"
            assert os.environ["COURSE_TEST_NEW"] == "new"
            raise RuntimeError("the block fails")
    assert os.environ["COURSE_TEST_KEPT"] == "before"
    assert "COURSE_TEST_NEW" not in os.environ
