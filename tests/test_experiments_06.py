"""Notebook 06's runs from the command line (issue 17): ``train_all`` trains what the notebook
trains, under the names in ``RUNS``, and the notebook's own calls reload those very runs.

The configuration is shrunk (``settings`` patched to a 17-frame drive and one epoch per
run) so that the sixteen runs train in seconds; everything else is the notebook's.
"""

import dataclasses

import pytest
import torch

from course_lib.datasets import DrivePairs, chained_flow
from course_lib.experiments import speed
from course_lib.speed import block_split
from course_lib.train import dry_run
from course_lib.transforms import hflip

from cache_helpers import as_rank_0_of, same_weights, trap_training


def small_settings():
    return dataclasses.replace(speed.SpeedSettings(), num_frames=17,
                               knots=((0, 8), (0.5, 16), (1, 10)),
                               helper_knots=((0, 14), (0.5, 6), (1, 18)), num_blocks=2, gap=2,
                               epochs=1, depth_epochs=1, flow_epochs=1, nvidia_epochs=1,
                               css_epochs=1, width=0.0625)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The shrunk notebook's runs trained once in a fresh data root."""
    root = tmp_path_factory.mktemp("speed_data")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(speed, "settings", small_settings)
        patch.setenv("COURSE_PRESET", "tiny")
        patch.setenv("COURSE_DATA", str(root))
        _, data = speed.drive_data(small_settings())
        models = speed.train_all(data=data, use_cache=True, progress=False)
    return root, data, models


@pytest.fixture
def cached(trained, monkeypatch):
    root, data, models = trained
    monkeypatch.setattr(speed, "settings", small_settings)
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(root))
    return root, data, models


def test_train_all_writes_one_cache_file_per_run_in_training_order(cached):
    root, _, models = cached
    assert list(models) == list(speed.RUNS) and len(set(speed.RUNS)) == len(speed.RUNS)
    files = sorted(path.name for path in (root / "checkpoints").glob("*.pt"))
    assert len(files) == len(speed.RUNS)
    for name in speed.RUNS:
        assert sum(file.startswith(f"{name}-tiny-") for file in files) == 1, name


def test_a_second_train_all_loads_every_run_instead_of_training(cached, monkeypatch):
    _, _, first = cached
    trap_training(monkeypatch)
    again = speed.train_all(use_cache=True, progress=False)  # renders the drive itself
    assert list(again) == list(speed.RUNS)
    for name in speed.RUNS:
        assert same_weights(first[name], again[name]), name


def test_the_notebooks_own_calls_load_the_same_runs(cached, monkeypatch):
    _, data, first = cached
    trap_training(monkeypatch)
    settings = speed.settings()
    train_idx, val_idx = block_split(len(data), 0.2, num_blocks=settings.num_blocks,
                                     gap=settings.gap, seed=0)
    options = {"use_cache": True, "progress": False}
    depth_net, flow_nets, depth_history, flow_histories = speed.train_helpers(
        data, val_idx, settings, **options)
    assert depth_history.from_cache and all(h.from_cache for h in flow_histories.values())
    regressors = speed.train_regressors(data, train_idx, val_idx, settings, flow_nets["FlowNetC"],
                                        **options)
    leaky, (random_train, random_val) = speed.train_leak_run(data, settings, **options)
    assert len(random_train) + len(random_val) == len(data)
    shortcut = speed.train_shortcut_runs(data, settings, **options)
    assert set(shortcut) == set(speed.SHORTCUT_VARIANTS)
    loaded = {"speed_depth_unet": depth_net, "speed_flownetc": flow_nets["FlowNetC"],
              "speed_pwcnet": flow_nets["PWCNet"],
              speed.regressor_run_name(speed.LEAK_MODEL, tag="random"): leaky}
    loaded.update({speed.regressor_run_name(name, tag="" if scenery == "independent" else scenery):
                   model for (name, scenery), (model, _) in shortcut.items()})
    loaded.update({speed.regressor_run_name(name, speed.DEPTH_INPUTS[depth]): model
                   for (name, depth), model in regressors.items()})
    assert set(loaded) == set(speed.RUNS)
    for name, model in loaded.items():
        assert same_weights(model, first[name]), name


def test_planning_lists_every_run_without_training(tmp_path, monkeypatch):
    monkeypatch.setattr(speed, "settings", small_settings)
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    trap_training(monkeypatch, planning=True)
    with dry_run() as plan:
        speed.train_all(progress=False)
    assert [run["name"] for run in plan] == list(speed.RUNS)
    assert not any(run["cached"] for run in plan)
    assert not list(tmp_path.rglob("*.pt"))


def test_a_batch_that_does_not_split_over_the_processes_is_refused(cached, monkeypatch):
    """Refused before the cache is read: every run of the drive is cached."""
    _, data, _ = cached
    as_rank_0_of(3, monkeypatch)
    with pytest.raises(ValueError, match="global batch 32 does not split evenly over 3"):
        speed.train_all(data=data, use_cache=True, progress=False)


def test_the_mirrored_flow_pairs_key_the_cache_without_drawing_a_mirror(cached):
    """The flow net's pairs are mirrored at random; their cache description must not be."""
    from course_lib.fingerprint import describe_data

    _, data, _ = cached
    pairs = DrivePairs(data, range(len(data)), ("image1", "flow"), mirror=hflip)
    torch.manual_seed(1)
    state = torch.random.get_rng_state()
    first = describe_data(pairs)
    assert torch.equal(torch.random.get_rng_state(), state)  # drew nothing
    torch.manual_seed(2)
    assert describe_data(pairs) == first
    mirrored = [pairs[0] for _ in range(20)]
    flips = [torch.equal(item["flow"], data.flow[0]) for item in mirrored]
    assert 0 < sum(flips) < 20  # both the pair and its mirror are drawn
    flipped = next(item for item, same in zip(mirrored, flips) if not same)
    torch.testing.assert_close(flipped["flow"][0], -data.flow[0][0].flip(-1))


def test_flow_pairs_with_frame_steps_pair_a_frame_with_itself_its_next_and_the_one_after(cached):
    """Step 0: the frame twice and zero flow; step 1: the item itself; step 2: the next item's
    second frame with the chained flow. The last item has no next one and stays a step 1."""
    _, data, _ = cached
    keys = ("image1", "image2", "flow", "valid")
    pairs = DrivePairs(data, range(len(data)), keys, steps=speed.FRAME_STEPS)
    torch.manual_seed(0)
    seen = set()
    for _ in range(60):
        item = pairs[3]
        assert torch.equal(item["image1"], data.image1[3])
        if torch.equal(item["image2"], data.image1[3]):
            assert not item["flow"].any() and item["valid"].all()
            seen.add(0)
        elif torch.equal(item["image2"], data.image2[3]):
            assert torch.equal(item["flow"], data.flow[3])
            seen.add(1)
        else:
            assert torch.equal(item["image2"], data.image2[4])
            flow, valid = chained_flow(data.flow[3], data.flow[4], data.valid[3], data.valid[4])
            assert torch.equal(item["flow"], flow) and torch.equal(item["valid"], valid)
            seen.add(2)
    assert seen == {0, 1, 2}
    last = [pairs[len(data) - 1]["image2"] for _ in range(30)]
    assert all(torch.equal(image, data.image2[-1]) or torch.equal(image, data.image1[-1])
               for image in last)


def test_flow_pairs_refuse_a_frame_step_they_cannot_build(cached):
    _, data, _ = cached
    with pytest.raises(ValueError, match="frame steps among 0, 1 and 2, got \\(3,\\)"):
        DrivePairs(data, range(len(data)), ("image1",), steps=(3,))
