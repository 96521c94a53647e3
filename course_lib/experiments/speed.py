"""The speed-estimation experiments of notebook 06, each one function call.

One definition of the configuration, shared by the notebook, the command line
(``python -m course_lib.experiments 06``) and ``benchmarks/speed.py``, so that the runs the
command line trains are the very cache entries the notebook reloads:

* :func:`speed_settings`: the drive and the schedule of the active preset (:class:`SpeedSettings`);
  :func:`drive_data` renders that drive;
* :func:`prepare_drive` renders a ``DrivingSequence`` once and keeps what every model needs
  (frames, true flow and depth, masks, Farneback and DIS flow) as a :class:`DriveData`.
* :func:`train_depth_net` and :func:`train_flow_net` train the helpers of the pipeline, a
  ``UNetDepth`` (notebook 04's model), a ``FlowNetC`` and a ``PWCNet`` (notebook 03's), on
  another drive (:func:`drive_data` with ``road="helper"``: another road, another speed log),
  never on the drive they are measured on; :func:`add_helper_outputs` runs them on a drive.
* :func:`train_regressor` trains one speed regressor (:data:`REGRESSORS`, with or without
  depth) with :func:`course_lib.train.fit`; :func:`predict_speeds` runs it on items.
* :func:`geometric_rows` runs the geometric estimator of :mod:`course_lib.speed` with every
  flow and depth.
* :func:`train_all`: the notebook's runs (:data:`RUNS`) in its order: :func:`train_helpers`
  (depth and flow nets), :func:`train_regressors` (the table's learned rows) and
  :func:`train_leak_run` (the same model on the paper's random split), then
  :func:`train_shortcut_runs` (the scenery shortcut: a one-frame model, and the NVIDIA nets on
  a drive whose scenery follows the speed).

Every training run is cached by name (class preset). The best epoch is chosen by the
*training* loss, never by the validation loss, so that the validation numbers stay honest.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset

from course_lib import config
from course_lib.classical import dis, farneback
from course_lib.datasets.base import capped_count
from course_lib.datasets.scenes3d import DrivingSequence
from course_lib.geometry import backward_warp
from course_lib.losses.flow import multiscale_epe
from course_lib.models.depth import UNetDepth
from course_lib.models.flownet import FlowNetC
from course_lib.models.pwcnet import PWCNet
from course_lib.models.resnet import resnet18
from course_lib.models.speed import INVERSE_DEPTH_UNIT, FlowSpeedNet, NvidiaSpeedNet
from course_lib.speed import (FLOW_QUANTILE, block_split, disparity_scaled_flow, fit_scale,
                              geometric_speed, hsv_flow_picture, random_split, speed_errors)
from course_lib.synthetic.scenes import SCENERY_MODES, smooth_speed_log
from course_lib.train import EarlyStopping, fit, per_process_batch, steps_per_epoch
from course_lib.transforms import NVIDIA_INPUT_SIZE, hflip

__all__ = ["SKY_DEPTH", "NEAREST_DEPTH", "REGRESSORS", "FLOW_SCALE", "KNOTS", "HELPER_KNOTS",
           "DriveData", "prepare_drive", "inverse_depth", "nvidia_input", "SpeedItems",
           "build_regressor", "regressor_output", "SpeedSettings", "speed_settings", "drive_data",
           "depth_loss", "log_depth_to_depth", "train_depth_net", "flow_loss", "FLOW_NETS", "FRAME_STEPS",
           "chained_flow", "train_flow_net",
           "predict_batches", "regressor_run_name", "train_regressor", "predict_speeds",
           "geometric_rows", "disparity_scaled_rows", "results_table", "DEPTH_INPUTS",
           "REGRESSOR_VARIANTS", "LEAK_MODEL", "ONE_FRAME_MODEL", "SHORTCUT_MODELS",
           "RUNS", "ROADS", "train_helpers", "add_helper_outputs", "train_regressors", "learned_rows", "train_leak_run",
           "SHORTCUT_VARIANTS", "train_shortcut_runs", "train_all", "prepare_video"]

SKY_DEPTH = 200.0  # metres: the depth net learns the sky as "far" (farther than any speed pixel)
NEAREST_DEPTH = 1.2  # metres: ln Z stays positive, as the depth head's output
REGRESSORS = ("NVIDIA (HSV picture)", "NVIDIA (raw flow)", "FlowNetS", "FlowNetC", "FlowNet2-CSS")
FLOW_SCALE = 4.0  # pixels: the NVIDIA net reads raw flow / 4


@dataclass
class DriveData:
    """One rendered drive, item-aligned tensors on the CPU.

    ``image1, image2 (N, 3, H, W)``; ``flow, farneback, dis (N, 2, H, W)`` pixels; ``depth
    (N, H, W)`` metres (``inf`` on the sky); ``valid, hood (N, H, W)`` bool; ``speed (N,)`` m/s;
    ``rows = (top, bottom)``: the rows the regressors see (the paper's crop of sky and hood);
    ``camera`` and ``fps`` of the drive. ``extra`` holds later additions (predicted depth, a
    FlowNet's flow) under their names.
    """

    image1: torch.Tensor
    image2: torch.Tensor
    flow: torch.Tensor
    farneback: torch.Tensor
    dis: torch.Tensor
    depth: torch.Tensor
    valid: torch.Tensor
    hood: torch.Tensor
    speed: torch.Tensor
    rows: tuple[int, int]
    camera: object
    fps: float
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.speed)

    def crop(self, values: torch.Tensor) -> torch.Tensor:
        """The regressors' rows of per-pixel ``values (N, ..., H, W)``."""
        return values[..., self.rows[0]: self.rows[1], :]


def prepare_drive(dataset, rows: tuple[int, int], progress=None) -> DriveData:
    """Render every item of a ``DrivingSequence`` once and compute Farneback and DIS flow.

    ``dataset`` must be built with ``occluder=True`` (items carry ``hood``). ``progress``:
    optional wrapper of the item range (e.g. ``tqdm``).
    """
    items = range(len(dataset)) if progress is None else progress(range(len(dataset)))
    parts = {key: [] for key in ("image1", "image2", "flow", "farneback", "dis", "depth",
                                 "valid", "hood", "speed")}
    for index in items:
        sample = dataset[index]
        for key in ("image1", "image2", "flow", "depth", "valid", "hood", "speed"):
            parts[key].append(sample[key])
        parts["farneback"].append(farneback(sample["image1"], sample["image2"]))
        parts["dis"].append(dis(sample["image1"], sample["image2"]))
    stacked = {key: torch.stack(values) for key, values in parts.items()}
    return DriveData(**stacked, rows=tuple(rows), camera=dataset.camera, fps=dataset.fps)


# ----------------------------------------------------------------------------- model inputs

def inverse_depth(depth: torch.Tensor) -> torch.Tensor:
    """``1 / Z`` in 1/m, 0 on the sky (``Z = inf``); ``(N, H, W) -> (N, 1, H, W)``."""
    return torch.where(torch.isfinite(depth), 1.0 / depth, torch.zeros_like(depth))[:, None]


def nvidia_input(flow: torch.Tensor, picture: str, inv_depth: torch.Tensor | None = None,
                 size=NVIDIA_INPUT_SIZE) -> torch.Tensor:
    """The NVIDIA net's ``(B, C, 66, 220)`` input from cropped flow ``(B, 2, h, w)``.

    The flow is resized with its vectors scaled (``u' = u W'/w``, ``v' = v H'/h``), then drawn
    as the paper's HSV picture (``picture="hsv"``, 3 channels) or kept as raw flow
    (``"raw"``, 2 channels); the inverse depth (``(B, 1, h, w)``, 1/m) joins as a channel.
    """
    scale = torch.tensor([size[1] / flow.shape[-1], size[0] / flow.shape[-2]]).view(1, 2, 1, 1)
    resized = F.interpolate(flow, size=size, mode="bilinear", align_corners=False) * scale
    channels = [hsv_flow_picture(resized) if picture == "hsv" else resized / FLOW_SCALE]
    if inv_depth is not None:
        channels.append(INVERSE_DEPTH_UNIT * F.interpolate(inv_depth, size=size, mode="area"))
    return torch.cat(channels, dim=1)


class SpeedItems(Dataset):
    """Items ``indices`` of a :class:`DriveData` as dicts of the regressors' inputs (cropped):
    ``image1, image2, flow`` (Farneback), ``speed`` and, with ``depth_key``, ``inverse_depth``
    from ``data.depth`` (``"true"``) or ``data.extra["predicted_depth"]`` (``"predicted"``)."""

    def __init__(self, data: DriveData, indices, depth_key: str | None = None):
        self.data, self.indices, self.depth_key = data, np.asarray(indices), depth_key
        if depth_key is not None:
            depth = data.depth if depth_key == "true" else data.extra["predicted_depth"]
            self.inverse_depth = data.crop(inverse_depth(depth))

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, position: int) -> dict:
        i, data = int(self.indices[position]), self.data
        item = {"image1": data.crop(data.image1[i]), "image2": data.crop(data.image2[i]),
                "flow": data.crop(data.farneback[i]), "speed": data.speed[i]}
        if self.depth_key is not None:
            item["inverse_depth"] = self.inverse_depth[i]
        return item


def build_regressor(name: str, depth: bool, initial_speed: float, width: float,
                    max_displacement: int = 4):
    """One of :data:`REGRESSORS` or :data:`ONE_FRAME_MODEL`; ``width`` multiplies its channels
    (FlowNets: 0.125 = 1/8)."""
    if name.startswith("NVIDIA"):
        channels = (2 if "raw flow" in name else 3) + (1 if depth else 0)
        return NvidiaSpeedNet(channels, width=min(1.0, 4 * width), initial_speed=initial_speed)
    encoder = {"FlowNetS": "S", "FlowNetC": "C", "FlowNet2-CSS": "CSS"}[name]
    return FlowSpeedNet(encoder, depth=depth, width=width, max_displacement=max_displacement,
                        initial_speed=initial_speed)


def regressor_output(model, name: str, batch: dict) -> torch.Tensor:
    """``(B,)`` m/s of a regressor on a :class:`SpeedItems` batch (:data:`ONE_FRAME_MODEL`:
    ``image1`` alone, resized to the NVIDIA net's input)."""
    depth = batch.get("inverse_depth")
    if name == ONE_FRAME_MODEL:
        return model(F.interpolate(batch["image1"], size=NVIDIA_INPUT_SIZE, mode="bilinear",
                                   antialias=True, align_corners=False))
    if name.startswith("NVIDIA"):
        return model(nvidia_input(batch["flow"], "hsv" if "HSV" in name else "raw", depth))
    return model(batch["image1"], batch["image2"], depth)


# ----------------------------------------------------------------------------- training

KNOTS = ((0, 12), (5, 12), (12, 28), (19, 28), (24, 16), (28, 16), (34, 0), (36, 0), (40, 8))
"""The class drive's speed log: (time s, speed m/s) knots joined by cosine ramps (city at
12 m/s, a highway stretch at 28 m/s, a slower road, a stop and a start)."""

HELPER_KNOTS = ((0, 20), (6, 20), (12, 6), (17, 6), (23, 32), (29, 32), (34, 0), (36, 0),
                (40, 24))
"""The helper drive's speed log (class preset): the speeds 0-32 m/s in another order, on
another road (``SpeedSettings.helper_seed``), for the depth and flow nets."""


@dataclass(frozen=True)
class SpeedSettings:
    """Notebook 06's drive and training schedule (pixels, items, epochs).

    ``epochs`` is the FlowNet regressors' schedule; the NVIDIA nets, FlowNet2-CSS, the depth
    net and the flow net have their own. ``batch_size`` is the global batch (all processes).
    """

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

    @property
    def data_key(self) -> str:
        """Names the drive in the checkpoint cache (road, scenery, frames, speed log, split)."""
        return (f"drive0_{self.scenery}_{self.num_frames}_{self.size}_{_knots_key(self.knots)}_"
                f"{self.num_blocks}_{self.gap}")

    @property
    def helper_key(self) -> str:
        """Names the helper drive in the checkpoint cache."""
        return (f"drive{self.helper_seed}_{self.scenery}_{self.num_frames}_{self.size}_"
                f"{_knots_key(self.helper_knots)}")

    def regressor_epochs(self, name: str) -> int:
        """The epochs of regressor ``name`` (:data:`REGRESSORS`)."""
        if name.startswith("NVIDIA"):
            return self.nvidia_epochs
        return self.css_epochs if name == "FlowNet2-CSS" else self.epochs


def _knots_key(knots) -> str:
    """The speed log as text: ``"t:v-t:v-..."``."""
    return "-".join(f"{time:g}:{speed:g}" for time, speed in knots)


def repeated_log(knots, times: int, pause: float = 5.0) -> tuple:
    """The speed log ``knots`` driven ``times`` times in a row, ``pause`` seconds of cosine
    ramp between the end of one and the start of the next."""
    period = knots[-1][0] + pause
    return tuple((time + k * period, speed) for k in range(times) for time, speed in knots)


def speed_settings() -> SpeedSettings:
    """The settings of the active preset (``COURSE_PRESET``). The epochs are the speed paper's
    scale in every preset but tiny (its NVIDIA net stopped early after 8-10 epochs, its FlowNetS
    after 13-14); the full preset drives three times as long (120 s, the speed log three times)
    with wider flow nets (the paper's video has 20,400 frames; every frame of the three roads is
    rendered, with its Farneback and DIS flow, before training starts)."""
    return SpeedSettings(num_frames=config.choose(tiny=41, class_=801, full=2401),
                         knots=config.choose(tiny=((0, 8), (1, 16), (2, 10)), class_=KNOTS,
                                             full=repeated_log(KNOTS, 3)),
                         helper_knots=config.choose(tiny=((0, 14), (1, 6), (2, 18)),
                                                    class_=HELPER_KNOTS,
                                                    full=repeated_log(HELPER_KNOTS, 3)),
                         num_blocks=config.choose(tiny=2, class_=5, full=15),
                         gap=config.choose(tiny=3, class_=20),
                         epochs=config.choose(tiny=1, class_=16),
                         depth_epochs=config.choose(tiny=1, class_=10),
                         flow_epochs=config.choose(tiny=1, class_=24),
                         nvidia_epochs=config.choose(tiny=1, class_=15),
                         css_epochs=config.choose(tiny=1, class_=5),
                         width=config.choose(tiny=0.0625, class_=0.125, full=0.5))


ROADS = ("measured", "helper", "new")
"""The drives of notebook 06 (:func:`drive_data`)."""


def drive_data(settings: SpeedSettings, progress=None,
               road: str = "measured") -> tuple[DrivingSequence, DriveData]:
    """A drive of the settings (with the hood and the settings' scenery) and its
    :class:`DriveData` (:func:`prepare_drive`). ``road``: ``"measured"``, the notebook's drive
    (seed 0, ``settings.knots``), split into training and validation blocks; ``"helper"``, the
    drive on which the depth and flow nets train (seed ``settings.helper_seed``,
    ``settings.helper_knots``); ``"new"``, the same speed log on a road no model has seen
    (seed ``settings.new_road_seed``)."""
    if road not in ROADS:
        raise ValueError(f"drive_data expects road in {ROADS}, got {road!r}")
    seed, knots = {"measured": (0, settings.knots),
                   "helper": (settings.helper_seed, settings.helper_knots),
                   "new": (settings.new_road_seed, settings.knots)}[road]
    sequence = DrivingSequence(settings.num_frames, settings.size, seed=seed, occluder=True,
                               frame_speeds=smooth_speed_log(knots, settings.num_frames, fps=20.0),
                               scenery=settings.scenery)
    return sequence, prepare_drive(sequence, settings.rows, progress)


def _train(model, name: str, train_set, val_set, loss_fn, settings: SpeedSettings,
           epochs: int, run_config=None, processes: int = 1, **fit_options):
    generator = torch.Generator().manual_seed(settings.seed)
    drop_last = len(train_set) > settings.batch_size
    batch = per_process_batch(settings.batch_size, processes)
    train_loader = DataLoader(train_set, batch_size=batch,
                              shuffle=True, drop_last=drop_last, generator=generator)
    val_loader = DataLoader(val_set, batch_size=64)
    trainable = [p for p in model.parameters() if p.requires_grad]  # CSS: not its frozen stage
    optimizer = torch.optim.Adam(trainable, lr=settings.lr)
    steps = epochs * steps_per_epoch(len(train_set), settings.batch_size, drop_last)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.5 * (1 + math.cos(math.pi * min(step, steps) / steps)))
    return fit(model, train_loader, val_loader, loss_fn, optimizer, epochs, scheduler=scheduler,
               clip_grad_norm=10.0, checkpoint=name,
               early_stopping=EarlyStopping(patience=epochs + 1, monitor="train_loss"),
               run_config={"data": settings.data_key, "seed": settings.seed, **(run_config or {})},
               **{"progress": False, **fit_options})


