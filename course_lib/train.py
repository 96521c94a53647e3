"""One training loop for every model of the course: :func:`fit`.

``fit`` runs epochs of gradient descent with a progress bar, records a per-epoch
:class:`History`, validates after every epoch, stops early when the monitored value stops
improving, restores the best epoch's weights (and says so), refuses to go on when anything
becomes NaN or infinite (:class:`TrainingDiverged`), and saves atomic checkpoints that a later
call resumes from. In the class and full presets a finished run is cached under
``config.data_root() / "checkpoints"`` and reloaded instead of retrained; the cache key covers
everything that changes the result (:mod:`course_lib.fingerprint`), ``COURSE_RETRAIN=1``
forces training, and the tiny preset never caches, so the tests always train. Under
``torchrun`` the same call trains data-parallel on every process, each loading its share of the
loader's (global) batch (:mod:`course_lib.distributed`).

A training step minimises what ``loss_fn(model, batch)`` returns: the function runs the model on
the batch itself, so one loop serves classifiers, two-frame flow networks and multi-scale
outputs alike. It may return the loss alone, or a dict ``{"loss": loss, name: metric, ...}`` so
that one forward pass gives the loss and the metrics (recorded as ``train_<name>`` and
``val_<name>``). A linear model learning ``y = 2 x``:

>>> import torch
>>> from torch.utils.data import DataLoader, TensorDataset
>>> from course_lib.train import fit
>>> x = torch.linspace(-1, 1, 64)[:, None]
>>> data = DataLoader(TensorDataset(x, 2 * x), batch_size=16, shuffle=True)
>>> def mse(model, batch):
...     inputs, targets = batch
...     error = model(inputs) - targets
...     return {"loss": (error ** 2).mean(), "mae": error.abs().mean()}
>>> torch.manual_seed(0) and None
>>> line = torch.nn.Linear(1, 1)
>>> history = fit(line, data, data, mse, torch.optim.SGD(line.parameters(), lr=0.5), epochs=20,
...               progress=False)
>>> round(line.weight.item(), 2), history["val_mae"][-1] < 0.01
(2.0, True)

FlowNet (:mod:`course_lib.models.flownet`) answers differently in its two modes: in training
mode ``model(image1, image2)`` returns the list of its five predictions, finest first, in
pixels / 20 (``div_flow``); in eval mode (which :func:`fit` uses for validation) it returns the
full-resolution flow ``(B, 2, H, W)`` in pixels. A loss for both modes asks for the list in each:

>>> from course_lib.datasets.flying_shapes import FlyingShapes
>>> from course_lib.losses.flow import multiscale_epe
>>> from course_lib.metrics.flow import epe
>>> from course_lib.models.flownet import FlowNetS, upsample_prediction
>>> def flow_loss(model, batch):
...     image1, image2 = batch["image1"], batch["image2"]
...     scales = model(image1, image2) if model.training else model.multiscale(image1, image2)
...     flow = upsample_prediction(scales[0])         # pixels, full resolution
...     return {"loss": multiscale_epe(scales, batch["flow"], batch["valid"]),
...             "epe": epe(flow, batch["flow"], batch["valid"])}
>>> pairs = DataLoader(FlyingShapes(8, size=(64, 64)), batch_size=4)
>>> net = FlowNetS(width=0.125)
>>> history = fit(net, pairs, pairs, flow_loss, torch.optim.Adam(net.parameters(), 1e-4),
...               epochs=1, progress=False)
>>> sorted(history.keys())
['epoch', 'lr', 'steps', 'train_epe', 'train_loss', 'val_epe', 'val_loss']
"""

from __future__ import annotations

import copy
import functools
import math
import random
import time
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from course_lib import config, distributed
from course_lib.checkpoints import (CheckpointError, check_writable, checkpoint_path,
                                    load_checkpoint, restore_weights, save_checkpoint)
from course_lib.estimates import estimate_run
from course_lib.fingerprint import code_digest, describe, describe_loader, key_of

__all__ = ["EarlyStopping", "History", "RUN_LAYOUT", "HISTORY_LAYOUT", "RunCache",
           "TrainingDiverged", "check_run_checkpoint", "dry_run", "evaluate", "fit",
           "fit_adam_cosine", "run_description", "steps_per_epoch", "training_loader",
           "warmup_cosine"]

LossFn = Callable[[torch.nn.Module, object], "torch.Tensor | dict[str, torch.Tensor]"]
SCHEDULER_STEPS = ("batch", "epoch")
_VOLATILE_SCHEDULER_FIELDS = {"optimizer", "last_epoch", "_step_count", "_last_lr",
                              "_get_lr_called_within_step", "_is_initial", "best",
                              "num_bad_epochs", "cooldown_counter", "verbose"}
_BAR_REFRESH_STEPS = 10  # the step bar reads the running loss (a device sync) this often


class TrainingDiverged(RuntimeError):
    """A loss, a gradient, a weight or a buffer became NaN or infinite; no weights were saved."""


@dataclass
class EarlyStopping:
    """Stop when ``monitor`` has not improved by more than ``min_delta`` for ``patience`` epochs.

    An epoch improves on the best value ``b`` when ``value < b - min_delta`` (``mode="min"``)
    or ``value > b + min_delta`` (``mode="max"``). The speed-estimation paper used
    ``min_delta=0.23, patience=3`` on the validation MSE.
    """

    patience: int = 3
    min_delta: float = 0.0
    monitor: str = "val_loss"
    mode: str = "min"

    def __post_init__(self):
        if self.mode not in ("min", "max"):
            raise ValueError(f"EarlyStopping mode must be 'min' or 'max', got {self.mode!r}")
        if self.patience < 1:
            raise ValueError(f"EarlyStopping patience must be at least 1, got {self.patience}")

    def improves(self, value: float, best: float | None) -> bool:
        if best is None:
            return True
        if self.mode == "min":
            return value < best - self.min_delta
        return value > best + self.min_delta


