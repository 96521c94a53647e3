"""Notebook 01's run from the command line: the notebook's own configuration (issue 17)."""

import pytest

from course_lib.experiments import __main__ as command_line
from course_lib.experiments import cnn
from course_lib.train import dry_run

from cache_helpers import trap_training


@pytest.fixture
def small(monkeypatch, course_data):
    """Notebook 01's configuration at a few pictures and one epoch, in an empty data root."""
    monkeypatch.setattr(cnn, "settings", lambda: cnn.CNNSettings(n_train=32, n_test=16,
                                                                     epochs=1))
    return course_data


def planned():
    with dry_run() as plan:
        cnn.train_all(progress=False)
    return [(run["name"], run["cached"]) for run in plan]


def test_the_command_line_trains_the_run_that_the_notebook_cells_then_load(small, monkeypatch):
    assert command_line.main(["01", "--preset", "class"]) == 0   # the class preset caches
    assert planned() == [("lenet_shapes", True)]
    trap_training(monkeypatch)
    # the notebook's cells, in their order
    settings = cnn.settings()
    train_set, val_set, _ = cnn.shape_sets(settings)
    model = cnn.build_lenet()
    assert cnn.train_lenet(model, train_set, val_set, settings, progress=False).from_cache

