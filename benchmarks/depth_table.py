"""The depth report's Table 1 and its models x losses comparison on held-out rooms, printed.

Run as ``python benchmarks/depth_table.py [--seed N]`` (sizes of the active preset,
``COURSE_PRESET``, default "class"). The configuration is notebook 04's own
(``course_lib.experiments.depth``): with ``--seed 0`` (the default) and the notebook's
``COURSE_DATA`` it reloads the notebook's runs and only tests them; ``--seed 1`` trains the same
comparison again from other initial weights, batch order and augmentation, to see which of the
notebook's claims hold with margin. Prints the report's Table 1 layout (the four models trained
with smooth-L1, their test abs rel, sq rel and smooth-L1), the models x training losses tables of
the report's first experiment (test RMSE and abs rel), the standard metrics of every run with its
training time, and the wall time of this session.
"""

from __future__ import annotations

import argparse

import torch

from course_lib import config
from course_lib.experiments.depth import compare_models, depth_data, settings


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of weights, batch order and augmentation (notebook: 0)")
    args = parser.parse_args(argv)
    chosen = settings(seed=args.seed)
    data = depth_data(chosen)
    config.print_sizes(seed=args.seed, size=chosen.size,
                       n_train=chosen.n_train, n_test=chosen.n_test, width=chosen.width,
                       epochs=chosen.epochs, threads=torch.get_num_threads())
    comparison = compare_models(data, chosen)
    print("\n" + comparison.report_table() + "\n")
    print(comparison.loss_table("rmse") + "\n")
    print(comparison.loss_table("abs_rel") + "\n")
    print(comparison.metrics_table())
    print(f"\nwall time of this session (training or reloading, rendering, testing): "
          f"{comparison.wall_seconds:.0f} s")


if __name__ == "__main__":
    main()
