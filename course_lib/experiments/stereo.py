"""The stereo experiments of notebook 05: one definition of the training of its three nets, and
the tables.

Notebook 07 (scene flow) trains its DispNetC with :func:`train_stereo_net` and this module's
:func:`preset_training` (with its own pairs, epochs and width), and
``python -m course_lib.experiments 05`` runs :func:`train_all`, which trains (or reloads)
exactly the notebook's three runs (:data:`RUNS`): DispNetS, DispNetC and CostVolumeStereo.

Clean and hard scenes. The "hard" pairs are the same kind of StereoScenes seen by imperfect
cameras (:data:`HARD_CAMERA`: a gain difference between the views, sensor noise, a blurred
right view, a quarter of the surfaces nearly textureless). ``hard_fraction`` of the training
and validation pairs are hard; the test split comes twice, clean and hard, with the same
scenes, so that the two tables differ only by the cameras.

The recipe is notebook 03's, the one that trains FlowNets reliably on a CPU: inputs
normalised inside the model, He initialisation and zero predictors, Adam with a linear
learning-rate warm-up, gradient clipping, the NaN guard of :func:`course_lib.train.fit`, and a
width multiplier (``width=0.25``) for a net that trains in minutes, and a cosine decay of
the learning rate after the warm-up (:func:`learning_rate_factor`; ``decay="none"`` keeps it
constant). On top comes DispNet's loss-weight schedule
(:mod:`course_lib.losses.disparity`); CostVolumeStereo has its own two-term smooth-L1 loss
(:func:`course_lib.losses.disparity.cascade_disparity_loss`). The losses use every pixel: the synthetic disparity is
exact also where a point is hidden in the right view (as in FlyingThings3D, whose disparity is
dense), while the metrics count the ``valid`` pixels only.

Scoring (:func:`evaluate_stereo`): a classical matcher leaves holes, so its errors are reported
over its own estimates, with its density, with holes counted as bad, and *dense*, after
:func:`fill_holes` has filled the holes from the background.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, Subset

from course_lib import config
from course_lib.classical import block_matching, sgbm
from course_lib.datasets.procedural import spread_share
from course_lib.datasets.scenes3d import StereoScenes
from course_lib.losses.disparity import (CASCADE_WEIGHTS, FINAL_WEIGHTS, LOSS_WEIGHT_SCHEDULE,
                                         cascade_disparity_loss, multiscale_disparity_l1,
                                         scheduled_weights)
from course_lib.metrics.flow import epe
from course_lib.metrics.sceneflow import interpolate_background
from course_lib.metrics.stereo import bad_pixel_rate, density
from course_lib.models.costvolume import CostVolumeStereo
from course_lib.models.dispnet import DispNetC, DispNetS, StereoNet
from course_lib.train import (EarlyStopping, History, fit, per_process_batch, training_loader,
                              steps_per_epoch)

__all__ = ["MODELS", "RUNS", "FINAL_LR_FACTOR", "STEREO_KEYS", "HARD_CAMERA", "StereoMethod",
           "StereoTraining", "preset_training", "RenderedStereo", "stereo_split", "build_model",
           "learning_rate_factor", "disparity_epe", "ScheduledDisparityLoss", "CascadeLoss",
           "train_stereo_net", "train_all",
           "classical_methods", "dense_method", "fill_holes", "evaluate_stereo", "results_table",
           "evaluate_kitti_stereo", "kitti_stereo_table"]

MODELS = ("DispNetS", "DispNetC", "CostVolumeStereo")
RUNS = tuple(name.lower() for name in MODELS)  # the checkpoints notebook 05 trains, in order
# Real-camera nuisances of the hard scenes (StereoScenes options): the right view 20 % brighter,
# sensor noise of 3 % of the range, the right lens out of focus (sigma 1 px), and a quarter of
# the textures nearly flat. Measured on 20 held-out pairs (128 x 192), census block matching
# goes from 0.48 to 3.38 px dense EPE and SGBM from 0.90 to 2.19 px.
HARD_CAMERA = {"brightness_change": 0.2, "noise_std": 0.03, "blur_sigma": 1.0, "textureless": 0.25}
STEREO_KEYS = ("left", "right", "disparity", "valid")
FLYINGTHINGS_TRAIN = 21818  # FlyingThings3D's training stereo pairs (Mayer et al. 2016)
FINAL_LR_FACTOR = 0.02  # the cosine decay ends at lr / 50
StereoMethod = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


@dataclass(frozen=True)
class StereoTraining:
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


def preset_training() -> StereoTraining:
    """The training of the active preset (tiny: seconds; class: 1500 steps with a warm-up and a
    cosine decay, about 4 CPU minutes per DispNet and 10 for CostVolumeStereo, on pairs half
    clean, half hard).
    ``max_displacement = 8`` covers ``4 D = 32`` px, above the largest disparity of the
    128 x 192 StereoScenes (27 px: objects at 1.5 m, ``f = 137`` px, ``B = 0.3`` m). The full
    preset renders a FlyingThings3D-sized set (:data:`FLYINGTHINGS_TRAIN` pairs) at DispNet's
    training crop of 384 x 768, where ``f`` is four times larger (disparities up to 110 px,
    ``4 D = 128``), with the nets at their published width."""
    return StereoTraining(size=config.choose(tiny=(64, 128), class_=(128, 192), full=(384, 768)),
                          n_train=config.choose(tiny=32, class_=1200, full=FLYINGTHINGS_TRAIN),
                          n_val=config.choose(tiny=8, class_=64, full=500),
                          n_test=config.choose(tiny=8, class_=100, full=500),
                          width=config.choose(tiny=0.125, class_=0.25, full=1.0),
                          max_displacement=config.choose(tiny=4, class_=8, full=32),
                          epochs=config.choose(tiny=2, class_=10, full=30),
                          warmup=config.choose(tiny=4, class_=200, full=2000),
                          decay="cosine", hard_fraction=0.5)


class RenderedStereo(Dataset):
    """StereoScenes pairs rendered when first asked for and then kept (``left, right,
    disparity, valid`` only). A run reloaded from its checkpoint never renders its training set.
    ``keep=False`` renders a pair again at every access (a training set too large to keep)."""

    def __init__(self, dataset: Dataset, keep: bool = True):
        self.dataset, self.keep, self._samples = dataset, keep, {}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict:
        if index in self._samples:
            return self._samples[index]
        sample = self.dataset[index]
        sample = {key: sample[key] for key in STEREO_KEYS}
        if self.keep:
            self._samples[index] = sample
        return sample


@functools.lru_cache(maxsize=8)
def stereo_split(training: StereoTraining, split: str) -> RenderedStereo:
    """``"train"``, ``"val"``, ``"test"`` or ``"test_hard"``: StereoScenes sets with disjoint
    scenes (different seeds), except that ``"test_hard"`` is the test scenes seen with
    :data:`HARD_CAMERA`.

    In ``"train"`` and ``"val"`` the pairs of ``spread_share(count, training.hard_fraction)``
    are hard (every second pair for a half). Kept in
    memory, so that all nets of a notebook train on one rendering of the same pairs."""
    splits = ("train", "val", "test", "test_hard")
    if split not in splits:
        raise ValueError(f"split must be one of {splits}, got {split!r}")
    index = min(splits.index(split), 2)
    count = (training.n_train, training.n_val, training.n_test)[index]
    scenes = functools.partial(StereoScenes, count, size=training.size, seed=training.seeds[index])
    if split == "test_hard":
        return RenderedStereo(scenes(**HARD_CAMERA))
    keep = split != "train" or config.keeps_rendered_data()
    if split == "test" or training.hard_fraction == 0:
        return RenderedStereo(scenes(), keep)
    hard = spread_share(count, training.hard_fraction)
    clean = sorted(set(range(count)) - set(hard))
    return RenderedStereo(ConcatDataset([Subset(scenes(), clean), Subset(scenes(**HARD_CAMERA), hard)]),
                          keep)


def build_model(name: str, training: StereoTraining) -> StereoNet | CostVolumeStereo:
    """``"DispNetS"`` or ``"DispNetC"`` at the training's width (and correlation range), or
    ``"CostVolumeStereo"`` with the same range, ``4 D`` pixels."""
    if name == "DispNetS":
        return DispNetS(width=training.width)
    if name == "DispNetC":
        return DispNetC(width=training.width, max_displacement=training.max_displacement)
    if name == "CostVolumeStereo":
        return CostVolumeStereo(max_disparity=4 * training.max_displacement)
    raise ValueError(f"unknown stereo model {name!r}; expected one of {MODELS}")


def learning_rate_factor(step: int, training: StereoTraining, total_steps: int) -> float:
    """The learning rate of optimizer step ``step`` as a fraction of ``training.lr``.

    A linear warm-up over ``training.warmup`` steps, then constant (``decay="none"``) or a cosine
    from 1 down to ``1/50`` at ``total_steps`` (``decay="cosine"``):
    :math:`f = f_{min} + (1 - f_{min}) \\tfrac{1}{2}(1 + \\cos \\pi t)`, ``t`` the fraction of
    the post-warm-up steps done.
    """
    if step < training.warmup or training.decay == "none":
        return min(1.0, (step + 1) / training.warmup)
    if training.decay != "cosine":
        raise ValueError(f"decay must be 'none' or 'cosine', got {training.decay!r}")
    done = min(1.0, (step - training.warmup) / max(1, total_steps - training.warmup))
    return FINAL_LR_FACTOR + (1 - FINAL_LR_FACTOR) * 0.5 * (1 + math.cos(math.pi * done))


def disparity_epe(model: StereoNet, batch: dict) -> torch.Tensor:
    """Validation metric: EPE (px) of the full-resolution disparity over the valid pixels."""
    return epe(model(batch["left"], batch["right"]), batch["disparity"], batch["valid"],
               kind="disparity")


class ScheduledDisparityLoss:
    """DispNet's multi-scale L1 loss with the weights of :data:`LOSS_WEIGHT_SCHEDULE` at the
    current optimizer step (:data:`FINAL_WEIGHTS` in validation).

    The step is the scheduler's count (``last_epoch``), which a resumed run restores. The cache
    key sees only :meth:`describe` (the code, the schedule and the number of steps), not the
    scheduler and optimizer objects behind it.
    """

    def __init__(self, scheduler: torch.optim.lr_scheduler.LRScheduler, total_steps: int):
        self.scheduler, self.total_steps = scheduler, total_steps

    def __call__(self, model: StereoNet, batch: dict) -> torch.Tensor:
        weights = (scheduled_weights(min(1.0, self.scheduler.last_epoch / self.total_steps))
                   if model.training else FINAL_WEIGHTS)
        predictions = model.multiscale(batch["left"], batch["right"])
        return multiscale_disparity_l1(predictions, batch["disparity"], None, weights)

    def describe(self) -> dict:
        return {"call": type(self).__call__, "total_steps": self.total_steps,
                "schedule": LOSS_WEIGHT_SCHEDULE}


class CascadeLoss:
    """CostVolumeStereo's loss: :func:`~course_lib.losses.disparity.cascade_disparity_loss` of
    its ``[refined, coarse]`` disparities (the same in training and in validation)."""

    def __call__(self, model: CostVolumeStereo, batch: dict) -> torch.Tensor:
        return cascade_disparity_loss(model.multiscale(batch["left"], batch["right"]),
                                      batch["disparity"], model.max_disparity)

    def describe(self) -> dict:
        return {"call": type(self).__call__, "weights": CASCADE_WEIGHTS}


def train_stereo_net(name: str, training: StereoTraining | None = None, *, progress: bool = True,
                     processes: int = 1, **fit_options) -> tuple[StereoNet | CostVolumeStereo, History]:
    """Train (or, in the class preset, reload) one of :data:`MODELS` on StereoScenes.

    The DispNets learn with their multi-scale L1 loss and its weight schedule
    (:class:`ScheduledDisparityLoss`), CostVolumeStereo with :class:`CascadeLoss`; everything
    else (pairs, steps, optimizer, warm-up) is the same. The checkpoint is named after the
    model in lower case (``"dispnetc"``); the best epoch is chosen by the validation EPE, since
    the DispNets' training loss changes with the weight schedule.
    ``processes``: under torchrun each process loads ``batch_size / processes`` pairs per step
    (the cache key records the global batch, so it is the same run). ``fit_options`` (e.g.
    ``use_cache``) go to :func:`course_lib.train.fit`. Returns the model in eval mode and its
    history.
    """
    training = training or preset_training()
    batch = per_process_batch(training.batch_size, processes)  # checked before rendering
    train_set, val_set = stereo_split(training, "train"), stereo_split(training, "val")
    train_loader = training_loader(train_set, batch)
    val_loader = DataLoader(val_set, batch_size=training.batch_size)
    config.seed_everything(training.seed)
    model = build_model(name, training)
    optimizer = torch.optim.Adam(model.parameters(), lr=training.lr)
    total_steps = training.epochs * steps_per_epoch(training.n_train, training.batch_size)
    ramp = torch.optim.lr_scheduler.LambdaLR(optimizer, functools.partial(
        learning_rate_factor, training=training, total_steps=total_steps))

    loss = CascadeLoss() if name == "CostVolumeStereo" else ScheduledDisparityLoss(ramp, total_steps)
    history = fit(model, train_loader, val_loader, loss, optimizer, training.epochs,
                  metrics={"epe": disparity_epe}, scheduler=ramp,
                  clip_grad_norm=training.clip_grad_norm,
                  early_stopping=EarlyStopping(patience=training.epochs + 1, monitor="val_epe"),
                  checkpoint=name.lower(), progress=progress,
                  run_config={**asdict(training), "schedule": LOSS_WEIGHT_SCHEDULE},
                  **fit_options)
    return model.eval(), history


def train_all(training: StereoTraining | None = None, processes: int = 1,
              **fit_options) -> dict[str, StereoNet | CostVolumeStereo]:
    """Train (or reload) the notebook's three runs (:data:`RUNS`) in its order; the trained
    models by name (``"DispNetS"``, ``"DispNetC"``, ``"CostVolumeStereo"``)."""
    return {name: train_stereo_net(name, training, processes=processes, **fit_options)[0]
            for name in MODELS}


def classical_methods(max_disparity: int) -> dict[str, StereoMethod]:
    """The classical rows of the notebook's table, each searching ``0 ... max_disparity`` px:
    block matching with the SAD, NCC and census costs (9 x 9 windows, left-right check) and
    OpenCV's SGBM."""
    return {"BM SAD": functools.partial(block_matching, max_disparity=max_disparity),
            "BM NCC": functools.partial(block_matching, max_disparity=max_disparity, cost="ncc"),
            "BM census": functools.partial(block_matching, max_disparity=max_disparity,
                                           cost="census"),
            "SGBM": functools.partial(sgbm, max_disparity=max_disparity)}


