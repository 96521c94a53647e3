"""Notebook 06's runs (speed from a dashcam) for the notebook, the command line (``python -m
course_lib.experiments 06``) and ``benchmarks/speed.py``: the depth and flow nets of the geometric
estimator (:func:`train_helpers`, with the drives in :mod:`course_lib.experiments.speed_drive`,
whose names this module re-exports), the speed regressors (:func:`train_regressors`,
:func:`train_leak_run`, :func:`train_shortcut_runs`) and :func:`train_all` (:data:`RUNS`). The
best epoch is chosen by the *training* loss, so that the validation numbers stay honest.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import torch

from course_lib import config
from course_lib.datasets import SpeedItems
from course_lib.experiments.speed_drive import (CLASSICAL_FLOWS, FRAME_STEPS,
                                                add_helper_outputs, drive_data, train_helpers,
                                                train_on_drive)
from course_lib.models import (SPEED_REGRESSORS, build_speed_regressor, predict_speeds,
                               speed_regressor_loss)
from course_lib.speed import block_split, random_split, speed_errors
from course_lib.synthetic.scenes import SCENERY_MODES, repeated_log

__all__ = ["KNOTS", "HELPER_KNOTS", "ROADS", "CLASSICAL_FLOWS", "FRAME_STEPS", "DEPTH_INPUTS",
           "LEAK_MODEL", "ONE_FRAME_MODEL", "REGRESSORS", "REGRESSOR_VARIANTS", "SHORTCUT_MODELS",
           "SHORTCUT_VARIANTS", "RUNS", "SpeedSettings", "settings", "drive_data", "train_helpers",
           "add_helper_outputs", "regressor_run_name", "train_regressor", "train_regressors",
           "learned_rows", "train_leak_run", "train_shortcut_runs", "train_all"]

KNOTS = ((0, 12), (5, 12), (12, 28), (19, 28), (24, 16), (28, 16), (34, 0), (36, 0), (40, 8))
HELPER_KNOTS = ((0, 20), (6, 20), (12, 6), (17, 6), (23, 32), (29, 32), (34, 0), (36, 0),
                (40, 24))  # the speed logs (time s, speed m/s) of the class drive and helper
ROADS = ("measured", "helper", "new")  # the drives of notebook 06 (SpeedSettings.drive)
DEPTH_INPUTS = {"none": None, "predicted": "predicted", "true": "true"}  # -> depth_key
LEAK_MODEL = "NVIDIA (raw flow)"  # trained again on the paper's random split
ONE_FRAME_MODEL = "NVIDIA (one frame)"  # frame 1 alone: a probe of the scenery shortcut
REGRESSORS = tuple(name for name in SPEED_REGRESSORS if name != ONE_FRAME_MODEL)  # table rows
REGRESSOR_VARIANTS = tuple((name, depth) for name in REGRESSORS for depth in DEPTH_INPUTS
                           if not (name.startswith("NVIDIA (HSV") and depth != "none"))
SHORTCUT_MODELS = (ONE_FRAME_MODEL, "NVIDIA (HSV picture)", "NVIDIA (raw flow)")
SHORTCUT_VARIANTS = tuple((name, scenery) for scenery in SCENERY_MODES for name in SHORTCUT_MODELS
                          if scenery == "coupled" or name == ONE_FRAME_MODEL)


@dataclass(frozen=True)
class SpeedSettings:
    """Notebook 06's drives and schedule (pixels, items, epochs; ``epochs``: the FlowNet
    regressors'; ``batch_size``: the global batch, fit shares it out under torchrun)."""

    size: tuple[int, int] = (64, 128)        # frames (H, W)
    rows: tuple[int, int] = (24, 56)         # the rows the regressors see (no sky, no hood)
    num_frames: int = 801
    knots: tuple = KNOTS
    num_blocks: int = 5                      # block split: validation blocks ...
    gap: int = 20                            # ... and items dropped on each side
    epochs: int = 16
    depth_epochs: int = 10
    flow_epochs: int = 24
    nvidia_epochs: int = 15
    css_epochs: int = 5
    batch_size: int = 32
    lr: float = 1e-3
    width: float = 0.125                     # FlowNet channel multiplier
    max_displacement: int = 4
    seed: int = 0
    scenery: str = "independent"             # DrivingSequence's scenery (SCENERY_MODES)
    helper_knots: tuple = HELPER_KNOTS       # the helper drive's speed log ...
    helper_seed: int = 1                     # ... and road (DrivingSequence's seed)
    new_road_seed: int = 2                   # the new road: the speed log `knots` on another road

    def drive(self, road: str = "measured") -> tuple[int, tuple, str]:
        """``(road seed, speed log, name in the checkpoint cache)`` of a drive of :data:`ROADS`
        (the measured drive's name includes its block split)."""
        if road not in ROADS:
            raise ValueError(f"drive_data expects road in {ROADS}, got {road!r}")
        seed, knots = {"measured": (0, self.knots), "helper": (self.helper_seed, self.helper_knots),
                       "new": (self.new_road_seed, self.knots)}[road]
        log = "-".join(f"{time:g}:{speed:g}" for time, speed in knots)
        split = f"_{self.num_blocks}_{self.gap}" if road == "measured" else ""
        return seed, knots, f"drive{seed}_{self.scenery}_{self.num_frames}_{self.size}_{log}{split}"

    def block_split(self, num_items: int):
        """The notebook's split of ``num_items``: ``(train_idx, val_idx)``, 20 % validation."""
        return block_split(num_items, 0.2, num_blocks=self.num_blocks, gap=self.gap, seed=0)

    def regressor_epochs(self, name: str) -> int:
        """The epochs of regressor ``name``."""
        if name.startswith("NVIDIA"):
            return self.nvidia_epochs
        return self.css_epochs if name == "FlowNet2-CSS" else self.epochs


