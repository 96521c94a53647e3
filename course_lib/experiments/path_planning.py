"""The training run of notebook 08: notebook 04's UNet (L1 loss), whose depth maps it plans on.

Notebook 08 trains nothing of its own. It takes notebook 04's UNet with exactly notebook 04's
configuration (:mod:`course_lib.experiments.depth`), so the two notebooks share one cache entry:
whichever runs first trains it, the other reloads it. ``python -m course_lib.experiments 08``
trains (or finds) that entry. The rooms are always the rendered ``IndoorScenes``, whose camera
poses the planner needs, even when NYU Depth v2 is under the data root.
"""

from __future__ import annotations

from torch import nn

from course_lib.experiments import depth
from course_lib.train import History

__all__ = ["RUNS", "settings", "train_all", "train_unet"]

RUNS = (depth.run_name("UNet", "L1"),)
"""Checkpoint names of the notebook's runs: notebook 04's first run."""


def settings() -> depth.DepthSettings:
    """Notebook 04's settings of the active preset, on its rendered rooms (``IndoorScenes``)."""
    return depth.settings(synthetic=True)


def train_unet(**fit_options) -> tuple[nn.Module, History]:
    """Notebook 04's UNet with the L1 loss, on its rendered rooms; ``(model, history)``."""
    chosen = settings()
    data = depth.depth_data(chosen)
    return depth.train_depth_model("UNet", "L1", data.train_set, data.val_set, chosen,
                                   **fit_options)


def train_all(**fit_options) -> dict[str, nn.Module]:
    """Train (or reload) the notebook's one run; ``{"UNet": model}``."""
    return {"UNet": train_unet(**fit_options)[0]}
