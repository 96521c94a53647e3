"""The rooms of a monocular-depth experiment: training, validation and test sets, kept once made.

:func:`depth_sets` reads NYU Depth v2 (resized) or renders ``IndoorScenes``; every set keeps
``image, depth, valid`` of its samples (:class:`~course_lib.datasets.kept.KeptSamples`). The
caller chooses the transforms: the training set's augmentation (the depth paper's recipe,
:func:`course_lib.transforms.depth_paper_recipe`), the normalisation of the other sets, and
the resizing of a real dataset's images.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from torch.utils.data import Dataset, Subset

from course_lib import config
from course_lib.datasets.base import capped_count
from course_lib.datasets.kept import KeptSamples
from course_lib.datasets.real import NYUDepthV2
from course_lib.datasets.scenes3d import IndoorScenes

__all__ = ["DEPTH_SAMPLE_KEYS", "VAL_SHARE", "DepthSets", "depth_sets", "nyu_depth_file"]

DEPTH_SAMPLE_KEYS = ("image", "depth", "valid")
"""What a depth set keeps of a sample."""

VAL_SHARE = 0.2
"""The largest share of a real training split that :func:`depth_sets` holds out for validation
when the split is smaller than the training and validation rooms asked for together."""


def nyu_depth_file() -> Path:
    """Where :class:`~course_lib.datasets.real.NYUDepthV2` reads its labeled ``.mat`` file."""
    return config.data_root() / "nyu_depth_v2" / "nyu_depth_v2_labeled.mat"


@dataclass
class DepthSets:
    """The sets as the models see them, and the raw rooms for the figures.

    ``train_set`` carries the paper's augmentation (ending in ImageNet normalisation),
    ``plain_train_set`` the same rooms only normalised; ``val_set`` and ``test_set`` are
    normalised, ``test_raw`` is the test set before normalisation (images in [0, 1]).
    """

    source: str
    train_raw: Dataset
    val_raw: Dataset
    test_raw: Dataset
    train_set: Dataset
    plain_train_set: Dataset
    val_set: Dataset
    test_set: Dataset


def _sources(size, n_train: int, n_val: int, n_test: int, source: str, resize):
    """The training source (training and validation rooms) and the test source."""
    if source == "NYUDepthV2":
        return (NYUDepthV2(nyu_depth_file(), split="train", transform=resize),
                NYUDepthV2(nyu_depth_file(), split="test", transform=resize))
    if source == "IndoorScenes":
        return IndoorScenes(n_train + n_val, size, seed=0), IndoorScenes(n_test, size, seed=1)
    raise ValueError(f"unknown depth source {source!r}; expected 'IndoorScenes' or 'NYUDepthV2'")


def depth_sets(size: tuple[int, int], n_train: int, n_val: int, n_test: int, *,
               augment: Callable, normalize: Callable, resize: Callable | None = None,
               source: str = "IndoorScenes", seed: int = 0) -> DepthSets:
    """``n_train, n_val, n_test`` rooms from ``source``: ``"IndoorScenes"`` (rendered at
    ``size = (H, W)`` pixels) or ``"NYUDepthV2"`` (its file under the data root, each sample
    through ``resize``, e.g. ``transforms.Resize(size)``).

    ``augment(sample, rng)`` transforms the training set (e.g.
    ``transforms.depth_paper_recipe()``), ``normalize`` the training set of ``plain_train_set``
    and the validation and test sets (e.g. ``transforms.Normalize()``).

    Training and validation rooms come from one source (rendered: seed 0; NYU: its train
    split), the test rooms from another (seed 1; its test split). Rooms are produced on first
    use and then kept (not the training rooms of the full preset: ``config.keeps_rendered_data``).
    ``seed`` seeds the augmentation of the training set.

    The validation rooms are the last ``n_val`` of the training source and the training rooms
    its first ``n_train``. A real split holds what it holds (NYU Depth v2's official train
    split: 795 images, its test split 654): where it is smaller than ``n_train + n_val``, at
    most :data:`VAL_SHARE` of it is held out for validation and the training rooms are the
    rest, capped at the request, so the two never overlap and no index passes the end. Each set
    that gets fewer rooms than asked for says so in one warning line
    (:func:`course_lib.datasets.base.capped_count`).
    """
    train_source, test_source = _sources(size, n_train, n_val, n_test, source, resize)
    title = getattr(train_source, "TITLE", type(train_source).__name__)
    available = len(train_source)
    if n_train + n_val > available:  # a real split smaller than the request
        n_val = capped_count(n_val, max(1, int(available * VAL_SHARE)),
                             f"{title} validation rooms (at most {VAL_SHARE:.0%} of the "
                             f"{available} images of its train split)")
    n_train = capped_count(n_train, available - n_val,
                           f"{title} training rooms ({available} in its train split, {n_val} "
                           f"held out for validation)")
    n_test = capped_count(n_test, len(test_source), f"{title} test rooms (its test split)")
    keep = config.keeps_rendered_data()  # the full preset's 20,000 rooms are not kept
    train_raw = KeptSamples(Subset(train_source, range(n_train)), DEPTH_SAMPLE_KEYS, keep=keep)
    val_raw = Subset(train_source, range(available - n_val, available))
    test_raw = KeptSamples(Subset(test_source, range(n_test)), DEPTH_SAMPLE_KEYS)
    return DepthSets(
        source=type(train_source).__name__, train_raw=train_raw, val_raw=val_raw,
        test_raw=test_raw,
        train_set=KeptSamples(train_raw, DEPTH_SAMPLE_KEYS, augment, seed=seed, keep=keep),
        plain_train_set=KeptSamples(train_raw, DEPTH_SAMPLE_KEYS, normalize, keep=keep),
        val_set=KeptSamples(val_raw, DEPTH_SAMPLE_KEYS, normalize),
        test_set=KeptSamples(test_raw, DEPTH_SAMPLE_KEYS, normalize))
