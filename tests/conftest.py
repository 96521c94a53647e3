"""Fixtures shared by the tests of the notebooks' training configurations (issue 17)."""

import pytest


@pytest.fixture
def course_data(tmp_path, monkeypatch):
    """An empty data root (``COURSE_DATA``) for this test, in the tiny preset."""
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path / "data"))
    return tmp_path / "data"

