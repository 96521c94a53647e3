"""One training loop for every model of the course: :func:`fit`.

``fit`` runs epochs of gradient descent with a progress bar, records a per-epoch
:class:`History`, validates after every epoch, stops early when the monitored value stops
improving, restores the best epoch's weights (and says so), refuses to go on when anything
becomes NaN or infinite (:class:`TrainingDiverged`), and saves atomic checkpoints that a later
call resumes from. In the class and full presets a finished run is cached under
``config.data_root() / "checkpoints"`` and reloaded instead of retrained; the cache key covers
everything that changes the result (:mod:`course_lib.fingerprint`), ``COURSE_RETRAIN=1``
forces training, and the tiny preset never caches, so the tests always train. Under
``torchrun`` the same call trains data-parallel on every process (:mod:`course_lib.distributed`).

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
import math
import random
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from course_lib import config, distributed
from course_lib.checkpoints import (CheckpointError, check_writable, checkpoint_path,
                                    load_checkpoint, load_weights, save_checkpoint)
from course_lib.estimates import estimate_run
from course_lib.fingerprint import describe, describe_loader, key_of

__all__ = ["EarlyStopping", "History", "TrainingDiverged", "evaluate", "fit", "planning",
           "per_process_batch", "run_description", "steps_per_epoch", "training_loader"]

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
                    early_stopping=None, max_steps=None, run_config=None,
                    world_size: int = 1) -> dict:
    """Everything that changes the result of a run, as plain data (its hash keys the cache).

    The model (architecture, initial weights, the source of its classes), the optimiser (class,
    hyper-parameters, which parameters it trains), the loss and metric functions (source and
    the values they read), the scheduler (class and settings, not its step counters), the
    clipping, early stopping and step limits, the data
    (:func:`course_lib.fingerprint.describe_loader`, with the *global* batch: per-process batch x
    ``world_size``) and ``run_config``.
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
    return {"name": name, "preset": config.preset(), "model": describe(model),
            "optimizer": {"class": describe(type(optimizer)), "groups": describe(groups)},
            "epochs": epochs, "max_steps": max_steps, "loss": describe(loss_fn),
            "metrics": describe(metrics or {}), "scheduler": scheduler_settings,
            "clip_grad_norm": describe(clip_grad_norm),
            "early_stopping": describe(early_stopping),
            "train": describe_loader(train_loader, world_size),
            "val": describe_loader(val_loader) if val_loader is not None else None,
            "extra": describe(run_config or {})}


_plan: list[dict] | None = None  # set by planning(): fit lists its runs instead of training


@contextmanager
def planning() -> Iterator[list[dict]]:
    """Inside this block :func:`fit` trains nothing: it lists the runs it would train.

    Yields a list that fills with ``{"name", "path", "cached"}`` and the run's optimizer steps
    and estimated seconds (:func:`course_lib.estimates.estimate_run`) per call of ``fit`` with
    a checkpoint name (the cache key is computed in every preset). A finished cached run is
    loaded as usual, so that runs built on it (a stacked network) get their true keys; a run
    that is not cached returns an empty :class:`History` and leaves the model as it was.
    ``python -m course_lib.experiments --list`` uses it.
    """
    global _plan
    previous, _plan = _plan, []
    try:
        yield _plan
    finally:
        _plan = previous


def _is_finished(path) -> bool:
    try:
        return path.is_file() and bool(load_checkpoint(path)["finished"])
    except (CheckpointError, KeyError):
        return False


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


