"""Rendered samples stored once on disk, so that a fresh kernel does not render them again.

A training set that :class:`~course_lib.datasets.KeptSamples` keeps is, in the class preset,
rendered once into ``$COURSE_DATA/rendered/<dataset>-<preset>-<key>/``: one ``.npy`` file per
kept entry (``camera.fx.npy`` for an entry of a nested dict), holding that entry of every
sample, ``(N, ...)`` in the sample's own dtype (so the stored samples are bit for bit the
rendered ones), and a ``manifest.json`` listing them. The
key is the SHA-256 of :func:`course_lib.fingerprint.describe_data` of the dataset (its class,
arguments, seed and the code of the renderer, as for the checkpoints) and the kept entries: a
fix in the renderer renders anew, a docstring edit does not.

The folder is written under a temporary name and renamed when whole, so an interrupted render
leaves nothing that looks finished (what a killed process left is removed by the next render
of the same set). The files are opened memory-mapped: the operating system reads the pages a
batch needs and can drop them again under memory pressure, instead of holding every sample in
the notebook's memory. Delete the ``rendered`` folder to free the disk; it is rendered again
when next needed.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.utils.data import ConcatDataset, Dataset

from course_lib import config
from course_lib.fingerprint import describe_data, key_of
from course_lib.io import remove_stale_temporaries, temporary_prefix

__all__ = ["MANIFEST", "KEY_LENGTH", "StoredSamples", "rendered_folder", "open_stored",
           "store_samples"]

MANIFEST = "manifest.json"
KEY_LENGTH = 12
"""Hex digits of the data key kept in a stored set's folder name."""


def rendered_folder(dataset, keys: tuple[str, ...]) -> Path:
    """Where the samples of ``dataset`` with entries ``keys`` are stored in the active preset."""
    key = key_of({"rendered": describe_data(dataset), "keys": list(keys)})
    name = f"{_source_name(dataset)}-{config.preset()}-{key[:KEY_LENGTH]}"
    return config.data_root() / "rendered" / name


def _source_name(dataset) -> str:
    """The class name of the dataset that renders the samples, inside a ``Subset``, a
    ``ConcatDataset`` or a ``HardShare``: ``"StereoScenes"`` for ``Subset(StereoScenes(...))``."""
    if isinstance(dataset, ConcatDataset):
        return _source_name(dataset.datasets[0])
    for attribute in ("dataset", "clean"):
        inner = getattr(dataset, attribute, None)
        if isinstance(inner, Dataset):
            return _source_name(inner)
    return type(dataset).__name__


class StoredSamples:
    """The stored samples of one folder: ``stored[i]`` is sample ``i`` as it was rendered (a
    dict of tensors, nested dicts rebuilt), read from arrays memory-mapped copy-on-write, so a
    sample changed in memory never changes the file."""

    def __init__(self, arrays: dict[str, np.ndarray]):
        self.arrays = arrays  # leaf name ("left", "camera.fx") -> (N, ...) array

    def __len__(self) -> int:
        return len(next(iter(self.arrays.values())))

    def __getitem__(self, index: int) -> dict:
        sample: dict = {}
        for leaf, array in self.arrays.items():
            *parents, name = leaf.split(".")
            place = sample
            for parent in parents:
                place = place.setdefault(parent, {})
            place[name] = torch.from_numpy(np.asarray(array[index]))
        return sample


def _leaves(sample: dict, keys, prefix: str = "") -> dict | None:
    """``{"left": tensor, "camera.fx": tensor, ...}``: the tensors of ``sample[keys]``, nested
    dicts flattened with dots; ``None`` when an entry is neither a tensor nor such a dict."""
    leaves = {}
    for key in keys:
        value = sample[key]
        if isinstance(value, dict) and all(isinstance(k, str) and "." not in k for k in value):
            inner = _leaves(value, tuple(value), f"{prefix}{key}.")
            if inner is None:
                return None
            leaves.update(inner)
        elif isinstance(value, torch.Tensor) and not value.requires_grad:
            leaves[f"{prefix}{key}"] = value
        else:
            return None
    return leaves