def dense_method(model: StereoNet | CostVolumeStereo) -> StereoMethod:
    """A trained net as a stereo method ``(left, right) -> (disparity (H, W), valid (H, W))``
    (dense: every pixel has an estimate)."""
    model.eval()

    def estimate(left, right):
        with torch.no_grad():
            disparity = model(left[None], right[None])[0, 0]
        return disparity, torch.ones_like(disparity, dtype=torch.bool)

    return estimate


def fill_holes(disparity: torch.Tensor, has_estimate: torch.Tensor) -> torch.Tensor:
    """A sparse disparity made dense by the classic *background* fill, ``(H, W) -> (H, W)``.

    Every pixel without an estimate takes the nearest estimate to its left or to its right on
    the same row, whichever is smaller (farther away): the holes of the left-right check are
    occlusions, and an occluded pixel belongs to the background surface beside the occluder.
    Rows with no estimate at all (where the window leaves the image at the top and bottom)
    then take the same rule along their column. A map with no estimate anywhere becomes 0.
    """
    if disparity.shape != has_estimate.shape or disparity.dim() != 2:
        raise ValueError("fill_holes expects disparity and has_estimate of the same shape (H, W), "
                         f"got {tuple(disparity.shape)} and {tuple(has_estimate.shape)}")
    filled = _fill_rows(disparity.double().numpy(), has_estimate.numpy())
    filled = _fill_rows(filled.T, np.isfinite(filled.T)).T
    return torch.from_numpy(np.where(np.isfinite(filled), filled, 0.0)).to(disparity.dtype)


