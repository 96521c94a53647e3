"""Stereo: the notebook 05 results table (class preset) and the time per method at 500 x 741.

Run as ``python benchmarks/stereo.py [--skip-synthetic]`` (``OMP_NUM_THREADS=1`` on a busy machine).

1. The Middlebury "Motorcycle" pair at full resolution (741 x 500, disparity 0-64 px searched):
   EPE and bad-2 over each method's own estimates, density, bad-2 with holes counted as bad,
   EPE and bad-2 over all valid pixels with the holes filled from the background
   (``experiments.stereo.fill_holes``) and seconds per pair, for the course's block matching (SAD, NCC,
   census), OpenCV's SGBM and StereoBM, and the class-preset DispNetS / DispNetC run on the pair
   shrunk by 2 (their answer doubled), as in the notebook.
2. Seconds per pair at 500 x 741 for every method, the nets at full resolution too (a net's
   time does not depend on its weights).
3. The held-out StereoScenes table of the notebook (class preset, 100 pairs, seed 3), with
   the notebook's methods (``experiments.stereo.classical_methods``) and OpenCV's StereoBM.

The nets come from the checkpoint cache under ``COURSE_DATA`` (run
``notebooks/05_stereo_dispnet.ipynb`` in the class preset first); without it their rows are
skipped with a message.
"""

from __future__ import annotations

import argparse
import time

import torch

from course_lib import config
from course_lib.classical import stereo_bm
from course_lib.datasets.real import MiddleburyMotorcycle
from course_lib.experiments.stereo import (MODELS, build_model, classical_methods, dense_method, evaluate_stereo,
                                           preset_training, results_table, stereo_split)
from course_lib.train import load_checkpoint

REAL_RANGE = 64  # px searched on the motorcycle (its disparities reach 60 px)


def cached_net(name: str, training):
    """The class-preset run of notebook 05 from the checkpoint cache, or None."""
    paths = sorted((config.data_root() / "checkpoints").glob(f"{name.lower()}-{config.preset()}-*.pt"),
                   key=lambda path: path.stat().st_mtime)
    if not paths:
        print(f"{name}: no {config.preset()}-preset checkpoint under {config.data_root()}; run "
              "notebooks/05_stereo_dispnet.ipynb in that preset first")
        return None
    state = load_checkpoint(paths[-1])
    model = build_model(name, training)
    model.load_state_dict(state["best_model"] or state["model"])
    return model.eval()


def half_resolution(method):
    """Run ``method`` on the pair shrunk by 2 and double its disparity back to full size."""
    def estimate(left, right):
        small = [torch.nn.functional.avg_pool2d(view[None], 2)[0] for view in (left, right)]
        disparity, _ = method(*small)
        full = torch.nn.functional.interpolate(disparity[None, None], size=left.shape[-2:],
                                               mode="bilinear")[0, 0]
        return 2 * full, torch.ones(left.shape[-2:], dtype=torch.bool)
    return estimate


def best_seconds(method, sample, repeats: int = 3) -> float:
    """Fastest of ``repeats`` runs on one pair (after one warm-up run), seconds."""
    method(sample["left"], sample["right"])
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        method(sample["left"], sample["right"])
        times.append(time.perf_counter() - start)
    return min(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-synthetic", action="store_true")
    args = parser.parse_args()
    training = preset_training()
    nets = {name: cached_net(name, training) for name in MODELS}
    classical = classical_methods(REAL_RANGE)
    classical["OpenCV StereoBM"] = lambda l, r: stereo_bm(l, r, REAL_RANGE)
    moto = MiddleburyMotorcycle()[0]
    real_methods = dict(classical)
    real_methods.update({f"{name} (1/2)": half_resolution(dense_method(net))
                         for name, net in nets.items() if net is not None})
    real = {name: evaluate_stereo(method, [moto]) for name, method in real_methods.items()}
    for name in real:
        real[name]["seconds"] = best_seconds(real_methods[name], moto)
    print(f"{torch.get_num_threads()} torch threads, preset {config.preset()}\n")
    print(results_table(real, "Middlebury Motorcycle, 741x500, one pair (s/pair: best of 3)"))

    timed = {f"{name} (full res, width {training.width})": dense_method(build_model(name, training))
             for name in MODELS}
    print("\nseconds per pair at 500x741 (best of 3)")
    for name, method in {**real_methods, **timed}.items():
        print(f"{name:<36}{best_seconds(method, moto):>8.3f}")

    if args.skip_synthetic:
        return
    test_set = stereo_split(training, "test")
    samples = [test_set[i] for i in range(len(test_set))]
    synthetic_range = 32 if config.preset() != "tiny" else 24
    methods = classical_methods(synthetic_range)
    methods["OpenCV StereoBM"] = lambda l, r: stereo_bm(l, r, synthetic_range)
    methods.update({name: dense_method(net) for name, net in nets.items() if net is not None})
    synthetic = {name: evaluate_stereo(method, samples) for name, method in methods.items()}
    print()
    print(results_table(synthetic, f"held-out StereoScenes, {len(samples)} pairs, "
                                   f"{training.size[0]}x{training.size[1]}, seed {training.seeds[2]}"))


if __name__ == "__main__":
    main()
