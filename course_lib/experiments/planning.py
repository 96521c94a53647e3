"""The training run of notebook 08: notebook 04's UNet (L1 loss), whose depth maps it plans on.

Notebook 08 trains nothing of its own. It takes notebook 04's UNet with exactly notebook 04's
configuration (:mod:`course_lib.experiments.depth`), so the two notebooks share one cache entry:
whichever runs first trains it, the other reloads it. ``python -m course_lib.experiments 08``
trains (or finds) that entry. The rooms are always the rendered ``IndoorScenes``, whose camera
poses the planner needs, even when NYU Depth v2 is under the data root.
"""

from __future__ import annotations

from torch import nn

from course_lib.experiments.depth import (depth_data, depth_settings, depth_sizes, run_name,
                                          train_depth_model)
from course_lib.train import History

__all__ = ["RUNS", "train_all", "train_unet"]

RUNS = (run_name("UNet", "L1"),)
"""Checkpoint names of the notebook's runs: notebook 04's first run."""


def train_unet(processes: int = 1, **fit_options) -> tuple[nn.Module, History]:
    """Notebook 04's UNet with the L1 loss, on its rendered rooms; ``(model, history)``."""
    sizes = depth_sizes()
    data = depth_data(sizes, synthetic=True)
    return train_depth_model("UNet", "L1", data.train_set, data.val_set,
                             depth_settings(sizes, data.source), processes=processes,
                             **fit_options)


def train_all(processes: int = 1, **fit_options) -> dict[str, nn.Module]:
    """Train (or reload) the notebook's one run; ``{"UNet": model}``."""
    return {"UNet": train_unet(processes, **fit_options)[0]}