@dataclass
class History:
    """Per-epoch records of a run: ``history["val_loss"]`` is the list over epochs.

    ``best_epoch`` is the 1-based epoch with the best monitored value (the last epoch when
    there is no validation); ``weights_epoch`` the epoch whose weights the model holds at the end.
    """

    columns: dict[str, list[float]] = field(default_factory=dict)
    best_epoch: int | None = None
    weights_epoch: int | None = None
    stop_reason: str = ""
    seconds: float = 0.0  # wall time spent training (summed over resumed sessions)
    from_cache: bool = False

    def __getitem__(self, name: str) -> list[float]:
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def keys(self):
        return self.columns.keys()

    @property
    def epochs_run(self) -> int:
        return len(self.columns.get("epoch", []))

    def append(self, record: dict[str, float]) -> None:
        for key, value in record.items():
            self.columns.setdefault(key, []).append(float(value))

    def state(self) -> dict:
        """Plain data (dicts, lists, numbers, strings) for a ``weights_only`` checkpoint."""
        return {"columns": self.columns, "best_epoch": self.best_epoch,
                "weights_epoch": self.weights_epoch, "stop_reason": self.stop_reason,
                "seconds": self.seconds}

    @classmethod
    def from_state(cls, state: dict) -> "History":
        return cls(columns={k: list(v) for k, v in state["columns"].items()},
                   best_epoch=state["best_epoch"], weights_epoch=state.get("weights_epoch"),
                   stop_reason=state["stop_reason"], seconds=state["seconds"])

    def __repr__(self) -> str:
        last = {k: round(v[-1], 5) for k, v in self.columns.items() if v and k != "epoch"}
        return (f"History(epochs={self.epochs_run}, best_epoch={self.best_epoch}, "
                f"stop_reason={self.stop_reason!r}, last={last})")


# ----------------------------------------------------------------------------- the cache key

def run_description(name: str, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                    epochs: int, train_loader, val_loader, loss_fn: LossFn, *,
                    metrics=None, scheduler=None, scheduler_step: str = "batch",
                    scheduler_monitor: str = "val_loss", clip_grad_norm=None,
                    early_stopping=None, max_steps=None, run_config=None) -> dict:
    """Everything that changes the result of a run, as plain data (its hash keys the cache).

    The code of this training loop (:func:`course_lib.fingerprint.code_digest` of this module
    and what it imports), the model (architecture, initial weights, the code of its classes),
    the optimiser (class, hyper-parameters, which parameters it trains), the loss and metric
    functions (their code, what they call and the values they read), the scheduler (class and
    settings, not its step counters), the clipping, early stopping and step limits, the data
    (:func:`course_lib.fingerprint.describe_loader`, with the global batch: the loader's
    ``batch_size``) and ``run_config``.
    Not in the key: the device, the number of processes for the same global batch, the
    DataLoader's workers, and whether the best epoch is restored.
    """
    names = {id(p): n for n, p in model.named_parameters()}
    groups = [{"params": [names.get(id(p), "?") for p in group["params"]],
               **{k: v for k, v in group.items() if k != "params"}}
              for group in optimizer.param_groups]
    scheduler_settings = None
    if scheduler is not None:
        scheduler_settings = {"class": describe(type(scheduler)), "step": scheduler_step,
                              "monitor": scheduler_monitor,
                              "settings": describe({k: v for k, v in vars(scheduler).items()
                                                    if k not in _VOLATILE_SCHEDULER_FIELDS})}
    return {"name": name, "preset": config.preset(), "loop": code_digest(__name__),
            "model": describe(model),
            "optimizer": {"class": describe(type(optimizer)), "groups": describe(groups)},
            "epochs": epochs, "max_steps": max_steps, "loss": describe(loss_fn),
            "metrics": describe(metrics or {}), "scheduler": scheduler_settings,
            "clip_grad_norm": describe(clip_grad_norm),
            "early_stopping": describe(early_stopping),
            "train": describe_loader(train_loader),
            "val": describe_loader(val_loader) if val_loader is not None else None,
            "extra": describe(run_config or {})}


# ----------------------------------------------------------------------------- helpers

