"""Notebook 04's runs from the command line: ``train_all`` fills the cache the notebook reads.

The notebook's configuration is shrunk (``settings`` patched to a few rooms of 32 x 32 and
one epoch per run) so that its 29 runs train in seconds; everything else is the notebook's.
"""

import dataclasses
import re
import warnings

import numpy as np
import pytest
import torch

from course_lib.experiments import depth
from course_lib.train import dry_run

from cache_helpers import as_rank_0_of, cached_names, trap_training
from test_real_datasets import write_nyu


def small_settings(seed=0, synthetic=False):
    """A few rooms of 32 x 32, one epoch per run."""
    return depth.DepthSettings(size=(32, 32), n_train=8, n_val=2, n_test=2, n_small=8,
                               small_epochs=1, width=4, epochs=1, batch_size=8,
                               data_key="IndoorScenes-small", seed=seed)


def shrink(patch, root):
    """The notebook's configuration at the small sizes, caching under the data root ``root``."""
    patch.setattr(depth, "settings", small_settings)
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
    settings = depth.settings()  # the notebook's setup cell
    data = depth.depth_data(settings)
    runs = [depth.train_depth_model("UNet", "L1", data.train_set, data.val_set, settings,
                                    use_cache=True),
            depth.train_on_subset(data, settings, use_cache=True),
            depth.train_without_augmentation(data, settings, use_cache=True),
            depth.train_with_random_head(data, settings, use_cache=True)]
    assert all(history.from_cache for _, history in runs)
    comparison = depth.compare_models(data, settings, use_cache=True)
    assert len(comparison.rows) == len(depth.paper_runs())
    assert all(history.from_cache for history in comparison.histories.values())


def test_planning_lists_every_run_in_order_and_trains_nothing(shrunk):
    with dry_run() as plan:
        depth.train_all(progress=False)
    assert [run["name"] for run in plan] == list(depth.RUNS)
    assert not any(run["cached"] for run in plan) and not list(shrunk.glob("*.pt"))
    assert not (shrunk.parent / "pretrained").exists()  # no encoder file from an untrained run


def test_another_seed_is_another_cache_entry(shrunk):
    data = depth.depth_data(small_settings())
    for seed in (0, 1):
        depth.train_depth_model("ResNet-FC", "L1", data.train_set, data.val_set,
                                small_settings(seed=seed), use_cache=True)
    assert cached_names(shrunk) == ["depth_resnet-fc_l1", "depth_resnet-fc_l1"]


def test_a_global_batch_that_does_not_split_over_the_processes_is_refused(shrunk, monkeypatch):
    data = depth.depth_data(small_settings())
    as_rank_0_of(3, monkeypatch)
    with pytest.raises(ValueError, match="global batch 8 does not split evenly over 3"):
        depth.train_all(data=data, progress=False)


def test_a_restarted_set_repeats_its_first_augmentations():
    rooms = depth.depth_data(small_settings()).train_set
    first = [rooms[i]["image"] for i in range(8)]
    second = [rooms[i]["image"] for i in range(8)]
    rooms.restart()
    again = [rooms[i]["image"] for i in range(8)]
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    assert not all(torch.equal(a, b) for a, b in zip(first, second))  # each epoch draws anew


