"""Notebook 03's learned-versus-classical table on clean and hard FlyingShapes, at any seed.

Run as ``python benchmarks/flow_hard.py [--seed N]`` (``OMP_NUM_THREADS=1`` on a busy machine).

The five runs are the notebook's (``course_lib.experiments.flow.train_all`` with the active
preset's settings, half of the training pairs seen with ``HARD_FLOW``): ``--seed 0`` (the
default) reloads the notebook's checkpoints from the cache under ``COURSE_DATA`` (training them
if they are missing), ``--seed 1`` trains all five again from other initial weights and batch
order (about 20 CPU minutes in the class preset) and caches them too. Printed: the EPE (px) of
every method on the 100 held-out test scenes, clean and seen by the hard cameras, and the
notebook's claims about PWC-Net checked on these
numbers (held / not held).
"""

from __future__ import annotations

import argparse
import dataclasses

import torch

from course_lib import config
from course_lib.classical import dis, farneback, horn_schunck, lucas_kanade
from course_lib.experiments.flow import flow_data, settings as flow_settings, train_all
from course_lib.metrics import evaluate_flow

FLOWNETS = ("FlowNetS", "FlowNetC", "FlowNet2-CSS")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="initial weights and batch order")
    args = parser.parse_args()
    settings = dataclasses.replace(flow_settings(), seed=args.seed)
    data = flow_data(settings)
    nets = train_all(settings, data)
    methods = {**nets, "Farneback": farneback, "DIS": dis, "Lucas-Kanade": lucas_kanade,
               "Horn-Schunck": horn_schunck}
    print(f"{torch.get_num_threads()} torch threads, preset {config.preset()}, seed {args.seed}")
    print(f"{'method':<14}{'EPE clean':>10}{'EPE hard':>10}")
    clean, hard = {}, {}
    for name, method in methods.items():
        clean[name] = evaluate_flow(method, data.test_set, batch_size=1)["epe"]
        hard[name] = evaluate_flow(method, data.test_hard_set, batch_size=1)["epe"]
        print(f"{name:<14}{clean[name]:>10.3f}{hard[name]:>10.3f}")
    claims = {
        "PWCNet beats every FlowNet, clean and hard":
            all(clean["PWCNet"] < clean[n] and hard["PWCNet"] < hard[n] for n in FLOWNETS),
        "hard: PWCNet beats DIS": hard["PWCNet"] < hard["DIS"],
        "clean: PWCNet beats DIS (stretch)": clean["PWCNet"] < clean["DIS"],
        "clean: DIS and Horn-Schunck beat every FlowNet":
            max(clean["DIS"], clean["Horn-Schunck"]) < min(clean[n] for n in FLOWNETS),
    }
    print()
    for claim, held in claims.items():
        print(f"{'held    ' if held else 'NOT held'}  {claim}")


if __name__ == "__main__":
    main()
