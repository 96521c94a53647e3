"""The scene-flow experiments of notebook 07: SceneFlowNet trained stage by stage, on clean and on
hard scenes (:data:`HARD_CAMERAS`), each stage with its own checkpoint (:data:`RUNS`): the
disparity network by notebook 05's :func:`~course_lib.experiments.stereo.train_stereo_net`, the
flow network on random, half of the time mirrored crops (:func:`flow_loss`), then the refinement
on the frozen networks' maps. :func:`first_generation` (FlowNetS and DispNetC, no refinement)
shows what the second generation's cost volumes buy. The evaluation:
:mod:`course_lib.metrics.sceneflow_evaluation`."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import asdict, dataclass

import torch
from torch.utils.data import DataLoader

from course_lib import config
from course_lib.datasets import KeptSamples, RefinementCrops, SceneFlowScenes
from course_lib.datasets.procedural import HardShare
from course_lib.experiments.stereo import (FLYINGTHINGS_TRAIN, HARD_CAMERA, StereoSettings,
                                           split_scenes, train_stereo_net)
from course_lib.fingerprint import weights_digest
from course_lib.losses import multiscale_epe, refinement_loss
from course_lib.metrics import epe
from course_lib.models import SceneFlowNet, base_maps, build
from course_lib.train import (EarlyStopping, History, fit, steps_per_epoch, training_loader,
                              warmup_cosine)
from course_lib.transforms import random_batch_crop, random_batch_flip

__all__ = ["RUNS", "FLOW_ARCHITECTURES", "HARD_CAMERAS", "SCENE_FLOW_KEYS", "SceneFlowSettings",
           "settings", "first_generation", "sceneflow_split", "disparity_training",
           "flow_net_settings", "flow_loss", "flow_epe", "train_flow_net", "train_refinement",
           "train_base_nets", "train_sceneflownet", "train_all"]

RUNS = ("costvolumestereo", "sceneflow_pwcnet", "sceneflow_refinement", "dispnetc",
        "sceneflow_flownets")  # the second generation's three stages, then the first's two
FLOW_ARCHITECTURES = ("PWCNet", "FlowNetS", "FlowNetC")
# The hard split's cameras: notebook 05's nuisances, with the gain change of 0.2 on both frames
# at t + 1 (SceneFlowScenes' brightness_change) where StereoScenes puts it on the right view.
HARD_CAMERAS = dict(HARD_CAMERA)
SCENE_FLOW_KEYS = ("left1", "right1", "left2", "right2", "flow", "disp1", "disp2", "valid",
                   "valid_flow", "valid_disp1", "valid_disp2", "obj_map")


@dataclass(frozen=True)
class SceneFlowSettings:
    """Everything that defines the SceneFlowNet runs (and keys their checkpoints): the scenes
    (``seeds`` pick them, ``hard_fraction`` seen through :data:`HARD_CAMERAS`); the flow stage
    (:data:`FLOW_ARCHITECTURES`, FlowNetC's ``max_displacement`` at 1/8 resolution reaches
    ``8 D`` px) on ``train_crop`` crops (multiples of 64); the refinement on ``crop`` crops; the
    disparity stage on StereoScenes pairs of the ``train_crop`` size (``disparity_displacement``
    at 1/4 resolution reaches ``4 D`` px); ``seed``: the initial weights and the batch order."""

    n_train: int
    n_val: int
    n_test: int
    size: tuple[int, int]
    flow_architecture: str
    flow_width: float
    max_displacement: int
    flow_epochs: int
    train_crop: tuple[int, int]
    refine_channels: int
    refine_epochs: int
    crop: tuple[int, int]
    disparity_pairs: int
    disparity_epochs: int
    disparity_width: float
    disparity_displacement: int
    seeds: tuple[int, int, int] = (21, 22, 23)  # train, validation, test
    batch_size: int = 8
    lr: float = 1e-3
    warmup: int = 200
    clip_grad_norm: float = 10.0
    disparity_architecture: str = "CostVolumeStereo"
    hard_fraction: float = 0.5
    seed: int = 0


def settings() -> SceneFlowSettings:
    """The training of the active preset (tiny: seconds; class: about 12 minutes on one thread,
    most of it the 3,000 steps of PWCNet; full: KITTI's aspect at 192 x 640, 2,000 scenes, a
    FlyingThings3D-sized set of stereo pairs for the disparity stage, 160 px of disparity)."""
    choose = config.choose
    return SceneFlowSettings(size=choose(tiny=(64, 64), class_=(96, 128), full=(192, 640)),
                             train_crop=choose(tiny=(64, 64), class_=(64, 128), full=(128, 640)),
                             n_train=choose(tiny=16, class_=1000, full=2000),
                             n_val=choose(tiny=4, class_=48, full=100),
                             n_test=choose(tiny=4, class_=100, full=200),
                             flow_architecture="PWCNet",
                             flow_width=choose(tiny=0.125, class_=0.25, full=1.0),
                             max_displacement=choose(tiny=2, class_=4, full=10),
                             flow_epochs=choose(tiny=2, class_=24, full=60),
                             refine_channels=choose(tiny=4, class_=16, full=32),
                             refine_epochs=choose(tiny=2, class_=8, full=20),
                             crop=choose(tiny=(32, 64), class_=(64, 96), full=(128, 256)),
                             disparity_pairs=choose(tiny=16, class_=1600, full=FLYINGTHINGS_TRAIN),
                             disparity_epochs=choose(tiny=2, class_=6, full=20),
                             disparity_width=choose(tiny=0.125, class_=0.25, full=1.0),
                             disparity_displacement=choose(tiny=4, class_=8, full=40),
                             warmup=choose(tiny=4, class_=100, full=2000))


def first_generation(training: SceneFlowSettings) -> SceneFlowSettings:
    """The same training with the first-generation networks: FlowNetS and DispNetC."""
    return dataclasses.replace(training, flow_architecture="FlowNetS",
                               disparity_architecture="DispNetC")


@functools.lru_cache(maxsize=8)
def sceneflow_split(training: SceneFlowSettings, split: str) -> KeptSamples:
    """SceneFlowScenes of :func:`~course_lib.experiments.stereo.split_scenes`, seen through
    :data:`HARD_CAMERAS` in ``"test_hard"`` and, for ``hard_fraction`` of them (``HardShare``),
    in ``"train"`` and ``"val"``; each keeps :data:`SCENE_FLOW_KEYS` and ``camera``."""
    count, seed = split_scenes(training, split)
    scenes = functools.partial(SceneFlowScenes, count, size=training.size, seed=seed)
    keys = SCENE_FLOW_KEYS + ("camera",)
    if split == "test":
        return KeptSamples(scenes(), keys)
    share = 1.0 if split == "test_hard" else training.hard_fraction
    keep = split != "train" or config.keeps_rendered_data()
    return KeptSamples(HardShare(scenes(), scenes(**HARD_CAMERAS), share), keys, keep=keep)


def disparity_training(training: SceneFlowSettings) -> StereoSettings:
    """The disparity stage in notebook 05's terms, on pairs of the ``train_crop`` size (the same
    width, so the same focal length and disparities), written out field by field (a change of
    notebook 05's preset does not silently change this run)."""
    return StereoSettings(size=training.train_crop, n_train=training.disparity_pairs,
                          n_val=training.n_val, n_test=training.n_test,
                          width=training.disparity_width,
                          max_displacement=training.disparity_displacement,
                          epochs=training.disparity_epochs, batch_size=training.batch_size,
                          lr=training.lr, warmup=training.warmup,
                          clip_grad_norm=training.clip_grad_norm, decay="cosine",
                          hard_fraction=training.hard_fraction, seed=training.seed)


def _schedule(optimizer, warmup: int, total_steps: int):
    """``LambdaLR`` of :func:`course_lib.train.warmup_cosine`: a linear warm-up, a cosine to 0."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, functools.partial(
        warmup_cosine, warmup=warmup, total=total_steps, final=0.0))


def flow_net_settings(training: SceneFlowSettings) -> dict[str, dict]:
    """The settings of each of :data:`FLOW_ARCHITECTURES` for :func:`course_lib.models.build`
    (PWCNet: its own sizes; FlowNetC: stride-1 correlation over ``max_displacement``)."""
    return {"PWCNet": {}, "FlowNetS": dict(width=training.flow_width),
            "FlowNetC": dict(width=training.flow_width,
                             max_displacement=training.max_displacement, stride=1)}


def flow_loss(model, batch, crop: tuple[int, int] | None = None) -> torch.Tensor:
    """FlowNet's multi-scale loss on the left frames; with ``crop``, on a random crop of the batch
    mirrored half of the time (:func:`course_lib.transforms.random_batch_crop`, then
    ``random_batch_flip``). Every pixel counts: the synthetic flow is exact also where hidden."""
    frames = {"image1": batch["left1"], "image2": batch["left2"], "flow": batch["flow"]}
    if crop is not None:  # the left frames as a flow sample: mirrored, they make no right view
        frames = random_batch_flip(random_batch_crop(frames, crop))
    return multiscale_epe(model.multiscale(frames["image1"], frames["image2"]), frames["flow"])


def flow_epe(model, batch) -> torch.Tensor:
    """Validation: EPE (px) of the full-resolution flow over ``valid_flow``."""
    return epe(model(batch["left1"], batch["left2"]), batch["flow"], batch["valid_flow"])


def train_flow_net(training: SceneFlowSettings | None = None,
                   **fit_options) -> tuple[torch.nn.Module, History]:
    """Stage 2 (checkpoint ``"sceneflow_"`` + the architecture in lower case): Adam,
    :func:`_schedule`, clipping, the epoch with the best validation EPE."""
    training = training or settings()
    architecture = training.flow_architecture
    if architecture not in FLOW_ARCHITECTURES:
        raise ValueError(f"flow_architecture must be one of {FLOW_ARCHITECTURES}, "
                         f"got {architecture!r}")
    train_set, val_set = sceneflow_split(training, "train"), sceneflow_split(training, "val")
    train_loader = training_loader(train_set, training.batch_size)
    config.seed_everything(training.seed)
    model = build(architecture, **flow_net_settings(training)[architecture])
    optimizer = torch.optim.Adam(model.parameters(), lr=training.lr)
    epochs = training.flow_epochs
    total_steps = epochs * steps_per_epoch(len(train_set), training.batch_size)
    history = fit(model, train_loader, DataLoader(val_set, batch_size=training.batch_size),
                  functools.partial(flow_loss, crop=training.train_crop), optimizer, epochs,
                  metrics={"epe": flow_epe},
                  scheduler=_schedule(optimizer, training.warmup, total_steps),
                  clip_grad_norm=training.clip_grad_norm,
                  early_stopping=EarlyStopping(patience=epochs + 1, monitor="val_epe"),
                  checkpoint=f"sceneflow_{architecture.lower()}", run_config=asdict(training),
                  **fit_options)
    return model.eval(), history


def train_refinement(model: SceneFlowNet, training: SceneFlowSettings | None = None,
                     **fit_options) -> tuple[torch.nn.Module, History]:
    """Stage 3 (checkpoint ``"sceneflow_refinement"``, keyed also by the frozen nets' weights):
    :func:`course_lib.losses.refinement_loss` on crops of :func:`course_lib.models.base_maps`."""
    training = training or settings()
    maps = functools.partial(base_maps, model)
    train_set = RefinementCrops(maps, sceneflow_split(training, "train"), training.crop)
    val_set = RefinementCrops(maps, sceneflow_split(training, "val"), None)
    # no DataLoader workers: the crops run the frozen nets, which may live on a GPU
    train_loader = DataLoader(train_set, batch_size=training.batch_size, shuffle=True)
    config.seed_everything(training.seed)
    refinement = build("SceneFlowRefinement", channels=training.refine_channels)
    optimizer = torch.optim.Adam(refinement.parameters(), lr=training.lr)
    total_steps = training.refine_epochs * steps_per_epoch(len(train_set), training.batch_size)
    history = fit(refinement, train_loader, DataLoader(val_set, batch_size=training.batch_size),
                  refinement_loss, optimizer, training.refine_epochs,
                  scheduler=_schedule(optimizer, training.warmup, total_steps),
                  clip_grad_norm=training.clip_grad_norm, checkpoint="sceneflow_refinement",
                  run_config={**asdict(training), "flow_net": weights_digest(model.flow_net),
                              "disparity_net": weights_digest(model.disparity_net)},
                  **fit_options)
    return refinement.eval(), history


def train_base_nets(training: SceneFlowSettings | None = None,
                    **fit_options) -> tuple[SceneFlowNet, dict[str, History]]:
    """Stages 1 and 2: ``(SceneFlowNet without refinement, {"disparity", "flow"} histories)``;
    ``fit_options`` (``progress``, ``use_cache``, ...) go to every :func:`fit`."""
    training = training or settings()
    disparity_net, disparity_history = train_stereo_net(
        training.disparity_architecture, disparity_training(training), **fit_options)
    flow_net, flow_history = train_flow_net(training, **fit_options)
    # the samples live on the CPU; fit may have trained on a GPU
    model = SceneFlowNet(flow_net.cpu().eval(), disparity_net.cpu().eval())
    return model.eval(), {"disparity": disparity_history, "flow": flow_history}


def train_sceneflownet(training: SceneFlowSettings | None = None,
                       **fit_options) -> tuple[SceneFlowNet, dict[str, History]]:
    """All three stages: ``(SceneFlowNet with refinement, histories by stage)``."""
    training = training or settings()
    model, histories = train_base_nets(training, **fit_options)
    refinement, refinement_history = train_refinement(model, training, **fit_options)
    model.refinement = refinement.cpu()
    return model.eval(), {**histories, "refinement": refinement_history}


def train_all(training: SceneFlowSettings | None = None,
              **fit_options) -> dict[str, torch.nn.Module]:
    """Train (or reload) the notebook's runs (:data:`RUNS`) in its order: ``{"SceneFlowNet"``
    (second generation, with its refinement), ``"first generation"}`` (FlowNetS + DispNetC)."""
    training = training or settings()
    model, _ = train_sceneflownet(training, **fit_options)
    first, _ = train_base_nets(first_generation(training), **fit_options)
    return {"SceneFlowNet": model, "first generation": first}