def settings() -> SpeedSettings:
    """The active preset's settings (class: the defaults): the speed paper's epochs, but tiny;
    the full preset drives three times as long (the speed logs repeated), wider flow nets."""
    tiny = dict(num_frames=41, knots=((0, 8), (1, 16), (2, 10)), num_blocks=2, gap=3,
                helper_knots=((0, 14), (1, 6), (2, 18)), epochs=1, depth_epochs=1,
                flow_epochs=1, nvidia_epochs=1, css_epochs=1, width=0.0625)
    full = dict(num_frames=2401, knots=repeated_log(KNOTS, 3), num_blocks=15, width=0.5,
                helper_knots=repeated_log(HELPER_KNOTS, 3))
    return SpeedSettings(**config.choose(tiny=tiny, class_={}, full=full))


def regressor_run_name(name: str, depth_key: str | None = None, tag: str = "") -> str:
    """The checkpoint name of regressor ``name`` with ``depth_key`` and a split ``tag``."""
    slug = f"speed_{name}_{depth_key or 'nodepth'}{'_' + tag if tag else ''}"
    return "".join(ch if ch.isalnum() else "_" for ch in slug.lower())


def train_regressor(name: str, data, train_idx, val_idx, settings: SpeedSettings,
                    depth_key: str | None = None, tag: str = "", flow_net=None, **fit_options):
    """``(model, history)`` of regressor ``name`` (MSE in (m/s)^2); ``depth_key``: ``None``,
    ``"predicted"`` or ``"true"``; ``flow_net``: FlowNet2-CSS's first stage (frozen)."""
    torch.manual_seed(settings.seed)
    model = build_speed_regressor(name, depth_key is not None, float(data.speed[train_idx].mean()),
                                  settings.width, settings.max_displacement)
    if flow_net is not None:
        model.load_flow_stage(flow_net)
    return model, train_on_drive(model, regressor_run_name(name, depth_key, tag),
                                 SpeedItems(data, train_idx, depth_key),
                                 SpeedItems(data, val_idx, depth_key),
                                 functools.partial(speed_regressor_loss, name=name), settings,
                                 settings.regressor_epochs(name), run_config={"split": tag},
                                 **fit_options)