def _fill_rows(disparity: np.ndarray, has_estimate: np.ndarray) -> np.ndarray:
    """Row pass of :func:`fill_holes`; ``inf`` where a row has no estimate."""
    columns = np.arange(disparity.shape[1])
    nearest_left = np.maximum.accumulate(np.where(has_estimate, columns, -1), axis=1)
    nearest_right = np.minimum.accumulate(
        np.where(has_estimate, columns, columns.size)[:, ::-1], axis=1)[:, ::-1]
    padded = np.concatenate([np.full((len(disparity), 1), np.inf),
                             np.where(has_estimate, disparity, np.inf),
                             np.full((len(disparity), 1), np.inf)], axis=1)
    from_left = np.take_along_axis(padded, nearest_left + 1, axis=1)
    from_right = np.take_along_axis(padded, nearest_right + 1, axis=1)
    return np.minimum(from_left, from_right)


def evaluate_stereo(method: StereoMethod, samples, threshold: float = 2.0) -> dict[str, float]:
    """Run ``method`` on every sample and score it (pooled over all valid pixels of all pairs).

    Returns ``epe`` and ``bad`` (fraction with error > ``threshold`` px) over the pixels the
    method estimates, ``density``, ``bad_holes`` (bad with holes counted as bad),
    ``epe_dense`` and ``bad_dense`` (over every valid pixel, after :func:`fill_holes` has filled
    the holes from the background: the same numbers as ``epe`` and ``bad`` for a dense method)
    and ``seconds`` per pair.
    """
    start = time.perf_counter()
    outputs = [method(sample["left"], sample["right"]) for sample in samples]
    seconds = (time.perf_counter() - start) / len(outputs)
    stack = lambda key: torch.stack([sample[key] for sample in samples])
    target, valid = stack("disparity"), stack("valid")
    pred = torch.stack([disparity.cpu() for disparity, _ in outputs])
    pred_valid = torch.stack([estimated.cpu() for _, estimated in outputs])
    filled = torch.stack([fill_holes(disparity, estimated) for disparity, estimated
                          in zip(pred, pred_valid)])
    return {"epe": epe(pred, target, valid & pred_valid, kind="disparity").item(),
            "bad": bad_pixel_rate(pred, target, valid & pred_valid, threshold).item(),
            "density": density(pred_valid, valid).item(),
            "bad_holes": bad_pixel_rate(pred, target, valid, threshold, pred_valid).item(),
            "epe_dense": epe(filled, target, valid, kind="disparity").item(),
            "bad_dense": bad_pixel_rate(filled, target, valid, threshold).item(),
            "seconds": seconds}


