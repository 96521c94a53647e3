"""What closes notebook 03's gap to DIS: FlowNetS trained longer, on more pairs, with a cosine decay.

Run as ``python benchmarks/flownet_longer.py [--pairs 4800] [--epochs 15]``. Notebook 03's
class-preset FlowNetS (width 0.25, 1,600 pairs, 6 epochs, constant learning rate after the
warm-up) trails DIS on the held-out FlyingShapes set; this trains the same network with the
notebook's recipe (``course_lib.experiments.flow``: Adam, the linear warm-up, clipping, the
multi-scale EPE) on ``--pairs`` training pairs for ``--epochs`` epochs, the learning rate
decaying along half a cosine to 0 from the first step on (:func:`course_lib.train.warmup_cosine`
with ``decay_start=0``: the warm-up ramp multiplies the start of the cosine), and prints the
held-out EPE next to DIS's and the notebook run's figures. The run is cached under
``COURSE_DATA`` (checkpoint ``flownets_longer``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import time

import torch

os.environ["COURSE_PRESET"] = "class"  # the notebook's class preset, before course_lib reads it

from course_lib import config  # noqa: E402
from course_lib.classical import dis  # noqa: E402
from course_lib.experiments.flow import flow_data, flow_loss, settings as flow_settings  # noqa: E402
from course_lib.metrics.flow import epe  # noqa: E402
from course_lib.models.flownet import FlowNetS  # noqa: E402
from course_lib.train import fit, steps_per_epoch, warmup_cosine  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=4800)
    parser.add_argument("--epochs", type=int, default=15)
    args = parser.parse_args()
    settings = dataclasses.replace(flow_settings(), n_train=args.pairs, epochs=args.epochs)
    started = time.perf_counter()
    data = flow_data(settings)  # the notebook's seeds: its validation and test sets
    rendered = time.perf_counter() - started
    config.seed_everything(0)
    model = FlowNetS(width=settings.width)
    optimizer = torch.optim.Adam(model.parameters(), lr=settings.lr)
    total = settings.epochs * steps_per_epoch(settings.n_train, settings.batch_size)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, functools.partial(
        warmup_cosine, warmup=settings.warmup, total=total, final=0.0, decay_start=0))
    history = fit(model, data.train_loader, data.val_loader, flow_loss,
                  optimizer, settings.epochs, scheduler=schedule,
                  clip_grad_norm=settings.clip_grad_norm, checkpoint="flownets_longer",
                  progress=False)
    flow = torch.stack([s["flow"] for s in data.test_set])
    valid = torch.stack([s["valid"] for s in data.test_set])
    with torch.no_grad():
        learned = torch.stack([model.eval()(s["image1"][None], s["image2"][None])[0]
                               for s in data.test_set])
    classical = torch.stack([dis(s["image1"], s["image2"]) for s in data.test_set])
    print(f"class test set: {len(data.test_set)} FlyingShapes pairs of {settings.size}, seed "
          f"{settings.seeds[2]}; torch threads {torch.get_num_threads()}")
    print(f"rendering {rendered:.0f} s, training {history.seconds:.0f} s "
          f"({history.epochs_run} epochs, {total} steps, best epoch {history.best_epoch})")
    print("| method | EPE (px) |\n|---|---|")
    print(f"| FlowNetS, {args.pairs} pairs, {args.epochs} epochs, cosine | "
          f"{epe(learned, flow, valid).item():.3f} |")
    print(f"| DIS | {epe(classical, flow, valid).item():.3f} |")


if __name__ == "__main__":
    main()
