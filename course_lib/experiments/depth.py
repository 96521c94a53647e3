"""The monocular-depth experiments of notebook 04, each one function call.

One definition of the training configuration, shared by the notebook, the command line
(``python -m course_lib.experiments 04``) and ``benchmarks/depth_table.py``, so that the runs
the command line trains are the very cache entries the notebook reloads: :func:`settings` (the
active preset's :class:`DepthSettings`) and :func:`depth_data` (its sets); one (model, loss)
run is :func:`train_depth_model` (Adam, cosine decay, :func:`course_lib.train.fit`), the
paper's comparison :func:`compare_models` (tested in a
:class:`course_lib.metrics.DepthComparison`), the transfer-learning study :func:`transfer_study`
(encoders pretrained by :mod:`course_lib.experiments.pretraining`), and :func:`train_all` trains
every run of the notebook (:data:`RUNS`) in its order. The class preset reloads finished runs
from the cache.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass
from pathlib import Path

from torch import nn
from torch.utils.data import Dataset, Subset

from course_lib import config, transforms
from course_lib.datasets import (DEPTH_SAMPLE_KEYS, DepthSets, KeptSamples, capped_count,
                                 depth_sets, nyu_depth_file)
from course_lib.experiments import pretraining
from course_lib.losses import (CODE_BETA, PIXEL_LOSSES, dense_depth_loss,
                               scale_invariant_log_loss, smooth_l1_per_image)
from course_lib.metrics import DepthComparison, depth_metrics, predict_depth
from course_lib.models import FrozenEncoder, build, predictions
from course_lib.train import History, fit_adam_cosine

__all__ = ["PAPER_MODELS", "MODEL_NAMES", "PAPER_LOSSES", "LOSSES", "MODEL_SETTINGS", "RUNS",
           "DepthSettings", "settings", "depth_data", "build_model", "make_loss_fn", "run_name",
           "train_depth_model", "train_on_subset", "paper_runs", "train_comparison",
           "compare_models", "train_without_augmentation", "train_with_random_head",
           "TRANSFER_WAYS", "TRANSFER_SEEDS", "seeded", "pretrain_encoder", "train_transfer",
           "transfer_keys", "transfer_run_name", "transfer_study", "train_all"]

PAPER_MODELS = ("ResNet-FC", "UNet", "FPN", "Multi-scale")
MODEL_NAMES = PAPER_MODELS + ("DenseDepth",)
PAPER_LOSSES = ("L1", "L2", "smooth-L1")
LOSSES = {**PIXEL_LOSSES, "DenseDepth": dense_depth_loss,
          "scale-invariant": scale_invariant_log_loss}

MODEL_SETTINGS = {
    "ResNet-FC": lambda size, width: dict(input_size=size, width=width, hidden=16 * width),
    "UNet": lambda size, width: dict(encoder=build("ResNet-18", width=width)),
    "FPN": lambda size, width: dict(encoder=build("ResNet-18", width=width),
                                    pyramid_channels=4 * width, segmentation_channels=2 * width),
    "Multi-scale": lambda size, width: dict(input_size=size, width=width, hidden=16 * width,
                                            fine_channels=width),
    "DenseDepth": lambda size, width: dict(encoder=build(
        "DenseNet-169" if width >= 64 else "DenseNet-121", growth_rate=max(width // 2, 4),
        num_init_features=width)),
}
"""Each model's constructor settings for an input ``size`` and a ``width`` (64: the papers'
encoders; a function, so that an encoder is built only for the model asked for): the ResNet-18
width, Eigen's first-layer channels / 6, the DenseNet stem (DenseNet-169 at 64, the paper's;
DenseNet-121 below, where 169's depth costs CPU time without helping the small task)."""


@dataclass(frozen=True)
class DepthSettings:
    """Notebook 04's data (size (H, W) in pixels, rooms per set, source) and training."""

    size: tuple[int, int]
    n_train: int
    n_val: int
    n_test: int
    n_small: int        # the small training subset of the overfitting experiment
    small_epochs: int   # its epochs (many: a small set is memorised)
    source: str = "IndoorScenes"  # or "NYUDepthV2"
    width: int = 16
    epochs: int = 8
    batch_size: int = 16  # the global batch (fit shares it out under torchrun)
    lr: float = 1e-3
    data_key: str = ""  # describes the datasets, so that other data never reuses a checkpoint
    seed: int = 0       # initial weights, batch order and augmentation of every run


