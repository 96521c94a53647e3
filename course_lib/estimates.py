"""What a training run will cost: its optimizer steps, and its time from one measured step.

``python -m course_lib.experiments --list`` asks :func:`course_lib.train.fit` to plan instead
of train (:func:`course_lib.train.dry_run`); for every run, ``fit`` calls :func:`estimate_run`,
which times one optimizer step on a copy of the model (the model itself is left untouched) and
scales it up:

.. math:: T_{\\mathrm{run}} \\approx S \\cdot t_{\\mathrm{step}} + T_{\\mathrm{data}}, \\qquad
          S = \\min(E \\cdot |\\mathrm{loader}|,\\ \\mathrm{max\\_steps})

with ``E`` epochs. The step is timed on ``n = TIMED_SAMPLES`` and on ``2 n`` samples of a batch
and extrapolated to the batch size ``B`` along that line,
``t(B) = t(n) + (B - n) (t(2n) - t(n)) / n`` (a step's fixed costs once, its per-sample cost
``B`` times), so that even the full preset's largest nets can be timed on a laptop; a step that
comes out cheap is timed again on the whole batch. ``T_data`` is the rendering: once for a set
that is kept in memory (:func:`course_lib.config.keeps_rendered_data`), every step for one
rendered on the fly, spread over :func:`course_lib.config.loader_workers` processes that work
while the model computes (the slower of the two sets the pace).

The GPU figure is not measured unless the run is on a GPU: it is the step's floating-point
operations (counted by ``torch.utils.flop_counter``) at an *assumed* sustained rate,
:data:`GPU_FLOPS`, plus :data:`GPU_STEP_OVERHEAD_S` per step, with the data rendered by
:data:`GPU_MACHINE_WORKERS` processes. Treat it as an order of magnitude. Validation is not
included (it adds a forward pass over the validation set per epoch).
"""

from __future__ import annotations

import copy
import random
import time
from contextlib import contextmanager

import numpy as np
import torch
from torch.utils.data import DataLoader
from torch.utils.flop_counter import FlopCounterMode

from course_lib import config

__all__ = ["GPU_FLOPS", "GPU_STEP_OVERHEAD_S", "GPU_MACHINE_WORKERS", "TIMED_SAMPLES",
           "FULL_BATCH_TIMING_S",
           "estimate_run", "format_duration"]

GPU_FLOPS = 15e12
"""Assumed sustained rate of one current GPU on these small fp32 nets, FLOP/s (about a quarter
of an H100's fp32 peak; small convolutions do not fill a GPU)."""
GPU_STEP_OVERHEAD_S = 0.005
"""Assumed fixed cost of one step on a GPU (kernel launches, the optimizer), seconds."""
GPU_MACHINE_WORKERS = 8
"""DataLoader processes of a GPU machine (what :func:`config.loader_workers` gives on 9+ cores)."""
TIMED_SAMPLES = 2
"""Samples of a batch in the timed step (two: batch norm needs more than one)."""
FULL_BATCH_TIMING_S = 2.0
"""A step estimated below this many seconds is timed again on the whole batch (small nets: a
step's fixed costs do not grow with the batch)."""


def _first(batch, count: int, size: int):
    """The first ``count`` of the ``size`` samples of a collated batch: tensors are cut along
    their first axis, a list of ``size`` items (one per sample, as detection targets) is cut,
    other lists, tuples and dicts (the fields of the samples) are cut field by field."""
    if count >= size:
        return batch
    if isinstance(batch, torch.Tensor):
        return batch[:count]
    if isinstance(batch, list) and len(batch) == size:
        return batch[:count]
    if isinstance(batch, (list, tuple)):
        return type(batch)(_first(part, count, size) for part in batch)
    if isinstance(batch, dict):
        return {key: _first(value, count, size) for key, value in batch.items()}
    return batch


def _timed_batches(loader):
    """Two batches of ``loader`` and the seconds it took to produce the second one, in this
    process (a loader with workers is read by a copy without them)."""
    if isinstance(loader, DataLoader) and loader.num_workers > 0:
        loader = DataLoader(loader.dataset, batch_size=loader.batch_size,
                            collate_fn=loader.collate_fn, shuffle=False)
    batches = iter(loader)
    first = next(batches)
    started = time.perf_counter()
    second = next(batches, None)
    seconds = time.perf_counter() - started
    return first, second if second is not None else first, seconds if second is not None else None


