"""Every model of the course by the name the notebooks print: ``build("FlowNetC", width=0.5)``.

One registry instead of an if-chain per notebook, as torchvision's ``get_model``. ``build``
passes its settings to the model's constructor unchanged (a setting the model does not take
is a ``TypeError``), so a notebook keeps one table of settings per model and one call.

``seed`` draws the initial weights from ``torch.manual_seed(seed)`` inside
``torch.random.fork_rng``: the same call gives the same weights whatever ran before, and the
random numbers of everything else (data order, dropout) are left as they were. The checkpoint
cache keys a run by its initial weights, so a model built with a seed keys the same run in a
fresh kernel and in the middle of a notebook, without ``config.seed_everything`` before it.
"""

from __future__ import annotations

import importlib

import torch
from torch import nn

__all__ = ["MODELS", "build"]

MODELS = {
    "LeNet": "cnn.LeNet",
    "FlowNetS": "flownet.FlowNetS", "FlowNetC": "flownet.FlowNetC",
    "FlowNet2-CSS": "flownet.FlowNet2CSS", "PWCNet": "pwcnet.PWCNet",
    "DispNetS": "dispnet.DispNetS", "DispNetC": "dispnet.DispNetC",
    "CostVolumeStereo": "costvolume.CostVolumeStereo",
    "ResNet-18": "resnet.resnet18", "ResNet-34": "resnet.resnet34", "ResNet-50": "resnet.resnet50",
    "DenseNet-121": "densenet.densenet121", "DenseNet-169": "densenet.densenet169",
    "ResNet-FC": "depth.ResNetFCBaseline", "UNet": "depth.UNetDepth", "FPN": "depth.FPNDepth",
    "Multi-scale": "depth.MultiScaleDepth", "DenseDepth": "depth.DenseDepth",
    "R-CNN": "detection.RCNN", "Fast R-CNN": "detection.FastRCNN",
    "Faster R-CNN": "detection.FasterRCNN",
    "NVIDIA": "speed.NvidiaSpeedNet", "FlowSpeedNet": "speed.FlowSpeedNet",
    "SceneFlowNet": "sceneflow.SceneFlowNet", "SceneFlowRefinement": "sceneflow.SceneFlowRefinement",
}
"""Name -> ``module.constructor`` inside :mod:`course_lib.models` (imported when first built)."""


def _constructor(name: str):
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; course_lib.models builds {sorted(MODELS)}")
    module, constructor = MODELS[name].split(".")
    return getattr(importlib.import_module(f"course_lib.models.{module}"), constructor)


def build(name: str, *, seed: int | None = None, **settings) -> nn.Module:
    """The model ``name`` of :data:`MODELS`, built with ``settings`` (its constructor's
    keyword arguments); with ``seed``, its initial weights depend on nothing else."""
    constructor = _constructor(name)
    if seed is None:
        return constructor(**settings)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return constructor(**settings)