def settings(seed: int = 0, synthetic: bool = False) -> DepthSettings:
    """The settings of the active preset (``COURSE_PRESET``) on NYU Depth v2 when its file is
    under the data root (and not ``synthetic``), else on rendered ``IndoorScenes``. ``seed``:
    0 in the notebook; ``benchmarks/depth_table.py --seed 1`` reruns the comparison with 1."""
    size = config.choose(tiny=(48, 64), class_=(64, 80), full=(240, 320))
    n_train = config.choose(tiny=48, class_=960, full=20000)
    n_val = config.choose(tiny=8, class_=48, full=654)
    n_test = config.choose(tiny=16, class_=96, full=654)
    source = "NYUDepthV2" if nyu_depth_file().exists() and not synthetic else "IndoorScenes"
    return DepthSettings(size=size, n_train=n_train, n_val=n_val, n_test=n_test,
                         n_small=config.choose(tiny=16, class_=48, full=480),
                         small_epochs=config.choose(tiny=4, class_=80, full=40), source=source,
                         width=config.choose(tiny=8, class_=16, full=64),
                         epochs=config.choose(tiny=2, class_=8, full=20),
                         batch_size=config.choose(tiny=16, class_=8, full=16),
                         lr=config.choose(tiny=3e-3, class_=2e-3, full=1e-3),
                         data_key=f"{source}-{size}-{n_train}-{n_val}-{n_test}", seed=seed)


def depth_data(chosen: DepthSettings) -> DepthSets:
    """The sets of ``chosen`` (:func:`course_lib.datasets.depth_sets`): the training set with
    the paper's augmentation (seed ``chosen.seed``), every set ending in ImageNet normalisation."""
    return depth_sets(chosen.size, chosen.n_train, chosen.n_val, chosen.n_test,
                      augment=transforms.depth_paper_recipe(), normalize=transforms.Normalize(),
                      resize=transforms.Resize(chosen.size), source=chosen.source,
                      seed=chosen.seed)


def build_model(name: str, chosen: DepthSettings, encoder: nn.Module | None = None) -> nn.Module:
    """The model ``name`` of :data:`MODEL_NAMES` at ``chosen``'s size and width; ``encoder``
    (a pretrained one) replaces the fresh encoder of a model that takes one."""
    model_settings = MODEL_SETTINGS[name](chosen.size, chosen.width)
    if encoder is not None:
        if "encoder" not in model_settings:
            raise ValueError(f"{name} builds its own encoder; it takes no pretrained one")
        model_settings["encoder"] = encoder
    return build(name, **model_settings)


def make_loss_fn(loss: str, beta: float = CODE_BETA):
    """``loss_fn(model, batch)`` for :func:`course_lib.train.fit`: ``loss`` (a key of
    :data:`LOSSES`; smooth-L1 with threshold ``beta``, metres) summed over the scales."""
    if loss not in LOSSES:
        raise ValueError(f"unknown depth loss {loss!r}; expected one of {sorted(LOSSES)}")
    criterion = (functools.partial(LOSSES[loss], beta=beta) if loss == "smooth-L1"
                 else LOSSES[loss])

    def loss_fn(model, batch):
        return sum(criterion(output, batch["depth"], batch["valid"])
                   for output in predictions(model, batch["image"]))

    return loss_fn


def run_name(name: str, loss: str, tag: str = "") -> str:
    """The checkpoint name of a run: ``depth_<model>_<loss>[_<tag>]``, lower case."""
    return f"depth_{name}_{loss}{'_' + tag if tag else ''}".lower().replace(" ", "_")


