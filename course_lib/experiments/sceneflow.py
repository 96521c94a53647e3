"""The scene-flow experiments of notebook 07: stage-wise training of SceneFlowNet, the classical
pipeline, and the KITTI table, on clean scenes and on the same scenes through imperfect cameras
(:data:`HARD_CAMERAS`).

Stages (each through :func:`course_lib.train.fit` with its own checkpoint name, :data:`RUNS`,
so the class preset caches it; :func:`train_all` runs them for ``python -m course_lib.experiments
07``):

1. the disparity network (``disparity_architecture``: notebook 05's CostVolumeStereo, or
   DispNetC for the first generation), trained by notebook 05's own function
   (:func:`course_lib.experiments.stereo.train_stereo_net`) on StereoScenes pairs of the crop size,
   half of them hard, with this notebook's pairs, epochs, width and warm-up
   (:func:`disparity_training`, written out field by field so that a change of notebook 05's
   preset does not change this run);
2. the flow network (``flow_architecture``: notebook 03's PWCNet, or FlowNetS / FlowNetC) trained
   on random, half of the time mirrored crops of the left frames of SceneFlowScenes (half of
   them hard), with a warm-up and a cosine decay of the learning rate (:func:`warmup_cosine`)
   and clipping (notebook 03 trains on 2D flying shapes, a different data set, so its runs are
   not reused);
3. the bootstrapped refinement, with both networks frozen: their maps are computed once per
   training sample and the refinement learns on random crops of them.

The first generation (:func:`first_generation`: FlowNetS and DispNetC in the same pipeline,
stages 1 and 2 only) is the comparison that shows what the second generation's cost volumes buy.

The classical pipeline is DIS optical flow (notebook 02), SGBM at ``t`` and SGBM at ``t + 1``
warped to the reference pixels by the DIS flow.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset

from course_lib import config
from course_lib.classical import dis, sgbm
from course_lib.datasets.procedural import HardShare
from course_lib.datasets.scenes3d import SceneFlowScenes
from course_lib.experiments.stereo import (FLYINGTHINGS_TRAIN, HARD_CAMERA, StereoTraining,
                                          train_stereo_net)
from course_lib.geometry import backward_warp, pixel_grid
from course_lib.losses.flow import multiscale_epe, robust_epe
from course_lib.metrics.flow import epe
from course_lib.metrics.sceneflow import MAPS, REGIONS, kitti_rates, kitti_sceneflow_counts
from course_lib.models.flownet import FlowNetC, FlowNetS, TwoFrameFlowNet
from course_lib.models.pwcnet import PWCNet
from course_lib.models.sceneflow import (SceneFlowNet, SceneFlowRefinement, apply_correction,
                                         refinement_inputs)
from course_lib.train import (EarlyStopping, History, fit, per_process_batch,
                              steps_per_epoch, training_loader)

__all__ = ["RUNS", "FLOW_ARCHITECTURES", "HARD_CAMERAS", "SCENE_FLOW_KEYS", "SceneFlowTraining",
           "preset_training", "first_generation", "RenderedSceneFlow", "sceneflow_split",
           "disparity_training", "warmup_cosine", "random_crop", "random_flip", "flow_loss",
           "flow_epe", "build_flow_net", "train_flow_net", "fingerprint", "base_maps",
           "RefinementCrops", "refinement_loss", "train_refinement", "train_base_nets",
           "train_sceneflownet", "train_all", "classical_sceneflow",
           "network_method", "evaluate_sceneflow", "kitti_table", "failure_masks",
           "evaluate_cases"]

RUNS = ("costvolumestereo", "sceneflow_pwcnet", "sceneflow_refinement", "dispnetc",
        "sceneflow_flownets")
"""Checkpoint names of the notebook's runs, in training order: the second generation's three
stages, then the first generation's two (the disparity runs carry notebook 05's names, with this
notebook's configuration in their keys)."""

FLOW_ARCHITECTURES = ("PWCNet", "FlowNetS", "FlowNetC")

# The imperfect cameras of the hard split: notebook 05's nuisances (sensor noise of 3 % of the
# range, the right lens out of focus with sigma 1 px, a quarter of the textures nearly flat),
# with the gain change of 0.2 on both frames at t + 1 (the light changed between the frames;
# SceneFlowScenes' brightness_change), where StereoScenes puts it on the right view.
HARD_CAMERAS = dict(HARD_CAMERA)