FRAME_STEPS = (0, 1, 2)
"""The frame steps of the flow nets' training pairs (:class:`_Pairs`)."""


def chained_flow(flow_01: torch.Tensor, flow_12: torch.Tensor, valid_01: torch.Tensor,
                 valid_12: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The flow from frame 0 to frame 2 of two consecutive flows ``(2, H, W)`` px:

    .. math:: w_{02}(x) = w_{01}(x) + w_{12}(x + w_{01}(x)),

    ``w_12`` sampled bilinearly where ``w_01`` lands. Valid where ``valid_01``, the landing
    point is inside frame 1 and ``valid_12`` holds there (all four neighbours' weight).
    """
    landed, inside = backward_warp(flow_12, flow_01)
    still_valid, _ = backward_warp(valid_12[None].float(), flow_01)
    return flow_01 + landed, valid_01 & inside & (still_valid[0] > 0.999)


class _Pairs(Dataset):
    """Full frames of a :class:`DriveData` for the depth and flow nets.

    With ``mirror``, each item is mirrored left-right (:func:`course_lib.transforms.hflip`:
    ``u -> -u``) with probability 1/2. With ``steps`` (``"image1", "image2", "flow", "valid"``
    items of consecutive ``indices``), frame ``k`` is paired with frame ``k + s``, ``s`` drawn
    from ``steps``: ``s = 0`` gives the frame twice and zero flow (a stop), ``s = 2`` the next
    pair's second frame and the :func:`chained_flow` (the same road at twice the speed). Every
    place of the drive is then seen at several speeds, so that its look does not tell its flow
    and the net must match the two frames. Draws come from torch's global generator.
    """

    def __init__(self, data: DriveData, indices, keys, mirror: bool = False, steps=(1,)):
        if not steps or not set(steps) <= {0, 1, 2}:
            raise ValueError(f"_Pairs expects frame steps among 0, 1 and 2, got {steps}")
        self.data, self.indices, self.keys, self.mirror = data, np.asarray(indices), keys, mirror
        self.steps = tuple(steps)

    def __len__(self) -> int:
        return len(self.indices)

    def _item(self, position: int) -> dict:
        i = int(self.indices[position])
        return {key: getattr(self.data, key)[i] for key in self.keys}

    def _stepped(self, position: int, step: int) -> dict:
        i, data = int(self.indices[position]), self.data
        if step == 0:
            return {"image1": data.image1[i], "image2": data.image1[i],
                    "flow": torch.zeros_like(data.flow[i]),
                    "valid": torch.ones_like(data.valid[i])}
        flow, valid = chained_flow(data.flow[i], data.flow[i + 1], data.valid[i],
                                   data.valid[i + 1])
        return {"image1": data.image1[i], "image2": data.image2[i + 1], "flow": flow,
                "valid": valid}

    def _has_next(self, position: int) -> bool:
        """Whether the next item of ``indices`` is the next pair of the drive."""
        return (position + 1 < len(self)
                and self.indices[position + 1] == self.indices[position] + 1)

    def __getitem__(self, position: int) -> dict:
        step = (self.steps[0] if len(self.steps) == 1
                else self.steps[int(torch.randint(len(self.steps), ()))])
        if step == 2 and not self._has_next(position):
            step = 1  # the last pair has no next one to chain
        item = self._item(position) if step == 1 else self._stepped(position, step)
        return hflip(item) if self.mirror and torch.rand(()) < 0.5 else item

    def describe(self) -> dict:
        """What keys the checkpoint cache (``course_lib.fingerprint``): the items, the mirroring,
        the steps and three items as stored, not as drawn (a random draw would change the key)."""
        probes = sorted({0, len(self) // 2, len(self) - 1})
        return {"keys": list(self.keys), "indices": self.indices, "mirror": self.mirror,
                "steps": self.steps, "probes": [self._item(position) for position in probes]}


def depth_loss(model, batch) -> torch.Tensor:
    """Mean ``|y - ln Z|`` over every pixel, ``Z`` clamped to ``[NEAREST_DEPTH, SKY_DEPTH]``.

    Here the depth net's (positive) output ``y`` is read as ``ln Z``: a drive spans 1-200 m, a
    range that ``softplus`` would need hundreds of steps to reach, and relative depth errors
    are what the geometric estimator turns into relative speed errors (:func:`log_depth_to_depth`).
    """
    target = torch.log(batch["depth"].clamp(NEAREST_DEPTH, SKY_DEPTH))
    return (model(batch["image1"])[:, 0] - target).abs().mean()


def log_depth_to_depth(model, image: torch.Tensor) -> torch.Tensor:
    """Depth ``(B, H, W)`` metres of a depth net trained with :func:`depth_loss`."""
    return torch.exp(model(image)[:, 0])


def train_depth_net(helper: DriveData, data: DriveData, val_idx, settings: SpeedSettings,
                    width: int = 8, epochs: int | None = None, **fit_options):
    """A ``UNetDepth`` on a ResNet-18 of ``width`` trained on frame 1 -> ``ln`` depth on every
    item of the ``helper`` drive, validated on ``data``'s ``val_idx`` (``epochs`` default
    ``settings.depth_epochs``; ``fit_options``: ``processes`` and
    :func:`~course_lib.train.fit`'s keywords)."""
    torch.manual_seed(settings.seed)
    model = UNetDepth(resnet18(width=width))
    keys = ("image1", "depth")
    history = _train(model, "speed_depth_unet", _Pairs(helper, range(len(helper)), keys),
                     _Pairs(data, val_idx, keys), depth_loss, settings,
                     epochs or settings.depth_epochs,
                     run_config={"width": width, "target": "log", "data": settings.helper_key},
                     **fit_options)
    return model, history


def flow_loss(model, batch) -> torch.Tensor:
    """Notebook 03's multi-scale EPE over the levels the net predicts (FlowNet's weights)."""
    scales = model.multiscale(batch["image1"], batch["image2"])
    return multiscale_epe(scales, batch["flow"], batch["valid"])


FLOW_NETS = ("FlowNetC", "PWCNet")  # the flow nets of the geometric estimator


def train_flow_net(helper: DriveData, data: DriveData, val_idx, settings: SpeedSettings,
                   epochs: int | None = None, architecture: str = "FlowNetC", **fit_options):
    """A ``FlowNetC`` (``settings.width``, correlation ``D = max_displacement``, stride 1) or
    notebook 03's ``PWCNet`` (``architecture``) trained on the ``helper`` drive's true flow
    (every item) with the multi-scale EPE of notebook 03, validated on ``data``'s ``val_idx``
    (``epochs`` default ``settings.flow_epochs``), as the run ``speed_flownetc`` or
    ``speed_pwcnet``.

    The training pairs are mirrored at random (a mirrored drive is as physical as the drive:
    flow ``(-u, v)``) and paired at the frame steps :data:`FRAME_STEPS` (:class:`_Pairs`).
    Without the steps, a place of one drive is seen at one speed only, and the nets learn the
    flow from the look of the place instead of matching the frames: measured in the class
    preset, fed the same frame twice they predicted a mean flow of 2.1 (FlowNetC) and 2.5 px
    (PWC-Net) where the drive's true mean is 1.9 px; with the steps, 0.13 and 0.02 px.
    """
    if architecture not in FLOW_NETS:
        raise ValueError(f"architecture must be one of {FLOW_NETS}, got {architecture!r}")
    torch.manual_seed(settings.seed)
    model = (FlowNetC(settings.width, settings.max_displacement, stride=1)
             if architecture == "FlowNetC" else PWCNet())
    keys = ("image1", "image2", "flow", "valid")
    history = _train(model, f"speed_{architecture.lower()}",
                     _Pairs(helper, range(len(helper)), keys, mirror=True, steps=FRAME_STEPS),
                     _Pairs(data, val_idx, keys), flow_loss, settings,
                     epochs or settings.flow_epochs,
                     run_config={"augment": "hflip+steps", "data": settings.helper_key},
                     **fit_options)
    return model, history


@torch.no_grad()
def predict_batches(function, data: DriveData, keys, batch_size: int = 64) -> torch.Tensor:
    """``function(*tensors)`` over all items in batches, concatenated (no gradients)."""
    outputs = []
    for start in range(0, len(data), batch_size):
        tensors = [getattr(data, key)[start: start + batch_size] for key in keys]
        outputs.append(function(*tensors))
    return torch.cat(outputs)


def regressor_run_name(name: str, depth_key: str | None = None, tag: str = "") -> str:
    """The checkpoint name of regressor ``name`` with ``depth_key`` and a split ``tag``."""
    slug = f"speed_{name}_{depth_key or 'nodepth'}{'_' + tag if tag else ''}"
    return "".join(ch if ch.isalnum() else "_" for ch in slug.lower())


def train_regressor(name: str, data: DriveData, train_idx, val_idx, settings: SpeedSettings,
                    depth_key: str | None = None, tag: str = "", flow_net=None,
                    epochs: int | None = None, **fit_options):
    """Train regressor ``name`` (MSE in (m/s)^2) and return ``(model, history)``.

    ``depth_key``: ``None``, ``"predicted"`` or ``"true"``. ``flow_net``: a trained FlowNetC
    for the first stage of FlowNet2-CSS (frozen). ``epochs``: default
    ``settings.regressor_epochs(name)``.
    """
    torch.manual_seed(settings.seed)
    initial = float(data.speed[train_idx].mean())
    model = build_regressor(name, depth_key is not None, initial, settings.width,
                            settings.max_displacement)
    if flow_net is not None:
        model.load_flow_stage(flow_net)

    def loss_fn(model, batch):
        return F.mse_loss(regressor_output(model, name, batch), batch["speed"])

    history = _train(model, regressor_run_name(name, depth_key, tag),
                     SpeedItems(data, train_idx, depth_key), SpeedItems(data, val_idx, depth_key),
                     loss_fn, settings, epochs or settings.regressor_epochs(name),
                     run_config={"split": tag}, **fit_options)
    return model, history


@torch.no_grad()
def predict_speeds(model, name: str, data: DriveData, indices,
                   depth_key: str | None = None) -> torch.Tensor:
    """``(len(indices),)`` m/s predicted by a trained regressor."""
    model.eval()
    loader = DataLoader(SpeedItems(data, indices, depth_key), batch_size=64)
    return torch.cat([regressor_output(model, name, batch) for batch in loader])


# ----------------------------------------------------------------------------- geometry

def geometric_rows(data: DriveData, train_idx, flows: dict, depths: dict,
                   rotation: bool = True, exclude_hood: bool = True,
                   flow_quantile: float = FLOW_QUANTILE) -> dict:
    """Geometric speed of every item for every ``flow`` x ``depth`` (names -> tensors).

    ``depths`` maps names to ``(N, H, W)`` metres or to ``None`` for the constant-depth
    baseline, whose scale (the one depth, metres) is fitted by least squares on ``train_idx``.
    The pixels used are ``valid & ~hood`` (``exclude_hood=False``: ``valid``), less the
    ``flow_quantile`` with the least radial flow; ``rotation``: estimate and remove a turn
    (both as :func:`~course_lib.speed.geometric_speed`, whose defaults they are).
    Returns ``{(flow_name, depth_name): (N,) speeds}``.
    """
    results = {}
    mask = data.valid & ~data.hood if exclude_hood else data.valid
    for flow_name, flow in flows.items():
        for depth_name, depth in depths.items():
            speeds = []
            for start in range(0, len(data), 64):
                part = slice(start, start + 64)
                speeds.append(geometric_speed(flow[part], 1.0 if depth is None else depth[part],
                                              data.camera, data.fps, mask[part],
                                              rotation=rotation,
                                              flow_quantile=flow_quantile))
            speeds = torch.cat(speeds)
            if depth is None:
                speeds = speeds * fit_scale(speeds[train_idx], data.speed[train_idx])
            results[(flow_name, depth_name)] = speeds
    return results


def disparity_scaled_rows(data: DriveData, train_idx, flows: dict, depths: dict) -> dict:
    """The speed paper's own method (:func:`~course_lib.speed.disparity_scaled_flow`: mean flow
    magnitude over the mean disparity, on ``valid & ~hood``) for every ``flow`` x ``depth``
    (names -> tensors), times one factor fitted by least squares on ``train_idx``. Returns
    ``{(flow_name, depth_name): (N,) speeds}``."""
    results, mask = {}, data.valid & ~data.hood
    for flow_name, flow in flows.items():
        for depth_name, depth in depths.items():
            scaled = disparity_scaled_flow(flow, depth, mask)  # per item, so no batching
            results[(flow_name, depth_name)] = scaled * fit_scale(scaled[train_idx],
                                                                  data.speed[train_idx])
    return results


# ----------------------------------------------------------------------------- reporting

def results_table(rows: list[dict]) -> str:
    """The results as text: one line per row ``{"model", "depth", "mse", "rmse_mph"}``."""
    lines = [f"{'model':<34}{'depth':<11}{'val MSE (m/s)^2':>17}{'RMSE mph':>10}"]
    for row in rows:
        lines.append(f"{row['model']:<34}{row['depth']:<11}{row['mse']:>17.3f}"
                     f"{row['rmse_mph']:>10.2f}")
    return "\n".join(lines)


DEPTH_INPUTS = {"none": None, "predicted": "predicted", "true": "true"}
"""The depth column of the table -> the regressors' ``depth_key``."""

REGRESSOR_VARIANTS = tuple((name, depth) for name in REGRESSORS for depth in DEPTH_INPUTS
                           if not (name.startswith("NVIDIA (HSV") and depth != "none"))
"""``(regressor, depth)`` of the table's learned rows (the paper's HSV model: no depth)."""

LEAK_MODEL = "NVIDIA (raw flow)"
"""The model trained again on the paper's random split to measure the leak."""

ONE_FRAME_MODEL = "NVIDIA (one frame)"
"""The NVIDIA net on ``image1`` alone: it sees no motion, so whatever it gets right it reads
from the scenery (a probe of the shortcut, not a speed model)."""

SHORTCUT_MODELS = (ONE_FRAME_MODEL, "NVIDIA (HSV picture)", "NVIDIA (raw flow)")
"""The models compared on the two sceneries to measure the shortcut."""

SHORTCUT_VARIANTS = tuple((name, scenery) for scenery in SCENERY_MODES for name in SHORTCUT_MODELS
                          if scenery == "coupled" or name == ONE_FRAME_MODEL)
"""``(model, scenery)`` of the shortcut runs: :data:`SHORTCUT_MODELS` on both sceneries, but the
two flow models on the independent scenery are the table's rows already."""


RUNS = ("speed_depth_unet", "speed_flownetc", "speed_pwcnet",
        *(regressor_run_name(name, DEPTH_INPUTS[depth]) for name, depth in REGRESSOR_VARIANTS),
        regressor_run_name(LEAK_MODEL, tag="random"),
        *(regressor_run_name(name, tag="" if scenery == "independent" else scenery)
          for name, scenery in SHORTCUT_VARIANTS))
"""Checkpoint names of the notebook's runs, in training order."""


def train_helpers(data: DriveData, val_idx, settings: SpeedSettings,
                  helper: DriveData | None = None, **fit_options):
    """Train (or reload) the depth net and the two flow nets (:data:`FLOW_NETS`) on the helper
    drive (``helper``, rendered here when not given: :func:`drive_data` with ``road="helper"``),
    validate them on ``data``'s ``val_idx``, and store their outputs for every item of ``data``
    (:func:`add_helper_outputs`). They never see ``data``'s labels: a real dashcam video has
    no true flow or depth, so its depth and flow nets must learn them elsewhere.

    Returns ``(depth_net, flow_nets, depth_history, flow_histories)``, the flow nets and their
    histories by architecture name, every net in eval mode.
    """
    helper = helper if helper is not None else drive_data(settings, road="helper")[1]
    depth_net, depth_history = train_depth_net(helper, data, val_idx, settings, **fit_options)
    flow_nets, flow_histories = {}, {}
    for name in FLOW_NETS:
        flow_nets[name], flow_histories[name] = train_flow_net(
            helper, data, val_idx, settings, architecture=name, **fit_options)
        flow_nets[name].eval()
    depth_net.eval()
    add_helper_outputs(data, depth_net, flow_nets)
    return depth_net, flow_nets, depth_history, flow_histories


def add_helper_outputs(data: DriveData, depth_net, flow_nets: dict) -> None:
    """Store the helpers' outputs for every item in ``data.extra``: ``"predicted_depth"``
    ``(N, H, W)`` m, ``"flownet"`` and ``"pwcnet"`` ``(N, 2, H, W)`` px (the flow nets by name,
    :data:`FLOW_NETS`)."""
    data.extra["predicted_depth"] = predict_batches(
        lambda image: log_depth_to_depth(depth_net, image), data, ["image1"])
    data.extra["flownet"] = predict_batches(flow_nets["FlowNetC"], data, ["image1", "image2"])
    data.extra["pwcnet"] = predict_batches(flow_nets["PWCNet"], data, ["image1", "image2"])


def train_regressors(data: DriveData, train_idx, val_idx, settings: SpeedSettings, flow_net,
                     variants=REGRESSOR_VARIANTS, **fit_options) -> dict:
    """Train (or reload) every ``(regressor, depth)`` of ``variants`` in order; the models by
    ``(name, depth)``. Needs :func:`train_helpers`' ``data.extra["predicted_depth"]``."""
    models = {}
    for name, depth in variants:
        models[(name, depth)], _ = train_regressor(
            name, data, train_idx, val_idx, settings, DEPTH_INPUTS[depth],
            flow_net=flow_net if "CSS" in name else None, **fit_options)
    return models


def learned_rows(models: dict, data: DriveData, val_idx) -> tuple[list[dict], dict]:
    """Table rows (:func:`results_table`) and validation predictions ``(len(val_idx),)`` m/s,
    by ``(name, depth)``, of the regressors of :func:`train_regressors`."""
    rows, predictions = [], {}
    for (name, depth), model in models.items():
        predicted = predict_speeds(model, name, data, val_idx, DEPTH_INPUTS[depth])
        rows.append({"model": name, "depth": depth,
                     **speed_errors(predicted, data.speed[val_idx])})
        predictions[(name, depth)] = predicted
    return rows, predictions


def train_leak_run(data: DriveData, settings: SpeedSettings, **fit_options):
    """:data:`LEAK_MODEL` trained on the paper's random split (seed 0, 20 % validation);
    returns ``(model, (train_idx, val_idx))``."""
    split = random_split(len(data), 0.2, seed=0)
    model, _ = train_regressor(LEAK_MODEL, data, *split, settings, tag="random", **fit_options)
    return model, split


def train_shortcut_runs(data: DriveData, settings: SpeedSettings, **fit_options) -> dict:
    """The shortcut runs (:data:`SHORTCUT_VARIANTS`) on the notebook's block split; ``data``
    is the notebook's drive (``settings.scenery``, independent), and the coupled drive is
    rendered here. Returns ``{(model, scenery): (model, DriveData)}``."""
    train_idx, val_idx = block_split(len(data), 0.2, num_blocks=settings.num_blocks,
                                     gap=settings.gap, seed=0)
    drives = {settings.scenery: (settings, data)}
    runs = {}
    for name, scenery in SHORTCUT_VARIANTS:
        if scenery not in drives:
            other = dataclasses.replace(settings, scenery=scenery)
            drives[scenery] = (other, drive_data(other)[1])
        run_settings, run_data = drives[scenery]
        tag = "" if scenery == "independent" else scenery
        model, _ = train_regressor(name, run_data, train_idx, val_idx, run_settings, tag=tag,
                                   **fit_options)
        runs[(name, scenery)] = (model, run_data)
    return runs


def train_all(settings: SpeedSettings | None = None, data: DriveData | None = None,
              processes: int = 1, **fit_options) -> dict:
    """Train (or reload) the notebook's runs in its order; the models by checkpoint name
    (:data:`RUNS`).

    ``data``: the settings' drive (:func:`drive_data`), rendered here when not given. The
    block split is the notebook's (``settings.num_blocks``, ``settings.gap``, seed 0).
    """
    settings = settings or speed_settings()
    data = data if data is not None else drive_data(settings)[1]
    train_idx, val_idx = block_split(len(data), 0.2, num_blocks=settings.num_blocks,
                                     gap=settings.gap, seed=0)
    options = {"processes": processes, **fit_options}
    depth_net, flow_nets, _, _ = train_helpers(data, val_idx, settings, **options)
    regressors = train_regressors(data, train_idx, val_idx, settings, flow_nets["FlowNetC"], **options)
    leaky, _ = train_leak_run(data, settings, **options)
    shortcut = train_shortcut_runs(data, settings, **options)
    models = {"speed_depth_unet": depth_net, "speed_flownetc": flow_nets["FlowNetC"],
              "speed_pwcnet": flow_nets["PWCNet"]}
    models.update({regressor_run_name(name, DEPTH_INPUTS[depth]): model
                   for (name, depth), model in regressors.items()})
    models[regressor_run_name(LEAK_MODEL, tag="random")] = leaky
    models.update({regressor_run_name(name, tag="" if scenery == "independent" else scenery): model
                   for (name, scenery), (model, _) in shortcut.items()})
    return models


def prepare_video(dataset, size: tuple[int, int], rows: tuple[int, int], count: int) -> DriveData:
    """The first ``count`` items of a real video dataset (``image1, image2, speed``, e.g.
    ``CommaSpeed``; all of them, with a warning, if it holds fewer) resized to ``size``, with
    Farneback and DIS flow. It has no true flow or
    depth: ``flow`` is zero, ``depth`` is ``inf`` and ``valid`` False, so that only the
    regressors without depth use it."""
    parts = {key: [] for key in ("image1", "image2", "farneback", "dis", "speed")}
    for index in range(capped_count(count, len(dataset), f"{type(dataset).__name__} frame pairs")):
        sample = dataset[index]
        pair = [F.interpolate(sample[key][None], size=size, mode="bilinear", antialias=True,
                              align_corners=False)[0] for key in ("image1", "image2")]
        parts["image1"].append(pair[0])
        parts["image2"].append(pair[1])
        parts["farneback"].append(farneback(*pair))
        parts["dis"].append(dis(*pair))
        parts["speed"].append(sample["speed"])
    stacked = {key: torch.stack(values) for key, values in parts.items()}
    n = len(stacked["speed"])
    return DriveData(**stacked, flow=torch.zeros(n, 2, *size),
                     depth=torch.full((n, *size), torch.inf),
                     valid=torch.zeros(n, *size, dtype=torch.bool),
                     hood=torch.zeros(n, *size, dtype=torch.bool), rows=tuple(rows), camera=None,
                     fps=20.0)
