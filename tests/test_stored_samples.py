"""Rendered samples stored on disk (issue 25, item 2): bit for bit the rendered samples, read
back by a fresh set instead of rendered again, keyed by the renderer, and never half-written."""

import json

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset, Subset

from course_lib import config
from course_lib.datasets import KeptSamples, StereoScenes
from course_lib.datasets.stored import MANIFEST, rendered_folder

PAIR_KEYS = ("left", "right", "disparity", "valid")


class Counting(Dataset):
    """Sample ``i``: an image-like float32 tensor, a bool mask, a float64 value and an int64
    label; counts the samples produced and can fail at one of them."""

    def __init__(self, n=5, fail_at=None):
        self.n, self.fail_at, self.produced = n, fail_at, []

    def __len__(self):
        return self.n

    def __getitem__(self, index):
        if index == self.fail_at:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the render
        self.produced.append(index)
        rng = np.random.default_rng(index)
        return {"image": torch.from_numpy(rng.random((3, 4, 5), dtype=np.float32)),
                "valid": torch.from_numpy(rng.random((4, 5)) > 0.5),
                "depth": torch.tensor(rng.random(), dtype=torch.float64),
                "label": torch.tensor(index)}

    def describe(self):
        return {"n": self.n}


KEYS = ("image", "valid", "depth", "label")