SCENE_FLOW_KEYS = ("left1", "right1", "left2", "right2", "flow", "disp1", "disp2", "valid",
                   "valid_flow", "valid_disp1", "valid_disp2", "obj_map")


@dataclass(frozen=True)
class SceneFlowTraining:
    """Everything that defines the SceneFlowNet runs (and keys their checkpoints).

    ``size = (H, W)`` of the SceneFlowScenes samples; ``train_crop`` the random crops (multiples
    of 64) that the flow network and the disparity network train on (the latter on StereoScenes
    pairs of that size: the same width gives the same focal length, so the same disparities);
    ``flow_architecture`` (one of :data:`FLOW_ARCHITECTURES`), the FlowNets' ``flow_width`` and,
    for FlowNetC, ``max_displacement`` (feature pixels at 1/8 resolution: it reaches ``8 D``
    image pixels; PWCNet has its own sizes); ``disparity_architecture`` (``"CostVolumeStereo"``
    or ``"DispNetC"``), its ``disparity_width`` (DispNetC) and ``disparity_displacement`` (1/4
    resolution: both reach ``4 D`` pixels); ``refine_channels`` of the refinement and ``crop``
    its training crops (pixels); ``warmup`` optimizer steps of every stage's learning-rate ramp;
    ``hard_fraction`` of the training and validation scenes seen through :data:`HARD_CAMERAS`;
    ``seed`` of the initial weights and batch order (``seeds`` pick the scenes).
    """

    size: tuple[int, int]
    train_crop: tuple[int, int]
    n_train: int
    n_val: int
    n_test: int
    flow_architecture: str
    flow_width: float
    max_displacement: int
    flow_epochs: int
    refine_channels: int
    refine_epochs: int
    crop: tuple[int, int]
    disparity_pairs: int
    disparity_epochs: int
    disparity_width: float
    disparity_displacement: int
    batch_size: int = 8
    lr: float = 1e-3
    warmup: int = 200
    clip_grad_norm: float = 10.0
    seeds: tuple[int, int, int] = (21, 22, 23)  # train, validation, test
    disparity_architecture: str = "CostVolumeStereo"
    hard_fraction: float = 0.5
    seed: int = 0


def preset_training() -> SceneFlowTraining:
    """The training of the active preset (tiny: seconds; class: about 12 minutes on one thread,
    most of it the 3,000 steps of PWCNet; full: KITTI's aspect at 192 x 640, 2,000 scenes, a
    FlyingThings3D-sized set of stereo pairs for the disparity stage, 160 px of disparity)."""
    return SceneFlowTraining(size=config.choose(tiny=(64, 64), class_=(96, 128), full=(192, 640)),
                             train_crop=config.choose(tiny=(64, 64), class_=(64, 128),
                                                      full=(128, 640)),
                             n_train=config.choose(tiny=16, class_=1000, full=2000),
                             n_val=config.choose(tiny=4, class_=48, full=100),
                             n_test=config.choose(tiny=4, class_=100, full=200),
                             flow_architecture="PWCNet",
                             flow_width=config.choose(tiny=0.125, class_=0.25, full=1.0),
                             max_displacement=config.choose(tiny=2, class_=4, full=10),
                             flow_epochs=config.choose(tiny=2, class_=24, full=60),
                             refine_channels=config.choose(tiny=4, class_=16, full=32),
                             refine_epochs=config.choose(tiny=2, class_=8, full=20),
                             crop=config.choose(tiny=(32, 64), class_=(64, 96), full=(128, 256)),
                             disparity_pairs=config.choose(tiny=16, class_=1600,
                                                           full=FLYINGTHINGS_TRAIN),
                             disparity_epochs=config.choose(tiny=2, class_=6, full=20),
                             disparity_width=config.choose(tiny=0.125, class_=0.25, full=1.0),
                             disparity_displacement=config.choose(tiny=4, class_=8, full=40),
                             warmup=config.choose(tiny=4, class_=100, full=2000))


def first_generation(training: SceneFlowTraining) -> SceneFlowTraining:
    """The same training with the first-generation networks: FlowNetS and DispNetC."""
    return dataclasses.replace(training, flow_architecture="FlowNetS",
                               disparity_architecture="DispNetC")


