"""The stereo experiments of notebook 05: one definition of the training of its four runs.

Notebook 07 (scene flow) trains its disparity net with :func:`train_stereo_net` and a
:class:`StereoSettings` of its own, and ``python -m course_lib.experiments 05`` runs
:func:`train_all`, which trains (or reloads) exactly the notebook's four runs (:data:`RUNS`):
DispNetS, DispNetC and CostVolumeStereo with the ground truth, and CostVolumeStereo from the
pairs alone (:func:`train_self_supervised`).

Clean and hard scenes. The "hard" pairs are the same kind of StereoScenes seen by imperfect
cameras (:data:`HARD_CAMERA`: a gain difference between the views, sensor noise, a blurred
right view, a quarter of the surfaces nearly textureless). ``hard_fraction`` of the training
and validation pairs are hard; the test split comes twice, clean and hard, with the same
scenes, so that the two tables differ only by the cameras.

The recipe is notebook 03's, the one that trains FlowNets reliably on a CPU: inputs
normalised inside the model, He initialisation and zero predictors, Adam with a linear
learning-rate warm-up, gradient clipping, the NaN guard of :func:`course_lib.train.fit`, a
width multiplier (``width=0.25``) for a net that trains in minutes, and a cosine decay of
the learning rate after the warm-up (:func:`learning_rate_schedule`; ``decay="none"`` keeps it
constant). On top comes DispNet's loss-weight schedule
(:class:`course_lib.losses.ScheduledDisparityLoss`); CostVolumeStereo has its own two-term
smooth-L1 loss (:class:`course_lib.losses.CascadeLoss`). The losses use every pixel: the
synthetic disparity is exact also where a point is hidden in the right view (as in
FlyingThings3D, whose disparity is dense), while the metrics count the ``valid`` pixels only.

The notebook scores the nets with :func:`course_lib.metrics.evaluate_stereo` (through
:func:`course_lib.metrics.dense_method`) against the classical rows of
:func:`course_lib.classical.classical_stereo_methods`.
"""
from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import torch
from torch.utils.data import ConcatDataset, DataLoader, Subset

from course_lib import config
from course_lib.datasets import KeptSamples, StereoScenes
from course_lib.datasets.procedural import spread_share
from course_lib.losses import (LOSS_WEIGHT_SCHEDULE, CascadeLoss, ScheduledDisparityLoss,
                               SelfSupervisedStereoLoss)
from course_lib.metrics import epe
from course_lib.models import build
from course_lib.train import (EarlyStopping, History, fit, steps_per_epoch, training_loader,
                              warmup_cosine)

__all__ = ["MODELS", "RUNS", "FINAL_LR_FACTOR", "PAIR_KEYS", "HARD_CAMERA", "FLYINGTHINGS_TRAIN",
           "SPLITS", "StereoSettings", "settings", "split_scenes", "stereo_split", "model_settings",
           "learning_rate_schedule", "disparity_epe", "train_stereo_net", "SELF_SUPERVISED_RUN",
           "train_self_supervised", "train_all"]

MODELS = ("DispNetS", "DispNetC", "CostVolumeStereo")
SELF_SUPERVISED_RUN = "costvolumestereo_self_supervised"
RUNS = (*(name.lower() for name in MODELS), SELF_SUPERVISED_RUN)  # notebook 05's checkpoints
# Real-camera nuisances of the hard scenes (StereoScenes options): the right view 20 % brighter,
# sensor noise of 3 % of the range, the right lens out of focus (sigma 1 px), and a quarter of
# the textures nearly flat. Measured on 20 held-out pairs (128 x 192), census block matching
# goes from 0.48 to 3.38 px dense EPE and SGBM from 0.90 to 2.19 px.
HARD_CAMERA = {"brightness_change": 0.2, "noise_std": 0.03, "blur_sigma": 1.0, "textureless": 0.25}
PAIR_KEYS = ("left", "right", "disparity", "valid")  # what each rendered pair keeps
FLYINGTHINGS_TRAIN = 21818  # FlyingThings3D's training stereo pairs (Mayer et al. 2016)
FINAL_LR_FACTOR = 0.02  # the cosine decay ends at lr / 50
SPLITS = ("train", "val", "test", "test_hard")


@dataclass(frozen=True)
class StereoSettings:
    """Everything that defines a DispNet run (and keys its checkpoint).

    ``size = (H, W)`` of the StereoScenes pairs (multiples of 64), ``width`` the channel
    multiplier of the DispNets, ``max_displacement`` DispNetC's correlation ``D`` in
    1/4-resolution pixels (it covers disparities up to ``4 D`` input pixels, and so does
    CostVolumeStereo's volume), ``warmup`` in optimizer steps, ``hard_fraction`` the share of
    training and validation pairs rendered with :data:`HARD_CAMERA`, ``seed`` the seed of the
    initial weights and the batch order.
    """

    size: tuple[int, int]
    n_train: int
    n_val: int
    n_test: int
    width: float
    max_displacement: int
    epochs: int
    batch_size: int = 8
    lr: float = 1e-3
    warmup: int = 200
    clip_grad_norm: float = 10.0
    decay: str = "none"  # after the warm-up: "none" (constant) or "cosine" (to lr / 50 at the end)
    seeds: tuple[int, int, int] = (1, 2, 3)  # train, validation, test
    hard_fraction: float = 0.0
    seed: int = 0  # initial weights and batch order (``seeds`` pick the scenes)
    self_supervised_epochs: int = 0  # of CostVolumeStereo trained from the pairs alone