def results_table(results: dict[str, dict[str, float]], title: str) -> str:
    """The rows of :func:`evaluate_stereo` as a text table, one method per row."""
    lines = [title, f"{'method':<18}{'EPE':>7}{'bad-2':>8}{'density':>9}{'bad-2 holes':>13}"
                    f"{'EPE dense':>11}{'bad-2 dense':>13}{'s/pair':>9}"]
    for name, row in results.items():
        lines.append(f"{name:<18}{row['epe']:>7.2f}{row['bad']:>8.3f}{row['density']:>9.3f}"
                     f"{row['bad_holes']:>13.3f}{row['epe_dense']:>11.2f}{row['bad_dense']:>13.3f}"
                     f"{row['seconds']:>9.3f}")
    return "\n".join(lines)


def evaluate_kitti_stereo(method: StereoMethod, samples) -> dict[str, float]:
    """KITTI 2015's D1 of ``method`` by its devkit's rule, pooled over every pixel with ground
    truth of all ``samples`` (which may differ in size).

    The holes of a sparse method are first filled as the devkit does
    (:func:`course_lib.metrics.sceneflow.interpolate_background`); then a pixel is an outlier
    when :math:`|\\hat d - d| > 3` px and :math:`> 0.05\\, d`. Returns ``d1`` (a fraction),
    ``epe`` (px, after filling), ``density`` (the share of the ground-truth pixels the method
    estimated itself) and ``seconds`` per pair.
    """
    outliers = errors = estimated = pixels = seconds = 0.0
    for sample in samples:
        start = time.perf_counter()
        disparity, has_estimate = method(sample["left"], sample["right"])
        seconds += time.perf_counter() - start
        filled = interpolate_background(disparity.cpu().float()[None, None],
                                        has_estimate.cpu()[None])[0, 0]
        truth, valid = sample["disparity"], sample["valid"]
        error = (filled - truth).abs()
        outliers += float(((error > 3.0) & (error > 0.05 * truth) & valid).sum())
        errors += float((error * valid).sum())
        estimated += float((has_estimate.cpu() & valid).sum())
        pixels += float(valid.sum())
    if pixels == 0:
        raise ValueError("no sample has a pixel with ground truth")
    return {"d1": outliers / pixels, "epe": errors / pixels, "density": estimated / pixels,
            "seconds": seconds / len(samples)}


def kitti_stereo_table(results: dict[str, dict[str, float]], title: str) -> str:
    """The rows of :func:`evaluate_kitti_stereo` as a text table, one method per row."""
    lines = [title, f"{'method':<26}{'D1-all %':>9}{'EPE':>7}{'density':>9}{'s/pair':>9}"]
    for name, row in results.items():
        lines.append(f"{name:<26}{100 * row['d1']:>9.2f}{row['epe']:>7.2f}{row['density']:>9.3f}"
                     f"{row['seconds']:>9.3f}")
    return "\n".join(lines)