def train_regressors(data, train_idx, val_idx, settings: SpeedSettings, flow_net,
                     **fit_options) -> dict:
    """Train (or reload) :data:`REGRESSOR_VARIANTS` in order; the models by ``(name, depth)``.
    Needs :func:`train_helpers`' ``data.extra["predicted_depth"]``."""
    return {(name, depth): train_regressor(
        name, data, train_idx, val_idx, settings, DEPTH_INPUTS[depth],
        flow_net=flow_net if "CSS" in name else None, **fit_options)[0]
        for name, depth in REGRESSOR_VARIANTS}


def learned_rows(models: dict, data, val_idx) -> tuple[list[dict], dict]:
    """Rows (``course_lib.speed.SPEED_ERROR_COLUMNS``) and validation predictions, by ``(name,
    depth)``, of :func:`train_regressors`' models."""
    predictions = {(name, depth): predict_speeds(model, name, SpeedItems(
        data, val_idx, DEPTH_INPUTS[depth])) for (name, depth), model in models.items()}
    return [{"model": name, "depth": depth, **speed_errors(predicted, data.speed[val_idx])}
            for (name, depth), predicted in predictions.items()], predictions


def train_leak_run(data, settings: SpeedSettings, **fit_options):
    """``(model, (train_idx, val_idx))``: :data:`LEAK_MODEL` on the paper's random split."""
    split = random_split(len(data), 0.2, seed=0)
    model, _ = train_regressor(LEAK_MODEL, data, *split, settings, tag="random", **fit_options)
    return model, split


def train_shortcut_runs(data, settings: SpeedSettings, **fit_options) -> dict:
    """:data:`SHORTCUT_VARIANTS` on the notebook's block split (``data``: the notebook's drive;
    the coupled one is rendered here); ``{(model, scenery): (trained model, its drive)}``."""
    split, drives, runs = settings.block_split(len(data)), {settings.scenery: (settings, data)}, {}
    for name, scenery in SHORTCUT_VARIANTS:
        if scenery not in drives:
            other = dataclasses.replace(settings, scenery=scenery)
            drives[scenery] = (other, drive_data(other)[1])
        run_settings, run_data = drives[scenery]
        model, _ = train_regressor(name, run_data, *split, run_settings,
                                   tag="" if scenery == "independent" else scenery, **fit_options)
        runs[(name, scenery)] = (model, run_data)
    return runs


RUNS = ("speed_depth_unet", "speed_flownetc", "speed_pwcnet",
        *(regressor_run_name(name, DEPTH_INPUTS[depth]) for name, depth in REGRESSOR_VARIANTS),
        regressor_run_name(LEAK_MODEL, tag="random"),
        *(regressor_run_name(name, tag="" if scenery == "independent" else scenery)
          for name, scenery in SHORTCUT_VARIANTS))
"""Checkpoint names of the notebook's runs, in training order."""


def train_all(chosen: SpeedSettings | None = None, data=None, **fit_options) -> dict:
    """Train (or reload) the notebook's runs in its order; the models by :data:`RUNS` name.
    ``chosen``: default :func:`settings`; ``data``: its drive, rendered here when not given."""
    chosen = chosen or settings()
    data = data if data is not None else drive_data(chosen)[1]
    train_idx, val_idx = chosen.block_split(len(data))
    depth_net, flow_nets, _, _ = train_helpers(data, val_idx, chosen, **fit_options)
    regressors = train_regressors(data, train_idx, val_idx, chosen, flow_nets["FlowNetC"],
                                  **fit_options)
    leaky, _ = train_leak_run(data, chosen, **fit_options)
    shortcut = train_shortcut_runs(data, chosen, **fit_options)
    models = (depth_net, *flow_nets.values(), *regressors.values(), leaky,
              *(model for model, _ in shortcut.values()))
    return dict(zip(RUNS, models, strict=True))