class RenderedSceneFlow(Dataset):
    """SceneFlowScenes samples rendered when first asked for and then kept (the scene-flow
    keys and ``camera``). A run reloaded from its checkpoint never renders its training set.
    ``keep=False`` renders a sample again at every access (a training set too large to keep)."""

    def __init__(self, dataset: SceneFlowScenes, keep: bool = True):
        self.dataset, self.keep, self._samples = dataset, keep, {}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(f"the split has {len(self)} samples, asked for {index}")
        if index in self._samples:
            return self._samples[index]
        sample = self.dataset[index]
        sample = {**{key: sample[key] for key in SCENE_FLOW_KEYS}, "camera": sample["camera"]}
        if self.keep:
            self._samples[index] = sample
        return sample

    def __iter__(self):
        return (self[i] for i in range(len(self)))


@functools.lru_cache(maxsize=8)
def sceneflow_split(training: SceneFlowTraining, split: str) -> RenderedSceneFlow:
    """``"train"``, ``"val"``, ``"test"`` or ``"test_hard"``: SceneFlowScenes sets with disjoint
    scenes (different seeds), except that ``"test_hard"`` is the test scenes seen through
    :data:`HARD_CAMERAS`. In ``"train"`` and ``"val"`` a share ``training.hard_fraction`` of the
    scenes is hard (:class:`~course_lib.datasets.procedural.HardShare`: every second one for a
    half). Each sample is rendered once, when first used (the full preset's training set at
    every use: :func:`course_lib.config.keeps_rendered_data`)."""
    splits = ("train", "val", "test", "test_hard")
    if split not in splits:
        raise ValueError(f"split must be one of {splits}, got {split!r}")
    index = min(splits.index(split), 2)
    count = (training.n_train, training.n_val, training.n_test)[index]
    scenes = functools.partial(SceneFlowScenes, count, size=training.size,
                               seed=training.seeds[index])
    if split == "test":
        return RenderedSceneFlow(scenes())
    share = 1.0 if split == "test_hard" else training.hard_fraction
    keep = split != "train" or config.keeps_rendered_data()
    return RenderedSceneFlow(HardShare(scenes(), scenes(**HARD_CAMERAS), share), keep)


def disparity_training(training: SceneFlowTraining) -> StereoTraining:
    """The disparity run of this notebook, in notebook 05's terms: StereoScenes pairs of the
    crop size ``train_crop`` (the same image width, so the same focal length and disparities
    as our scenes), this notebook's pairs, epochs, width, warm-up, share of hard pairs and seed;
    notebook 05's cosine decay (written out, so that a change of notebook 05's preset does not
    silently change this run)."""
    return StereoTraining(size=training.train_crop, n_train=training.disparity_pairs,
                          n_val=training.n_val, n_test=training.n_test,
                          width=training.disparity_width,
                          max_displacement=training.disparity_displacement,
                          epochs=training.disparity_epochs, batch_size=training.batch_size,
                          lr=training.lr, warmup=training.warmup,
                          clip_grad_norm=training.clip_grad_norm, decay="cosine",
                          hard_fraction=training.hard_fraction, seed=training.seed)


def warmup_cosine(step: int, warmup: int, total_steps: int) -> float:
    """The learning rate of optimizer step ``step`` as a fraction of the base rate: a linear
    warm-up over ``warmup`` steps, then a cosine decay to 0 at ``total_steps``,

    .. math:: f(t) = \\min\\Big(1, \\frac{t + 1}{T_w}\\Big)\\,
              \\tfrac{1}{2}\\Big(1 + \\cos \\pi \\frac{\\max(0, t - T_w)}{T - T_w}\\Big).

    The warm-up tames Adam's first, badly informed steps (notebook 03, section 5); the decay lets
    the last steps settle into a minimum instead of hopping around it at the full rate.
    """
    done = min(1.0, max(0, step - warmup) / max(1, total_steps - warmup))
    return min(1.0, (step + 1) / warmup) * 0.5 * (1.0 + math.cos(math.pi * done))


def _schedule(optimizer, warmup: int, total_steps: int):
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, functools.partial(warmup_cosine, warmup=warmup, total_steps=total_steps))


