"""Fixtures shared by the tests of the notebooks' training configurations (issue 17)."""

import pytest


@pytest.fixture
def course_data(tmp_path, monkeypatch):
    """An empty data root (``COURSE_DATA``) for this test, in the tiny preset."""
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path / "data"))
    return tmp_path / "data"


@pytest.fixture
def checkout(monkeypatch):
    """``edit(module, change)``: the cache key sees course_lib's ``module`` as
    ``change(source)`` (``cache_helpers.edited_checkout``); forgotten again after the test,
    whether it passed or not."""
    from cache_helpers import edited_checkout
    from course_lib import fingerprint

    yield edited_checkout(monkeypatch)
    fingerprint.forget_code()
