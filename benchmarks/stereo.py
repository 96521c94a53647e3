"""Stereo: notebook 05's results tables (clean and hard scenes) and the time per method at 500 x 741.

Run as ``python benchmarks/stereo.py [--seed N] [--skip-synthetic]`` (``OMP_NUM_THREADS=1`` on a
busy machine).

1. The held-out StereoScenes tables of the notebook (100 pairs, scene seed 3), clean and seen by
   the hard cameras (``experiments.stereo.HARD_CAMERA``, the same scenes), with the notebook's
   classical methods (``course_lib.classical.classical_stereo_methods``), OpenCV's StereoBM and the four
   nets (the last trained without labels), and the notebook's ranking claims checked on them
   (printed as held / not held).
2. The Middlebury "Motorcycle" pair at full resolution (741 x 500, disparity 0-64 px searched):
   the same scores, the nets run on the pair shrunk by 2 (their answer doubled,
   ``course_lib.metrics.at_lower_resolution``), as in the notebook.
3. Seconds per pair at 500 x 741 for every method, the nets at full resolution too (a net's
   time does not depend on its weights).

The nets are the notebook's runs, trained through ``experiments.stereo.train_all`` with the
active preset's configuration: ``--seed 0`` (the default) reloads the notebook's checkpoints
from the cache under ``COURSE_DATA`` (training them if they are missing), ``--seed 1`` trains the
same four runs again from other initial weights and batch order (about 20 CPU minutes in the
class preset) and caches them too.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch

from course_lib import config
from course_lib.classical import classical_stereo_methods, stereo_bm
from course_lib.datasets import MiddleburyMotorcycle
from course_lib.experiments import stereo as experiment
from course_lib.metrics import at_lower_resolution, dense_method, evaluate_stereo, stereo_table
from course_lib.tables import format_table

REAL_RANGE = 64  # px searched on the motorcycle (its disparities reach 60 px)
LABEL_FREE = "CostVolumeStereo (self-supervised)"  # train_all's name of the net trained without labels


def best_seconds(method, sample, repeats: int = 3) -> float:
    """Fastest of ``repeats`` runs on one pair (after one warm-up run), seconds."""
    method(sample["left"], sample["right"])
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        method(sample["left"], sample["right"])
        times.append(time.perf_counter() - start)
    return min(times)


def ranking_claims(clean: dict, hard: dict) -> dict[str, bool]:
    """The acceptance claims of notebook 05 (issue 21), on dense EPE and dense bad-2."""
    net = "CostVolumeStereo"
    return {
        "clean: CostVolumeStereo beats SGBM (dense EPE)": clean[net]["epe_dense"] < clean["SGBM"]["epe_dense"],
        "clean: CostVolumeStereo beats census (dense EPE; stretch)":
            clean[net]["epe_dense"] < clean["BM census"]["epe_dense"],
        "hard: CostVolumeStereo beats census and SGBM (dense EPE and bad-2)": all(
            hard[net][key] < hard[other][key] for other in ("BM census", "SGBM")
            for key in ("epe_dense", "bad_dense")),
        "both: CostVolumeStereo beats both DispNets (dense EPE)": all(
            table[net]["epe_dense"] < table[other]["epe_dense"]
            for table in (clean, hard) for other in ("DispNetS", "DispNetC")),
        "hard: CostVolumeStereo without labels beats census and SGBM (dense EPE)": all(
            hard[LABEL_FREE]["epe_dense"] < hard[other]["epe_dense"]
            for other in ("BM census", "SGBM")),
        "both: CostVolumeStereo without labels beats DispNetC with labels (dense EPE)": all(
            table[LABEL_FREE]["epe_dense"] < table["DispNetC"]["epe_dense"]
            for table in (clean, hard)),
        "both: with labels beats without (dense EPE)": all(
            table[net]["epe_dense"] < table[LABEL_FREE]["epe_dense"] for table in (clean, hard)),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="initial weights and batch order")
    parser.add_argument("--skip-synthetic", action="store_true")
    args = parser.parse_args()
    training = dataclasses.replace(experiment.settings(), seed=args.seed)
    nets = experiment.train_all(training)
    print(f"{torch.get_num_threads()} torch threads, preset {config.preset()}, seed {args.seed}\n")

    if not args.skip_synthetic:
        synthetic_range = 32 if config.preset() != "tiny" else 24
        methods = classical_stereo_methods(synthetic_range)
        methods["OpenCV StereoBM"] = lambda l, r: stereo_bm(l, r, synthetic_range)
        methods.update({name: dense_method(net) for name, net in nets.items()})
        tables = {}
        for split in ("test", "test_hard"):
            test_set = experiment.stereo_split(training, split)
            samples = [test_set[i] for i in range(len(test_set))]
            tables[split] = {name: evaluate_stereo(method, samples) for name, method in methods.items()}
            print(stereo_table(tables[split], f"held-out StereoScenes ({split}), {len(samples)} pairs, "
                                              f"{training.size[0]}x{training.size[1]}, scene seed "
                                              f"{training.seeds[2]}"), "\n")
        for claim, held in ranking_claims(tables["test"], tables["test_hard"]).items():
            print(f"{'held    ' if held else 'NOT held'}  {claim}")
        print()

    classical = classical_stereo_methods(REAL_RANGE)
    classical["OpenCV StereoBM"] = lambda l, r: stereo_bm(l, r, REAL_RANGE)
    moto = MiddleburyMotorcycle()[0]
    real_methods = dict(classical)
    real_methods.update({f"{name} (1/2)": at_lower_resolution(dense_method(net), 2)
                         for name, net in nets.items()})
    real = {name: evaluate_stereo(method, [moto]) for name, method in real_methods.items()}
    for name in real:
        real[name]["seconds"] = best_seconds(real_methods[name], moto)
    print(stereo_table(real, "Middlebury Motorcycle, 741x500, one pair (s/pair: best of 3)"))

    timed = {**real_methods, **{f"{name} (full res)": dense_method(net) for name, net in nets.items()}}
    rows = [{"method": name, "seconds": best_seconds(method, moto)} for name, method in timed.items()]
    print(format_table(rows, [("method", "method", ""), ("seconds", "s/pair", ".3f")],
                       title="\nseconds per pair at 500x741 (best of 3)"))


if __name__ == "__main__":
    main()
