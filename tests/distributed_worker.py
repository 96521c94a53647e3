"""Worker for tests/test_distributed.py, started by ``torchrun --nproc_per_node=2`` (or alone).

``python distributed_worker.py OUT`` trains the run "ddp"; then the run "resumed" until a Ctrl-C
in its second epoch, after epoch 1 was saved; then "resumed" again, which resumes from the
saved checkpoint (one launch: starting torchrun twice would double the test's time); then a run
whose loss becomes NaN on rank 1 only. Every rank writes its weights and history to
``OUT/<run>-rank<r>.pt`` and what stopped the NaN run to ``OUT/diverged-rank<r>.txt``.
"""

import os
import sys
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from course_lib import config
from course_lib.datasets.flying_shapes import FlyingShapes
from course_lib.train import TrainingDiverged, fit

GLOBAL_BATCH, EPOCHS, SAMPLES = 8, 3, 16


class TinyFlow(torch.nn.Module):
    """Two convolutions from the stacked frames to the flow: no BatchNorm, no dropout."""

    def __init__(self):
        super().__init__()
        self.layers = torch.nn.Sequential(torch.nn.Conv2d(6, 8, 3, padding=1), torch.nn.ReLU(),
                                          torch.nn.Conv2d(8, 2, 3, padding=1))

    def forward(self, image1, image2):
        return self.layers(torch.cat([image1, image2], dim=1))


def flow_mse(model, batch):
    """Mean over the batch of the per-sample mean squared flow error (flow in units of 8 px)."""
    error = model(batch["image1"], batch["image2"]) - batch["flow"] / 8
    return (error ** 2).mean()


def train(global_batch, loss_fn=flow_mse, **options):
    """``fit`` on a loader of ``global_batch``: under torchrun each process loads its share."""
    config.seed_everything(0)
    model = TinyFlow()
    loader = DataLoader(FlyingShapes(SAMPLES, size=(16, 16), seed=1),
                        batch_size=global_batch, shuffle=False)
    history = fit(model, loader, None, loss_fn, torch.optim.SGD(model.parameters(), lr=0.05),
                  EPOCHS, device="cpu", progress=False, **options)
    return model, history


class CtrlCAtStep:
    """Makes the optimiser's ``step`` raise KeyboardInterrupt at its ``n``-th call.

    It patches the optimiser class, not the loss, so the run keeps its cache key.
    """

    def __init__(self, n):
        self.n, self.calls, self.original = n, 0, torch.optim.SGD.step

    def __enter__(self):
        def step(optimizer, *args, **kwargs):
            self.calls += 1
            if self.calls == self.n:
                raise KeyboardInterrupt
            return self.original(optimizer, *args, **kwargs)
        torch.optim.SGD.step = step

    def __exit__(self, *exc):
        torch.optim.SGD.step = self.original


def save(out, name, model, history):
    rank = int(os.environ.get("RANK", "0"))
    torch.save({"weights": model.state_dict(), "history": history.state()},
               Path(out) / f"{name}-rank{rank}.pt")


def main(out):
    save(out, "ddp", *train(GLOBAL_BATCH, checkpoint="ddp", use_cache=True))
    try:  # 2 steps per epoch: the Ctrl-C falls in epoch 2, after epoch 1 was saved
        with CtrlCAtStep(4):
            train(GLOBAL_BATCH, checkpoint="resumed", use_cache=True)
    except KeyboardInterrupt:
        pass
    else:
        raise AssertionError("the interruption did not happen")
    save(out, "resumed", *train(GLOBAL_BATCH, checkpoint="resumed", use_cache=True))
    try:
        train(GLOBAL_BATCH, loss_fn=nan_on_rank_1_at_step_3)
    except TrainingDiverged as stop:
        (Path(out) / f"diverged-rank{os.environ.get('RANK', '0')}.txt").write_text(str(stop))


def nan_on_rank_1_at_step_3(model, batch):
    nan_on_rank_1_at_step_3.calls += 1
    loss = flow_mse(model, batch)
    if os.environ.get("RANK") == "1" and nan_on_rank_1_at_step_3.calls == 3:
        return loss * float("nan")
    return loss


nan_on_rank_1_at_step_3.calls = 0


if __name__ == "__main__":
    # run the module's own copy (not __main__'s), so that its functions and classes carry the
    # same qualified names as when the test imports it: they are part of the cache key
    import distributed_worker
    distributed_worker.main(sys.argv[1])
