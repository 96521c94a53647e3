"""Scene flow: notebook 07's KITTI tables (D1, D2, Fl, SF; bg / fg / all), clean and hard scenes.

Run as ``COURSE_PRESET=class python benchmarks/sceneflow.py [--seed N]`` (``OMP_NUM_THREADS=1``
on a busy machine).

The methods of notebook 07 on its 100 held-out SceneFlowScenes (scene seed 23), once as rendered
(``test``) and once through the hard cameras (``test_hard``, ``experiments.sceneflow.HARD_CAMERAS``,
the same scenes): the classical pipeline (DIS + SGBM + SGBM at t + 1 warped by the flow), the
first generation (FlowNetS + DispNetC) and the second (PWCNet + CostVolumeStereo), without and with
the bootstrapped refinement; then the notebook's claims checked on them (held / not held).

The networks come from ``experiments.sceneflow.train_all`` with the preset's training: ``--seed
0`` (the default) reloads notebook 07's checkpoints from the cache under ``COURSE_DATA`` (training
them if they are missing, about as long as the notebook), ``--seed 1`` trains the same runs again
from other initial weights and batch order and caches them too. Times are per sample, batch 1,
on this CPU, including the warping.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch

from course_lib import config
from course_lib.classical import classical_sceneflow
from course_lib.experiments import sceneflow as experiment
from course_lib.metrics import evaluate_sceneflow, kitti_sceneflow_table, sceneflow_network_method

MAX_DISPARITY = 32  # SGBM's search range, as in notebook 07
CLASSICAL, FIRST, SECOND, REFINED = ("classical (DIS+SGBM)", "FlowNetS + DispNetC",
                                     "PWCNet + CostVolumeStereo", "PWCNet + CV + refinement")


def methods_of(nets: dict) -> dict:
    """The notebook's methods by the names of its table."""
    return {CLASSICAL: lambda *views: classical_sceneflow(*views, MAX_DISPARITY),
            FIRST: sceneflow_network_method(nets["first generation"], refine=False),
            SECOND: sceneflow_network_method(nets["SceneFlowNet"], refine=False),
            REFINED: sceneflow_network_method(nets["SceneFlowNet"], refine=True)}


def claims(clean: dict, hard: dict) -> dict[str, bool]:
    """Issue 21's acceptance for notebook 07, on SF-all (and what the notebook's prose says)."""
    sf = lambda table, name: table[name]["SF"]["all"]
    return {
        "hard: the second generation + refinement below DIS + SGBM (SF-all)":
            sf(hard, REFINED) < sf(hard, CLASSICAL),
        "clean: the second generation + refinement below DIS + SGBM (SF-all)":
            sf(clean, REFINED) < sf(clean, CLASSICAL),
        "both: the second generation below the first (SF-all, no refinement)":
            all(sf(t, SECOND) < sf(t, FIRST) for t in (clean, hard)),
        "both: the refinement lowers the second generation's SF-all":
            all(sf(t, REFINED) < sf(t, SECOND) for t in (clean, hard)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="initial weights and batch order")
    args = parser.parse_args()
    training = dataclasses.replace(experiment.settings(), seed=args.seed)
    config.print_sizes(size=training.size, n_test=training.n_test)
    start = time.perf_counter()
    nets = experiment.train_all(training, progress=False)
    print(f"networks ready in {time.perf_counter() - start:.0f} s (trained or loaded from the "
          f"cache); {torch.get_num_threads()} torch threads, seed {args.seed}")
    methods, tables = methods_of(nets), {}
    for split in ("test", "test_hard"):
        samples = experiment.sceneflow_split(training, split)
        tables[split] = {name: evaluate_sceneflow(method, samples) for name, method in methods.items()}
        print(kitti_sceneflow_table(tables[split], f"\nheld-out SceneFlowScenes ({split}), "
                                    f"{training.size}, {len(samples)} samples, outliers in %"))
    print()
    for claim, held in claims(tables["test"], tables["test_hard"]).items():
        print(f"{'held    ' if held else 'NOT held'}  {claim}")


if __name__ == "__main__":
    main()
