"""Samples produced once and kept: a rendered (or read) training set in memory, and in the
class preset also on disk (:mod:`course_lib.datasets.stored`), so that a fresh kernel reads it
instead of rendering it again.

Rendering a 3D scene costs far more than a training step on it, so the notebooks render each
sample once, keep the keys their loss needs, and augment a fresh copy at every access.
"""

from __future__ import annotations

import numpy as np
from torch.utils.data import Dataset

from course_lib import config
from course_lib.datasets.base import sample_index
from course_lib.datasets.stored import (StoredSamples, open_stored, rendered_folder,
                                        store_samples)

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

    ``store`` (default ``None``: :func:`course_lib.config.stores_rendered_data`, the class
    preset) also keeps the samples on disk: at the first access every sample is produced, in
    order, and stored (or, when a run before stored the same set, read back memory-mapped),
    bit for bit the same samples. A set that wraps another ``KeptSamples`` never stores: the
    inner one does.
    """

    def __init__(self, dataset: Dataset, keys: tuple[str, ...], transform=None, seed: int = 0,
                 keep: bool = True, store: bool | None = None):
        self.dataset, self.keys, self.transform = dataset, tuple(keys), transform
        self.seed, self.keep = seed, keep
        self._store = store and keep and not isinstance(dataset, KeptSamples)
        self._samples: dict[int, dict] = {}
        self._accesses: dict[int, int] = {}
        self._stored: StoredSamples | None = None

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

    @property
    def stores(self) -> bool:
        """Whether the samples are (to be) stored on disk, now (see ``store``)."""
        if self._store is None:
            return (self.keep and not isinstance(self.dataset, KeptSamples)
                    and config.stores_rendered_data())
        return self._store

    def _produce(self, index: int) -> dict:
        if self.stores:
            stored = self._stored_samples()
            if stored is not None:
                return stored[index]
        return self._kept_entries(index)

    def _kept_entries(self, index: int) -> dict:
        sample = self.dataset[index]
        missing = [key for key in self.keys if key not in sample]
        if missing:
            raise KeyError(f"{type(self.dataset).__name__} samples lack {missing}; this set "
                           f"keeps {list(self.keys)}")
        return {key: sample[key] for key in self.keys}

    def _stored_samples(self) -> StoredSamples | None:
        """The stored samples (read, or produced and stored at the first call); ``None`` where
        the set cannot be stored (then it stays in memory only)."""
        if self._stored is None:
            folder = rendered_folder(self.dataset, self.keys)
            self._stored = open_stored(folder, len(self))
            if self._stored is None:
                self._stored = store_samples(folder, self._kept_entries, len(self), self.keys)
            else:
                print(f"Read {len(self)} stored samples from {folder}.")
            if self._stored is None:
                self._store = False  # entries that cannot be stored: kept in memory only
        return self._stored

    def restart(self) -> None:
        """Count accesses from 0 again: the next epoch sees the first epoch's augmentations."""
        self._accesses.clear()

    def describe(self) -> dict:
        """The wrapped dataset, the kept keys, the seed and the transform, for the cache."""
        return {"class": f"{type(self).__module__}.{type(self).__qualname__}",
                "arguments": {"dataset": self.dataset, "keys": list(self.keys)},
                "seed": self.seed, "options": {}, "transform": self.transform}
