"""Notebook 05's runs from the command line: ``experiments.stereo.train_all`` (issue 17).

The notebook's configuration is shrunk (``preset_training`` patched to a few tiny pairs and one
epoch) so that its three nets train in seconds; everything else is the notebook's.
"""

import dataclasses

import pytest
import torch

from course_lib.experiments import stereo

from cache_helpers import trap_training


def small_training(**changes):
    base = stereo.StereoTraining(size=(64, 64), n_train=8, n_val=4, n_test=4, width=0.125,
                                 max_displacement=2, epochs=1, batch_size=4, warmup=2)
    return dataclasses.replace(base, **changes)


@pytest.fixture
def shrunk(tmp_path, monkeypatch):
    monkeypatch.setattr(stereo, "preset_training", small_training)
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    return tmp_path / "checkpoints"


def test_train_all_caches_one_file_per_run_and_the_notebooks_calls_reload_them(shrunk,
                                                                               monkeypatch):
    models = stereo.train_all(use_cache=True, progress=False)
    assert list(models) == list(stereo.MODELS)
    cached = sorted(path.name.split("-")[0] for path in shrunk.glob("*.pt"))
    assert cached == sorted(stereo.RUNS)

    trap_training(monkeypatch)
    again = stereo.train_all(use_cache=True, progress=False)
    for name in stereo.MODELS:  # reloaded: the very same weights
        for trained, loaded in zip(models[name].state_dict().values(),
                                   again[name].state_dict().values()):
            assert torch.equal(trained, loaded)
    # the notebook's own call (train_stereo_net with the preset's training) loads as well
    net, history = stereo.train_stereo_net("DispNetC", stereo.preset_training(), use_cache=True,
                                        progress=False)
    assert len(history["val_epe"]) == 1 and isinstance(net, stereo.DispNetC)
    assert len(list(shrunk.glob("*.pt"))) == len(stereo.RUNS)


def test_a_global_batch_that_does_not_split_over_the_processes_is_refused(shrunk):
    with pytest.raises(ValueError, match="global batch 4.*3 processes"):
        stereo.train_all(processes=3, use_cache=True, progress=False)


def test_planning_lists_every_run_as_not_cached_and_trains_nothing(shrunk, monkeypatch):
    from course_lib.train import planning
    trap_training(monkeypatch, planning=True)
    with planning() as plan:
        models = stereo.train_all(use_cache=True, progress=False)
    assert [run["name"] for run in plan] == list(stereo.RUNS)
    assert not any(run["cached"] for run in plan) and not list(shrunk.glob("*.pt"))
    assert list(models) == list(stereo.MODELS)
