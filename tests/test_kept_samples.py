"""KeptSamples: each sample produced once, only the kept keys, augmented anew at each access."""

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from course_lib.datasets import KeptSamples
from course_lib.fingerprint import describe_data


class Counting(Dataset):
    """Sample ``i`` is ``{"x": [i], "extra": ...}``; counts how often each is produced."""

    def __init__(self, n=4):
        self.n, self.produced = n, []

    def __len__(self):
        return self.n

    def __getitem__(self, index):
        self.produced.append(index)
        return {"x": torch.tensor([float(index)]), "extra": torch.zeros(1000)}

    def describe(self):
        return {"n": self.n}


def add_noise(sample, rng):
    return {**sample, "x": sample["x"] + float(rng.normal())}


def test_a_kept_sample_is_produced_once_and_holds_only_the_kept_keys():
    source = Counting()
    kept = KeptSamples(source, ("x",))
    assert [kept[i]["x"].item() for i in (0, 1, 0, -1)] == [0.0, 1.0, 0.0, 3.0]
    assert source.produced == [0, 1, 3] and set(kept[0]) == {"x"}
    fresh = KeptSamples(source, ("x",), keep=False)
    fresh[2], fresh[2]
    assert source.produced[-2:] == [2, 2]


def test_each_access_draws_new_augmentations_and_a_rerun_the_same_ones():
    kept = KeptSamples(Counting(), ("x",), transform=add_noise, seed=5)
    first, second = kept[1]["x"].item(), kept[1]["x"].item()
    expected = [1 + np.random.default_rng([5, 1, k]).normal() for k in (0, 1)]
    assert [first, second] == pytest.approx(expected) and first != second
    assert kept[1]["x"].item() != first  # third access
    kept.restart()
    assert kept[1]["x"].item() == pytest.approx(first)
    assert kept._samples[1]["x"].item() == 1.0  # the kept sample itself is never augmented


def test_missing_keys_and_bad_indices_get_clear_errors():
    with pytest.raises(KeyError, match=r"Counting samples lack \['depth'\]"):
        KeptSamples(Counting(), ("x", "depth"))[0]
    with pytest.raises(IndexError, match="KeptSamples has 4 samples, asked for 4"):
        KeptSamples(Counting(), ("x",))[4]


def test_the_cache_key_sees_the_kept_keys_and_the_seed_without_producing_anything():
    source = Counting()
    base = describe_data(KeptSamples(source, ("x",), seed=0))
    assert source.produced == []
    assert describe_data(KeptSamples(source, ("x",), seed=0)) == base
    assert describe_data(KeptSamples(source, ("x", "extra"), seed=0)) != base
    assert describe_data(KeptSamples(source, ("x",), seed=1)) != base
