"""The checkpoint cache: where trained runs live, how they are written and read safely.

A run that :func:`course_lib.train.fit` trains with a checkpoint name is saved under
``config.data_root() / "checkpoints"`` as ``<name>-<preset>-<key>.pt``; ``key`` is the first 12
hex digits of the SHA-256 of the run's description (:mod:`course_lib.fingerprint`), so any
change that alters the result (data, loss, model, optimiser, schedule, ...) is a new file and
trains anew.

Files are written atomically (:func:`course_lib.io.atomic_write`) with Ctrl-C held back until
the file is whole, and read with ``torch.load(..., weights_only=True)``: a checkpoint holds only
tensors and plain containers (dicts, lists, numbers, strings), so a file dropped into the data
root cannot run code when it is loaded. Checkpoints are shared between instructors and
students (:mod:`course_lib.experiments.archive`, see the README), so this matters.

This module is a leaf of the library: it knows files, not the notebooks' runs.
"""

from __future__ import annotations

import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

import torch

from course_lib import config
from course_lib.io import atomic_write

__all__ = ["CheckpointError", "KEY_LENGTH", "check_writable", "checkpoint_folder",
           "checkpoint_path", "load_checkpoint", "restore_weights", "save_checkpoint"]

KEY_LENGTH = 12
"""Hex digits of the configuration hash kept in a checkpoint's file name."""

RETRAIN_ADVICE = "delete it (or set COURSE_RETRAIN=1) to train again"


class CheckpointError(ValueError):
    """A checkpoint file is damaged, unsafe, or does not fit the model; the message names it."""


def checkpoint_folder() -> Path:
    """The folder of the cache: ``config.data_root() / "checkpoints"``."""
    return config.data_root() / "checkpoints"


def checkpoint_path(name: str, key: str) -> Path:
    """Where the run ``name`` with configuration hash ``key`` lives in the active preset."""
    return checkpoint_folder() / f"{name}-{config.preset()}-{key[:KEY_LENGTH]}.pt"


def check_writable(folder: Path) -> None:
    """Raise ``PermissionError`` naming ``folder`` unless a file can be created in it.

    Called before training, so that an unusable ``COURSE_DATA`` fails at once rather than
    after the first epoch.
    """
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as problem:
        raise PermissionError(
            f"cannot write checkpoints to {folder} ({problem.strerror or problem}); set "
            "COURSE_DATA to a writable folder, or train without a checkpoint name") from problem


@contextmanager
def _interrupt_held_back():
    """Hold a Ctrl-C (SIGINT) until the block ends, then raise ``KeyboardInterrupt``.

    An interrupt that lands inside ``torch.save``'s C++ writer surfaces as an obscure enforce
    failure; held back, it becomes a clean ``KeyboardInterrupt`` after the file is whole.
    Signal handlers can only be set from the main thread; elsewhere the block runs as is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if received:
        raise KeyboardInterrupt


def save_checkpoint(path: str | Path, state: dict) -> Path:
    """Write ``state`` (tensors and plain containers only) to ``path``, whole or not at all."""
    path = Path(path)
    with _interrupt_held_back(), atomic_write(path) as file:
        torch.save(state, file)
    return path


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint` with ``weights_only=True``.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: the file is damaged, holds anything but tensors and plain data (e.g. a
            pickled object that would run code), or is not a course_lib checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as problem:  # torch raises several types for damaged or unsafe files
        raise CheckpointError(
            f"{path} is not a readable checkpoint of tensors and plain data ({problem}); "
            f"{RETRAIN_ADVICE}") from None
    if not isinstance(state, dict) or "model" not in state or "history" not in state:
        raise CheckpointError(f"{path} is not a course_lib.train checkpoint (no model/history "
                              f"entry); {RETRAIN_ADVICE}")
    return state


def restore_weights(model: torch.nn.Module, weights: dict, path: Path) -> None:
    """``model.load_state_dict(weights)``, or a :class:`CheckpointError` naming ``path``.

    A checkpoint whose keys or shapes do not match the model (a file from another version of
    the model, or a damaged one) says which file it is and how to train again.
    """
    try:
        model.load_state_dict(weights)
    except (RuntimeError, KeyError, TypeError) as problem:
        details = str(problem).strip().splitlines()
        raise CheckpointError(
            f"the checkpoint {path} does not fit the model {type(model).__name__} "
            f"({' '.join(line.strip() for line in details[:4])}); {RETRAIN_ADVICE}") from None