def train_depth_model(name: str, loss: str, train_set: Dataset, val_set: Dataset,
                      chosen: DepthSettings, *, tag: str = "", freeze=None,
                      encoder: nn.Module | None = None, **fit_options):
    """Train model ``name`` with ``loss`` (:func:`course_lib.train.fit_adam_cosine`: Adam, a
    cosine decay to 0) and return ``(model, history)``.

    ``freeze``: names of top-level parts to leave untrained (the frozen-head pitfall);
    ``encoder``: a pretrained encoder for the model (:func:`build_model`); ``tag`` tells runs
    apart in the cache; ``fit_options`` (``progress``, ``use_cache``) go to ``fit``.
    A :class:`KeptSamples` training set restarts its augmentation, so a run sees the same
    augmented samples whatever was trained before it."""
    config.seed_everything(chosen.seed)
    model = build_model(name, chosen, encoder)
    for part in freeze or ():
        getattr(model, part).requires_grad_(False)
    if isinstance(train_set, KeptSamples):
        train_set.restart()
    history = fit_adam_cosine(model, train_set, val_set, make_loss_fn(loss), epochs=chosen.epochs,
                              batch_size=chosen.batch_size, lr=chosen.lr, seed=chosen.seed,
                              checkpoint=run_name(name, loss, tag),
                              run_config={"data": chosen.data_key, "freeze": list(freeze or ()),
                                          "seed": chosen.seed, "lr_schedule": "cosine"},
                              **fit_options)
    return model, history


def seeded(tag: str, seed: int) -> str:
    """A run's tag at ``seed``: the tag itself at the notebook's seed 0, else ``<tag>_seed<N>``
    (runs at two seeds are two cache entries and two names)."""
    return f"{tag}_seed{seed}" if seed else tag


def train_on_subset(data: DepthSets, chosen: DepthSettings, *, encoder: nn.Module | None = None,
                    tag: str | None = None, **fit_options):
    """The UNet with L1 on the first ``chosen.n_small`` training rooms (all, with a warning,
    where there are fewer) for ``chosen.small_epochs`` epochs: the overfitting experiment, and
    the "from scratch" row of the transfer study. ``encoder``: a pretrained encoder (default
    a fresh one); ``tag`` default ``seeded("small_subset", chosen.seed)``."""
    n_small = capped_count(chosen.n_small, len(data.train_raw),
                           f"{data.source} small subset of the training rooms")
    small = KeptSamples(Subset(data.train_raw, range(n_small)), DEPTH_SAMPLE_KEYS,
                        transforms.depth_paper_recipe(), seed=chosen.seed)
    small_settings = dataclasses.replace(chosen, epochs=chosen.small_epochs,
                                         data_key=f"{chosen.data_key}-first-{chosen.n_small}")
    return train_depth_model("UNet", "L1", small, data.val_set, small_settings,
                             tag=tag or seeded("small_subset", chosen.seed), encoder=encoder,
                             **fit_options)


def paper_runs(models=PAPER_MODELS, losses=PAPER_LOSSES, dense_depth: bool = True):
    """The (model, loss) pairs of the comparison: every paper model with every pixel loss, and
    DenseDepth with its own loss."""
    runs = [(model, loss) for model in models for loss in losses]
    return runs + ([("DenseDepth", "DenseDepth")] if dense_depth else [])


def train_comparison(data: DepthSets, chosen: DepthSettings, runs=None,
                     **fit_options) -> dict[tuple[str, str], tuple[nn.Module, History]]:
    """Train (or reload) each (model, loss) of ``runs`` (default :func:`paper_runs`) on
    ``data.train_set``; returns ``(model, loss) -> (model, history)`` in that order."""
    return {(name, loss): train_depth_model(name, loss, data.train_set, data.val_set, chosen,
                                            **fit_options)
            for name, loss in runs or paper_runs()}


def compare_models(data: DepthSets, chosen: DepthSettings, runs=None,
                   **fit_options) -> DepthComparison:
    """:func:`train_comparison`, then each run tested on ``data.test_set``: its metrics
    (per-image average), its test smooth-L1 (``"smooth_l1"``, :func:`smooth_l1_per_image`) and
    its training time in seconds (recorded when it was trained, also when reloaded)."""
    comparison = DepthComparison(report_models=PAPER_MODELS, beta=CODE_BETA)
    started = time.perf_counter()
    for (name, loss), (model, history) in train_comparison(data, chosen, runs,
                                                           **fit_options).items():
        pred, depth, valid = predict_depth(model, data.test_set)
        scores = {**depth_metrics(pred, depth, valid),
                  "smooth_l1": smooth_l1_per_image(pred, depth, valid)}
        comparison.add(name, loss, model.cpu(), history, scores)
    comparison.wall_seconds = time.perf_counter() - started
    return comparison