def random_crop(batch: dict, size: tuple[int, int]) -> dict:
    """The same random window ``size = (h, w)`` of every per-pixel entry of a batch (drawn
    from torch's generator, which ``fit`` seeds and checkpoints)."""
    height, width = batch["left1"].shape[-2:]
    top = int(torch.randint(0, height - size[0] + 1, ()))
    left = int(torch.randint(0, width - size[1] + 1, ()))
    return {key: value[..., top:top + size[0], left:left + size[1]] if key != "camera" else value
            for key, value in batch.items()}


def random_flip(batch: dict) -> dict:
    """With probability 1/2 (torch's generator), the batch mirrored left-right: the images and
    masks flipped along ``W`` and the flow's ``u`` negated (a mirrored motion is as plausible as
    the original, so this doubles the motions the flow network sees)."""
    if bool(torch.rand(()) < 0.5):
        return batch
    flipped = {key: value.flip(-1) for key, value in batch.items() if key != "camera"}
    flipped["flow"] = flipped["flow"] * flipped["flow"].new_tensor([-1.0, 1.0])[:, None, None]
    return flipped


def flow_loss(model, batch, crop: tuple[int, int] | None = None) -> torch.Tensor:
    """FlowNet's multi-scale loss (PWCNet: its finest three weights) on the left frames, on a
    random ``crop`` (FlowNets train on multiples of 64) of the batch, mirrored half of the time
    (:func:`random_flip`); every pixel counts (the synthetic flow is exact also where the point
    is hidden at ``t + 1``)."""
    if crop is not None:
        batch = random_flip(random_crop(batch, crop))
    return multiscale_epe(model.multiscale(batch["left1"], batch["left2"]), batch["flow"])


def flow_epe(model, batch) -> torch.Tensor:
    """Validation: EPE (px) of the full-resolution flow over ``valid_flow``."""
    return epe(model(batch["left1"], batch["left2"]), batch["flow"], batch["valid_flow"])


def build_flow_net(training: SceneFlowTraining) -> TwoFrameFlowNet:
    """The flow stage's network: notebook 03's PWCNet (its own sizes), or FlowNetS or FlowNetC
    (stride-1 correlation over ``max_displacement`` feature pixels at 1/8 resolution) at
    ``flow_width``."""
    if training.flow_architecture == "PWCNet":
        return PWCNet()
    if training.flow_architecture == "FlowNetS":
        return FlowNetS(width=training.flow_width)
    if training.flow_architecture == "FlowNetC":
        return FlowNetC(width=training.flow_width, max_displacement=training.max_displacement,
                        stride=1)
    raise ValueError(f"flow_architecture must be one of {FLOW_ARCHITECTURES}, "
                     f"got {training.flow_architecture!r}")


def train_flow_net(training: SceneFlowTraining | None = None, *, processes: int = 1,
                   **fit_options) -> tuple[TwoFrameFlowNet, History]:
    """Stage 2: the flow network on SceneFlowScenes' left frames (checkpoint
    ``"sceneflow_"`` + the architecture in lower case): Adam, warm-up then cosine decay
    (:func:`warmup_cosine`), clipping, the epoch with the best validation EPE. ``fit_options``
    go to :func:`fit`."""
    training = training or preset_training()
    train_set, val_set = sceneflow_split(training, "train"), sceneflow_split(training, "val")
    train_loader = training_loader(train_set, per_process_batch(training.batch_size, processes))
    config.seed_everything(training.seed)
    model = build_flow_net(training)
    optimizer = torch.optim.Adam(model.parameters(), lr=training.lr)
    total_steps = training.flow_epochs * steps_per_epoch(len(train_set), training.batch_size)
    history = fit(model, train_loader, DataLoader(val_set, batch_size=training.batch_size),
                  functools.partial(flow_loss, crop=training.train_crop), optimizer,
                  training.flow_epochs, metrics={"epe": flow_epe},
                  scheduler=_schedule(optimizer, training.warmup, total_steps),
                  clip_grad_norm=training.clip_grad_norm,
                  early_stopping=EarlyStopping(patience=training.flow_epochs + 1,
                                               monitor="val_epe"),
                  checkpoint=f"sceneflow_{training.flow_architecture.lower()}",
                  run_config=asdict(training), **fit_options)
    return model.eval(), history


def fingerprint(module: torch.nn.Module) -> str:
    """A short hash of a module's weights (keys the refinement's cache on the frozen nets)."""
    digest = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:12]


