"""How fast does each model of the class preset train on this CPU, and how much of it does it use?

For every run that a notebook trains (the plan of ``python -m course_lib.experiments --list``:
``course_lib.train.dry_run``, which times one optimizer step on a copy of each model with
``course_lib.estimates``), this prints the optimizer steps per second at the run's global
batch, the step's floating-point operations (forward and backward, counted by
``torch.utils.flop_counter``) and their rate as a fraction of this CPU's matmul rate, measured
in the same process (a ``1024 x 1024`` float32 matmul): small convolutions, correlations and
Python loops reach a few per cent of it, one large matmul close to 100 %.

    COURSE_PRESET=class python benchmarks/training_throughput.py [--notebooks 03 05] [--threads 2]

Timings on a shared machine are noisy: compare the columns of one run with each other, and
the two thread counts in runs made one after the other.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

MATMUL_SIZE = 1024


def matmul_flops(size: int = MATMUL_SIZE, repeats: int = 20) -> float:
    """This CPU's float32 matmul rate at the current thread count, FLOP/s (``2 n^3`` per
    product, the best of three timings of ``repeats`` products)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    best = float("inf")
    for _ in range(3):
        started = time.perf_counter()
        for _ in range(repeats):
            a @ b
        best = min(best, time.perf_counter() - started)
    return 2 * size ** 3 * repeats / best


def planned_runs(number: str) -> list[dict]:
    """The runs of notebook ``number`` with their timed step (``dry_run``'s plan)."""
    from course_lib.experiments import experiment
    from course_lib.train import dry_run

    with dry_run() as plan:
        experiment(number).train_all(progress=False)
    return plan


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--notebooks", nargs="*", help="e.g. 03 05 (default: all)")
    parser.add_argument("--threads", type=int, help="torch.set_num_threads (default: torch's)")
    args = parser.parse_args(argv)
    os.environ.setdefault("COURSE_PRESET", "class")
    if args.threads:
        torch.set_num_threads(args.threads)
    from course_lib import config
    from course_lib.experiments import NOTEBOOKS
    from course_lib.tables import format_table

    peak = matmul_flops()
    print(f"{config.preset()} preset, {torch.get_num_threads()} thread(s); float32 matmul "
          f"{MATMUL_SIZE}^2: {peak / 1e9:.1f} GFLOP/s")
    rows = []
    for number in args.notebooks or list(NOTEBOOKS):
        for run in planned_runs(number):
            rate = run["flops"] / run["step_seconds"]
            rows.append({"notebook": number, "run": run["name"],
                         "steps_per_s": 1 / run["step_seconds"],
                         "gflop": run["flops"] / 1e9, "gflops": rate / 1e9,
                         "of_matmul": 100 * rate / peak})
    print(format_table(rows, [("notebook", "nb", ""), ("run", "run", ""),
                              ("steps_per_s", "steps/s", ".2f"),
                              ("gflop", "GFLOP/step", ".2f"), ("gflops", "GFLOP/s", ".1f"),
                              ("of_matmul", "% of matmul", ".1f")]))


if __name__ == "__main__":
    main()