def settings() -> StereoSettings:
    """The training of the active preset (tiny: seconds; class: 1500 steps with a warm-up and a
    cosine decay, about 4 CPU minutes per DispNet and 10 for CostVolumeStereo, on pairs half
    clean, half hard).
    ``max_displacement = 8`` covers ``4 D = 32`` px, above the largest disparity of the
    128 x 192 StereoScenes (27 px: objects at 1.5 m, ``f = 137`` px, ``B = 0.3`` m). The full
    preset renders a FlyingThings3D-sized set (:data:`FLYINGTHINGS_TRAIN` pairs) at DispNet's
    training crop of 384 x 768, where ``f`` is four times larger (disparities up to 110 px,
    ``4 D = 128``), with the nets at their published width."""
    return StereoSettings(size=config.choose(tiny=(64, 128), class_=(128, 192), full=(384, 768)),
                          n_train=config.choose(tiny=32, class_=1200, full=FLYINGTHINGS_TRAIN),
                          n_val=config.choose(tiny=8, class_=64, full=500),
                          n_test=config.choose(tiny=8, class_=100, full=500),
                          width=config.choose(tiny=0.125, class_=0.25, full=1.0),
                          max_displacement=config.choose(tiny=4, class_=8, full=32),
                          epochs=config.choose(tiny=2, class_=10, full=30),
                          warmup=config.choose(tiny=4, class_=200, full=2000),
                          decay="cosine", hard_fraction=0.5,
                          self_supervised_epochs=config.choose(tiny=1, class_=3, full=30))


