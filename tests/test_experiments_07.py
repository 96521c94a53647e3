"""Notebook 07's runs from the command line (issue 17): ``experiments.sceneflow.train_all``.

The notebook's configuration is shrunk (``preset_training`` patched to a few 64 x 64 samples and
one epoch per stage) so that the three runs train in seconds; everything else is the notebook's.
The class preset is set because the disparity stage is notebook 05's ``train_stereo_net``, which
caches by the preset (it takes no ``use_cache``).
"""

import dataclasses

import pytest

from course_lib import train
from course_lib.experiments import sceneflow as experiment

from cache_helpers import cached_names, same_weights, trap_training


def small_settings(**changes):
    base = experiment.SceneFlowTraining(
        size=(64, 64), train_crop=(64, 64), n_train=8, n_val=2, n_test=2,
        flow_architecture="FlowNetC", flow_width=0.125, max_displacement=2, flow_epochs=1,
        refine_channels=4, refine_epochs=1, crop=(32, 32), disparity_pairs=8,
        disparity_epochs=1, disparity_width=0.125, disparity_displacement=2, batch_size=4,
        warmup=2)
    return dataclasses.replace(base, **changes)


@pytest.fixture
def notebook_root(tmp_path, monkeypatch):
    monkeypatch.setattr(experiment, "preset_training", small_settings)
    monkeypatch.setenv("COURSE_PRESET", "class")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    experiment.sceneflow_split.cache_clear()
    yield tmp_path
    experiment.sceneflow_split.cache_clear()


def test_train_all_caches_each_run_once_and_the_notebook_functions_reload_them(notebook_root,
                                                                                monkeypatch):
    trained = experiment.train_all(use_cache=True, progress=False)
    assert cached_names(notebook_root / "checkpoints") == sorted(experiment.RUNS)
    trap_training(monkeypatch)
    reloaded = experiment.train_all(use_cache=True, progress=False)
    for name in ("DispNetC", "flow net", "SceneFlowNet"):
        assert same_weights(trained[name], reloaded[name]), name
    # as the notebook calls it: the preset's training, progress bars on, the preset's caching
    model, histories = experiment.train_sceneflownet(experiment.preset_training())
    assert all(history.from_cache for history in histories.values())
    assert same_weights(model, trained["SceneFlowNet"])
    assert cached_names(notebook_root / "checkpoints") == sorted(experiment.RUNS)


def test_planning_lists_every_run_of_an_empty_root_and_trains_nothing(notebook_root,
                                                                      monkeypatch):
    trap_training(monkeypatch)
    with train.planning() as plan:
        experiment.train_all(progress=False)
    assert [entry["name"] for entry in plan] == list(experiment.RUNS)
    assert not any(entry["cached"] for entry in plan)
    assert not list(notebook_root.rglob("*.pt"))


def test_a_global_batch_that_does_not_split_over_the_processes_is_refused(notebook_root):
    with pytest.raises(ValueError, match="global batch 4 .* 3 processes"):
        experiment.train_flownet(processes=3, progress=False)
