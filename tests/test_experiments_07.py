"""Notebook 07's runs from the command line (issue 17): ``experiments.sceneflow.train_all``.

The notebook's configuration is shrunk (``settings`` patched to a few 64 x 64 samples and
one epoch per stage) so that the three runs train in seconds; everything else is the notebook's.
The class preset is set because the disparity stage is notebook 05's ``train_stereo_net``, which
caches by the preset (it takes no ``use_cache``).
"""

import dataclasses

import pytest
import torch

from course_lib import train
from course_lib.experiments import sceneflow as experiment

from cache_helpers import as_rank_0_of, cached_names, same_weights, trap_training


def small_settings(**changes):
    base = experiment.SceneFlowSettings(
        size=(64, 64), train_crop=(64, 64), n_train=8, n_val=2, n_test=2,
        flow_architecture="PWCNet", flow_width=0.125, max_displacement=2, flow_epochs=1,
        refine_channels=4, refine_epochs=1, crop=(32, 32), disparity_pairs=8,
        disparity_epochs=1, disparity_width=0.125, disparity_displacement=2, batch_size=4,
        warmup=2)
    return dataclasses.replace(base, **changes)


@pytest.fixture
def notebook_root(tmp_path, monkeypatch):
    monkeypatch.setattr(experiment, "settings", small_settings)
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
    for name in ("SceneFlowNet", "first generation"):
        assert same_weights(trained[name], reloaded[name]), name
    assert type(trained["SceneFlowNet"].flow_net).__name__ == "PWCNet"
    assert type(trained["SceneFlowNet"].disparity_net).__name__ == "CostVolumeStereo"
    assert type(trained["first generation"].flow_net).__name__ == "FlowNetS"
    assert type(trained["first generation"].disparity_net).__name__ == "DispNetC"
    # as the notebook calls it: the preset's training, progress bars on, the preset's caching
    model, histories = experiment.train_sceneflownet(experiment.settings())
    assert all(history.from_cache for history in histories.values())
    assert same_weights(model, trained["SceneFlowNet"])
    assert cached_names(notebook_root / "checkpoints") == sorted(experiment.RUNS)


def test_planning_lists_every_run_of_an_empty_root_and_trains_nothing(notebook_root,
                                                                      monkeypatch):
    trap_training(monkeypatch, planning=True)
    with train.dry_run() as plan:
        experiment.train_all(progress=False)
    assert [entry["name"] for entry in plan] == list(experiment.RUNS)
    assert not any(entry["cached"] for entry in plan)
    assert not list(notebook_root.rglob("*.pt"))


def test_a_global_batch_that_does_not_split_over_the_processes_is_refused(notebook_root,
                                                                          monkeypatch):
    as_rank_0_of(3, monkeypatch)
    with pytest.raises(ValueError, match="global batch 4 .* 3 processes"):
        experiment.train_flow_net(progress=False)


def test_the_hard_test_split_shows_the_test_scenes_through_the_hard_cameras(notebook_root):
    from course_lib.datasets.scenes3d import SceneFlowScenes
    training = small_settings(n_train=4)
    test, test_hard = (experiment.sceneflow_split(training, split) for split in ("test", "test_hard"))
    for clean, hard in zip(test, test_hard):
        assert torch.equal(clean["flow"], hard["flow"]) and torch.equal(clean["disp2"], hard["disp2"])
        assert not torch.equal(clean["right1"], hard["right1"])
    # every second training scene is hard, in the scenes' own order
    train = experiment.sceneflow_split(training, "train")
    hard = SceneFlowScenes(4, size=training.size, seed=training.seeds[0], **experiment.HARD_CAMERAS)
    clean = SceneFlowScenes(4, size=training.size, seed=training.seeds[0])
    for index, source in enumerate([clean, hard, clean, hard]):
        assert torch.equal(train[index]["right2"], source[index]["right2"]), index
    with pytest.raises(ValueError, match="test_hard"):
        experiment.sceneflow_split(training, "hard")