def train_without_augmentation(data: DepthSets, chosen: DepthSettings, **fit_options):
    """The UNet with L1 on the training rooms only normalised (the dataset-bias experiment)."""
    return train_depth_model("UNet", "L1", data.plain_train_set, data.val_set, chosen,
                             tag="no_augmentation", **fit_options)


def train_with_random_head(data: DepthSets, chosen: DepthSettings, **fit_options):
    """The UNet with L1 whose ``head`` keeps its random initialisation (the paper's optimiser
    holds only the decoder's parameters); encoder and decoder train."""
    return train_depth_model("UNet", "L1", data.train_set, data.val_set, chosen,
                             tag="random_head", freeze=("head",), **fit_options)


TRANSFER_WAYS = ("frozen", "fine-tuned")
"""How a pretrained encoder is reused: fixed (:class:`course_lib.models.FrozenEncoder`), or as
the starting point of the encoder's training."""
TRANSFER_SEEDS = (0, 1)


def pretrain_encoder(source: str, chosen: DepthSettings,
                     **fit_options) -> tuple[Path | None, History]:
    """Pretrain a ResNet-18 of ``chosen.width`` on ``source`` (one of
    :data:`course_lib.experiments.pretraining.SOURCES`; Adam with a cosine decay, seed
    ``chosen.seed``), save it (:func:`~course_lib.experiments.pretraining.save_encoder`) and
    return ``(path of the encoder file, history)``. ``"rooms"`` trains a whole UNet for depth
    (L1) and keeps its encoder; ``"shapes"`` trains the ResNet's own classifier. Inside
    :func:`course_lib.train.dry_run` nothing is trained or saved and the path is ``None``."""
    task = pretraining.pretrain_settings(source, chosen.size, chosen.width, chosen.seed)
    train_set, val_set = pretraining.pretraining_sets(task)
    config.seed_everything(chosen.seed)
    if source == "rooms":
        model = build_model("UNet", chosen)
        encoder, loss_fn, metrics = model.encoder, make_loss_fn("L1"), None
    else:
        model = encoder = build("ResNet-18", width=chosen.width)
        loss_fn = pretraining.classification_loss
        metrics = {"accuracy": pretraining.classification_accuracy}
    history = fit_adam_cosine(model, train_set, val_set, loss_fn, epochs=task.epochs,
                              batch_size=task.batch_size, lr=task.lr, seed=chosen.seed,
                              metrics=metrics,
                              checkpoint=transfer_run_name(chosen.seed, "pretraining", source),
                              run_config={"task": dataclasses.asdict(task)}, **fit_options)
    trained = history.epochs_run > 0
    return (pretraining.save_encoder(encoder.cpu(), source) if trained else None), history


def train_transfer(data: DepthSets, chosen: DepthSettings, source: str, way: str,
                   encoder_file: Path | None, **fit_options):
    """The UNet with L1 on the small subset (:func:`train_on_subset`) whose encoder is loaded
    from ``encoder_file`` (pretrained on ``source``) like ImageNet weights,
    ``build("ResNet-18", width=w, weights=encoder_file)``, and reused ``way`` (one of
    :data:`TRANSFER_WAYS`); ``(model, history)``. ``encoder_file=None`` (a dry run) plans the
    run with a fresh encoder."""
    if way not in TRANSFER_WAYS:
        raise ValueError(f"unknown way {way!r} to reuse an encoder; expected one of "
                         f"{TRANSFER_WAYS}")
    encoder = build("ResNet-18", width=chosen.width, weights=encoder_file)
    return train_on_subset(data, chosen,
                           encoder=FrozenEncoder(encoder) if way == "frozen" else encoder,
                           tag=seeded(f"{way}_{source}", chosen.seed), **fit_options)


def transfer_keys(seeds=TRANSFER_SEEDS):
    """The study's runs in training order, as ``(seed, way, source)``: at each seed the UNet
    from scratch (``way="from scratch"``, ``source=None``), then for each source its
    pretraining (``way="pretraining"``) and the UNet with that encoder each of
    :data:`TRANSFER_WAYS`."""
    for seed in seeds:
        yield seed, "from scratch", None
        for source in pretraining.SOURCES:
            yield seed, "pretraining", source
            for way in TRANSFER_WAYS:
                yield seed, way, source


