"""Presets, seeding, the compute device and the data root.

Every notebook reads its sizes from the *preset*, chosen by the environment variable
``COURSE_PRESET``:

=========  =====================================================================
``tiny``   pytest and CI: seconds per notebook, results only roughly right
``class``  the default: a few minutes per notebook on a 2-core laptop CPU
``full``   the sources' scale where they state it (a Flying Chairs-sized set, a
           FlyingThings3D-sized one, the speed paper's epochs): hours to days, for a GPU
           machine (listing notebook 03's runs alone takes 15 GB of memory)
=========  =====================================================================

``python -m course_lib.experiments --list --preset full`` prints every run's optimizer steps
and its estimated time on this machine and on one GPU.

A notebook states its sizes in one readable line per quantity::

    n_train = config.choose(tiny=64, class_=2000, full=20000)

Other environment variables:

* ``COURSE_DEVICE``  -- force ``cpu``, ``cuda``, ``cuda:N`` (e.g. ``cuda:1``) or ``mps``.
* ``COURSE_DATA``    -- where datasets and trained checkpoints live (default ``~/course_data``);
  a relative path is made absolute the first time it is read, so a later ``os.chdir`` in a
  notebook does not move the data root.
* ``COURSE_RETRAIN`` -- ``1``/``true``/``yes``/``on`` ignores cached checkpoints and trains again;
  ``0``/``false``/``no``/``off`` (the default) uses them.

An empty variable means its default; any other value that is not understood is an error that
names the variable and the accepted values.
"""

from __future__ import annotations

import os
import random
import re
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

import numpy as np
import torch

__all__ = ["PRESETS", "DEFAULT_PRESET", "DEVICES", "RETRAIN_WORDS", "preset", "choose",
           "uses_checkpoint_cache", "keeps_rendered_data", "loader_workers", "retrain_requested",
           "seed_everything", "device", "data_root", "print_sizes"]

PRESETS = ("tiny", "class", "full")
DEFAULT_PRESET = "class"
DEVICES = ("cpu", "cuda", "cuda:N", "mps")
_DEVICE_NAME = re.compile(r"cpu|mps|cuda(?::(?:0|[1-9][0-9]{0,2}))?")
RETRAIN_WORDS = {"1": True, "true": True, "yes": True, "on": True,
                 "0": False, "false": False, "no": False, "off": False, "": False}
_resolved_roots: dict[str, Path] = {}  # COURSE_DATA as given -> the absolute path it meant


def preset() -> str:
    """The active preset: ``COURSE_PRESET`` if set and not empty, else ``"class"``."""
    name = os.environ.get("COURSE_PRESET", "").strip().lower() or DEFAULT_PRESET
    if name not in PRESETS:
        raise ValueError(
            f"COURSE_PRESET={name!r} is not a preset; expected one of {', '.join(PRESETS)}"
        )
    return name


def choose(*, tiny, class_, full=None):
    """Return the value for the active preset (``full`` defaults to ``class_``).

    ``class_`` has a trailing underscore because ``class`` is a Python keyword.
    """
    return {"tiny": tiny, "class": class_, "full": class_ if full is None else full}[preset()]


def uses_checkpoint_cache() -> bool:
    """Whether trained checkpoints are cached and reloaded (class and full, never tiny)."""
    return preset() != "tiny"


def keeps_rendered_data() -> bool:
    """Whether a rendered training set is kept in memory (tiny and class) or rendered again on
    the fly every epoch by :func:`loader_workers` processes (full: a source-sized set of
    float32 samples, e.g. 22,232 Flying Chairs-sized pairs, would need about 100 GB)."""
    return preset() != "full"


def stores_rendered_data() -> bool:
    """Whether a kept training set is also stored on disk, under ``data_root() / "rendered"``,
    and reused by a fresh kernel instead of rendered again (class only: tiny renders in a
    moment and its tests must render, full keeps nothing: see :func:`keeps_rendered_data`),
    except inside :func:`storing_paused`."""
    return preset() == "class" and not _storing_paused.get()


_storing_paused = ContextVar("storing_paused", default=False)


@contextmanager
def storing_paused():
    """Inside this block no kept set renders its samples to store them (it produces only those
    asked for): ``course_lib.train.dry_run`` plans runs from two batches each."""
    token = _storing_paused.set(True)
    try:
        yield
    finally:
        _storing_paused.reset(token)


def loader_workers() -> int:
    """DataLoader worker processes for a training set: 0 while rendered samples are kept
    (tiny, class), else all cores but one, at most 8 (full)."""
    return 0 if keeps_rendered_data() else max(1, min(8, (os.cpu_count() or 2) - 1))


def retrain_requested() -> bool:
    """True when ``COURSE_RETRAIN`` asks to ignore cached checkpoints (1/true/yes/on)."""
    value = os.environ.get("COURSE_RETRAIN", "")
    if value.strip().lower() not in RETRAIN_WORDS:
        raise ValueError(f"COURSE_RETRAIN={value!r} is not understood; use 1/true/yes/on to "
                         f"retrain, or 0/false/no/off (or leave it unset) to reuse checkpoints")
    return RETRAIN_WORDS[value.strip().lower()]


def seed_everything(seed: int = 0) -> None:
    """Seed Python's ``random``, NumPy's global generator and PyTorch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)  # also seeds every CUDA device


def device() -> torch.device:
    """The device to compute on: ``COURSE_DEVICE`` if set, else cuda, then mps, then cpu."""
    value = os.environ.get("COURSE_DEVICE", "")
    forced = value.strip().lower()
    if forced:
        if not _DEVICE_NAME.fullmatch(forced):
            raise ValueError(f"COURSE_DEVICE={value!r} is not a device; expected one of "
                             f"{', '.join(repr(name) for name in DEVICES)} (N = 0, 1, ...), "
                             f"or leave it unset to pick the best one available")
        dev = torch.device(forced)
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise RuntimeError(f"COURSE_DEVICE={forced!r} but PyTorch sees no CUDA device")
        if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
            raise RuntimeError(f"COURSE_DEVICE={forced!r} but PyTorch sees "
                               f"{torch.cuda.device_count()} CUDA device(s), numbered from 0")
        if dev.type == "mps" and not torch.backends.mps.is_available():
            raise RuntimeError(f"COURSE_DEVICE={forced!r} but the MPS backend is not available")
        return dev
    if torch.cuda.is_available():
        return torch.device("cuda")
    if torch.backends.mps.is_available():
        return torch.device("mps")
    return torch.device("cpu")


def data_root() -> Path:
    """Folder for datasets and checkpoints, absolute: ``COURSE_DATA`` or ``~/course_data``.

    A relative ``COURSE_DATA`` is resolved against the working folder the first time it is
    read and keeps that meaning for the rest of the process.
    """
    root = os.environ.get("COURSE_DATA", "").strip()
    if not root:
        return Path.home() / "course_data"
    if root not in _resolved_roots:
        _resolved_roots[root] = Path(os.path.abspath(Path(root).expanduser()))
    return _resolved_roots[root]


def print_sizes(**sizes) -> None:
    """Print one line naming the preset, the device and the sizes a notebook chose."""
    parts = [f"preset={preset()}", f"device={device()}"]
    parts += [f"{key}={value}" for key, value in sizes.items()]
    print("  ".join(parts))
