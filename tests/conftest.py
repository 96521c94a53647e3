"""Fixtures shared by the tests of the notebooks' training configurations (issue 17)."""

import pytest
import torch


@pytest.fixture
def course_data(tmp_path, monkeypatch):
    """An empty data root (``COURSE_DATA``) for this test, in the tiny preset."""
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path / "data"))
    return tmp_path / "data"


@pytest.fixture
def no_training(monkeypatch):
    """Call it to make any backward pass fail: what runs afterwards must load, not train."""
    def trap():
        def must_not_train(self, *args, **kwargs):
            raise AssertionError("trained instead of loading from the cache")

        monkeypatch.setattr(torch.Tensor, "backward", must_not_train)

    return trap