def per_process_batch(global_batch: int, processes: int) -> int:
    """The DataLoader batch of each of ``processes`` torchrun processes: ``global_batch / P``.

    The cache key records the global batch (per-process batch x processes), so a run split
    over P processes is the same run as on one. Raises when it does not split evenly.
    """
    if processes < 1 or global_batch % processes:
        raise ValueError(f"the global batch {global_batch} does not split evenly over "
                         f"{processes} processes")
    return global_batch // processes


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
    ``ceil(N / B)``, or ``floor(N / B)`` with ``drop_last``.

    Under torchrun every process takes this many steps (its shard holds ``N / P`` samples in
    batches of ``B / P``), so a learning-rate schedule sized with it is the same on 1 or N
    processes; ``len(train_loader)`` of a per-process loader is not.
    """
    return num_samples // global_batch if drop_last else math.ceil(num_samples / global_batch)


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


# ----------------------------------------------------------------------------- the loop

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
        train_loader: what one epoch iterates (a DataLoader; under torchrun it must be one,
            and its ``batch_size`` is per process).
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
        scheduler: a learning-rate scheduler. ``scheduler_step="batch"`` (the default) steps it
            after every optimizer step (warm-up, cosine over steps); ``"epoch"`` after every
            epoch. ``ReduceLROnPlateau`` steps every epoch on ``scheduler_monitor``
            (a history column, ``"val_loss"`` by default).
        clip_grad_norm: clip the global gradient norm to this value before each step.
        early_stopping: an :class:`EarlyStopping`; without it every epoch runs and the best
            epoch is chosen by ``val_loss``.
        restore_best: load the best epoch's weights at the end (announced when it is not the
            last epoch); ``False`` keeps the last epoch's weights.
        max_steps: stop after this many optimizer steps in all (mid-epoch; that epoch is then
            validated and is the last).
        checkpoint: a run name. When caching is on (class and full presets, or
            ``use_cache=True``) the run is saved after every epoch under the data root,
            resumed if interrupted, and reloaded without training once finished.
        run_config: extra settings that also key the cache (anything the key cannot see).
        device: defaults to :func:`course_lib.config.device`.
        progress: show progress bars and the closing summary.

    Raises:
        TrainingDiverged: a training or validation loss, the gradient norm, a weight or a
            buffer became NaN or infinite (naming the epoch); the run's checkpoint is removed.
        PermissionError: caching is on and the checkpoint folder is not writable.
        CheckpointError: a cached file is damaged or does not fit the model.
    """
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
    device = torch.device(device) if device is not None else config.device()
    ctx, device = distributed.context(device)
    talk = progress and ctx.is_main
    model.to(device)
    stopper = early_stopping or EarlyStopping(patience=epochs + 1)
    selects_best = val_loader is not None or early_stopping is not None
    caching = checkpoint is not None and (config.uses_checkpoint_cache() if use_cache is None
                                          else use_cache)
    caching = caching or (checkpoint is not None and _plan is not None)
    path = None
    history, best_value, best_state, stale = History(), None, None, 0
    if caching:
        description = run_description(
            checkpoint, model, optimizer, epochs, train_loader, val_loader, loss_fn,
            metrics=metrics, scheduler=scheduler, scheduler_step=scheduler_step,
            scheduler_monitor=scheduler_monitor, clip_grad_norm=clip_grad_norm,
            early_stopping=early_stopping, max_steps=max_steps, run_config=run_config,
            world_size=ctx.world_size)
        path = checkpoint_path(checkpoint, key_of(description))
        if _plan is not None:
            _plan.append({"name": checkpoint, "path": path, "cached": _is_finished(path),
                          **estimate_run(model, optimizer, loss_fn, train_loader, epochs,
                                         max_steps, device)})
            if not _plan[-1]["cached"]:
                return History(stop_reason="not trained (planning)")
        check_writable(path.parent)
        if path.is_file() and config.retrain_requested():
            if talk:
                print(f"COURSE_RETRAIN is set: training {checkpoint!r} again.")
        elif path.is_file():
            state = load_checkpoint(path)
            history = History.from_state(state["history"])
            if state["finished"]:
                chosen = state["best_model"] if restore_best and state["best_model"] else None
                load_weights(model, chosen or state["model"], path)
                history.weights_epoch = history.best_epoch if chosen else history.epochs_run
                model.eval()
                history.from_cache = True
                if talk:
                    print(f"Loaded the trained run {checkpoint!r} from {path} "
                          f"({history.epochs_run} epochs, {history.seconds:.0f} s of training); "
                          "set COURSE_RETRAIN=1 to train again.")
                return history
            load_weights(model, state["model"], path)
            optimizer.load_state_dict(state["optimizer"])
            if scheduler is not None and state["scheduler"] is not None:
                scheduler.load_state_dict(state["scheduler"])
            best_value, best_state, stale = state["best_value"], state["best_model"], state["stale"]
            _set_rng_state(state["rng"], train_loader)
            if talk:
                print(f"Resuming {checkpoint!r} after epoch {history.epochs_run} from {path}.")

    trained = distributed.wrap_model(model, ctx, device)
    train_data = distributed.shard_for_training(train_loader, ctx, device)
    val_data = distributed.shard_for_evaluation(val_loader, ctx)

    def diverged(message: str):
        if path is not None and ctx.is_main:
            path.unlink(missing_ok=True)  # an unfinished run that diverged: nothing is kept
        return TrainingDiverged(
            f"{message}; training stopped and no weights were saved. Try a lower learning "
            "rate, a learning-rate warm-up, gradient clipping (fit(..., clip_grad_norm=1.0)) "
            "or normalised inputs.")

    start_epoch = history.epochs_run + 1
    global_step = int(history["steps"][-1]) if "steps" in history else 0
    epoch_bar = tqdm(total=epochs, initial=start_epoch - 1, desc=checkpoint or "training",
                     unit="epoch", disable=not talk)
    for epoch in range(start_epoch, epochs + 1):
        started = time.perf_counter()
        trained.train()
        if hasattr(getattr(train_data, "sampler", None), "set_epoch"):
            train_data.sampler.set_epoch(epoch)
        sums = _Sums()
        step_bar = tqdm(train_data, desc=f"epoch {epoch}", leave=False, unit="batch",
                        disable=not talk)
        for step, batch in enumerate(step_bar, start=1):
            batch = move_to(batch, device)
            values = _as_dict(loss_fn(trained, batch), "loss_fn")
            loss = values["loss"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            parameters = [p for p in model.parameters() if p.grad is not None]
            norm = (torch.nn.utils.clip_grad_norm_(parameters, clip_grad_norm or float("inf"))
                    if parameters else torch.zeros((), device=device))
            loss_ok, grad_ok = _step_is_finite(loss, norm, ctx)
            if not (loss_ok and grad_ok):
                what = "training loss" if not loss_ok else "gradient norm"
                raise diverged(
                    f"the {what} became NaN or infinite at epoch {epoch}, step {step} "
                    f"(optimizer step {global_step + 1})") from None
            optimizer.step()
            global_step += 1
            if scheduler is not None and scheduler_step == "batch":
                scheduler.step()
            sums.add(values, batch_size_of(batch))
            if talk and step % _BAR_REFRESH_STEPS == 0:
                step_bar.set_postfix(loss=f"{sums.totals['loss'].item() / sums.count:.4g}")
            if max_steps is not None and global_step >= max_steps:
                break
        step_bar.close()
        record = {"epoch": epoch, "steps": global_step}
        record.update({f"train_{name}": value for name, value in sums.means(ctx, device).items()})
        broken = _first_non_finite(model, ctx)
        if broken is not None:
            raise diverged(f"{broken!r} holds NaN or infinite values after epoch {epoch}")
        if val_data is not None:
            with torch.no_grad():
                model.eval()
                validation = _evaluate_sums(model, val_data, loss_fn, metrics, device)
                model.train()
            record.update({f"val_{name}": value
                           for name, value in validation.means(ctx, device).items()})
            if not np.isfinite(record["val_loss"]):
                raise diverged(f"the validation loss became {record['val_loss']} after epoch "
                               f"{epoch}")
        monitored = stopper.monitor if selects_best else "train_loss"
        for column in {monitored, scheduler_monitor if plateau else monitored}:
            if column not in record:
                raise KeyError(f"{column!r} is monitored, but the history only has "
                               f"{sorted(record)}")
        if plateau:
            scheduler.step(record[scheduler_monitor])
        elif scheduler is not None and scheduler_step == "epoch":
            scheduler.step()
        record["lr"] = optimizer.param_groups[0]["lr"]  # the rate the next step will use
        history.append(record)
        history.seconds += time.perf_counter() - started
        if not selects_best or stopper.improves(record[monitored], best_value):
            best_value, stale, history.best_epoch = record[monitored], 0, epoch
            best_state = copy.deepcopy(model.state_dict()) if selects_best else None
        else:
            stale += 1
        epoch_bar.update(1)
        epoch_bar.set_postfix({k: f"{record[k]:.4g}" for k in ("train_loss", "val_loss")
                               if k in record})
        reached_steps = max_steps is not None and global_step >= max_steps
        finished = stale >= stopper.patience or epoch == epochs or reached_steps
        if stale >= stopper.patience:
            history.stop_reason = (f"early stop after epoch {epoch}: {stopper.monitor} did not "
                                   f"improve by more than {stopper.min_delta} for "
                                   f"{stopper.patience} epochs")
        elif reached_steps:
            history.stop_reason = f"reached max_steps={max_steps} in epoch {epoch}"
        elif finished:
            history.stop_reason = f"ran all {epochs} epochs"
        if caching and ctx.is_main:
            save_checkpoint(path, {
                "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict() if scheduler is not None else None,
                "history": history.state(), "best_value": best_value, "best_model": best_state,
                "stale": stale, "rng": _rng_state(train_loader), "finished": finished,
            })
        distributed.barrier(ctx)
        if finished:
            break
    epoch_bar.close()
    last_epoch = history.epochs_run
    history.weights_epoch = last_epoch
    if restore_best and best_state is not None and history.best_epoch != last_epoch:
        model.load_state_dict(best_state)
        history.weights_epoch = history.best_epoch
    model.eval()
    if talk:
        print(f"{history.stop_reason}; {history.seconds:.1f} s.")
        if history.weights_epoch != last_epoch:
            print(f"Restored the weights of epoch {history.best_epoch}, the best "
                  f"({stopper.monitor} = {best_value:.4g}); pass restore_best=False to keep "
                  f"epoch {last_epoch}'s.")
    return history