@torch.no_grad()
def base_maps(model: SceneFlowNet, sample: dict) -> dict:
    """The frozen pipeline's maps of one sample and the refinement's inputs:
    ``inputs (10, H, W)`` (:func:`refinement_inputs`) and ``flow, disp1, disp2``."""
    images = [sample[key][None] for key in ("left1", "right1", "left2", "right2")]
    maps = model.base(*images)
    inputs = refinement_inputs(*images, maps)
    return {"inputs": inputs[0], "flow": maps["flow"][0], "disp1": maps["disp1"][0],
            "disp2": maps["disp2"][0]}


class RefinementCrops(torch.utils.data.Dataset):
    """The refinement's training items: its inputs, the frozen maps (``flow, disp1, disp2``,
    computed at the first use of a sample and kept), the ground truth (``true_flow``,
    ``true_disp1``, ``true_disp2``) and its masks; a new random ``crop`` at every call (seeded
    by ``seed``, the index and the call count), or the whole images for ``crop=None``."""

    def __init__(self, model: SceneFlowNet, samples, crop: tuple[int, int] | None,
                 seed: int = 0):
        self.model, self.samples, self.crop, self.seed = model, samples, crop, seed
        self.calls, self.maps = 0, {}

    def __len__(self) -> int:
        return len(self.samples)

    def describe(self) -> dict:
        """What keys the checkpoint cache: the frozen nets by their weights, the samples, the
        crop and the seed, not the computed maps (whose last bits depend on how the nets' tensors
        are laid out in memory, which differs between a net just trained and one reloaded)."""
        return {"flow_net": fingerprint(self.model.flow_net),
                "disparity_net": fingerprint(self.model.disparity_net),
                "samples": self.samples, "crop": self.crop, "seed": self.seed}

    def __getitem__(self, index: int) -> dict:
        sample = self.samples[index]
        if index not in self.maps:
            self.maps[index] = base_maps(self.model, sample)
        maps = self.maps[index]
        entry = {"inputs": maps["inputs"], "flow": maps["flow"], "disp1": maps["disp1"],
                 "disp2": maps["disp2"], "true_flow": sample["flow"],
                 "true_disp1": sample["disp1"][None], "true_disp2": sample["disp2"][None],
                 **{key: sample[key] for key in ("valid_flow", "valid_disp1", "valid_disp2")}}
        if self.crop is None:
            return entry
        self.calls += 1
        rng = np.random.default_rng([self.seed, index, self.calls])
        height, width = entry["inputs"].shape[-2:]
        top = int(rng.integers(0, height - self.crop[0] + 1))
        left = int(rng.integers(0, width - self.crop[1] + 1))
        window = (..., slice(top, top + self.crop[0]), slice(left, left + self.crop[1]))
        return {key: value[window] for key, value in entry.items()}


def refinement_loss(refinement: SceneFlowRefinement, batch: dict) -> torch.Tensor:
    """Robust error of the refined maps: flow EPE + |d1 error| + |d2 error|, each averaged over
    its ground truth's valid pixels (pixels)."""
    refined = apply_correction(batch, refinement.correction(batch["inputs"]))
    loss = robust_epe(refined["flow"], batch["true_flow"], batch["valid_flow"])
    for key in ("disp1", "disp2"):
        mask = batch[f"valid_{key}"][:, None].float()
        error = (refined[key] - batch[f"true_{key}"]).abs()
        loss = loss + (error * mask).sum() / mask.sum().clamp(min=1.0)
    return loss


