"""Notebook 05's runs from the command line: ``experiments.stereo.train_all`` (issue 17), and
the learning-rate schedule of its runs.

The notebook's configuration is shrunk (``settings`` patched to a few tiny pairs and one
epoch) so that its three nets train in seconds; everything else is the notebook's. The schedule
is checked against the closed form of a warm-up and a cosine.
"""

import dataclasses
import math

import pytest
import torch

from course_lib.experiments import stereo
from course_lib.experiments.stereo import FINAL_LR_FACTOR, StereoSettings, learning_rate_schedule
from course_lib.models import DispNetC

from cache_helpers import as_rank_0_of, trap_training


def small_training(**changes):
    base = stereo.StereoSettings(size=(64, 64), n_train=8, n_val=4, n_test=4, width=0.125,
                                 max_displacement=2, epochs=1, batch_size=4, warmup=2,
                                 self_supervised_epochs=1)
    return dataclasses.replace(base, **changes)


@pytest.fixture
def shrunk(tmp_path, monkeypatch):
    monkeypatch.setattr(stereo, "settings", small_training)
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    return tmp_path / "checkpoints"


def test_train_all_caches_one_file_per_run_and_the_notebooks_calls_reload_them(shrunk,
                                                                               monkeypatch):
    models = stereo.train_all(use_cache=True, progress=False)
    assert list(models) == [*stereo.MODELS, "CostVolumeStereo (self-supervised)"]
    cached = sorted(path.name.split("-")[0] for path in shrunk.glob("*.pt"))
    assert cached == sorted(stereo.RUNS)

    trap_training(monkeypatch)
    again = stereo.train_all(use_cache=True, progress=False)
    for name in models:  # reloaded: the very same weights
        for trained, loaded in zip(models[name].state_dict().values(),
                                   again[name].state_dict().values()):
            assert torch.equal(trained, loaded)
    # the notebook's own call (train_stereo_net with the preset's training) loads as well
    net, history = stereo.train_stereo_net("DispNetC", stereo.settings(), use_cache=True,
                                           progress=False)
    assert len(history["val_epe"]) == 1 and isinstance(net, DispNetC)
    assert len(list(shrunk.glob("*.pt"))) == len(stereo.RUNS)


def test_a_global_batch_that_does_not_split_over_the_processes_is_refused(shrunk, monkeypatch):
    as_rank_0_of(3, monkeypatch)
    with pytest.raises(ValueError, match="global batch 4.*3 processes"):
        stereo.train_all(use_cache=True, progress=False)


def test_planning_lists_every_run_as_not_cached_and_trains_nothing(shrunk, monkeypatch):
    from course_lib.train import dry_run
    trap_training(monkeypatch, planning=True)
    with dry_run() as plan:
        models = stereo.train_all(use_cache=True, progress=False)
    assert [run["name"] for run in plan] == list(stereo.RUNS)
    assert not any(run["cached"] for run in plan) and not list(shrunk.glob("*.pt"))
    assert list(models) == [*stereo.MODELS, "CostVolumeStereo (self-supervised)"]


def test_learning_rate_warms_up_linearly_then_follows_the_cosine_to_its_floor():
    training = StereoSettings(size=(64, 64), n_train=8, n_val=4, n_test=4, width=0.125,
                              max_displacement=2, epochs=1, warmup=10, decay="cosine")
    factor = learning_rate_schedule(training, total_steps=110)
    assert [factor(s) for s in (0, 4, 9)] == pytest.approx([0.1, 0.5, 1.0])
    assert factor(10) == pytest.approx(1.0)
    assert factor(60) == pytest.approx(FINAL_LR_FACTOR + (1 - FINAL_LR_FACTOR) * 0.5)
    assert factor(35) == pytest.approx(FINAL_LR_FACTOR + (1 - FINAL_LR_FACTOR) * 0.5 * (1 + math.cos(math.pi / 4)))
    assert factor(110) == pytest.approx(FINAL_LR_FACTOR) and factor(500) == pytest.approx(FINAL_LR_FACTOR)
    constant = StereoSettings(**{**training.__dict__, "decay": "none"})
    assert learning_rate_schedule(constant, 110)(100) == 1.0


def test_an_unknown_decay_is_refused():
    training = StereoSettings(size=(64, 64), n_train=8, n_val=4, n_test=4, width=0.125,
                              max_displacement=2, epochs=1, warmup=1, decay="linear")
    with pytest.raises(ValueError, match="decay must be 'none' or 'cosine', got 'linear'"):
        learning_rate_schedule(training, 10)