def move_to(batch, device: torch.device):
    """Move a batch (tensor, or dict / list / tuple of them) to ``device``."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {key: move_to(value, device) for key, value in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(move_to(value, device) for value in batch)
    return batch


def training_loader(dataset, batch_size: int, **options) -> DataLoader:
    """A shuffling DataLoader of a training set, with :func:`course_lib.config.loader_workers`
    worker processes (none in tiny and class, where the rendered samples are kept; several in
    full, where they are rendered on the fly and the workers stay up between epochs).
    ``options`` go to the DataLoader (``drop_last``, ``generator``, ``collate_fn``)."""
    workers = config.loader_workers()
    return DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers,
                      persistent_workers=workers > 0, **options)


def steps_per_epoch(num_samples: int, global_batch: int, drop_last: bool = False) -> int:
    """Optimizer steps per epoch of ``num_samples`` at ``global_batch`` (all processes together):
    ``ceil(N / B)``, or ``floor(N / B)`` with ``drop_last``: ``len(train_loader)`` of the loader
    given to :func:`fit`.

    Under torchrun every process takes this many steps (its shard holds ``N / P`` samples in
    batches of ``B / P``), so a learning-rate schedule sized with it is the same on 1 or N
    processes.
    """
    return num_samples // global_batch if drop_last else math.ceil(num_samples / global_batch)


def warmup_cosine(step: int, *, warmup: int, total: int, final: float,
                  decay_start: int | None = None) -> float:
    """The learning-rate factor of optimizer step ``step``: a linear warm-up from ``1 / warmup``
    to 1 over the first ``warmup`` steps, then half a cosine from 1 down to ``final`` at step
    ``total`` (and ``final`` after it),

    .. math:: f(t) = \\min\\Big(1, \\frac{t + 1}{T_w}\\Big)
              \\Big(f_T + (1 - f_T)\\,\\tfrac{1}{2}\\big(1 + \\cos \\pi p\\big)\\Big), \\qquad
              p = \\min\\Big(1, \\frac{\\max(0,\\ t - t_0)}{T - t_0}\\Big),

    with ``T_w = warmup`` (``0``: no warm-up), ``T = total``, ``f_T = final`` and the cosine
    starting at ``t_0 = decay_start``, by default the end of the warm-up (``0`` starts it with
    the ramp; ``T - t_0`` and ``T_w`` count as at least 1). ``final=1`` keeps the rate constant
    after the warm-up. Every schedule of the course is one: notebook 03's warm-up (``final=1``),
    the plain cosine of notebooks 04 and 06 (``warmup=0, final=0``), the warm-up then cosine of
    notebooks 05 and 07. For ``LambdaLR``, as a ``functools.partial`` (which the cache key
    describes by its function and arguments):

    >>> from functools import partial
    >>> schedule = partial(warmup_cosine, warmup=4, total=12, final=0.1)
    >>> [round(schedule(step), 3) for step in (0, 1, 3, 8, 12, 20)]
    [0.25, 0.5, 1.0, 0.55, 0.1, 0.1]
    """
    ramp = min(1.0, (step + 1) / max(1, warmup))
    start = warmup if decay_start is None else decay_start
    progress = min(1.0, max(0, step - start) / max(1, total - start))
    return ramp * (final + (1 - final) * 0.5 * (1 + math.cos(math.pi * progress)))


def batch_size_of(batch) -> int:
    """Number of samples in a batch: the leading size of its first tensor."""
    if isinstance(batch, torch.Tensor):
        return batch.shape[0]
    values = batch.values() if isinstance(batch, dict) else batch
    for value in values:
        if isinstance(value, torch.Tensor) and value.dim() > 0:
            return value.shape[0]
    return 1


def _as_dict(output, where: str) -> dict[str, torch.Tensor]:
    """A loss function's output as ``{"loss": ..., metric: ...}``."""
    if isinstance(output, dict):
        if "loss" not in output:
            raise KeyError(f"{where} returned a dict without a 'loss' entry: {sorted(output)}")
        return output
    return {"loss": output}


class _Sums:
    """Sample-weighted sums of scalar tensors, kept on the device (no sync per batch)."""

    def __init__(self):
        self.totals: dict[str, torch.Tensor] = {}
        self.count = 0

    def add(self, values: dict[str, torch.Tensor], size: int) -> None:
        for name, value in values.items():
            value = torch.as_tensor(value).detach().float() * size
            self.totals[name] = self.totals[name] + value if name in self.totals else value
        self.count += size

    def means(self, ctx: distributed.Context, device) -> dict[str, float]:
        """One sync: every sum and the count, summed over the processes, as Python floats."""
        names = sorted(self.totals)
        packed = torch.stack([self.totals[n].to(device) for n in names]
                             + [torch.tensor(float(self.count), device=device)])
        packed = distributed.all_sum(packed, ctx).tolist()
        if packed[-1] == 0:
            raise ValueError("the loader yielded no batch")
        return {name: total / packed[-1] for name, total in zip(names, packed[:-1])}


def _evaluate_sums(model, loader, loss_fn, metrics, device) -> _Sums:
    sums = _Sums()
    for batch in loader:
        batch = move_to(batch, device)
        values = _as_dict(loss_fn(model, batch), "loss_fn") if loss_fn is not None else {}
        values.update({name: fn(model, batch) for name, fn in (metrics or {}).items()})
        sums.add(values, batch_size_of(batch))
    return sums


@torch.no_grad()
def evaluate(model: torch.nn.Module, loader, loss_fn: LossFn | None = None,
             metrics: dict[str, Callable] | None = None, device=None) -> dict[str, float]:
    """Sample-weighted means over ``loader``, in eval mode, without gradients.

    Returns ``{"loss": ..., name: ...}``: ``loss_fn`` (optional; if it returns a dict, every
    entry) and each metric ``fn(model, batch) -> scalar``. At least one of the two is needed.
    """
    if loss_fn is None and not metrics:
        raise ValueError("evaluate needs a loss_fn or at least one metric")
    device = torch.device(device) if device is not None else next(model.parameters()).device
    was_training = model.training
    model.eval()
    try:
        sums = _evaluate_sums(model, loader, loss_fn, metrics, device)
    finally:
        model.train(was_training)
    return sums.means(distributed.Context(), device)