def train_refinement(model: SceneFlowNet, training: SceneFlowTraining | None = None, *,
                     processes: int = 1, **fit_options) -> tuple[SceneFlowRefinement, History]:
    """Stage 3: the refinement on the frozen nets' maps (checkpoint ``"sceneflow_refinement"``,
    keyed also by the frozen nets' weights), warm-up then cosine decay."""
    training = training or preset_training()
    train_set = RefinementCrops(model, sceneflow_split(training, "train"), training.crop)
    val_set = RefinementCrops(model, sceneflow_split(training, "val"), None)
    # no worker processes: the crops run the frozen nets, which may live on a GPU
    train_loader = DataLoader(train_set, batch_size=per_process_batch(training.batch_size, processes),
                              shuffle=True)
    config.seed_everything(training.seed)
    refinement = SceneFlowRefinement(training.refine_channels)
    optimizer = torch.optim.Adam(refinement.parameters(), lr=training.lr)
    total_steps = training.refine_epochs * steps_per_epoch(len(train_set), training.batch_size)
    history = fit(refinement, train_loader, DataLoader(val_set, batch_size=training.batch_size),
                  refinement_loss, optimizer, training.refine_epochs,
                  scheduler=_schedule(optimizer, training.warmup, total_steps),
                  clip_grad_norm=training.clip_grad_norm, checkpoint="sceneflow_refinement",
                  run_config={**asdict(training), "flow_net": fingerprint(model.flow_net),
                              "disparity_net": fingerprint(model.disparity_net)},
                  **fit_options)
    return refinement.eval(), history


def train_base_nets(training: SceneFlowTraining | None = None, *, processes: int = 1,
                    **fit_options) -> tuple[SceneFlowNet, dict[str, History]]:
    """Stages 1 and 2: ``(SceneFlowNet without refinement, {"disparity", "flow"} histories)``.
    ``fit_options`` (``progress``, ``use_cache``, ...) go to every :func:`fit`, including the
    disparity stage's, notebook 05's :func:`~course_lib.experiments.stereo.train_stereo_net`;
    under torchrun every stage splits its global batch over the ``processes``."""
    training = training or preset_training()
    disparity_net, disparity_history = train_stereo_net(
        training.disparity_architecture, disparity_training(training), processes=processes,
        **fit_options)
    flow_net, flow_history = train_flow_net(training, processes=processes, **fit_options)
    # the samples live on the CPU; fit may have trained on a GPU
    model = SceneFlowNet(flow_net.cpu().eval(), disparity_net.cpu().eval())
    return model.eval(), {"disparity": disparity_history, "flow": flow_history}


def train_sceneflownet(training: SceneFlowTraining | None = None, *, processes: int = 1,
                       **fit_options) -> tuple[SceneFlowNet, dict[str, History]]:
    """All three stages (:func:`train_base_nets`, then :func:`train_refinement`); returns
    ``(SceneFlowNet with refinement, histories by stage)``."""
    training = training or preset_training()
    model, histories = train_base_nets(training, processes=processes, **fit_options)
    refinement, refinement_history = train_refinement(model, training, processes=processes,
                                                      **fit_options)
    model.refinement = refinement.cpu()
    return model.eval(), {**histories, "refinement": refinement_history}


def train_all(training: SceneFlowTraining | None = None, processes: int = 1,
              **fit_options) -> dict[str, torch.nn.Module]:
    """Train (or reload) the notebook's runs (:data:`RUNS`) in its order, with the notebook's
    configuration: ``{"SceneFlowNet"`` (second generation, with its refinement),
    ``"first generation"}`` (FlowNetS + DispNetC, no refinement). The command line's entry
    (``python -m course_lib.experiments 07``)."""
    training = training or preset_training()
    model, _ = train_sceneflownet(training, processes=processes, **fit_options)
    first, _ = train_base_nets(first_generation(training), processes=processes, **fit_options)
    return {"SceneFlowNet": model, "first generation": first}


# ----------------------------------------------------------------------------- evaluation

def classical_sceneflow(left1, right1, left2, right2, max_disparity: int) -> dict:
    """DIS flow + SGBM at ``t`` + SGBM at ``t + 1`` warped by the flow, one sample ``(3, H, W)``.

    Returns ``flow (2, H, W)``, ``disp1, disp2 (H, W)`` and the estimate's masks
    ``valid_disp1`` (SGBM's accepted matches) and ``valid_disp2`` (accepted at ``t + 1``, at a
    point the flow keeps inside the frame, all four bilinear neighbours accepted).
    """
    flow = dis(left1, left2)
    disp1, valid1 = sgbm(left1, right1, max_disparity)
    disp_t2, valid_t2 = sgbm(left2, right2, max_disparity)
    planes = torch.stack([disp_t2, valid_t2.float()])
    warped, in_frame = backward_warp(planes, flow)
    return {"flow": flow, "disp1": disp1, "disp2": warped[0], "valid_disp1": valid1,
            "valid_disp2": in_frame & (warped[1] > 1 - 1e-4)}


