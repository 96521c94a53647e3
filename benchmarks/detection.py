"""The speed / mAP table of notebook 09: R-CNN, Fast R-CNN and Faster R-CNN on DetectionShapes.

Run as ``COURSE_PRESET=class python benchmarks/detection.py``. It trains the three detectors
with notebook 09's class-preset settings through ``course_lib.train.fit`` under the same
checkpoint names and the notebook's own settings (``experiments.detection.settings``),
so after the notebook has run once with the same ``COURSE_DATA`` every model is loaded from the
cache and only the evaluation runs. Prints one table: milliseconds per image (batch 1,
``torch.no_grad``, model call only), VOC mAP@0.5 (all-point and 11-point) on the held-out set,
the AP of each class, and the training time.
"""

from __future__ import annotations

import torch

from course_lib import config
from course_lib.detection import DETECTOR_COLUMNS, evaluate_detector
from course_lib.experiments import detection as experiment
from course_lib.models import default_windows
from course_lib.tables import format_table


def main() -> None:
    settings = experiment.settings()
    train_set, val_set, test_set = experiment.detection_sets(settings)
    rows = []
    for name in experiment.DETECTORS:
        model, history = experiment.train_named(name, settings, train_set, val_set,
                                                progress=False)
        result = evaluate_detector(name, model, test_set)
        rows.append({**vars(result), "train_s": history.seconds})
    classes = [(lambda row, k=k: row["ap"][k + 1], f"AP {name}", ".2f")
               for k, name in enumerate(test_set.classes)]
    size = (settings.image_size, settings.image_size)
    print(f"preset {config.preset()}, {settings.n_test} held-out images of {size[0]} x {size[1]}, "
          f"{len(default_windows(settings.image_size))} windows, torch threads {torch.get_num_threads()}")
    print(format_table(rows, DETECTOR_COLUMNS + classes + [("train_s", "train (s)", ".0f")]))


if __name__ == "__main__":
    main()