def _rng_state(train_loader) -> dict:
    """Python's, NumPy's, torch's and the loader's generator states, as tensors and plain data."""
    name, keys, position, has_gauss, gauss = np.random.get_state()
    generator = getattr(train_loader, "generator", None)
    return {"python": random.getstate(),
            "numpy": [name, torch.from_numpy(keys.astype(np.int64)), position, has_gauss, gauss],
            "torch": torch.get_rng_state(),
            "loader": generator.get_state() if generator is not None else None}


def _set_rng_state(state: dict, train_loader) -> None:
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))
    name, keys, position, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), position, has_gauss, gauss))
    torch.set_rng_state(state["torch"])
    generator = getattr(train_loader, "generator", None)
    if generator is not None and state["loader"] is not None:
        generator.set_state(state["loader"])


def _step_is_finite(loss, norm, ctx) -> tuple[bool, bool]:
    """(loss finite, gradient norm finite) on every process: the loop's one sync per step."""
    bad = torch.stack([~torch.isfinite(loss.detach()), ~torch.isfinite(norm)]).float()
    loss_bad, grad_bad = distributed.all_sum(bad, ctx).tolist()
    return loss_bad == 0, grad_bad == 0


def _first_non_finite(model: torch.nn.Module, ctx) -> str | None:
    """The name of a parameter or floating buffer holding NaN / inf on any process, or None."""
    tensors = [(n, t) for n, t in model.named_parameters()]
    tensors += [(n, t) for n, t in model.named_buffers() if t.is_floating_point()]
    if not tensors:
        return None
    bad = torch.stack([~torch.isfinite(t.detach()).all() for _, t in tensors]).float()
    bad = distributed.all_sum(bad, ctx)
    if not bad.any():
        return None
    return tensors[int(bad.nonzero()[0])][0]


# ----------------------------------------------------------------------------- the run cache

_planned_runs: ContextVar[list[dict] | None] = ContextVar("planned_runs", default=None)
"""The list that :func:`dry_run` fills inside its block; ``None`` outside it (fit trains)."""


@contextmanager
def dry_run() -> Iterator[list[dict]]:
    """Inside this block :func:`fit` trains nothing: it lists the runs it would train.

    Yields a list that fills with ``{"name", "path", "cached"}`` and the run's optimizer steps
    and estimated seconds (:func:`course_lib.estimates.estimate_run`) per call of ``fit`` with
    a checkpoint name (the cache key is computed in every preset). A finished cached run is
    loaded as usual, so that runs built on it (a stacked network) get their true keys; a run
    that is not cached returns an empty :class:`History` and leaves the model as it was. No
    training set is stored on disk meanwhile (:func:`course_lib.config.storing_paused`).
    ``python -m course_lib.experiments --list`` uses it.
    """
    token = _planned_runs.set([])
    try:
        with config.storing_paused():
            yield _planned_runs.get()
    finally:
        _planned_runs.reset(token)


@dataclass
class _RunState:
    """What the loop carries from epoch to epoch, and a checkpoint saves: the history, the best
    monitored value so far, that epoch's weights (when the best epoch is kept) and the number
    of epochs since it."""

    history: History = field(default_factory=History)
    best_value: float | None = None
    best_weights: dict | None = None
    stale: int = 0

    @property
    def steps(self) -> int:
        """Optimizer steps taken so far, over all epochs."""
        return int(self.history["steps"][-1]) if "steps" in self.history else 0


RUN_LAYOUT = {"model": dict, "optimizer": dict, "scheduler": (dict, type(None)),
              "history": dict, "best_value": (float, int, type(None)),
              "best_model": (dict, type(None)), "stale": int, "rng": dict, "finished": bool}
"""The entries of a run's checkpoint (:meth:`RunCache.save`) and the types each may hold."""

HISTORY_LAYOUT = {"columns": dict, "best_epoch": (int, type(None)), "stop_reason": str,
                  "seconds": (float, int)}
"""The entries of a saved :class:`History` (:meth:`History.state`)."""


def check_run_checkpoint(state: dict, path) -> dict:
    """``state`` (a loaded checkpoint) if it has the layout :meth:`RunCache.save` writes, every
    entry of :data:`RUN_LAYOUT` and :data:`HISTORY_LAYOUT` of its type and every history column
    a list of numbers; else a :class:`~course_lib.checkpoints.CheckpointError` naming ``path``
    and what is missing or of the wrong type (a file that loads but was written otherwise)."""
    problems = _layout_problems(state, RUN_LAYOUT, "")
    if not problems:
        problems = _layout_problems(state["history"], HISTORY_LAYOUT, "history")
    if not problems:
        problems = [f"history['columns'][{name!r}] is not a list of numbers"
                    for name, column in state["history"]["columns"].items()
                    if not isinstance(column, list)
                    or not all(isinstance(v, (int, float)) for v in column)]
    if problems:
        raise CheckpointError(f"{path} is not a checkpoint of a course_lib.train.fit run: "
                              f"{'; '.join(problems)}; delete it (or set COURSE_RETRAIN=1) "
                              "to train again")
    return state


def _layout_problems(state, layout: dict, where: str) -> list[str]:
    """What in ``state`` (named ``where`` in the messages) does not match ``layout``
    (``{entry: type or types}``)."""
    if not isinstance(state, dict):
        return [f"{where or 'the file'} holds a {type(state).__name__}, not a dict"]
    label = (lambda key: f"{where}[{key!r}]") if where else repr
    names = (lambda kinds: " or ".join(kind.__name__ for kind in
                                       (kinds if isinstance(kinds, tuple) else (kinds,))))
    missing = [f"no entry {label(key)}" for key in layout if key not in state]
    wrong = [f"entry {label(key)} is a {type(state[key]).__name__}, expected {names(kinds)}"
             for key, kinds in layout.items() if key in state and not isinstance(state[key], kinds)]
    return missing + wrong