@contextmanager
def _random_state_kept(loader):
    """Leave every random generator as it was (Python, NumPy, torch, the loader's own), so that
    the runs planned after this one get the initial weights, and so the keys, they would get."""
    states = random.getstate(), np.random.get_state(), torch.get_rng_state()
    generator = getattr(loader, "generator", None)
    generator_state = generator.get_state() if generator is not None else None
    cuda_states = torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None
    try:
        yield
    finally:
        random.setstate(states[0])
        np.random.set_state(states[1])
        torch.set_rng_state(states[2])
        if generator_state is not None:
            generator.set_state(generator_state)
        if cuda_states is not None:
            torch.cuda.set_rng_state_all(cuda_states)


def estimate_run(model: torch.nn.Module, optimizer: torch.optim.Optimizer, loss_fn,
                 train_loader, epochs: int, max_steps: int | None, device) -> dict:
    """Optimizer steps and estimated seconds of one ``fit`` run (see the module docstring).

    Returns ``{"steps", "step_seconds" (one full batch, this device), "data_seconds" (one batch,
    one process), "flops" (one full batch), "seconds" (the run, this device), "gpu_seconds"}``.
    """
    with _random_state_kept(train_loader):
        return _estimate(model, optimizer, loss_fn, train_loader, epochs, max_steps,
                         torch.device(device))


def _estimate(model, optimizer, loss_fn, train_loader, epochs, max_steps, device) -> dict:
    from course_lib.train import batch_size_of, move_to  # train imports this module

    steps = epochs * len(train_loader)
    steps = steps if max_steps is None else min(steps, max_steps)
    warmup_batch, batch, data_seconds = _timed_batches(train_loader)
    full_batch = batch_size_of(batch)
    scale = full_batch / min(full_batch, TIMED_SAMPLES)
    # one deepcopy of both, so that the copied optimizer holds the copied weights
    copied, copied_optimizer = copy.deepcopy((model, optimizer))
    copied.train()

    def step(samples, count: int) -> float:
        """One optimizer step on the first ``count`` samples; its seconds."""
        samples = move_to(_first(samples, count, batch_size_of(samples)), device)
        started = time.perf_counter()
        output = loss_fn(copied, samples)
        loss = output["loss"] if isinstance(output, dict) else output
        copied_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        copied_optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return time.perf_counter() - started

    small = min(full_batch, TIMED_SAMPLES)
    step(warmup_batch, min(full_batch, 2 * small))  # first-call costs: memory, kernel selection
    one, two = step(batch, small), step(batch, min(full_batch, 2 * small))
    # t(B) = t(n) + (B - n) t_sample: the fixed costs once, the per-sample cost B - n more times
    per_sample = max(two - one, 0.0) / max(min(full_batch, 2 * small) - small, 1)
    step_seconds = one + (full_batch - small) * per_sample
    if step_seconds < FULL_BATCH_TIMING_S:  # cheap enough: time the whole batch itself
        step(warmup_batch, full_batch)
        step_seconds = step(batch, full_batch)
    with FlopCounterMode(display=False) as counter:  # slow: counted apart from the timing
        step(batch, TIMED_SAMPLES)
    flops = counter.get_total_flops() * scale
    data_per_batch = data_seconds or 0.0
    gpu_step = (step_seconds if device.type == "cuda"
                else flops / GPU_FLOPS + GPU_STEP_OVERHEAD_S)
    return {"steps": steps, "step_seconds": step_seconds, "data_seconds": data_per_batch,
            "flops": flops,
            "seconds": _run_seconds(steps, step_seconds, data_per_batch, len(train_loader),
                                    max(1, config.loader_workers())),
            "gpu_seconds": _run_seconds(steps, gpu_step, data_per_batch, len(train_loader),
                                        GPU_MACHINE_WORKERS)}


def _run_seconds(steps: int, step_seconds: float, data_seconds: float, batches_per_epoch: int,
                 workers: int) -> float:
    """``S t_step`` plus one epoch of rendering for a kept set, or ``S max(t_step, t_data / W)``
    for a set rendered on the fly by ``W`` workers."""
    if config.keeps_rendered_data():
        return steps * step_seconds + min(steps, batches_per_epoch) * data_seconds
    return steps * max(step_seconds, data_seconds / workers)


def format_duration(seconds: float) -> str:
    """``42 s``, ``12 min``, ``3.4 h`` or ``2.1 d``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 36 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} d"