def test_a_real_split_smaller_than_the_preset_is_used_whole_disjoint_and_said(course_data,
                                                                              monkeypatch):
    """Issue 23: NYU Depth v2 under the data root holds fewer training images than the preset
    asks for. The sets are the split's own images (none past its end), validation is disjoint
    from training, every sample reads, and a warning names the dataset, the request and the
    count used."""
    rng = np.random.default_rng(23)
    images = rng.integers(0, 256, (14, 12, 16, 3), dtype=np.uint8)
    depths = rng.uniform(0.5, 10, (14, 12, 16)).astype(np.float32)
    train_split, test_split = [1, 2, 3, 5, 6, 7, 9, 10, 12, 13], [4, 8, 11, 14]  # 1-based
    write_nyu(course_data / "nyu_depth_v2", images, depths, train_split, test_split, monkeypatch)
    settings = depth.settings()  # tiny: 48 training, 8 validation and 16 test rooms
    assert settings.n_train + settings.n_val > len(train_split)
    assert settings.n_test > len(test_split)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        data = depth.depth_data(settings)
        for dataset in (data.train_set, data.plain_train_set, data.val_set, data.test_set):
            for index in range(len(dataset)):  # not `for sample in dataset`: it stops at IndexError
                sample = dataset[index]
                assert sample["image"].shape == (3, *settings.size), index
                assert sample["depth"].shape == sample["valid"].shape == settings.size, index
        small = dataclasses.replace(settings, small_epochs=1, width=4, epochs=1, batch_size=4)
        depth.train_on_subset(data, small)  # 16 small-subset rooms asked, 8 there
    nyu = data.train_raw.dataset.dataset  # KeptSamples(Subset(NYUDepthV2))
    train_rooms = {int(nyu.indices[i]) for i in data.train_raw.dataset.indices}
    val_rooms = {int(nyu.indices[i]) for i in data.val_raw.indices}
    assert data.source == "NYUDepthV2"
    assert (len(data.train_set), len(data.val_set), len(data.test_set)) == (8, 2, 4)
    assert not train_rooms & val_rooms
    assert train_rooms | val_rooms == {index - 1 for index in train_split}  # 0-based in the file
    messages = "\n".join(str(warning.message) for warning in caught)
    for what, asked, used in (("training", 48, 8), ("validation", 8, 2), ("test", 16, 4),
                              ("small subset", 16, 8)):
        assert re.search(rf"NYU.*{what}.*\b{asked} requested.*\b{used} available", messages), what


def independent_smooth_l1(model, dataset, beta):
    """torch's own smooth-L1 over each test image's valid pixels, averaged over the images."""
    samples = [dataset[index] for index in range(len(dataset))]
    with torch.no_grad():  # one batch: GroupNorm at 1 x 1 pixels needs more than one image
        pred = model.eval()(torch.stack([sample["image"] for sample in samples]))[:, 0]
    per_image = [torch.nn.functional.smooth_l1_loss(p[s["valid"]].double(),
                                                    s["depth"][s["valid"]].double(), beta=beta)
                 for p, s in zip(pred, samples)]
    return float(torch.stack(per_image).mean())


def test_report_table_shows_the_smooth_l1_runs_with_their_test_smooth_l1():
    """Issue 22, item 13: Table 1 of the report holds the models trained with smooth-L1, under
    three test metrics. Its smooth-L1 column is torch's smooth-L1 with beta = 1 over the valid
    pixels of each test image, averaged over the images, and not that of another run or beta."""
    settings = dataclasses.replace(small_settings(), n_test=4, epochs=3, batch_size=4, lr=3e-3)
    data = depth.depth_data(settings)
    runs = [("FPN", "smooth-L1"), ("UNet", "L1"), ("UNet", "smooth-L1"), ("UNet", "L2")]
    comparison = depth.compare_models(data, settings, runs, use_cache=False)
    title, header, *lines = comparison.report_table().splitlines()
    assert header.split()[0] == "model" and "smooth-L1" in title
    shown = {line.split()[0]: [float(cell) for cell in line.split()[1:]] for line in lines}
    assert list(shown) == ["UNet", "FPN"]  # the smooth-L1 runs, in the paper's model order
    for model in shown:
        row, trained = comparison.get(model, "smooth-L1"), comparison.models[(model, "smooth-L1")]
        assert shown[model][:2] == [round(row["abs_rel"], 4), round(row["sq_rel"], 4)]
        expected = independent_smooth_l1(trained, data.test_set, beta=1.0)
        assert shown[model][2] == pytest.approx(expected, abs=6e-5), model  # 4 decimals shown
        wrong_beta = independent_smooth_l1(trained, data.test_set, beta=2.0)
        assert abs(shown[model][2] - wrong_beta) > 1e-3, model
    for loss in ("L1", "L2"):  # the UNets trained with the other losses are not the row shown
        other = independent_smooth_l1(comparison.models[("UNet", loss)], data.test_set, beta=1.0)
        assert abs(shown["UNet"][2] - other) > 3e-4, (loss, other, shown["UNet"])
