"""Notebook 04's runs from the command line: ``train_all`` fills the cache the notebook reads.

The notebook's configuration is shrunk (``depth_sizes`` patched to a few rooms of 32 x 32 and
one epoch per run) so that its sixteen runs train in seconds; everything else is the notebook's.
"""

import dataclasses

import pytest
import torch

from course_lib.experiments import depth
from course_lib.train import planning

from cache_helpers import cached_names, trap_training


def small_sizes():
    return depth.DepthSizes(size=(32, 32), n_train=8, n_val=2, n_test=2, n_small=8,
                            small_epochs=1)


def one_epoch_settings(sizes, source="IndoorScenes", seed=0):
    return dataclasses.replace(depth.TrainSettings(input_size=sizes.size, width=4, epochs=1,
                                                   batch_size=8, data_key=f"{source}-small"),
                               seed=seed)


def shrink(patch, root):
    """The notebook's configuration at the small sizes, caching under the data root ``root``."""
    patch.setattr(depth, "depth_sizes", small_sizes)
    patch.setattr(depth, "depth_settings", one_epoch_settings)
    patch.setenv("COURSE_DATA", str(root))
    return root / "checkpoints"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``train_all`` once in an empty data root: its models by name, and the data root."""
    root = tmp_path_factory.mktemp("instructor")
    with pytest.MonkeyPatch.context() as patch:
        shrink(patch, root)
        return depth.train_all(use_cache=True, progress=False), root


@pytest.fixture
def shrunk(monkeypatch, tmp_path):
    return shrink(monkeypatch, tmp_path)


def test_train_all_writes_one_cache_file_per_run_then_loads_them_all(trained, monkeypatch):
    models, root = trained
    assert list(models) == list(depth.RUNS)
    assert cached_names(shrink(monkeypatch, root)) == sorted(depth.RUNS)
    trap_training(monkeypatch)
    reloaded = depth.train_all(use_cache=True, progress=False)
    for name in depth.RUNS:
        for mine, theirs in zip(models[name].state_dict().values(),
                                reloaded[name].state_dict().values()):
            assert torch.equal(mine.cpu(), theirs.cpu()), name


def test_the_notebooks_own_calls_load_what_train_all_trained(trained, monkeypatch):
    shrink(monkeypatch, trained[1])
    trap_training(monkeypatch)
    sizes = depth.depth_sizes()  # the notebook's setup cell
    data = depth.depth_data(sizes)
    settings = depth.depth_settings(sizes, data.source)
    runs = [depth.train_depth_model("UNet", "L1", data.train_set, data.val_set, settings,
                                    use_cache=True),
            depth.train_on_subset(data, settings, sizes, use_cache=True),
            depth.train_without_augmentation(data, settings, use_cache=True),
            depth.train_with_random_head(data, settings, use_cache=True)]
    assert all(history.from_cache for _, history in runs)
    comparison = depth.compare_models(data, settings, use_cache=True)
    assert len(comparison.rows) == len(depth.paper_runs())
    assert all(history.from_cache for history in comparison.histories.values())


def test_planning_lists_every_run_in_order_and_trains_nothing(shrunk):
    with planning() as plan:
        depth.train_all(progress=False)
    assert [run["name"] for run in plan] == list(depth.RUNS)
    assert not any(run["cached"] for run in plan) and not list(shrunk.glob("*.pt"))


def test_another_seed_is_another_cache_entry(shrunk):
    sizes = small_sizes()
    data = depth.depth_data(sizes)
    for seed in (0, 1):
        depth.train_depth_model("ResNet-FC", "L1", data.train_set, data.val_set,
                                one_epoch_settings(sizes, seed=seed), use_cache=True)
    assert cached_names(shrunk) == ["depth_resnet-fc_l1", "depth_resnet-fc_l1"]


def test_a_global_batch_that_does_not_split_over_the_processes_is_refused(shrunk):
    data = depth.depth_data(small_sizes())
    with pytest.raises(ValueError, match="global batch 8 does not split evenly over 3"):
        depth.train_all(data=data, processes=3, progress=False)


def test_a_restarted_set_repeats_its_first_augmentations():
    rooms = depth.depth_data(small_sizes()).train_set
    first = [rooms[i]["image"] for i in range(8)]
    second = [rooms[i]["image"] for i in range(8)]
    rooms.restart()
    again = [rooms[i]["image"] for i in range(8)]
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    assert not all(torch.equal(a, b) for a, b in zip(first, second))  # each epoch draws anew
