"""Scene flow: KITTI's table (D1, D2, Fl, SF; bg / fg / all) and time per sample, class preset.

Run as ``COURSE_PRESET=class python benchmarks/sceneflow.py`` (the default preset is class).

The three methods of notebook 07 on its held-out SceneFlowScenes test set (seed 23): the
classical pipeline (DIS + SGBM + SGBM at t + 1 warped by the flow), SceneFlowNet (the preset's
flow network, FlowNetS in the class preset, + DispNetC + warped disp2) and SceneFlowNet with its
bootstrapped refinement. The networks come from
:func:`course_lib.experiments.sceneflow.train_sceneflownet` with the preset's training: cached
under ``COURSE_DATA`` once notebook 07 ran (otherwise this script trains them, about as long as
the notebook). Times are per sample, batch 1, on the device ``config.device()`` picks (the nets)
and the CPU (OpenCV), including the warping.
"""

from __future__ import annotations

import time

from course_lib import config
from course_lib.experiments import sceneflow as experiment

MAX_DISPARITY = 32  # SGBM's search range, as in notebook 07


def main() -> None:
    training = experiment.preset_training()
    config.describe(size=training.size, n_test=training.n_test)
    start = time.perf_counter()
    model, _ = experiment.train_sceneflownet(training, progress=False)
    print(f"networks ready in {time.perf_counter() - start:.0f} s (trained or loaded from the cache)")
    test_set = experiment.sceneflow_split(training, "test")
    methods = {
        "classical (DIS+SGBM)": lambda *views: experiment.classical_sceneflow(*views, MAX_DISPARITY),
        "SceneFlowNet": experiment.network_method(model, refine=False),
        "SceneFlowNet + refinement": experiment.network_method(model, refine=True),
    }
    results = {name: experiment.evaluate_sceneflow(method, test_set)
               for name, method in methods.items()}
    print(experiment.kitti_table(results, f"held-out SceneFlowScenes {training.size}, "
                                          f"{len(test_set)} samples, outliers in %"))
    print("density (estimated / valid ground-truth pixels):")
    for name, row in results.items():
        print(f"  {name:<26}" + "  ".join(f"{key} {value:.3f}" for key, value in row["density"].items()))


if __name__ == "__main__":
    main()