class RunCache:
    """The checkpoint file of one named run: ``<name>-<preset>-<key>.pt`` in the cache folder.

    The key is the hash of the run's :func:`run_description`. A finished run is loaded instead
    of trained, an unfinished one resumes after its last saved epoch, every epoch is saved
    (atomically, by the main process only: ``writes``) and a run that diverged is removed.
    """

    def __init__(self, name: str, description: dict, *, writes: bool, talk: bool):
        self.name, self.path = name, checkpoint_path(name, key_of(description))
        self.writes, self.talk = writes, talk

    @staticmethod
    def wanted(name: str | None, use_cache: bool | None) -> bool:
        """Whether :func:`fit` caches a run: it has a name, and caching is on (the class and
        full presets, or ``use_cache=True``) or :func:`dry_run` asks for its key."""
        if name is None:
            return False
        caching = config.uses_checkpoint_cache() if use_cache is None else use_cache
        return caching or _planned_runs.get() is not None

    @property
    def dry_running(self) -> bool:
        """Inside a :func:`dry_run` block: the run is listed, not trained."""
        return _planned_runs.get() is not None

    def add_to_plan(self, estimate: dict) -> bool:
        """List the run in :func:`dry_run`'s plan, with ``estimate`` (its steps and time);
        whether it is cached (then ``fit`` loads it)."""
        cached = self._is_finished()
        _planned_runs.get().append({"name": self.name, "path": self.path, "cached": cached,
                                    **estimate})
        return cached

    def _is_finished(self) -> bool:
        """Whether the file holds a finished run (a damaged file holds none)."""
        try:
            return self.path.is_file() and check_run_checkpoint(load_checkpoint(self.path),
                                                                self.path)["finished"]
        except CheckpointError:
            return False

    def saved(self) -> dict | None:
        """The saved checkpoint to go on from, or ``None`` to train from the start (no file yet,
        or ``COURSE_RETRAIN=1``, said). First checks that the folder is writable
        (``PermissionError``): the run is going to be saved there."""
        check_writable(self.path.parent)
        if not self.path.is_file():
            return None
        if config.retrain_requested():
            if self.talk:
                print(f"COURSE_RETRAIN is set: training {self.name!r} again.")
            return None
        return check_run_checkpoint(load_checkpoint(self.path), self.path)

    def load_finished(self, saved: dict, model: torch.nn.Module, restore_best: bool) -> History:
        """A finished run: its weights (the best epoch's, with ``restore_best``) in ``model``,
        in eval mode; its history, marked ``from_cache``."""
        history = History.from_state(saved["history"])
        chosen = saved["best_model"] if restore_best and saved["best_model"] else None
        restore_weights(model, chosen or saved["model"], self.path)
        history.weights_epoch = history.best_epoch if chosen else history.epochs_run
        model.eval()
        history.from_cache = True
        if self.talk:
            print(f"Loaded the trained run {self.name!r} from {self.path} "
                  f"({history.epochs_run} epochs, {history.seconds:.0f} s of training); "
                  "set COURSE_RETRAIN=1 to train again.")
        return history

    def resume(self, saved: dict, model: torch.nn.Module, optimizer, scheduler,
               train_loader) -> _RunState:
        """An unfinished run: the model, the optimizer, the scheduler and every random generator
        as they were after its last saved epoch; the loop's state then."""
        state = _RunState(History.from_state(saved["history"]), saved["best_value"],
                          saved["best_model"], saved["stale"])
        restore_weights(model, saved["model"], self.path)
        optimizer.load_state_dict(saved["optimizer"])
        if scheduler is not None and saved["scheduler"] is not None:
            scheduler.load_state_dict(saved["scheduler"])
        _set_rng_state(saved["rng"], train_loader)
        if self.talk:
            print(f"Resuming {self.name!r} after epoch {state.history.epochs_run} from "
                  f"{self.path}.")
        return state

    def save(self, loop: _Loop, state: _RunState, train_loader, finished: bool) -> None:
        """The run after an epoch: everything that :meth:`resume` or :meth:`load_finished`
        needs."""
        if not self.writes:
            return
        scheduler = loop.scheduler
        save_checkpoint(self.path, {
            "model": loop.model.state_dict(), "optimizer": loop.optimizer.state_dict(),
            "scheduler": scheduler.state_dict() if scheduler is not None else None,
            "history": state.history.state(), "best_value": state.best_value,
            "best_model": state.best_weights, "stale": state.stale,
            "rng": _rng_state(train_loader), "finished": finished,
        })

    def discard(self) -> None:
        """Remove the file of a run that diverged: nothing of it is kept."""
        if self.writes:
            self.path.unlink(missing_ok=True)


# ----------------------------------------------------------------------------- the loop

@dataclass
class _Loop:
    """One call of :func:`fit`, its arguments resolved: what every epoch reads."""

    model: torch.nn.Module
    loss_fn: LossFn
    optimizer: torch.optim.Optimizer
    scheduler: object
    scheduler_step: str              # "batch" or "epoch"
    scheduler_monitor: str
    clip_grad_norm: float | None
    max_steps: int | None
    metrics: dict[str, Callable] | None
    epochs: int
    stopper: EarlyStopping
    selects_best: bool               # a validation set or early stopping picks the best epoch
    ctx: distributed.Context
    device: torch.device
    talk: bool                       # progress bars and messages (the main process only)

    @property
    def plateau(self) -> bool:
        """A ``ReduceLROnPlateau`` scheduler: stepped every epoch on a history column."""
        return isinstance(self.scheduler, torch.optim.lr_scheduler.ReduceLROnPlateau)

    @property
    def monitored(self) -> str:
        """The history column whose best value picks the best epoch."""
        return self.stopper.monitor if self.selects_best else "train_loss"


