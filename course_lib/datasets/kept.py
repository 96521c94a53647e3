"""Samples produced once and kept: a rendered (or read) training set in memory.

Rendering a 3D scene costs far more than a training step on it, so the notebooks render each
sample once, keep the keys their loss needs, and augment a fresh copy at every access.
"""

from __future__ import annotations

import numpy as np
from torch.utils.data import Dataset

from course_lib.datasets.base import sample_index

__all__ = ["KeptSamples"]


class KeptSamples(Dataset):
    """The samples of ``dataset`` with only ``keys``, each produced when first asked for and
    then kept, and augmented at every access.

    ``transform(sample, rng)`` (e.g. ``course_lib.transforms.depth_paper_recipe()``) is applied
    to a fresh copy of the kept sample at every access, with
    ``rng = np.random.default_rng([seed, index, k])`` for the ``k``-th access of that index:
    each epoch sees new random augmentations, and a rerun sees the same ones (with
    ``num_workers=0``, as the course's loaders use). A run reloaded from its checkpoint never
    produces its training set. ``keep=False`` produces a sample again at every access (a set
    too large to keep).
    """

    def __init__(self, dataset: Dataset, keys: tuple[str, ...], transform=None, seed: int = 0,
                 keep: bool = True):
        self.dataset, self.keys, self.transform = dataset, tuple(keys), transform
        self.seed, self.keep = seed, keep
        self._samples: dict[int, dict] = {}
        self._accesses: dict[int, int] = {}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict:
        index = sample_index(index, len(self), type(self).__name__)
        sample = self._samples.get(index)
        if sample is None:
            sample = self._produce(index)
            if self.keep:
                self._samples[index] = sample
        if self.transform is None:
            return sample
        access = self._accesses.get(index, 0)
        self._accesses[index] = access + 1
        return self.transform(dict(sample), np.random.default_rng([self.seed, index, access]))

    def _produce(self, index: int) -> dict:
        sample = self.dataset[index]
        missing = [key for key in self.keys if key not in sample]
        if missing:
            raise KeyError(f"{type(self.dataset).__name__} samples lack {missing}; this set "
                           f"keeps {list(self.keys)}")
        return {key: sample[key] for key in self.keys}

    def restart(self) -> None:
        """Count accesses from 0 again: the next epoch sees the first epoch's augmentations."""
        self._accesses.clear()

    def describe(self) -> dict:
        """The wrapped dataset, the kept keys, the seed and the transform, for the cache."""
        return {"class": f"{type(self).__module__}.{type(self).__qualname__}",
                "arguments": {"dataset": self.dataset, "keys": list(self.keys)},
                "seed": self.seed, "options": {}, "transform": self.transform}