@pytest.fixture
def data_root(tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    return tmp_path


def assert_same(stored, rendered, where):
    if isinstance(rendered, dict):
        assert set(stored) == set(rendered), where
        for key in rendered:
            assert_same(stored[key], rendered[key], (*where, key))
    else:
        assert stored.dtype == rendered.dtype and stored.shape == rendered.shape, where
        assert torch.equal(stored, rendered), where


def assert_same_samples(kept, source):
    for index in range(len(source)):
        for key in kept.keys:
            assert_same(kept[index][key], source[index][key], (index, key))


def test_stored_stereo_pairs_are_bit_for_bit_the_rendered_ones_and_a_fresh_set_reads_them(
        data_root, capsys):
    scenes = StereoScenes(3, (32, 48), seed=4)
    first = KeptSamples(Subset(scenes, range(3)), PAIR_KEYS, store=True)
    assert_same_samples(first, scenes)
    folder = rendered_folder(Subset(scenes, range(3)), PAIR_KEYS)
    assert (folder / MANIFEST).is_file() and "Rendered 3 samples" in capsys.readouterr().out
    again = KeptSamples(Subset(StereoScenes(3, (32, 48), seed=4), range(3)), PAIR_KEYS,
                        store=True)
    assert_same_samples(again, scenes)
    assert "Read 3 stored samples" in capsys.readouterr().out


def test_a_fresh_set_reads_the_disk_and_renders_nothing(data_root):
    first = Counting()
    assert_same_samples(KeptSamples(first, KEYS, store=True), Counting())
    assert first.produced == [0, 1, 2, 3, 4]  # every sample once, in order
    second = Counting()
    kept = KeptSamples(second, KEYS, store=True)
    [kept[i] for i in range(5)]
    assert second.produced == []


def test_another_seed_or_another_renderer_is_another_folder(data_root, monkeypatch):
    a = rendered_folder(StereoScenes(3, (32, 48), seed=4), PAIR_KEYS)
    assert a != rendered_folder(StereoScenes(3, (32, 48), seed=5), PAIR_KEYS)
    assert a != rendered_folder(StereoScenes(3, (32, 48), seed=4), PAIR_KEYS[:3])
    assert a.parent == data_root / "rendered" and a.name.startswith("StereoScenes-")
    import course_lib.fingerprint as fingerprint
    monkeypatch.setattr(fingerprint, "code_digest", lambda module: "a renderer fixed today")
    assert a != rendered_folder(StereoScenes(3, (32, 48), seed=4), PAIR_KEYS)


def test_an_interrupted_render_leaves_nothing_that_looks_finished(data_root):
    with pytest.raises(KeyboardInterrupt):
        KeptSamples(Counting(fail_at=3), KEYS, store=True)[0]
    rendered = data_root / "rendered"
    assert list(rendered.iterdir()) == []  # the temporary folder is removed as well
    kept = KeptSamples(Counting(), KEYS, store=True)
    assert_same_samples(kept, Counting())


def test_a_damaged_store_is_said_and_rendered_again(data_root, capsys):
    KeptSamples(Counting(), KEYS, store=True)[0]
    folder = rendered_folder(Counting(), KEYS)
    (folder / "image.npy").write_bytes(b"\x93NUMPY broken")
    source = Counting()
    kept = KeptSamples(source, KEYS, store=True)
    assert_same_samples(kept, Counting())
    assert "damaged" in capsys.readouterr().out and source.produced == [0, 1, 2, 3, 4]
    manifest = json.loads((folder / MANIFEST).read_text())
    assert manifest["entries"]["image"] == {"shape": [5, 3, 4, 5], "dtype": "float32"}


def test_nested_entries_are_stored_and_rebuilt(data_root):
    """SceneFlowScenes' ``camera`` is a dict of scalar tensors: stored as ``camera.fx.npy`` and
    so on, and rebuilt as the same dict."""
    class WithCamera(Counting):
        def __getitem__(self, index):
            return {**super().__getitem__(index),
                    "camera": {"fx": torch.tensor(100.0 + index), "R": torch.eye(3) * index}}

    kept = KeptSamples(WithCamera(), ("image", "camera"), store=True)
    assert_same_samples(kept, WithCamera())
    folder = rendered_folder(WithCamera(), ("image", "camera"))
    assert (folder / "camera.fx.npy").is_file()
    again = KeptSamples(WithCamera(), ("image", "camera"), store=True)
    assert set(again[3]["camera"]) == {"fx", "R"}
    assert again[3]["camera"]["fx"].item() == 103.0
    assert torch.equal(again[3]["camera"]["R"], torch.eye(3) * 3)


def test_a_stored_sample_changed_in_memory_leaves_the_file_as_it_was(data_root):
    kept = KeptSamples(Counting(), KEYS, store=True)
    kept[1]["image"].zero_()
    fresh = KeptSamples(Counting(), KEYS, store=True)
    assert torch.equal(fresh[1]["image"], Counting()[1]["image"])


def test_entries_that_are_not_tensors_stay_in_memory(data_root):
    class Named(Counting):
        def __getitem__(self, index):
            return {**super().__getitem__(index), "name": f"sample {index}"}

    kept = KeptSamples(Named(), ("image", "name"), store=True)
    assert kept[2]["name"] == "sample 2" and not kept.stores
    assert not (data_root / "rendered").exists() or not any((data_root / "rendered").iterdir())


def test_only_the_class_preset_stores_by_default_and_wrappers_never(data_root, monkeypatch):
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    assert not KeptSamples(Counting(), KEYS).stores
    monkeypatch.setenv("COURSE_PRESET", "class")
    assert config.stores_rendered_data()
    inner = KeptSamples(Counting(), KEYS)
    assert inner.stores and not KeptSamples(inner, KEYS, transform=lambda s, r: s).stores
    assert not KeptSamples(Counting(), KEYS, keep=False).stores
    assert not KeptSamples(Counting(), KEYS, store=False).stores


def test_a_dry_run_renders_only_the_samples_it_asks_for(data_root, monkeypatch):
    """``python -m course_lib.experiments --list`` plans each run from two batches: it must not
    render a whole training set to store it."""
    from course_lib.train import dry_run
    monkeypatch.setenv("COURSE_PRESET", "class")
    source = Counting()
    kept = KeptSamples(source, KEYS)
    with dry_run():
        kept[1]
    assert source.produced == [1] and not (data_root / "rendered").exists()
    kept[2]  # training: the whole set is stored now, in order (sample 1 stays as produced)
    assert source.produced == [1, 0, 1, 2, 3, 4]
    assert (rendered_folder(Counting(), KEYS) / MANIFEST).is_file()