def fit(model: torch.nn.Module, train_loader, val_loader, loss_fn: LossFn,
        optimizer: torch.optim.Optimizer, epochs: int, *,
        metrics: dict[str, Callable] | None = None, scheduler=None,
        scheduler_step: str | None = None, scheduler_monitor: str = "val_loss",
        clip_grad_norm: float | None = None, early_stopping: EarlyStopping | None = None,
        restore_best: bool = True, max_steps: int | None = None,
        checkpoint: str | None = None, use_cache: bool | None = None,
        run_config: dict | None = None, device=None, progress: bool = True) -> History:
    """Train ``model`` for up to ``epochs`` epochs and return its :class:`History`.

    Args:
        train_loader: what one epoch iterates; its ``batch_size`` is the global batch (under
            torchrun it must be a DataLoader; each of the P processes loads ``batch_size / P``
            samples a step, ``ValueError`` when P does not divide it).
        val_loader: evaluated after every epoch, or ``None`` for no validation (then the model
            keeps its last weights and nothing is restored).
        loss_fn: ``loss_fn(model, batch) -> loss`` or ``-> {"loss": loss, name: metric}``;
            ``batch`` is what the loader yields, already moved to ``device``. The model is in
            training mode while training and in eval mode for validation: a model that answers
            differently in the two (FlowNet: a list in px/20 vs a tensor in px) needs a loss
            that handles both (see the module's example).
        metrics: ``{name: fn(model, batch) -> scalar}`` evaluated on ``val_loader`` after every
            epoch and recorded as ``"val_<name>"`` (each runs the model again: returning a dict
            from ``loss_fn`` is cheaper).
        scheduler: a learning-rate scheduler, stepped after every optimizer step
            (``scheduler_step="batch"``, the default: warm-up, cosine over steps) or every epoch
            (``"epoch"``; ``ReduceLROnPlateau``, on the history column ``scheduler_monitor``).
        clip_grad_norm: clip the global gradient norm to this value before each step.
        early_stopping: an :class:`EarlyStopping`; without it every epoch runs and the best
            epoch is chosen by ``val_loss``.
        restore_best: load the best epoch's weights at the end (announced when it is not the
            last epoch); ``False`` keeps the last epoch's weights.
        max_steps: stop after this many optimizer steps in all (mid-epoch, then validated).
        checkpoint: a run name. When caching is on (class and full presets, or ``use_cache``)
            the run is saved after every epoch, resumed, and reloaded once finished (RunCache).
        run_config: extra settings that also key the cache (anything the key cannot see).
        device: defaults to :func:`course_lib.config.device`.
        progress: show progress bars and the closing summary.

    Raises:
        TrainingDiverged: a training or validation loss, the monitored value (of
            ``early_stopping``), the gradient norm, a weight or a buffer became NaN or infinite
            (naming the epoch); the run's checkpoint is removed.
        PermissionError: caching is on and the checkpoint folder is not writable.
        CheckpointError: a cached file is damaged, has another layout (:data:`RUN_LAYOUT`) or
            does not fit the model.
    """
    scheduler_step = _checked_settings(epochs, max_steps, scheduler, scheduler_step, val_loader,
                                       early_stopping)
    ctx, device = distributed.context(config.device() if device is None else torch.device(device))
    distributed.check_training_loader(train_loader, ctx)
    model.to(device)
    loop = _Loop(model, loss_fn, optimizer, scheduler, scheduler_step, scheduler_monitor,
                 clip_grad_norm, max_steps, metrics, epochs,
                 stopper=early_stopping or EarlyStopping(patience=epochs + 1),
                 selects_best=val_loader is not None or early_stopping is not None,
                 ctx=ctx, device=device, talk=progress and ctx.is_main)
    state, cache = _RunState(), None
    if RunCache.wanted(checkpoint, use_cache):
        cache = RunCache(checkpoint, run_description(
            checkpoint, model, optimizer, epochs, train_loader, val_loader, loss_fn,
            metrics=metrics, scheduler=scheduler, scheduler_step=scheduler_step,
            scheduler_monitor=scheduler_monitor, clip_grad_norm=clip_grad_norm,
            early_stopping=early_stopping, max_steps=max_steps, run_config=run_config),
            writes=ctx.is_main, talk=loop.talk)
        if cache.dry_running and not cache.add_to_plan(estimate_run(
                model, optimizer, loss_fn, train_loader, epochs, max_steps, device)):
            return History(stop_reason="not trained (dry run)")
        saved = cache.saved()
        if saved is not None and saved["finished"]:
            return cache.load_finished(saved, model, restore_best)
        if saved is not None:
            state = cache.resume(saved, model, optimizer, scheduler, train_loader)
    try:
        _train_epochs(loop, train_loader, val_loader, state, cache, checkpoint or "training")
    except TrainingDiverged:
        if cache is not None:
            cache.discard()
        raise
    return _finish(loop, state, restore_best)