def transfer_run_name(seed: int, way: str, source: str | None = None) -> str:
    """The checkpoint name of the study's run ``(seed, way, source)`` (:func:`transfer_keys`);
    the from-scratch run is the overfitting experiment's subset run."""
    if way == "pretraining":
        return f"depth_pretrain_{seeded(source, seed)}"
    return run_name("UNet", "L1", seeded("small_subset" if way == "from scratch"
                                         else f"{way}_{source}", seed))


def transfer_study(chosen: DepthSettings, data: DepthSets | None = None, seeds=TRANSFER_SEEDS,
                   trained: dict | None = None, **fit_options) -> dict[tuple, tuple]:
    """Every run of the transfer study (:func:`transfer_keys`), trained or reloaded:
    ``(seed, way, source) -> (model, history)``, and ``(path of the encoder file, history)``
    for a pretraining. ``chosen``/``data``: the notebook's settings and sets (``data`` default
    :func:`depth_data`); ``trained``: results already at hand, not asked for again."""
    data = data or depth_data(chosen)
    results = dict(trained or {})
    for key in transfer_keys(seeds):
        if key in results:
            continue
        seed, way, source = key
        at_seed = dataclasses.replace(chosen, seed=seed)
        if way == "from scratch":
            results[key] = train_on_subset(data, at_seed, **fit_options)
        elif way == "pretraining":
            results[key] = pretrain_encoder(source, at_seed, **fit_options)
        else:
            results[key] = train_transfer(data, at_seed, source, way,
                                          results[seed, "pretraining", source][0], **fit_options)
    return {key: results[key] for key in transfer_keys(seeds)}


RUNS = (run_name("UNet", "L1"), run_name("UNet", "L1", "small_subset"),
        *(run_name(name, loss) for name, loss in paper_runs() if (name, loss) != ("UNet", "L1")),
        run_name("UNet", "L1", "no_augmentation"), run_name("UNet", "L1", "random_head"),
        *(transfer_run_name(*key) for key in transfer_keys() if key[:2] != (0, "from scratch")))
"""Checkpoint names of the notebook's runs (class preset), in training order: the UNet trained
in view, the UNet on the small subset, the rest of the comparison, the bias and head runs, and
the transfer study's pretraining and subset runs."""


def train_all(chosen: DepthSettings | None = None, data: DepthSets | None = None,
              **fit_options) -> dict[str, nn.Module]:
    """Train (or reload) the notebook's runs in its order (``chosen``: default :func:`settings`);
    the trained models by run name. Section 4 trains the UNet with L1 in view, then on the
    small subset; :func:`train_comparison` reloads that UNet and trains the other pairs;
    sections 5 and 6 train the UNet without augmentation and with a random head; section 8 the
    transfer study (:func:`transfer_study`), whose seed-0 from-scratch run is the subset run."""
    chosen = chosen or settings()
    data = data or depth_data(chosen)
    models = {run_name("UNet", "L1"): train_depth_model(
        "UNet", "L1", data.train_set, data.val_set, chosen, **fit_options)[0]}
    models[run_name("UNet", "L1", "small_subset")] = train_on_subset(data, chosen,
                                                                     **fit_options)[0]
    rest = [run for run in paper_runs() if run != ("UNet", "L1")]  # the UNet is trained above
    for (name, loss), (model, _) in train_comparison(data, chosen, rest, **fit_options).items():
        models[run_name(name, loss)] = model
    for tag, train in (("no_augmentation", train_without_augmentation),
                       ("random_head", train_with_random_head)):
        models[run_name("UNet", "L1", tag)] = train(data, chosen, **fit_options)[0]
    scratch = (models[run_name("UNet", "L1", "small_subset")], None)
    study = transfer_study(chosen, data, trained={(0, "from scratch", None): scratch},
                           **fit_options)
    for (seed, way, source), (result, _) in study.items():
        if way == "pretraining":  # the encoder, from its file (none in a dry run)
            result = build("ResNet-18", width=chosen.width, weights=result)
        models.setdefault(transfer_run_name(seed, way, source), result)
    return models
