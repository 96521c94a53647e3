"""The monocular-depth experiments of notebook 04, each one function call.

One definition of the training configuration, shared by the notebook, the command line
(``python -m course_lib.experiments 04``) and ``benchmarks/depth_table.py``, so that the runs
the command line trains are the very cache entries the notebook reloads:

* :func:`depth_sizes`, :func:`depth_settings` and :func:`depth_data`: the sizes of the active
  preset, the training settings and the rendered (or NYU) sets;
* :func:`train_depth_model`: one (model, loss) run, Adam with a cosine decay, through
  :func:`course_lib.train.fit` with a checkpoint name;
* :func:`train_on_subset`: the same UNet on a small subset of the rooms (overfitting);
* :func:`train_comparison` and :func:`compare_models`: every (model, loss) pair of the depth
  paper's comparison, trained, then tested in a :class:`DepthComparison` (the report's Table 1,
  the smooth-L1-trained models under three test metrics; the models x training losses of its
  first experiment; and the standard metrics of :mod:`course_lib.metrics.depth`);
* :func:`train_without_augmentation` and :func:`train_with_random_head`: the runs of the
  dataset-bias and frozen-head experiments;
* :func:`train_all`: all of the notebook's runs (:data:`RUNS`) in its order;
* :func:`flip_test` measures the dataset bias ("the top of the image is far");
  :func:`integer_target_metrics`, :func:`epoch_loss` and :func:`frozen_parts` put numbers on
  the pitfalls found in the paper's code.

The class preset reloads finished runs from the checkpoint cache instead of training again.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Subset

from course_lib import config, transforms
from course_lib.datasets.base import capped_count, sample_index
from course_lib.datasets.real import NYUDepthV2
from course_lib.datasets.scenes3d import IndoorScenes
from course_lib.losses.depth import (CODE_BETA, PIXEL_LOSSES, dense_depth_loss,
                                     masked_smooth_l1, scale_invariant_log_loss)
from course_lib.metrics.depth import METRIC_NAMES, depth_metrics
from course_lib.metrics.evaluation import evaluate_depth, predict_depth
from course_lib.models.densenet import densenet121, densenet169
from course_lib.models.depth import (MIN_DEPTH, DenseDepth, FPNDepth, MultiScaleDepth,
                                     ResNetFCBaseline, UNetDepth)
from course_lib.models.resnet import resnet18
from course_lib.train import History, fit, per_process_batch, steps_per_epoch, training_loader

__all__ = ["PAPER_MODELS", "MODEL_NAMES", "PAPER_LOSSES", "LOSSES", "DEPTH_SAMPLE_KEYS", "RUNS",
           "PreparedSet", "vertically_flipped", "build_model", "predictions", "make_loss_fn",
           "DepthSizes", "depth_sizes", "TrainSettings", "depth_settings", "VAL_SHARE", "DepthData",
           "depth_data", "run_name", "train_depth_model", "train_on_subset",
           "smooth_l1_per_image", "REPORT_COLUMNS", "DepthComparison", "paper_runs",
           "train_comparison", "compare_models", "train_without_augmentation",
           "train_with_random_head", "train_all", "flip_test", "integer_target_metrics",
           "epoch_loss", "frozen_parts", "evaluate_depth", "predict_depth"]

PAPER_MODELS = ("ResNet-FC", "UNet", "FPN", "Multi-scale")
MODEL_NAMES = PAPER_MODELS + ("DenseDepth",)
PAPER_LOSSES = ("L1", "L2", "smooth-L1")
LOSSES = {**PIXEL_LOSSES, "DenseDepth": dense_depth_loss,
          "scale-invariant": scale_invariant_log_loss}
DEPTH_SAMPLE_KEYS = ("image", "depth", "valid")  # what PreparedSet keeps of a sample


# ----------------------------------------------------------------------------- data


class PreparedSet(Dataset):
    """A depth dataset whose samples are rendered (or read) once, kept, and then augmented.

    Only ``image, depth, valid`` are kept. ``transform(sample, rng)`` (e.g.
    ``course_lib.transforms.depth_paper_recipe()``) is applied to a fresh copy of the sample
    dict at every access, with ``rng = np.random.default_rng([seed, index, k])`` for the
    ``k``-th access of that index: each epoch sees new random augmentations, and a rerun sees
    the same ones (with ``num_workers=0``, as the course's loaders use). A sample is produced
    only when first asked for: a run reloaded from its checkpoint never renders its training set.
    ``keep=False`` produces the sample again at every access (a set too large to keep).
    """

    def __init__(self, dataset: Dataset, transform=None, seed: int = 0, keep: bool = True):
        self.dataset, self.transform, self.seed, self.keep = dataset, transform, seed, keep
        self._samples: dict[int, dict] = {}
        self._accesses: dict[int, int] = {}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict:
        index = sample_index(index, len(self), "PreparedSet")
        sample = self._samples.get(index)
        if sample is None:
            sample = self.dataset[index]
            missing = [key for key in DEPTH_SAMPLE_KEYS if key not in sample]
            if missing:
                raise KeyError(f"{type(self.dataset).__name__} samples lack {missing}; a depth "
                               f"dataset returns {DEPTH_SAMPLE_KEYS}")
            sample = {key: sample[key] for key in DEPTH_SAMPLE_KEYS}
            if self.keep:
                self._samples[index] = sample
        sample = dict(sample)
        if self.transform is None:
            return sample
        access = self._accesses.get(index, 0)
        self._accesses[index] = access + 1
        return self.transform(sample, np.random.default_rng([self.seed, index, access]))

    def restart(self) -> None:
        """Count accesses from 0 again: the next epoch sees the first epoch's augmentations."""
        self._accesses.clear()

    def describe(self) -> dict:
        """The wrapped dataset, the seed and the transform, for the checkpoint cache."""
        return {"class": f"{type(self).__module__}.{type(self).__qualname__}",
                "arguments": {"dataset": self.dataset}, "seed": self.seed, "options": {},
                "transform": self.transform}


def vertically_flipped(sample: dict, rng: np.random.Generator | None = None) -> dict:
    """The sample upside down: image, depth and mask flipped along the rows (a transform)."""
    return {"image": sample["image"].flip(-2), "depth": sample["depth"].flip(-2),
            "valid": sample["valid"].flip(-2)}


# ----------------------------------------------------------------------------- models


def build_model(name: str, input_size, width: int = 16) -> nn.Module:
    """One of :data:`MODEL_NAMES`, sized by ``width`` (64 = the papers' ImageNet encoders).

    ``width`` is the ResNet-18 width (UNet, FPN, ResNet-FC), Eigen's first-layer channels / 6
    scaled alike, and the DenseNet stem (growth rate ``width / 2``). DenseDepth uses
    DenseNet-169 at ``width >= 64`` (the paper's) and DenseNet-121 below, where the depth of
    169 costs CPU time without helping the small synthetic task.
    """
    if name == "ResNet-FC":
        return ResNetFCBaseline(input_size, width=width, hidden=16 * width)
    if name == "UNet":
        return UNetDepth(resnet18(width=width))
    if name == "FPN":
        return FPNDepth(resnet18(width=width), pyramid_channels=4 * width,
                        segmentation_channels=2 * width)
    if name == "Multi-scale":
        return MultiScaleDepth(input_size, width=width, hidden=16 * width, fine_channels=width)
    if name == "DenseDepth":
        encoder = densenet169 if width >= 64 else densenet121
        return DenseDepth(encoder(growth_rate=max(width // 2, 4), num_init_features=width))
    raise ValueError(f"unknown depth model {name!r}; expected one of {MODEL_NAMES}")


def predictions(model: nn.Module, image: torch.Tensor) -> list[torch.Tensor]:
    """A model's outputs as a list, finest first (one entry for single-scale models)."""
    output = model(image)
    return output if isinstance(output, list) else [output]


def make_loss_fn(loss: str, beta: float = CODE_BETA):
    """``loss_fn(model, batch)`` for :func:`course_lib.train.fit`: ``loss`` summed over scales.

    ``loss``: a key of :data:`LOSSES`; ``beta``: the smooth-L1 threshold in metres.
    """
    if loss not in LOSSES:
        raise ValueError(f"unknown depth loss {loss!r}; expected one of {sorted(LOSSES)}")
    criterion = (functools.partial(LOSSES[loss], beta=beta) if loss == "smooth-L1"
                 else LOSSES[loss])

    def loss_fn(model, batch):
        return sum(criterion(output, batch["depth"], batch["valid"])
                   for output in predictions(model, batch["image"]))

    return loss_fn


# ----------------------------------------------------------------------------- train / test


@dataclass(frozen=True)
class DepthSizes:
    """The data of notebook 04: image size (H, W) in pixels and the number of rooms per set."""

    size: tuple[int, int]
    n_train: int
    n_val: int
    n_test: int
    n_small: int        # the small training subset of the overfitting experiment
    small_epochs: int   # its epochs (many: a small set is memorised)


def depth_sizes() -> DepthSizes:
    """The sizes of the active preset (``COURSE_PRESET``)."""
    return DepthSizes(size=config.choose(tiny=(48, 64), class_=(64, 80), full=(240, 320)),
                      n_train=config.choose(tiny=48, class_=960, full=20000),
                      n_val=config.choose(tiny=8, class_=48, full=654),
                      n_test=config.choose(tiny=16, class_=96, full=654),
                      n_small=config.choose(tiny=16, class_=48, full=480),
                      small_epochs=config.choose(tiny=4, class_=80, full=40))


@dataclass(frozen=True)
class TrainSettings:
    """What a depth run needs besides the data: sizes, schedule and the cache key of the data."""

    input_size: tuple[int, int]
    width: int = 16
    epochs: int = 8
    batch_size: int = 16  # the global batch (all processes together)
    lr: float = 1e-3
    data_key: str = ""  # describes the datasets, so that other data never reuses a checkpoint
    seed: int = 0


def depth_settings(sizes: DepthSizes, source: str = "IndoorScenes", seed: int = 0) -> TrainSettings:
    """The training settings of the active preset for the data ``sizes`` of ``source``.

    ``seed`` sets the initial weights, the batch order and the augmentation of every run;
    the notebook uses 0, ``benchmarks/depth_table.py --seed 1`` reruns the comparison with 1.
    """
    return TrainSettings(input_size=sizes.size, width=config.choose(tiny=8, class_=16, full=64),
                         epochs=config.choose(tiny=2, class_=8, full=20),
                         batch_size=config.choose(tiny=16, class_=8, full=16),
                         lr=config.choose(tiny=3e-3, class_=2e-3, full=1e-3),
                         data_key=f"{source}-{sizes.size}-{sizes.n_train}-{sizes.n_val}-"
                                  f"{sizes.n_test}", seed=seed)


VAL_SHARE = 0.2
"""The largest share of a real training split that :func:`depth_data` holds out for validation
when the split is smaller than the preset's training and validation rooms together."""


@dataclass
class DepthData:
    """The sets of notebook 04 as the models see them, and the raw test rooms for the figures.

    ``train_set`` carries the paper's augmentation (ending in ImageNet normalisation),
    ``plain_train_set`` the same rooms only normalised; ``val_set`` and ``test_set`` are
    normalised, ``test_raw`` is the test set before normalisation (images in [0, 1]).
    """

    source: str
    train_raw: Dataset
    val_raw: Dataset
    test_raw: Dataset
    train_set: Dataset
    plain_train_set: Dataset
    val_set: Dataset
    test_set: Dataset


def depth_data(sizes: DepthSizes, seed: int = 0, nyu_file=None,
               synthetic: bool = False) -> DepthData:
    """NYU Depth v2 when its file is under the data root (and not ``synthetic``), else rendered
    ``IndoorScenes``.

    Training and validation rooms come from one source (seed 0), the test rooms from another
    (seed 1). Rooms are rendered on first use and then kept (:class:`PreparedSet`). ``seed``
    seeds the augmentation of the training set (one seed per comparison, as the settings').

    The validation rooms are the last ``sizes.n_val`` of the training source and the training
    rooms its first ``sizes.n_train``. A real split holds what it holds (NYU Depth v2's official
    train split: 795 images, its test split 654): where it is smaller than the preset's
    training and validation rooms together, at most :data:`VAL_SHARE` of it is held out for
    validation and the training rooms are the rest, capped at the request, so the two never
    overlap and no index passes the end. Each set that gets fewer rooms than the preset asks
    for says so in one warning line (:func:`course_lib.datasets.base.capped_count`).
    """
    nyu_file = Path(nyu_file or config.data_root() / "nyu_depth_v2" / "nyu_depth_v2_labeled.mat")
    if nyu_file.exists() and not synthetic:
        resize = transforms.Resize(sizes.size)
        train_source = NYUDepthV2(nyu_file, split="train", transform=resize)
        test_source = NYUDepthV2(nyu_file, split="test", transform=resize)
    else:
        train_source = IndoorScenes(sizes.n_train + sizes.n_val, sizes.size, seed=0)
        test_source = IndoorScenes(sizes.n_test, sizes.size, seed=1)
    title = getattr(train_source, "TITLE", type(train_source).__name__)
    available, n_val = len(train_source), sizes.n_val
    if sizes.n_train + sizes.n_val > available:  # a real split smaller than the preset
        n_val = capped_count(n_val, max(1, int(available * VAL_SHARE)),
                             f"{title} validation rooms (at most {VAL_SHARE:.0%} of the "
                             f"{available} images of its train split)")
    n_train = capped_count(sizes.n_train, available - n_val,
                           f"{title} training rooms ({available} in its train split, {n_val} "
                           f"held out for validation)")
    n_test = capped_count(sizes.n_test, len(test_source), f"{title} test rooms (its test split)")
    keep = config.keeps_rendered_data()  # the full preset's 20,000 rooms are not kept
    train_raw = PreparedSet(Subset(train_source, range(n_train)), keep=keep)
    val_raw = Subset(train_source, range(available - n_val, available))
    test_raw = PreparedSet(Subset(test_source, range(n_test)))
    normalize = transforms.Normalize()
    return DepthData(source=type(train_source).__name__, train_raw=train_raw, val_raw=val_raw,
                     test_raw=test_raw,
                     train_set=PreparedSet(train_raw, transforms.depth_paper_recipe(), seed=seed,
                                           keep=keep),
                     plain_train_set=PreparedSet(train_raw, normalize, keep=keep),
                     val_set=PreparedSet(val_raw, normalize),
                     test_set=PreparedSet(test_raw, normalize))


def run_name(name: str, loss: str, tag: str = "") -> str:
    """The checkpoint name of a run: ``depth_<model>_<loss>[_<tag>]``, lower case."""
    return f"depth_{name}_{loss}{'_' + tag if tag else ''}".lower().replace(" ", "_")


def train_depth_model(name: str, loss: str, train_set: Dataset, val_set: Dataset,
                      settings: TrainSettings, *, tag: str = "", freeze=None,
                      processes: int = 1, **fit_options):
    """Train model ``name`` with ``loss`` (Adam, cosine decay) and return ``(model, history)``.

    ``freeze``: optional names of the model's top-level parts to leave untrained (the
    frozen-head pitfall); ``tag`` distinguishes runs in the checkpoint cache. ``processes``:
    under torchrun each process loads ``settings.batch_size / processes`` samples a step (the
    cache key records the global batch). ``fit_options`` (``progress``, ``use_cache``) go to
    :func:`course_lib.train.fit`. A :class:`PreparedSet` training set restarts its
    augmentation, so a run sees the same augmented samples whatever was trained before it.
    """
    batch = per_process_batch(settings.batch_size, processes)
    config.seed_everything(settings.seed)
    model = build_model(name, settings.input_size, settings.width)
    for part in freeze or ():
        getattr(model, part).requires_grad_(False)
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(trainable, lr=settings.lr)
    if isinstance(train_set, PreparedSet):
        train_set.restart()
    generator = torch.Generator().manual_seed(settings.seed)
    drop_last = len(train_set) > settings.batch_size  # a real split may hold less than a batch
    train_loader = training_loader(train_set, batch, drop_last=drop_last, generator=generator)
    val_loader = DataLoader(val_set, batch_size=settings.batch_size)
    steps = settings.epochs * steps_per_epoch(len(train_set), settings.batch_size, drop_last)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.5 * (1 + math.cos(math.pi * step / steps)))
    fit_options.setdefault("progress", False)
    history = fit(model, train_loader, val_loader, make_loss_fn(loss), optimizer, settings.epochs,
                  scheduler=scheduler, checkpoint=run_name(name, loss, tag),
                  run_config={"data": settings.data_key, "freeze": list(freeze or ()),
                              "seed": settings.seed, "lr_schedule": "cosine"}, **fit_options)
    return model, history


def train_on_subset(data: DepthData, settings: TrainSettings, sizes: DepthSizes,
                    **fit_options):
    """The UNet with L1 on the first ``sizes.n_small`` training rooms (all of them, with a
    warning, where there are fewer), ``sizes.small_epochs`` epochs (the overfitting experiment);
    validated on the same rooms as every run."""
    n_small = capped_count(sizes.n_small, len(data.train_raw),
                           f"{data.source} small subset of the training rooms")
    small = PreparedSet(Subset(data.train_raw, range(n_small)),
                        transforms.depth_paper_recipe(), seed=settings.seed)
    small_settings = dataclasses.replace(settings, epochs=sizes.small_epochs,
                                         data_key=f"{settings.data_key}-first-{sizes.n_small}")
    return train_depth_model("UNet", "L1", small, data.val_set, small_settings,
                             tag="small_subset", **fit_options)


# ----------------------------------------------------------------------------- comparison


def smooth_l1_per_image(pred: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor,
                        beta: float = CODE_BETA) -> float:
    """The test smooth-L1 loss, per image over its valid pixels, then averaged over the images:

    .. math:: \\frac{1}{N}\\sum_{n=1}^{N} \\frac{1}{|V_n|}\\sum_{i \\in V_n}
              \\rho_\\beta(\\hat d_i - d_i),

    as :func:`course_lib.metrics.evaluation.evaluate_depth` averages its metrics (images without
    a valid pixel are skipped). ``pred, depth``: ``(N, H, W)`` metres, ``valid``: bool
    ``(N, H, W)``; ``beta`` in metres, default :data:`course_lib.losses.depth.CODE_BETA`.
    """
    losses = [masked_smooth_l1(p[None], d[None], v[None], beta=beta)
              for p, d, v in zip(pred.double(), depth.double(), valid) if v.any()]
    return float(torch.stack(losses).mean())


REPORT_COLUMNS = {"L1 (abs rel)": "abs_rel", "L2 (sq rel)": "sq_rel", "smooth-L1": "smooth_l1"}
"""The columns of the report's Table 1 and the row keys of :func:`compare_models` they show.

The report's names mapped to the course's metrics: its "absolute relative difference" (L_1) and
"mean squared relative difference" (L_2) are abs rel and sq rel, its smooth-L1 test loss is
:func:`smooth_l1_per_image` with ``CODE_BETA`` = 1 (what ``part_A/train.py`` ran; its text states
beta = 2, ``part_B/train.py`` ran 2). Its equations 1-2 write plain mean ``|e|`` and ``e^2``, but
its numbers cannot be both of the same errors (mean ``e^2 >= (mean |e|)^2``, while the baseline's
L_2, 6.42, is below ``3.76^2``), so its names decide."""


@dataclass
class DepthComparison:
    """Results of :func:`compare_models`: one row per (model, loss) run, test-set metrics."""

    rows: list[dict] = field(default_factory=list)
    models: dict = field(default_factory=dict)  # (model, loss) -> trained nn.Module
    histories: dict = field(default_factory=dict)
    wall_seconds: float = 0.0  # training (or reloading) and testing all runs, this session

    def get(self, model: str, loss: str) -> dict:
        """The row of one run: ``metric -> value`` plus ``seconds`` (training wall time)."""
        for row in self.rows:
            if row["model"] == model and row["loss"] == loss:
                return row
        raise KeyError(f"no run of {model!r} with loss {loss!r} in this comparison")

    def best_loss(self, model: str, metric: str = "rmse") -> str:
        """The loss that gave ``model`` its best (lowest) ``metric``."""
        runs = [row for row in self.rows if row["model"] == model]
        return min(runs, key=lambda row: row[metric])["loss"]

    def report_table(self) -> str:
        """The layout of the report's Table 1 ("Results using various metrics"): one row per
        model of :data:`PAPER_MODELS` trained with smooth-L1, its test metrics in the columns
        of :data:`REPORT_COLUMNS`."""
        smooth_runs = {row["model"]: row for row in self.rows if row["loss"] == "smooth-L1"}
        lines = [f"trained with smooth-L1 (beta = {CODE_BETA:g}), tested on held-out rooms",
                 f"{'model':<14}" + "".join(f"{column:>14}" for column in REPORT_COLUMNS)]
        for model in (model for model in PAPER_MODELS if model in smooth_runs):
            lines.append(f"{model:<14}" + "".join(f"{smooth_runs[model][key]:>14.4f}"
                                                  for key in REPORT_COLUMNS.values()))
        return "\n".join(lines)

    def loss_table(self, metric: str = "rmse") -> str:
        """Models x training losses, the report's first experiment (which it describes but does
        not tabulate): one row per model, one column per training loss, cells = test ``metric``."""
        losses = list(dict.fromkeys(row["loss"] for row in self.rows))
        models = list(dict.fromkeys(row["model"] for row in self.rows))
        lines = [f"{'test ' + metric:<14}" + "".join(f"{loss:>12}" for loss in losses)]
        for model in models:
            cells = []
            for loss in losses:
                try:
                    cells.append(f"{self.get(model, loss)[metric]:>12.4f}")
                except KeyError:
                    cells.append(f"{'-':>12}")
            lines.append(f"{model:<14}" + "".join(cells))
        return "\n".join(lines)

    def metrics_table(self) -> str:
        """Every run with the eight standard metrics and its training time."""
        header = f"{'model':<12}{'loss':<11}" + "".join(f"{m:>9}" for m in METRIC_NAMES)
        lines = [header + f"{'train s':>9}"]
        for row in self.rows:
            lines.append(f"{row['model']:<12}{row['loss']:<11}"
                         + "".join(f"{row[m]:>9.4f}" for m in METRIC_NAMES)
                         + f"{row['seconds']:>9.1f}")
        return "\n".join(lines)


def paper_runs(models=PAPER_MODELS, losses=PAPER_LOSSES, dense_depth: bool = True):
    """The (model, loss) pairs of the comparison: every paper model with every pixel loss, and
    DenseDepth with its own loss."""
    runs = [(model, loss) for model in models for loss in losses]
    return runs + ([("DenseDepth", "DenseDepth")] if dense_depth else [])


def train_comparison(data: DepthData, settings: TrainSettings, runs=None,
                     **fit_options) -> dict[tuple[str, str], tuple[nn.Module, History]]:
    """Train (or reload) each (model, loss) of ``runs`` (default :func:`paper_runs`) on
    ``data.train_set``; returns ``(model, loss) -> (model, history)`` in that order."""
    return {(name, loss): train_depth_model(name, loss, data.train_set, data.val_set, settings,
                                            **fit_options)
            for name, loss in runs or paper_runs()}


def compare_models(data: DepthData, settings: TrainSettings, runs=None,
                   **fit_options) -> DepthComparison:
    """:func:`train_comparison`, then each run tested on ``data.test_set``.

    Returns a :class:`DepthComparison` with the held-out metrics (per-image average), the test
    smooth-L1 (``"smooth_l1"``, :func:`smooth_l1_per_image`) and each run's training time in
    seconds (the time recorded when it was trained, also when reloaded).
    """
    comparison = DepthComparison()
    started = time.perf_counter()
    for (name, loss), (model, history) in train_comparison(data, settings, runs,
                                                           **fit_options).items():
        pred, depth, valid = predict_depth(model, data.test_set)
        comparison.rows.append({"model": name, "loss": loss, **depth_metrics(pred, depth, valid),
                                "smooth_l1": smooth_l1_per_image(pred, depth, valid),
                                "seconds": history.seconds})
        comparison.models[(name, loss)] = model.cpu()
        comparison.histories[(name, loss)] = history
    comparison.wall_seconds = time.perf_counter() - started
    return comparison


def train_without_augmentation(data: DepthData, settings: TrainSettings, **fit_options):
    """The UNet with L1 on the training rooms only normalised (the dataset-bias experiment)."""
    return train_depth_model("UNet", "L1", data.plain_train_set, data.val_set, settings,
                             tag="no_augmentation", **fit_options)


def train_with_random_head(data: DepthData, settings: TrainSettings, **fit_options):
    """The UNet with L1 whose ``head`` keeps its random initialisation (the paper's optimiser
    holds only the decoder's parameters); encoder and decoder train."""
    return train_depth_model("UNet", "L1", data.train_set, data.val_set, settings,
                             tag="random_head", freeze=("head",), **fit_options)


RUNS = (run_name("UNet", "L1"), run_name("UNet", "L1", "small_subset"),
        *(run_name(name, loss) for name, loss in paper_runs() if (name, loss) != ("UNet", "L1")),
        run_name("UNet", "L1", "no_augmentation"), run_name("UNet", "L1", "random_head"))
"""Checkpoint names of the notebook's runs (class preset), in training order: the UNet trained
in view, the UNet on the small subset, the rest of the comparison, the bias and head runs."""


def train_all(sizes: DepthSizes | None = None, data: DepthData | None = None, seed: int = 0,
              processes: int = 1, **fit_options) -> dict[str, nn.Module]:
    """Train (or reload) the notebook's runs in its order; the trained models by run name.

    Section 4 trains the UNet with L1 in view, then the same UNet on the small subset;
    :func:`train_comparison` reloads that UNet and trains the other pairs; sections 5 and 6
    train the UNet without augmentation and with a random head.
    """
    sizes = sizes or depth_sizes()
    data = data or depth_data(sizes, seed)
    settings = depth_settings(sizes, data.source, seed)
    models = {run_name("UNet", "L1"): train_depth_model(
        "UNet", "L1", data.train_set, data.val_set, settings, processes=processes,
        **fit_options)[0]}
    models[run_name("UNet", "L1", "small_subset")] = train_on_subset(
        data, settings, sizes, processes=processes, **fit_options)[0]
    rest = [run for run in paper_runs() if run != ("UNet", "L1")]  # the UNet is trained above
    for (name, loss), (model, _) in train_comparison(data, settings, rest, processes=processes,
                                                     **fit_options).items():
        models[run_name(name, loss)] = model
    for tag, train in (("no_augmentation", train_without_augmentation),
                       ("random_head", train_with_random_head)):
        models[run_name("UNet", "L1", tag)] = train(data, settings, processes=processes,
                                                    **fit_options)[0]
    return models


# ----------------------------------------------------------------------------- bias, pitfalls


def flip_test(model: nn.Module, dataset: Dataset) -> dict:
    """Metrics on upright and on upside-down images, and mean depth per row of each.

    A model that learned "the top of the image is far" keeps predicting far at the top of a
    flipped image. Returns ``{"upright": metrics, "flipped": metrics, "rows": {...}}`` where the
    rows entry holds ``(H,)`` mean true and predicted depth of the flipped images.
    """
    upright = predict_depth(model, dataset)
    flipped = predict_depth(model, PreparedSet(dataset, vertically_flipped))
    pred, depth, valid = flipped
    counts = valid.sum(dim=(0, 2)).clamp_min(1)
    rows = {"true": (depth * valid).sum(dim=(0, 2)) / counts,
            "predicted": (pred * valid).sum(dim=(0, 2)) / counts}
    return {"upright": depth_metrics(*upright), "flipped": depth_metrics(*flipped), "rows": rows}


def integer_target_metrics(dataset: Dataset) -> dict[str, float]:
    """The metrics of integer-cast targets ``floor(d)`` scored against the true depth ``d``.

    Casting float depth to an integer type (``depth.long()``, ``astype(int)``) truncates it to
    whole metres; a network trained on such targets can at best reproduce them, so these are
    the best scores it can reach. Depths below 1 m become 0 and are clamped to the smallest
    depth a model can output (:data:`course_lib.models.depth.MIN_DEPTH`).
    """
    batches = list(DataLoader(dataset, batch_size=64))
    depth = torch.cat([batch["depth"] for batch in batches])
    valid = torch.cat([batch["valid"] for batch in batches])
    cast = depth.long().to(depth.dtype).clamp_min(MIN_DEPTH)
    return depth_metrics(cast, depth, valid)


@torch.no_grad()
def epoch_loss(model: nn.Module, dataset: Dataset, loss: str = "L1", batch_size: int = 4,
               divide_by: str = "samples") -> float:
    """The mean loss of an epoch as a training script reports it.

    Scripts often sum ``loss.item() * batch_size`` over the batches. Dividing that sum by the
    number of samples gives the mean loss; dividing it by the number of *batches*
    (``divide_by="batches"``) inflates the report by the batch size (4x at batch size 4).
    """
    if divide_by not in ("samples", "batches"):
        raise ValueError(f"divide_by must be 'samples' or 'batches', got {divide_by!r}")
    model.eval()
    loss_fn, total, batches = make_loss_fn(loss), 0.0, 0
    device = next(model.parameters()).device
    for batch in DataLoader(dataset, batch_size=batch_size):
        batch = {key: value.to(device) for key, value in batch.items()}
        total += float(loss_fn(model, batch)) * batch["image"].shape[0]
        batches += 1
    return total / (len(dataset) if divide_by == "samples" else batches)


def frozen_parts(model: nn.Module) -> dict[str, float]:
    """Fraction of trainable parameters in each top-level part of ``model`` (0 = frozen)."""
    fractions = {}
    for name, part in model.named_children():
        sizes = [(p.numel(), p.requires_grad) for p in part.parameters()]
        total = sum(n for n, _ in sizes)
        if total:
            fractions[name] = sum(n for n, trains in sizes if trains) / total
    return fractions
