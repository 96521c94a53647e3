"""Each notebook's training configurations, shared by the notebook and the command line.

``python -m course_lib.experiments <notebook>`` trains every model that notebook trains, with
the notebook's own configuration, and leaves the runs in the checkpoint cache where the
notebook looks for them (see ``__main__``). :data:`NOTEBOOKS` maps a notebook's number to the
module holding its configuration; each such module has ``RUNS`` (its checkpoint names) and
``train_all(**fit_options)``. The modules are imported when asked for (one per
notebook, each with its own names: ``from course_lib.experiments.flow import flow_loss``).
"""

from __future__ import annotations

import importlib
from types import ModuleType

NOTEBOOKS = {
    "01": ("01_cnn_basics", "course_lib.experiments.cnn"),
    "03": ("03_flownet", "course_lib.experiments.flow"),
    "04": ("04_monocular_depth", "course_lib.experiments.depth"),
    "05": ("05_stereo_dispnet", "course_lib.experiments.stereo"),
    "06": ("06_speed_estimation", "course_lib.experiments.speed"),
    "07": ("07_scene_flow", "course_lib.experiments.sceneflow"),
    "08": ("08_path_planning", "course_lib.experiments.path_planning"),
    "09": ("09_object_detection", "course_lib.experiments.detection"),
    "10": ("10_capstone", "course_lib.experiments.capstone"),
}
"""Notebook number -> (notebook name, module with ``RUNS`` and ``train_all``)."""

__all__ = ["NOTEBOOKS", "experiment"]


def experiment(notebook: str) -> ModuleType:
    """The configuration module of ``notebook`` (``"03"``, ``"3"`` or ``"03_flownet"``)."""
    number = notebook.split("_")[0].zfill(2)
    if number not in NOTEBOOKS:
        known = ", ".join(f"{n} ({name})" for n, (name, _) in NOTEBOOKS.items())
        raise ValueError(f"no training configuration for notebook {notebook!r}; the command "
                         f"line knows {known}")
    return importlib.import_module(NOTEBOOKS[number][1])