def fit_adam_cosine(model: torch.nn.Module, train_set, val_set, loss_fn: LossFn, *, epochs: int,
                    batch_size: int, lr: float, seed: int, val_batch_size: int | None = None,
                    **fit_options) -> History:
    """The course's plain recipe around :func:`fit` (notebooks 04, 06 and 08): Adam at ``lr`` on
    the parameters that require gradients (a frozen part stays frozen), the rate decayed by half
    a cosine to 0 over every optimizer step,

    .. math:: \\eta_t = \\mathrm{lr}\\,\\tfrac{1}{2}\\big(1 + \\cos \\pi t / T\\big)

    (:func:`warmup_cosine` with ``warmup=0, final=0``), batches of ``batch_size`` shuffled by a
    generator seeded with ``seed`` (the last partial batch dropped when the set holds more than
    one batch: a real split may hold less), validation in batches of ``val_batch_size``
    (default ``batch_size``). ``fit_options`` go to :func:`fit` (``checkpoint``,
    ``run_config``, ``clip_grad_norm``, ...; ``progress`` is off unless asked for)."""
    drop_last = len(train_set) > batch_size
    train_loader = training_loader(train_set, batch_size, drop_last=drop_last,
                                   generator=torch.Generator().manual_seed(seed))
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=lr)
    total = epochs * steps_per_epoch(len(train_set), batch_size, drop_last)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, functools.partial(
        warmup_cosine, warmup=0, total=total, final=0.0))
    return fit(model, train_loader, DataLoader(val_set, batch_size=val_batch_size or batch_size),
               loss_fn, optimizer, epochs, scheduler=scheduler,
               **{"progress": False, **fit_options})


def _checked_settings(epochs, max_steps, scheduler, scheduler_step, val_loader,
                      early_stopping) -> str:
    """Refuse settings that cannot run; the scheduler's step, by default ``"epoch"`` for
    ``ReduceLROnPlateau`` and ``"batch"`` for any other."""
    if epochs < 1:
        raise ValueError(f"epochs must be at least 1, got {epochs}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be at least 1 (or None), got {max_steps}")
    plateau = isinstance(scheduler, torch.optim.lr_scheduler.ReduceLROnPlateau)
    scheduler_step = scheduler_step or ("epoch" if plateau else "batch")
    if scheduler_step not in SCHEDULER_STEPS or (plateau and scheduler_step != "epoch"):
        raise ValueError(f"scheduler_step must be one of {SCHEDULER_STEPS} ('epoch' for "
                         f"ReduceLROnPlateau), got {scheduler_step!r}")
    if val_loader is None and early_stopping is not None and \
            early_stopping.monitor.startswith("val_"):
        raise ValueError(f"early stopping monitors {early_stopping.monitor!r}, but there is no "
                         "val_loader; monitor 'train_loss' or give a val_loader")
    return scheduler_step


def _diverged(message: str) -> TrainingDiverged:
    """The error that stops a run whose numbers became NaN or infinite, with what to try."""
    return TrainingDiverged(
        f"{message}; training stopped and no weights were saved. Try a lower learning "
        "rate, a learning-rate warm-up, gradient clipping (fit(..., clip_grad_norm=1.0)) "
        "or normalised inputs.")


def _train_epochs(loop: _Loop, train_loader, val_loader, state: _RunState,
                  cache: RunCache | None, name: str) -> None:
    """The epochs after the last one in ``state``, until ``loop.epochs`` or a stop: train
    (:func:`_train_epoch`), validate (:func:`_validate`), keep the best epoch, save."""
    trained = distributed.wrap_model(loop.model, loop.ctx, loop.device)
    train_data = distributed.shard_for_training(train_loader, loop.ctx, loop.device)
    val_data = distributed.shard_for_evaluation(val_loader, loop.ctx)
    history = state.history
    epoch_bar = tqdm(total=loop.epochs, initial=history.epochs_run, desc=name, unit="epoch",
                     disable=not loop.talk)
    for epoch in range(history.epochs_run + 1, loop.epochs + 1):
        started = time.perf_counter()
        record = _train_epoch(loop, trained, train_data, epoch, state.steps)
        broken = _first_non_finite(loop.model, loop.ctx)
        if broken is not None:
            raise _diverged(f"{broken!r} holds NaN or infinite values after epoch {epoch}")
        if val_data is not None:
            record.update(_validate(loop, val_data, epoch))
        _step_epoch_scheduler(loop, record)
        history.append(record)
        history.seconds += time.perf_counter() - started
        _keep_if_best(loop, state, record, epoch)
        epoch_bar.update(1)
        epoch_bar.set_postfix({k: f"{record[k]:.4g}" for k in ("train_loss", "val_loss")
                               if k in record})
        stop_reason = _stop_reason(loop, state.stale, epoch, record["steps"])
        if stop_reason:
            history.stop_reason = stop_reason
        if cache is not None:
            cache.save(loop, state, train_loader, finished=bool(stop_reason))
        distributed.barrier(loop.ctx)
        if stop_reason:
            break
    epoch_bar.close()


