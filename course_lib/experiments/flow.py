"""The learned-flow experiments of notebook 03: FlowNetS, FlowNetC, FlowNet2-CSS and PWCNet.

One definition of the training configuration, shared by the notebook, the command line
(``python -m course_lib.experiments 03``) and ``benchmarks/flownet.py``, so that the runs the
command line trains are the very cache entries the notebook reloads:

* :func:`settings`: the sizes of the active preset (:class:`FlowSettings`);
* :func:`flow_data`: the FlyingShapes training, validation and test sets, rendered once; half
  of the training and validation pairs, and a second copy of the test scenes, are seen by
  imperfect cameras (:data:`HARD_FLOW`);
* :func:`flow_loss`: the multi-scale EPE and the full-resolution EPE from one forward pass;
* :func:`train_flownet`: Adam with a linear learning-rate warm-up
  (:func:`course_lib.train.warmup_cosine` without the decay) and gradient clipping (the recipe
  of notebook 03, section 5) through :func:`course_lib.train.fit`;
* :func:`stacked_on`: FlowNet2-CSS on top of a trained FlowNetC;
* :func:`train_all`: the five runs of the notebook in its order (S, C, CSS stage 2, stage 3,
  PWCNet).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch
from torch.utils.data import DataLoader

from course_lib import config
from course_lib.datasets.flying_shapes import FlyingShapes
from course_lib.datasets.procedural import HardShare
from course_lib.losses.flow import multiscale_epe
from course_lib.metrics.flow import epe
from course_lib.models.flownet import FlowNet2CSS, FlowNetC
from course_lib.models.registry import build
from course_lib.train import History, fit, training_loader, warmup_cosine

__all__ = ["FlowData", "FlowSettings", "HARD_FLOW", "CHAIRS_SPLIT", "RUNS", "build_flownet",
           "flow_data", "flow_loss", "net_settings", "settings", "stacked_on", "train_all",
           "train_flownet"]

RUNS = ("flownets", "flownetc", "flownet2css_stage2", "flownet2css_stage3", "pwcnet")
"""Checkpoint names of the notebook's runs, in training order."""
# Real-camera nuisances of the hard pairs (FlyingShapes options, pixels only): frame 2 20 %
# brighter (the exposure changed) and sensor noise of 3 % of the range on both frames.
HARD_FLOW = {"brightness_change": 0.2, "noise_std": 0.03}
CHAIRS_SPLIT = (22232, 640)
"""Flying Chairs' training and test pairs (Dosovitskiy et al. 2015, 512 x 384): the full preset
renders as many FlyingShapes pairs at that size, with the FlowNets at their published width."""


@dataclass(frozen=True)
class FlowSettings:
    """Sizes and training settings of notebook 03 (pixels, samples, epochs, optimizer steps)."""

    size: tuple[int, int]          # (H, W), multiples of 64
    n_train: int
    n_val: int
    n_test: int
    width: float                   # channel multiplier of every FlowNet
    displacement: int              # correlation D, in feature pixels (1/8 resolution)
    epochs: int                    # FlowNetS and FlowNetC
    stage_epochs: int              # each stacked S network of FlowNet2-CSS
    warmup: int                    # optimizer steps of the linear learning-rate warm-up
    batch_size: int = 8            # the global batch (fit shares it out under torchrun)
    val_batch_size: int = 16
    lr: float = 1e-3
    clip_grad_norm: float = 10.0
    seeds: tuple[int, int, int] = (1, 2, 3)  # training, validation, test
    hard_fraction: float = 0.5     # share of training and validation pairs seen with HARD_FLOW
    seed: int = 0                  # initial weights and batch order of train_all's runs


def settings() -> FlowSettings:
    """The settings of the active preset (``COURSE_PRESET``)."""
    return FlowSettings(size=config.choose(tiny=(64, 64), class_=(128, 128), full=(384, 512)),
                        n_train=config.choose(tiny=48, class_=1600, full=CHAIRS_SPLIT[0]),
                        n_val=config.choose(tiny=16, class_=100, full=CHAIRS_SPLIT[1]),
                        n_test=config.choose(tiny=16, class_=100, full=CHAIRS_SPLIT[1]),
                        width=config.choose(tiny=0.125, class_=0.25, full=1.0),
                        displacement=config.choose(tiny=2, class_=4, full=10),
                        epochs=config.choose(tiny=3, class_=6, full=60),
                        stage_epochs=config.choose(tiny=2, class_=3, full=30),
                        warmup=config.choose(tiny=4, class_=200, full=2000))


@dataclass
class FlowData:
    """The sets as lists of sample dicts (``test_hard_set``: the test scenes seen with
    :data:`HARD_FLOW`), and the loaders that :func:`fit` iterates."""

    train_set: list
    val_set: list
    test_set: list
    test_hard_set: list
    train_loader: DataLoader
    val_loader: DataLoader


def _render(count: int, seed: int, size, hard_fraction: float = 0.0, keep: bool = True):
    """Scenes ``0 ... count - 1`` of ``seed``; the scenes of ``spread_share(count, hard_fraction)``
    (every second one for a half) are seen with :data:`HARD_FLOW`. The nuisances change the
    pixels only, so a hard scene has the same flow as its clean version. ``keep``: rendered
    now into a list, else a dataset that renders each pair when asked (the full preset)."""
    clean = FlyingShapes(count, size=size, seed=seed)
    hard = FlyingShapes(count, size=size, seed=seed, **HARD_FLOW)
    scenes = HardShare(clean, hard, hard_fraction)
    return list(scenes) if keep else scenes


