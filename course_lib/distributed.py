"""Data-parallel training with PyTorch's own engine: torchrun, DistributedDataParallel.

``torchrun --nproc_per_node=N script.py`` starts N copies of the script with the environment
variables ``WORLD_SIZE`` (N), ``RANK`` (0 ... N-1) and ``LOCAL_RANK`` (the rank on this
machine). :func:`course_lib.train.fit` reads them through :func:`context`, and then

* joins the process group (``nccl`` on CUDA, ``gloo`` on the CPU) and uses ``cuda:LOCAL_RANK``;
* wraps the model in ``DistributedDataParallel``, which all-reduces (averages) the gradients,
  so that every process takes the same optimiser step;
* gives each process its share of the training data (``DistributedSampler``): the loader
  given to ``fit`` has the global batch ``B``, each process loads ``B / N`` samples of its
  shard per step, so one step sees ``B`` samples, as on one process (a ``B`` that does not
  split evenly is refused);
* sums the loss and metrics of all processes (:func:`all_sum`), so every rank records the
  same ``History`` and makes the same early-stopping decision.

Only rank 0 shows progress bars and writes checkpoints; the others wait at a barrier. The
process group joined here is left again when the process exits (:func:`leave_process_group`):
a process that exits while gloo's threads still run is aborted by the C++ runtime
("terminate called without an active exception"), and torchrun then stops every rank.
Without these variables (a notebook, a plain ``python`` run) nothing here does anything.
"""

from __future__ import annotations

import atexit
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler, Subset

__all__ = ["Context", "all_sum", "barrier", "broadcast_int", "check_training_loader", "context",
           "leave_process_group", "shard_for_evaluation", "shard_for_training", "wrap_model"]


@dataclass(frozen=True)
class Context:
    """Where this process stands: ``world_size`` processes, this one is ``rank``."""

    world_size: int = 1
    rank: int = 0
    local_rank: int = 0

    @property
    def active(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def context(device: torch.device) -> tuple[Context, torch.device]:
    """Read torchrun's variables, join the process group once, and pick this rank's device.

    Returns the context and the device: ``cuda:LOCAL_RANK`` for a CUDA device, else ``device``.
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return Context(), device
    ctx = Context(world_size, int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0")))
    if device.type == "cuda":
        device = torch.device("cuda", ctx.local_rank)
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        atexit.register(leave_process_group)
    return ctx, device


def leave_process_group() -> None:
    """Destroy the process group, if one is joined (it stops gloo's threads and frees its
    sockets); registered at exit by :func:`context`, safe to call more than once."""
    if dist.is_initialized():
        dist.destroy_process_group()


def all_sum(values: torch.Tensor, ctx: Context) -> torch.Tensor:
    """Sum ``values`` over all processes (every rank gets the result); identity for one."""
    if ctx.active:
        values = values.clone()
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values


def barrier(ctx: Context) -> None:
    """Wait until every process arrives (no-op for one process)."""
    if ctx.active:
        dist.barrier()


def broadcast_int(value: int, ctx: Context, device: torch.device) -> int:
    """Rank 0's ``value`` on every rank."""
    if not ctx.active:
        return value
    tensor = torch.tensor([value], dtype=torch.int64, device=device)
    dist.broadcast(tensor, src=0)
    return int(tensor.item())


def check_training_loader(loader, ctx: Context) -> None:
    """Refuse training data that cannot be shared out over the processes: anything but a
    DataLoader (``TypeError``), or a global batch ``B`` that ``world_size`` does not divide
    (``ValueError``). Nothing to check on one process."""
    if not ctx.active:
        return
    if not isinstance(loader, DataLoader):
        raise TypeError("under torchrun the training data must be a torch DataLoader (fit "
                        f"shards its dataset across processes), got {type(loader).__name__}")
    if loader.batch_size is None or loader.batch_size % ctx.world_size:
        raise ValueError(f"the global batch {loader.batch_size} does not split evenly over "
                         f"{ctx.world_size} processes")


def shard_for_training(loader, ctx: Context, device: torch.device):
    """This process's DataLoader: a ``DistributedSampler`` shard of the dataset, in batches of
    ``b = B / world_size`` for the global batch ``B = loader.batch_size``.

    The sampler shuffles when the original loader did (its ``RandomSampler``), with a seed
    that rank 0 chooses from its loader's generator, so every rank draws the same permutation
    and takes its own slice. Call ``loader.sampler.set_epoch(epoch)`` every epoch.
    """
    if not ctx.active:
        return loader
    check_training_loader(loader, ctx)
    generator = loader.generator
    seed = generator.initial_seed() if generator is not None else torch.initial_seed()
    sampler = DistributedSampler(loader.dataset, num_replicas=ctx.world_size, rank=ctx.rank,
                                 shuffle=isinstance(loader.sampler, RandomSampler),
                                 seed=broadcast_int(seed % 2**62, ctx, device),
                                 drop_last=loader.drop_last)
    return DataLoader(loader.dataset, batch_size=loader.batch_size // ctx.world_size,
                      sampler=sampler, num_workers=loader.num_workers,
                      collate_fn=loader.collate_fn, pin_memory=loader.pin_memory,
                      drop_last=loader.drop_last, worker_init_fn=loader.worker_init_fn,
                      persistent_workers=loader.persistent_workers)


def shard_for_evaluation(loader, ctx: Context):
    """Every ``world_size``-th sample from ``rank`` on: disjoint shards, none repeated.

    Unlike ``DistributedSampler`` (which pads the shards to equal length with repeated samples),
    the shards cover the set exactly once, so the summed means equal one process's.
    """
    if not ctx.active or loader is None:
        return loader
    if not isinstance(loader, DataLoader):
        raise TypeError("under torchrun the validation data must be a torch DataLoader, got "
                        f"{type(loader).__name__}")
    shard = Subset(loader.dataset, range(ctx.rank, len(loader.dataset), ctx.world_size))
    return DataLoader(shard, batch_size=loader.batch_size, num_workers=loader.num_workers,
                      collate_fn=loader.collate_fn, pin_memory=loader.pin_memory)


def wrap_model(model: torch.nn.Module, ctx: Context, device: torch.device) -> torch.nn.Module:
    """``DistributedDataParallel(model)`` under torchrun, else ``model`` itself.

    DDP copies rank 0's weights to every rank when it wraps the model, and averages the
    gradients during ``backward``. The loss function must call the wrapped model (``model(x)``),
    not one of its methods, for the gradients to be averaged.
    """
    if not ctx.active:
        return model
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None)