def split_scenes(training, split: str) -> tuple[int, int]:
    """``(count, seed)`` of the scenes of ``split`` (one of :data:`SPLITS`) of a training with
    ``n_train, n_val, n_test`` and ``seeds``; ``"test_hard"`` has the test scenes."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    index = min(SPLITS.index(split), 2)
    return (training.n_train, training.n_val, training.n_test)[index], training.seeds[index]


@functools.lru_cache(maxsize=8)
def stereo_split(training: StereoSettings, split: str) -> KeptSamples:
    """``"train"``, ``"val"``, ``"test"`` or ``"test_hard"``: StereoScenes sets with disjoint
    scenes (different seeds), except that ``"test_hard"`` is the test scenes seen with
    :data:`HARD_CAMERA`.

    In ``"train"`` and ``"val"`` the pairs of ``spread_share(count, training.hard_fraction)``
    are hard (every second pair for a half). Each pair is rendered once, when first used, and
    kept (:class:`course_lib.datasets.KeptSamples`; the full preset's training set is rendered
    at every use), so that all nets of a notebook train on one rendering of the same pairs."""
    count, seed = split_scenes(training, split)
    scenes = functools.partial(StereoScenes, count, size=training.size, seed=seed)
    if split == "test_hard":
        return KeptSamples(scenes(**HARD_CAMERA), PAIR_KEYS)
    keep = split != "train" or config.keeps_rendered_data()
    if split == "test" or training.hard_fraction == 0:
        return KeptSamples(scenes(), PAIR_KEYS, keep=keep)
    hard = spread_share(count, training.hard_fraction)
    clean = sorted(set(range(count)) - set(hard))
    mixed = ConcatDataset([Subset(scenes(), clean), Subset(scenes(**HARD_CAMERA), hard)])
    return KeptSamples(mixed, PAIR_KEYS, keep=keep)


def model_settings(training: StereoSettings) -> dict[str, dict]:
    """The constructor settings of each of :data:`MODELS` for :func:`course_lib.models.build`:
    the DispNets at the training's width (DispNetC correlating over ``max_displacement``), and
    CostVolumeStereo with the same range, ``4 D`` pixels."""
    return {"DispNetS": dict(width=training.width),
            "DispNetC": dict(width=training.width, max_displacement=training.max_displacement),
            "CostVolumeStereo": dict(max_disparity=4 * training.max_displacement)}


def learning_rate_schedule(training: StereoSettings, total_steps: int) -> functools.partial:
    """The learning rate of every optimizer step as a fraction of ``training.lr``, for
    ``LambdaLR``: :func:`course_lib.train.warmup_cosine` with a linear warm-up over
    ``training.warmup`` steps, then constant (``decay="none"``: ``final=1``) or a cosine from 1
    down to :data:`FINAL_LR_FACTOR` (``1/50``) at ``total_steps`` (``decay="cosine"``).
    """
    finals = {"none": 1.0, "cosine": FINAL_LR_FACTOR}
    if training.decay not in finals:
        raise ValueError(f"decay must be 'none' or 'cosine', got {training.decay!r}")
    return functools.partial(warmup_cosine, warmup=training.warmup, total=total_steps,
                             final=finals[training.decay])


def disparity_epe(model: torch.nn.Module, batch: dict) -> torch.Tensor:
    """Validation metric: EPE (px) of the full-resolution disparity over the valid pixels."""
    return epe(model(batch["left"], batch["right"]), batch["disparity"], batch["valid"],
               kind="disparity")


def train_stereo_net(name: str, training: StereoSettings | None = None, *, progress: bool = True,
                     **fit_options) -> tuple[torch.nn.Module, History]:
    """Train (or, in the class preset, reload) one of :data:`MODELS` on StereoScenes.

    The DispNets learn with their multi-scale L1 loss and its weight schedule
    (:class:`~course_lib.losses.ScheduledDisparityLoss`), CostVolumeStereo with
    :class:`~course_lib.losses.CascadeLoss`; everything else (pairs, steps, optimizer, warm-up)
    is the same. The checkpoint is named after the model in lower case (``"dispnetc"``); the
    best epoch is chosen by the validation EPE, since the DispNets' training loss changes with
    the weight schedule. ``fit_options`` (e.g. ``use_cache``) go to
    :func:`course_lib.train.fit`. Returns the model in eval mode and its history.
    """
    if name not in MODELS:
        raise ValueError(f"unknown stereo model {name!r}; expected one of {MODELS}")
    training = training or settings()
    return _fit_stereo(name, training, training.epochs, lambda ramp, total_steps: (
        CascadeLoss() if name == "CostVolumeStereo" else ScheduledDisparityLoss(ramp, total_steps)),
        monitor="val_epe", checkpoint=name.lower(),
        run_config={**asdict(training), "schedule": LOSS_WEIGHT_SCHEDULE}, progress=progress,
        **fit_options)


def train_self_supervised(training: StereoSettings | None = None, *, progress: bool = True,
                          **fit_options) -> tuple[torch.nn.Module, History]:
    """CostVolumeStereo trained from the rectified pairs alone (MonoDepth's losses,
    :class:`~course_lib.losses.SelfSupervisedStereoLoss`), on the pairs of
    :func:`train_stereo_net`, for ``training.self_supervised_epochs`` with the same recipe.

    No label is used to train or to choose the weights: the best epoch is the one with the
    lowest validation loss (the same self-supervised loss); the validation EPE is recorded
    to be read, not to choose. The checkpoint is :data:`SELF_SUPERVISED_RUN`.
    """
    training = training or settings()
    return _fit_stereo("CostVolumeStereo", training, training.self_supervised_epochs,
                       lambda ramp, total_steps: SelfSupervisedStereoLoss(), monitor="val_loss",
                       checkpoint=SELF_SUPERVISED_RUN, run_config=asdict(training),
                       progress=progress, **fit_options)


def _fit_stereo(name: str, training: StereoSettings, epochs: int, make_loss, *, monitor: str,
                checkpoint: str, run_config: dict, progress: bool,
                **fit_options) -> tuple[torch.nn.Module, History]:
    """The recipe both trainings share: model ``name`` on the pairs of ``training``, Adam with
    the warm-up schedule over ``epochs``, clipping, the validation EPE recorded, the best epoch
    by ``monitor``; ``make_loss(ramp, total_steps)`` builds the loss. Returns the model in eval
    mode and its history."""
    train_loader = training_loader(stereo_split(training, "train"), training.batch_size)
    val_loader = DataLoader(stereo_split(training, "val"), batch_size=training.batch_size)
    config.seed_everything(training.seed)
    model = build(name, **model_settings(training)[name])
    optimizer = torch.optim.Adam(model.parameters(), lr=training.lr)
    total_steps = epochs * steps_per_epoch(training.n_train, training.batch_size)
    ramp = torch.optim.lr_scheduler.LambdaLR(optimizer,
                                             learning_rate_schedule(training, total_steps))
    history = fit(model, train_loader, val_loader, make_loss(ramp, total_steps), optimizer, epochs,
                  metrics={"epe": disparity_epe}, scheduler=ramp,
                  clip_grad_norm=training.clip_grad_norm,
                  early_stopping=EarlyStopping(patience=epochs + 1, monitor=monitor),
                  checkpoint=checkpoint, progress=progress, run_config=run_config, **fit_options)
    return model.eval(), history


def train_all(training: StereoSettings | None = None,
              **fit_options) -> dict[str, torch.nn.Module]:
    """Train (or reload) the notebook's four runs (:data:`RUNS`) in its order; the trained
    models by name (``"DispNetS"``, ``"DispNetC"``, ``"CostVolumeStereo"`` and
    ``"CostVolumeStereo (self-supervised)"``)."""
    models = {name: train_stereo_net(name, training, **fit_options)[0] for name in MODELS}
    models["CostVolumeStereo (self-supervised)"] = train_self_supervised(training,
                                                                         **fit_options)[0]
    return models