def network_method(model: SceneFlowNet, refine: bool):
    """SceneFlowNet (with or without its refinement) as a per-sample method, like
    :func:`classical_sceneflow`."""

    @torch.no_grad()
    def estimate(left1, right1, left2, right2) -> dict:
        images = [image[None] for image in (left1, right1, left2, right2)]
        maps = model(*images) if refine else model.base(*images)
        return {key: value[0] for key, value in maps.items()}

    return estimate


def evaluate_sceneflow(method, samples) -> dict:
    """Run ``method(left1, right1, left2, right2) -> maps`` on every sample; KITTI's rates pooled
    over all samples (:func:`course_lib.metrics.sceneflow.kitti_rates`), plus ``seconds`` per
    sample."""
    counts, seconds = torch.zeros(len(MAPS), len(REGIONS), 4, dtype=torch.float64), 0.0
    for sample in samples:
        start = time.perf_counter()
        pred = method(sample["left1"], sample["right1"], sample["left2"], sample["right2"])
        seconds += time.perf_counter() - start
        counts += kitti_sceneflow_counts(pred, sample)
    return {**kitti_rates(counts), "seconds": seconds / max(len(samples), 1)}


def kitti_table(results: dict[str, dict], title: str) -> str:
    """Rows of :func:`evaluate_sceneflow` as KITTI's table: D1, D2, Fl, SF (bg / fg / all, in %)."""
    header = "".join(f"{name + '-' + region:>9}" for name in MAPS for region in REGIONS)
    lines = [title, f"{'method':<24}{header}{'s/sample':>10}"]
    for method, row in results.items():
        cells = "".join(f"{100 * row[name][region]:>9.2f}" for name in MAPS for region in REGIONS)
        lines.append(f"{method:<24}{cells}{row['seconds']:>10.3f}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- failure cases

def failure_masks(sample: dict, texture_fraction: float = 0.2) -> dict[str, torch.Tensor]:
    """Pixels of the hard cases of one SceneFlowScenes sample, bool ``(H, W)`` each.

    The synthetic labels are exact everywhere (also where a point is hidden), so these pixels
    can be scored although KITTI would have no ground truth there:

    * ``visible``: every map valid (KITTI's SF pixels, its "noc" evaluation);
    * ``all pixels``: every pixel (KITTI's "occ" evaluation, which also scores the pixels that
      are occluded at ``t + 1``; here it also holds those leaving the frame);
    * ``occluded at t+1``: the flow lands inside the frame, but the point is hidden there;
    * ``leaving the frame``: the flow takes the point out of the image;
    * ``textureless``: the ``texture_fraction`` of visible pixels with the weakest image
      gradient (mean squared gradient of ``left1``'s grey level over a 5 x 5 window).
    """
    flow = sample["flow"]
    height, width = flow.shape[-2:]
    target = pixel_grid(height, width) + flow
    in_frame = ((target[0] >= 0) & (target[0] <= width - 1) & (target[1] >= 0)
                & (target[1] <= height - 1))
    grey = sample["left1"].mean(0)
    gx = F.pad(grey[:, 1:] - grey[:, :-1], (0, 1))
    gy = F.pad(grey[1:] - grey[:-1], (0, 0, 0, 1))
    energy = F.avg_pool2d((gx ** 2 + gy ** 2)[None, None], 5, 1, 2, count_include_pad=False)[0, 0]
    visible = sample["valid"]
    threshold = torch.quantile(energy[visible], texture_fraction) if visible.any() else 0.0
    return {"visible": visible, "all pixels": torch.ones_like(visible),
            "occluded at t+1": in_frame & ~sample["valid_flow"],
            "leaving the frame": ~in_frame, "textureless": visible & (energy <= threshold)}


def evaluate_cases(method, samples) -> dict[str, float]:
    """SF outlier rate (all pixels of the case, pooled) of ``method`` on each failure case."""
    counts = {}
    for sample in samples:
        pred = method(sample["left1"], sample["right1"], sample["left2"], sample["right2"])
        for case, mask in failure_masks(sample).items():
            target = {**sample, "valid_flow": mask, "valid_disp1": mask, "valid_disp2": mask}
            counts[case] = counts.get(case, 0) + kitti_sceneflow_counts(pred, target)
    return {case: kitti_rates(total)["SF"]["all"] for case, total in counts.items()}