def _train_epoch(loop: _Loop, trained: torch.nn.Module, data, epoch: int,
                 steps: int) -> dict[str, float]:
    """One epoch of optimizer steps, one per batch of ``data``, after ``steps`` steps in all.

    Each step minimises ``loss_fn(trained, batch)`` (``trained`` is the model, wrapped in DDP
    under torchrun), clipped to ``clip_grad_norm``, and first checks that the loss and the
    gradient norm are finite on every process (:class:`TrainingDiverged` names the epoch and
    step). Returns the epoch's record: ``epoch``, ``steps`` (in all, after it) and the
    sample-weighted means ``train_<name>`` of what ``loss_fn`` returned.
    """
    trained.train()
    if hasattr(getattr(data, "sampler", None), "set_epoch"):
        data.sampler.set_epoch(epoch)
    sums = _Sums()
    step_bar = tqdm(data, desc=f"epoch {epoch}", leave=False, unit="batch", disable=not loop.talk)
    for step, batch in enumerate(step_bar, start=1):
        batch = move_to(batch, loop.device)
        values = _as_dict(loop.loss_fn(trained, batch), "loss_fn")
        loss = values["loss"]
        loop.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        parameters = [p for p in loop.model.parameters() if p.grad is not None]
        norm = (torch.nn.utils.clip_grad_norm_(parameters, loop.clip_grad_norm or float("inf"))
                if parameters else torch.zeros((), device=loop.device))
        loss_ok, grad_ok = _step_is_finite(loss, norm, loop.ctx)
        if not (loss_ok and grad_ok):
            what = "training loss" if not loss_ok else "gradient norm"
            raise _diverged(f"the {what} became NaN or infinite at epoch {epoch}, step {step} "
                            f"(optimizer step {steps + 1})")
        loop.optimizer.step()
        steps += 1
        if loop.scheduler is not None and loop.scheduler_step == "batch":
            loop.scheduler.step()
        sums.add(values, batch_size_of(batch))
        if loop.talk and step % _BAR_REFRESH_STEPS == 0:
            step_bar.set_postfix(loss=f"{sums.totals['loss'].item() / sums.count:.4g}")
        if loop.max_steps is not None and steps >= loop.max_steps:
            break
    step_bar.close()
    means = sums.means(loop.ctx, loop.device)
    return {"epoch": epoch, "steps": steps, **{f"train_{name}": v for name, v in means.items()}}


def _validate(loop: _Loop, data, epoch: int) -> dict[str, float]:
    """``val_<name>``: the sample-weighted means of ``loss_fn`` and the metrics over ``data``
    (all processes together), in eval mode without gradients; :class:`TrainingDiverged` when
    the validation loss is not finite."""
    with torch.no_grad():
        loop.model.eval()
        sums = _evaluate_sums(loop.model, data, loop.loss_fn, loop.metrics, loop.device)
        loop.model.train()
    record = {f"val_{name}": value for name, value in sums.means(loop.ctx, loop.device).items()}
    if not np.isfinite(record["val_loss"]):
        raise _diverged(f"the validation loss became {record['val_loss']} after epoch {epoch}")
    return record


def _step_epoch_scheduler(loop: _Loop, record: dict[str, float]) -> None:
    """After an epoch: step an epoch scheduler (``ReduceLROnPlateau`` on its monitored column)
    and record as ``lr`` the rate the next step will use. Refuses a monitored column that the
    record lacks."""
    for column in {loop.monitored, loop.scheduler_monitor if loop.plateau else loop.monitored}:
        if column not in record:
            raise KeyError(f"{column!r} is monitored, but the history only has "
                           f"{sorted(record)}")
    if loop.plateau:
        loop.scheduler.step(record[loop.scheduler_monitor])
    elif loop.scheduler is not None and loop.scheduler_step == "epoch":
        loop.scheduler.step()
    record["lr"] = loop.optimizer.param_groups[0]["lr"]


def _keep_if_best(loop: _Loop, state: _RunState, record: dict[str, float], epoch: int) -> None:
    """Make ``epoch`` the best (its value and, when the loop selects the best epoch, a copy of
    its weights) if it improves on the best monitored value, else count it as stale. A value
    that is NaN or infinite is never the best: :class:`TrainingDiverged`."""
    value = record[loop.monitored]
    if not math.isfinite(value):
        raise _diverged(f"the monitored {loop.monitored} became {value} after epoch {epoch}")
    if not loop.selects_best or loop.stopper.improves(value, state.best_value):
        state.best_value, state.stale, state.history.best_epoch = value, 0, epoch
        state.best_weights = copy.deepcopy(loop.model.state_dict()) if loop.selects_best else None
    else:
        state.stale += 1


def _stop_reason(loop: _Loop, stale: int, epoch: int, steps: int) -> str:
    """Why the run ends after ``epoch`` (early stop, ``max_steps``, the last epoch), or ``""``."""
    stopper = loop.stopper
    if stale >= stopper.patience:
        return (f"early stop after epoch {epoch}: {stopper.monitor} did not improve by more "
                f"than {stopper.min_delta} for {stopper.patience} epochs")
    if loop.max_steps is not None and steps >= loop.max_steps:
        return f"reached max_steps={loop.max_steps} in epoch {epoch}"
    return f"ran all {loop.epochs} epochs" if epoch == loop.epochs else ""


def _finish(loop: _Loop, state: _RunState, restore_best: bool) -> History:
    """The model in eval mode, with the best epoch's weights when ``restore_best`` and the best
    is not the last epoch (announced); the history, with the epoch whose weights it holds."""
    history = state.history
    last_epoch = history.epochs_run
    history.weights_epoch = last_epoch
    if restore_best and state.best_weights is not None and history.best_epoch != last_epoch:
        loop.model.load_state_dict(state.best_weights)
        history.weights_epoch = history.best_epoch
    loop.model.eval()
    if loop.talk:
        print(f"{history.stop_reason}; {history.seconds:.1f} s.")
        if history.weights_epoch != last_epoch:
            print(f"Restored the weights of epoch {history.best_epoch}, the best "
                  f"({loop.stopper.monitor} = {state.best_value:.4g}); pass restore_best=False "
                  f"to keep epoch {last_epoch}'s.")
    return history