def flow_data(settings: FlowSettings) -> FlowData:
    """Render the sets once (the training set on the fly in the full preset; seeds 1, 2, 3; ``settings.hard_fraction`` of the training and
    validation pairs hard, the test set clean and hard) and build the loaders."""
    train_seed, val_seed, test_seed = settings.seeds
    train_set = _render(settings.n_train, train_seed, settings.size, settings.hard_fraction,
                        keep=config.keeps_rendered_data())
    val_set = _render(settings.n_val, val_seed, settings.size, settings.hard_fraction)
    test_set = _render(settings.n_test, test_seed, settings.size)
    test_hard_set = _render(settings.n_test, test_seed, settings.size, hard_fraction=1.0)
    return FlowData(train_set, val_set, test_set, test_hard_set,
                    training_loader(train_set, settings.batch_size),
                    DataLoader(val_set, batch_size=settings.val_batch_size))


def flow_loss(model, batch) -> dict[str, torch.Tensor]:
    """Multi-scale EPE (the training objective) and the EPE in pixels, from one forward pass.

    In training mode a FlowNet returns its five predictions (px / 20, finest first), PWCNet its
    three (1/4, 1/8, 1/16); in eval mode (validation) we ask for the same list with
    ``model.multiscale``. Each level gets FlowNet's weight for its scale (PWC-Net uses the same
    ones). The finest prediction upsampled x4 and times 20 is the full-resolution flow in
    pixels, whose EPE over the valid pixels is the metric ``epe`` (recorded as ``val_epe``).
    """
    image1, image2 = batch["image1"], batch["image2"]
    scales = model(image1, image2) if model.training else model.multiscale(image1, image2)
    flow = model.upsample(scales[0])
    return {"loss": multiscale_epe(scales, batch["flow"], batch["valid"]),
            "epe": epe(flow, batch["flow"], batch["valid"])}


def net_settings(settings: FlowSettings) -> dict[str, dict]:
    """Each network's constructor settings: the FlowNets at the settings' width (correlation
    stride 1), PWCNet at its own small sizes (4 levels, cost volumes of radius 4)."""
    correlation = dict(width=settings.width, max_displacement=settings.displacement, stride=1)
    return {"FlowNetS": dict(width=settings.width), "FlowNetC": correlation,
            "FlowNet2-CSS": correlation, "PWCNet": {}}


def build_flownet(name: str, settings: FlowSettings) -> torch.nn.Module:
    """The network ``name`` (a key of :func:`net_settings`), built by
    :func:`course_lib.models.build`."""
    return build(name, **net_settings(settings)[name])


def stacked_on(flownetc: FlowNetC, settings: FlowSettings) -> FlowNet2CSS:
    """A FlowNet2-CSS whose first network is a copy of the trained ``flownetc``.

    The two S networks are initialised right after ``config.seed_everything(settings.seed)``:
    their initial weights are part of the cache key, so they must not depend on whether FlowNetC
    was just trained (which draws random numbers) or reloaded.
    """
    config.seed_everything(settings.seed)
    css = build_flownet("FlowNet2-CSS", settings)
    css.flownetc.load_state_dict(flownetc.state_dict())
    return css


def train_flownet(model: torch.nn.Module, name: str, epochs: int, data: FlowData,
                  settings: FlowSettings, parameters=None, **fit_options) -> History:
    """Adam, a linear warm-up over ``settings.warmup`` steps (then the full rate to the end:
    ``final=1``), clipping, :func:`fit` as ``name``.

    ``parameters``: what the optimizer trains (default: all of the model's).
    """
    optimizer = torch.optim.Adam(model.parameters() if parameters is None else parameters,
                                 lr=settings.lr)
    ramp = torch.optim.lr_scheduler.LambdaLR(optimizer, functools.partial(
        warmup_cosine, warmup=settings.warmup, total=epochs * len(data.train_loader), final=1.0))
    return fit(model, data.train_loader, data.val_loader, flow_loss, optimizer, epochs,
               scheduler=ramp, clip_grad_norm=settings.clip_grad_norm, checkpoint=name,
               **fit_options)


def train_all(chosen: FlowSettings | None = None, data: FlowData | None = None,
              **fit_options) -> dict[str, torch.nn.Module]:
    """Train (or reload) the notebook's five runs in its order; the trained models by name.

    ``chosen``: the settings (default: :func:`settings`, the active preset's). Each model
    starts from ``config.seed_everything(chosen.seed)`` (0, as in the notebook); FlowNet2-CSS
    starts from the trained FlowNetC and trains its two S networks one after the other; PWCNet
    trains with FlowNetS's recipe and number of steps.
    """
    chosen = chosen or settings()
    data = data or flow_data(chosen)
    models = {}
    for name, checkpoint in (("FlowNetS", "flownets"), ("FlowNetC", "flownetc")):
        config.seed_everything(chosen.seed)
        models[name] = build_flownet(name, chosen)
        train_flownet(models[name], checkpoint, chosen.epochs, data, chosen, **fit_options)
    css = stacked_on(models["FlowNetC"], chosen)
    for stage in (2, 3):
        config.seed_everything(chosen.seed)
        train_flownet(css, f"flownet2css_stage{stage}", chosen.stage_epochs, data, chosen,
                      parameters=css.train_stage(stage), **fit_options)
    models["FlowNet2-CSS"] = css
    config.seed_everything(chosen.seed)
    models["PWCNet"] = build_flownet("PWCNet", chosen)
    train_flownet(models["PWCNet"], "pwcnet", chosen.epochs, data, chosen, **fit_options)
    return models