def open_stored(folder: Path, count: int) -> StoredSamples | None:
    """The samples stored in ``folder``, or ``None`` when it holds no finished set of ``count``
    samples. A folder whose manifest and files do not match is refused with a message (and
    ``None``): it is rendered again."""
    manifest = folder / MANIFEST
    if not manifest.is_file():
        return None
    try:
        listed = json.loads(manifest.read_text(encoding="utf-8"))["entries"]
        arrays = {leaf: np.load(folder / f"{leaf}.npy", mmap_mode="c") for leaf in listed}
        for leaf, array in arrays.items():
            if (len(array) != count or list(array.shape) != listed[leaf]["shape"]
                    or str(array.dtype) != listed[leaf]["dtype"]):
                raise ValueError(f"{leaf}.npy holds {array.dtype} {list(array.shape)}, the "
                                 f"manifest lists {listed[leaf]} for {count} samples")
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as problem:
        print(f"The stored samples in {folder} are damaged ({problem}); rendering them again.")
        return None
    return StoredSamples(arrays) if arrays else None


def store_samples(folder: Path, produce: Callable[[int], dict], count: int,
                  keys: tuple[str, ...]) -> StoredSamples | None:
    """Produce samples ``0 ... count - 1`` in order and store their ``keys`` in ``folder``
    (written under a temporary name, renamed when whole); the stored samples.

    Returns ``None`` and stores nothing when an entry is not a tensor (or a dict of them) or
    its shape or dtype changes from sample to sample: such a set stays in memory only.
    """
    if count == 0:
        return None
    folder.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(folder.parent, folder.name)
    if folder.exists():
        _discard(folder)  # damaged: the caller found no finished set in it
    started = time.perf_counter()
    first = _leaves(produce(0), keys)
    if first is None:
        return None
    temporary = _temporary_folder(folder)
    try:
        arrays = {leaf: np.lib.format.open_memmap(
            temporary / f"{leaf}.npy", mode="w+", dtype=value.numpy().dtype,
            shape=(count, *value.shape)) for leaf, value in first.items()}
        for index in range(count):
            leaves = first if index == 0 else _leaves(produce(index), keys)
            if leaves is None or not _fits(leaves, arrays):
                shutil.rmtree(temporary, ignore_errors=True)
                return None
            for leaf, value in leaves.items():
                arrays[leaf][index] = value.numpy()
        entries = {}
        for leaf, array in arrays.items():
            array.flush()
            entries[leaf] = {"shape": list(array.shape), "dtype": str(array.dtype)}
        del arrays
        (temporary / MANIFEST).write_text(json.dumps({"count": count, "entries": entries},
                                                     indent=1), encoding="utf-8")
        _rename_into_place(temporary, folder)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    print(f"Rendered {count} samples in {time.perf_counter() - started:.0f} s and stored them "
          f"in {folder} (reused by later runs; delete the folder to free the disk).")
    return open_stored(folder, count)


def _fits(leaves: dict, arrays: dict) -> bool:
    """Whether a sample's leaves have the names, shapes and dtypes of the first sample's."""
    return leaves.keys() == arrays.keys() and all(
        tuple(value.shape) == arrays[leaf].shape[1:] and value.numpy().dtype == arrays[leaf].dtype
        for leaf, value in leaves.items())


def _temporary_folder(folder: Path) -> Path:
    """A new empty folder beside ``folder`` named as :func:`course_lib.io.atomic_write` names its
    temporaries (``.<name>.tmp-<pid>-<8 random>``), with the usual permissions (``0o777`` less
    the umask: a class may share one data root)."""
    while True:
        temporary = folder.parent / f"{temporary_prefix(folder.name)}{secrets.token_hex(4)}"
        try:
            temporary.mkdir()
            return temporary
        except FileExistsError:
            continue


def _discard(folder: Path) -> None:
    """Remove ``folder``: first renamed to a temporary name, so that no reader sees it half gone."""
    doomed = _temporary_folder(folder)
    doomed.rmdir()
    os.rename(folder, doomed)
    shutil.rmtree(doomed, ignore_errors=True)


def _rename_into_place(temporary: Path, folder: Path) -> None:
    """Move the finished ``temporary`` folder to ``folder``; when another process stored the
    same set meanwhile, its copy is kept and this one removed."""
    try:
        os.rename(temporary, folder)
    except OSError:
        if not (folder / MANIFEST).is_file():
            raise
        shutil.rmtree(temporary, ignore_errors=True)
