"""Notebook 06's drives and the nets trained on them, for :mod:`course_lib.experiments.speed`
(which re-exports these names): a drive rendered with its classical flows (:func:`drive_data`),
the training recipe of every run on a drive (:func:`train_on_drive`), and the geometric
estimator's learned parts, a depth net and two flow nets trained on the helper drive
(:func:`train_helpers`), whose answers are added to a drive (:func:`add_helper_outputs`).
``settings`` is a :class:`course_lib.experiments.speed.SpeedSettings`.
"""

from __future__ import annotations

import torch

from course_lib.classical import dis, farneback
from course_lib.datasets import DrivePairs, render_drive
from course_lib.experiments.flow import flow_loss
from course_lib.losses import log_depth_l1
from course_lib.metrics import predict_batches
from course_lib.models import build
from course_lib.train import EarlyStopping, fit_adam_cosine
from course_lib.transforms import hflip

__all__ = ["SKY_DEPTH", "NEAREST_DEPTH", "CLASSICAL_FLOWS", "FRAME_STEPS", "drive_data",
           "train_on_drive", "depth_loss", "train_helpers", "add_helper_outputs"]

SKY_DEPTH, NEAREST_DEPTH = 200.0, 1.2  # metres: the depth net's range (ln Z stays positive)
CLASSICAL_FLOWS = {"farneback": farneback, "dis": dis}  # a DriveData's estimated flows
FRAME_STEPS = (0, 1, 2)  # the frame steps of the flow nets' training pairs (DrivePairs)


def drive_data(settings, progress=None, road: str = "measured"):
    """``(DrivingSequence, DriveData)`` of a drive of ``course_lib.experiments.speed.ROADS``
    with the hood, the settings' scenery and the :data:`CLASSICAL_FLOWS`
    (``course_lib.datasets.render_drive``)."""
    seed, knots, _ = settings.drive(road)
    return render_drive(settings.num_frames, settings.size, seed, knots, settings.scenery,
                        settings.rows, CLASSICAL_FLOWS, progress)


def train_on_drive(model, name: str, train_set, val_set, loss_fn, settings, epochs: int,
                   road: str = "measured", run_config=None, **fit_options):
    """Train ``model`` as run ``name`` on items of a drive of ``settings`` (``road``, which
    names the data in the cache): :func:`course_lib.train.fit_adam_cosine`, clipping at 10,
    the best epoch by the *training* loss (the validation numbers stay honest)."""
    return fit_adam_cosine(model, train_set, val_set, loss_fn, epochs=epochs,
                           batch_size=settings.batch_size, lr=settings.lr, seed=settings.seed,
                           val_batch_size=64, clip_grad_norm=10.0, checkpoint=name,
                           early_stopping=EarlyStopping(patience=epochs + 1, monitor="train_loss"),
                           run_config={"data": settings.drive(road)[2], "seed": settings.seed,
                                       **(run_config or {})}, **fit_options)


def depth_loss(model, batch) -> torch.Tensor:
    """:func:`course_lib.losses.log_depth_l1` of the net's ``ln Z`` on frame 1, ``Z`` in
    ``[NEAREST_DEPTH, SKY_DEPTH]`` (relative depth errors become relative speed errors)."""
    return log_depth_l1(model(batch["image1"])[:, 0], batch["depth"], NEAREST_DEPTH, SKY_DEPTH)


def train_helpers(data, val_idx, settings, **fit_options):
    """Train (or reload) the geometric estimator's nets on every item of the helper drive (a
    dashcam video has no true flow or depth), validated on ``data``'s ``val_idx``, then
    :func:`add_helper_outputs` to ``data``: a ``UNet`` on a ResNet-18 of width 8, frame 1 ->
    ``ln Z`` (:func:`depth_loss`), and a FlowNetC and a PWCNet (notebook 03's multi-scale EPE,
    :func:`course_lib.experiments.flow.flow_loss`) on pairs mirrored at random and stepped by
    :data:`FRAME_STEPS` (without the steps they learn a place's flow from its look: notebook
    06, section 4). Returns ``(depth_net, flow_nets,
    depth_history, flow_histories)`` by name, every net in eval mode."""
    helper = drive_data(settings, road="helper")[1]
    torch.manual_seed(settings.seed)
    depth_net = build("UNet", encoder=build("ResNet-18", width=8))
    keys = ("image1", "depth")
    depth_history = train_on_drive(depth_net, "speed_depth_unet",
                                   DrivePairs(helper, range(len(helper)), keys),
                                   DrivePairs(data, val_idx, keys), depth_loss, settings,
                                   settings.depth_epochs, "helper", {"width": 8, "target": "log"},
                                   **fit_options)
    flow_nets, flow_histories, keys = {}, {}, ("image1", "image2", "flow", "valid")
    for name, options in {"FlowNetC": dict(width=settings.width, stride=1,
                                           max_displacement=settings.max_displacement),
                          "PWCNet": {}}.items():
        torch.manual_seed(settings.seed)
        flow_nets[name] = build(name, **options)
        pairs = DrivePairs(helper, range(len(helper)), keys, mirror=hflip, steps=FRAME_STEPS)
        flow_histories[name] = train_on_drive(
            flow_nets[name], f"speed_{name.lower()}", pairs, DrivePairs(data, val_idx, keys),
            flow_loss, settings, settings.flow_epochs, "helper", {"augment": "hflip+steps"},
            **fit_options)
        flow_nets[name].eval()
    depth_net.eval()
    add_helper_outputs(data, depth_net, flow_nets)
    return depth_net, flow_nets, depth_history, flow_histories


def add_helper_outputs(data, depth_net, flow_nets: dict) -> None:
    """Store every item's ``"predicted_depth"`` ``Z = exp(y)`` ``(N, H, W)`` m and ``"flownet"``
    and ``"pwcnet"`` flow ``(N, 2, H, W)`` px in ``data.extra``."""
    frames = [data.image1, data.image2]
    data.extra["predicted_depth"] = predict_batches(
        lambda image: torch.exp(depth_net(image)[:, 0]), frames[:1])
    data.extra["flownet"] = predict_batches(flow_nets["FlowNetC"], frames)
    data.extra["pwcnet"] = predict_batches(flow_nets["PWCNet"], frames)
