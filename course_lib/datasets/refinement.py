"""The training items of a refinement network: frozen estimates, computed once, and their truth.

A refinement (notebook 07's :class:`course_lib.models.SceneFlowRefinement`) learns to correct
the maps of networks that no longer train. Running those networks costs far more than a step of
the small refinement, so :class:`RefinementCrops` computes their maps at the first use of a
sample, keeps them, and cuts a new random crop of maps and ground truth at every access.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from torch.utils.data import Dataset

__all__ = ["RefinementCrops"]

_MAP_KEYS = ("inputs", "flow", "disp1", "disp2")  # what ``maps(sample)`` returns
_TRUTH_MASKS = ("valid_flow", "valid_disp1", "valid_disp2")


class RefinementCrops(Dataset):
    """The refinement's training items of ``samples`` (SceneFlowScenes samples).

    ``maps(sample)`` gives the frozen estimate of one sample: ``inputs (C, H, W)``, ``flow (2,
    H, W)``, ``disp1, disp2 (1, H, W)`` (e.g. ``functools.partial(base_maps, model)`` with
    :func:`course_lib.models.base_maps`); it runs at the first use of a sample and its result is
    kept. Each item is that estimate, the ground truth (``true_flow``, ``true_disp1``,
    ``true_disp2``, the disparities as ``(1, H, W)``) and its masks ``valid_flow, valid_disp1,
    valid_disp2``, all cut to one random window of ``crop = (h, w)`` pixels: a new one at every
    access, ``top`` and then ``left`` drawn by ``np.random.default_rng([seed, index, k])`` for
    the ``k``-th access of the set (counted from 1). ``crop=None`` gives the whole images.
    """

    def __init__(self, maps: Callable[[dict], dict], samples, crop: tuple[int, int] | None,
                 seed: int = 0):
        self.maps, self.samples, self.crop, self.seed = maps, samples, crop, seed
        self.calls, self.kept = 0, {}

    def __len__(self) -> int:
        return len(self.samples)

    def describe(self) -> dict:
        """What keys the checkpoint cache: the function of the maps (with the frozen nets'
        weights it is bound to), the samples, the crop and the seed; not the computed maps,
        whose last bits depend on how the nets' tensors lie in memory (a net just trained and
        the same net reloaded differ there)."""
        return {"maps": self.maps, "samples": self.samples, "crop": self.crop, "seed": self.seed}

    def __getitem__(self, index: int) -> dict:
        sample = self.samples[index]
        if index not in self.kept:
            self.kept[index] = self.maps(sample)
        maps = self.kept[index]
        entry = {**{key: maps[key] for key in _MAP_KEYS}, "true_flow": sample["flow"],
                 "true_disp1": sample["disp1"][None], "true_disp2": sample["disp2"][None],
                 **{key: sample[key] for key in _TRUTH_MASKS}}
        if self.crop is None:
            return entry
        self.calls += 1
        rng = np.random.default_rng([self.seed, index, self.calls])
        height, width = entry["inputs"].shape[-2:]
        top = int(rng.integers(0, height - self.crop[0] + 1))
        left = int(rng.integers(0, width - self.crop[1] + 1))
        window = (..., slice(top, top + self.crop[0]), slice(left, left + self.crop[1]))
        return {key: value[window] for key, value in entry.items()}
