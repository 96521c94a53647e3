"""Evaluate a flow or depth estimator over a whole dataset, the same way in every notebook.

The estimator is either a trained network or a plain function:

* an ``nn.Module`` is run in eval mode without gradients, on batches of ``batch_size``
  samples on the device of its parameters: ``model(image1, image2) -> (B, 2, H, W)`` pixels
  for flow, ``model(image) -> (B, 1, H, W)``, ``(B, H, W)`` or a list of those (finest first,
  the first is used) in metres for depth;
* any other callable gets one sample at a time: ``fn(image1, image2) -> (2, H, W)`` for flow
  (the classical methods of :mod:`course_lib.classical`), ``fn(image) -> (H, W)`` or
  ``(1, H, W)`` for depth.

The dataset is anything with ``len`` and integer indexing that returns the course's sample
dicts (a Dataset or a plain list of samples). This module imports no model and no dataset.

Averages (the README's "Conventions"): the flow scores pool *all valid pixels of the set*
(``average="pixel"``, how KITTI and Sintel rank methods: an image with more valid pixels
weighs more) or average the per-image scores (``average="image"``, images without a valid
pixel are skipped); the depth metrics average per image by default, as
:func:`course_lib.metrics.depth.depth_metrics` does.
"""

from __future__ import annotations

import time
from typing import Callable

import torch
import torch.nn.functional as F
from torch import nn

from course_lib.metrics.depth import depth_metrics
from course_lib.metrics.flow import endpoint_error
from course_lib.tables import format_table

__all__ = ["evaluate_flow", "flow_results_table", "predict_flow", "predict_depth", "evaluate_depth",
           "at_lower_resolution", "predict_batches"]

AVERAGES = ("pixel", "image")


def _check_dataset(dataset, name: str) -> None:
    if not hasattr(dataset, "__len__") or not hasattr(dataset, "__getitem__"):
        raise TypeError(f"{name} expects a dataset (len and indexing) or a list of samples, "
                        f"got {type(dataset).__name__}")
    if len(dataset) == 0:
        raise ValueError(f"{name} got an empty dataset: there is nothing to evaluate")


def _batches(dataset, keys: tuple[str, ...], batch_size: int):
    """Stacked ``{key: (B, ...)}`` chunks of ``batch_size`` samples, in order."""
    for start in range(0, len(dataset), batch_size):
        samples = [dataset[i] for i in range(start, min(start + batch_size, len(dataset)))]
        missing = [key for key in keys if key not in samples[0]]
        if missing:
            raise KeyError(f"the samples lack the keys {missing}; they have {sorted(samples[0])}")
        yield {key: torch.stack([sample[key] for sample in samples]) for key in keys}


def _model_device(model: nn.Module) -> torch.device:
    parameter = next(model.parameters(), None)
    return parameter.device if parameter is not None else torch.device("cpu")


def _run(estimator, inputs: list[torch.Tensor]) -> torch.Tensor:
    """The estimator's output for one batch ``(B, ...)`` of inputs, on the CPU."""
    if isinstance(estimator, nn.Module):
        device = _model_device(estimator)
        output = estimator(*(x.to(device) for x in inputs))
        if isinstance(output, (list, tuple)):
            output = output[0]
        return output.detach().cpu()
    return torch.stack([estimator(*sample).detach().cpu() for sample in zip(*inputs)])


@torch.no_grad()
def predict_flow(model_or_fn: nn.Module | Callable, dataset, *, batch_size: int = 8,
                 image_keys: tuple[str, str] = ("image1", "image2"),
                 extra_keys: tuple[str, ...] = ()) -> tuple[torch.Tensor, dict, float]:
    """Every flow estimate ``(N, 2, H, W)`` pixels on the CPU, the samples' ``extra_keys``
    stacked (e.g. ``("flow", "valid")``), and the seconds the estimator took."""
    _check_dataset(dataset, "predict_flow")
    if isinstance(model_or_fn, nn.Module):
        model_or_fn.eval()
    flows, extras, seconds = [], {key: [] for key in extra_keys}, 0.0
    for batch in _batches(dataset, tuple(image_keys) + tuple(extra_keys), batch_size):
        start = time.perf_counter()
        flows.append(_run(model_or_fn, [batch[key] for key in image_keys]).float())
        seconds += time.perf_counter() - start
        for key in extra_keys:
            extras[key].append(batch[key])
    return torch.cat(flows), {key: torch.cat(parts) for key, parts in extras.items()}, seconds


@torch.no_grad()
def evaluate_flow(model_or_fn: nn.Module | Callable, dataset, *, mask: str = "valid",
                  average: str = "pixel", batch_size: int = 8,
                  image_keys: tuple[str, str] = ("image1", "image2"),
                  abs_thresh: float = 3.0, rel_thresh: float = 0.05) -> dict[str, float]:
    """Endpoint error and KITTI's Fl outlier rate of a flow estimator over a dataset.

    .. math:: \\mathrm{EPE} = \\frac{1}{|V|} \\sum_{x \\in V} \\lVert \\hat w(x) - w(x) \\rVert_2,
              \\qquad \\mathrm{Fl} = \\frac{1}{|V|} \\sum_{x \\in V} [\\mathrm{EE}(x) > 3
              \\wedge \\mathrm{EE}(x) > 0.05 \\lVert w(x) \\rVert]

    Args:
        model_or_fn: a network or a function (see the module docstring).
        dataset: flow samples with ``image_keys``, ``flow`` and ``mask``.
        mask: the bool ``(H, W)`` key of the pixels that count (``"valid"``, ``"occlusion"``, ...).
        average: ``"pixel"`` (pool the valid pixels of all samples) or ``"image"``.
        batch_size: samples per forward pass of a network (1 for samples that differ in
            size, as KITTI's do: the sums are pooled batch by batch).
        image_keys: the two frames, e.g. ``("left1", "left2")`` for scene-flow samples.
        abs_thresh, rel_thresh: the outlier thresholds (pixels, fraction of ``||w||``).

    Returns:
        ``{"epe": px, "fl": fraction in [0, 1], "samples": N, "seconds_per_sample": s}``
        (``seconds_per_sample``: the estimator's own time, data loading excluded).
    """
    if average not in AVERAGES:
        raise ValueError(f"evaluate_flow expects average in {AVERAGES}, got {average!r}")
    _check_dataset(dataset, "evaluate_flow")
    if isinstance(model_or_fn, nn.Module):
        model_or_fn.eval()
    errors, outliers, counts, seconds = [], [], [], 0.0  # per image: sums over its valid pixels
    for batch in _batches(dataset, tuple(image_keys) + ("flow", mask), batch_size):
        start = time.perf_counter()
        flows = _run(model_or_fn, [batch[key] for key in image_keys]).float()
        seconds += time.perf_counter() - start
        truth, valid = batch["flow"].float(), batch[mask]
        if flows.shape != truth.shape:
            raise ValueError(f"the estimates have shape {tuple(flows.shape[1:])}, the ground "
                             f"truth {tuple(truth.shape[1:])}: a flow estimator returns (2, H, W)")
        error = endpoint_error(flows, truth, kind="flow")
        outlier = (error > abs_thresh) & (error > rel_thresh * truth.norm(dim=1))
        errors.append((error * valid).sum(dim=(1, 2)).double())
        outliers.append((outlier & valid).sum(dim=(1, 2)).double())
        counts.append(valid.sum(dim=(1, 2)).double())
    errors, outliers, counts = torch.cat(errors), torch.cat(outliers), torch.cat(counts)
    if counts.sum() == 0:
        raise ValueError(f"no sample has a pixel where {mask!r} is True")
    if average == "pixel":
        epe_value, fl_value = errors.sum() / counts.sum(), outliers.sum() / counts.sum()
    else:
        keep = counts > 0
        epe_value = (errors[keep] / counts[keep]).mean()
        fl_value = (outliers[keep] / counts[keep]).mean()
    return {"epe": float(epe_value), "fl": float(fl_value), "samples": len(dataset),
            "seconds_per_sample": seconds / len(dataset)}


def flow_results_table(results: dict[str, dict[str, dict]], title: str) -> str:
    """``{dataset: {method: evaluate_flow(...)}}`` as one text table: a row per method, its EPE
    (px) and Fl (%) on each dataset (``-`` where it was not run)."""
    methods = list(dict.fromkeys(name for rows in results.values() for name in rows))
    rows = [{"method": method, **{dataset: rows.get(method) for dataset, rows in results.items()}}
            for method in methods]

    def score(dataset, key, scale=1.0):
        return lambda row: None if row[dataset] is None else scale * row[dataset][key]

    columns = [("method", "method", "")]
    for dataset in results:
        columns += [(score(dataset, "epe"), f"{dataset} EPE", ".2f"),
                    (score(dataset, "fl", 100.0), "Fl %", ".1f")]
    return format_table(rows, columns, title=title)


@torch.no_grad()
def predict_batches(function: Callable, tensors, batch_size: int = 64) -> torch.Tensor:
    """``function(*parts)`` on ``batch_size`` items of ``tensors`` (each ``(N, ...)``) at a
    time, in order, the outputs concatenated along the first dimension (no gradients): e.g. a
    flow net over all frame pairs of a drive, ``predict_batches(net, [image1, image2])``."""
    outputs = []
    for start in range(0, len(tensors[0]), batch_size):
        outputs.append(function(*(tensor[start: start + batch_size] for tensor in tensors)))
    return torch.cat(outputs)


def at_lower_resolution(estimator: nn.Module | Callable, factor: int) -> Callable:
    """``estimator`` run on views shrunk ``factor`` times, its answer brought back:

    .. math:: \\hat w(x) = s \\, \\mathrm{up}_s\\big(\\hat w_{1/s}\\big)(x)

    Each view is averaged over ``s x s`` blocks (``avg_pool2d``, a last partial block dropped),
    the estimate is upsampled bilinearly to the full size and multiplied by ``s`` (a motion or
    a disparity of ``d`` pixels is ``d / s`` pixels at ``1/s`` of the size). A network trained
    on small motions then sees a large one in the range it learned.

    Works for a flow estimator (``-> (2, H, W)``) and a stereo method
    (``-> (disparity (H, W), has_estimate (H, W))``, the mask brought back by nearest
    neighbours); a network is run in eval mode on a batch of one. The result is a plain
    function of unbatched views, as :func:`evaluate_flow` and the stereo evaluations call it.
    """
    if factor < 1:
        raise ValueError(f"factor must be a positive integer, got {factor}")

    def upsample(values: torch.Tensor, size, mode: str) -> torch.Tensor:
        batched = values.reshape(1, -1, *values.shape[-2:]).float()
        return F.interpolate(batched, size=size, mode=mode).reshape(*values.shape[:-2], *size)

    @torch.no_grad()
    def estimate(*views: torch.Tensor):
        size = views[0].shape[-2:]
        small = [F.avg_pool2d(view[None], factor) for view in views]
        if isinstance(estimator, nn.Module):
            answer = estimator.eval()(*small)
            answer = (answer[0] if isinstance(answer, (list, tuple)) else answer)[0]
        else:
            answer = estimator(*(view[0] for view in small))
        if isinstance(answer, tuple):  # a stereo method: (disparity, has_estimate)
            disparity, known = answer
            return (factor * upsample(disparity, size, "bilinear"),
                    upsample(known, size, "nearest").bool())
        return factor * upsample(answer, size, "bilinear")

    return estimate


@torch.no_grad()
def predict_depth(model_or_fn: nn.Module | Callable, dataset, *, batch_size: int = 32,
                  image_key: str = "image") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(pred, depth, valid)``, each ``(N, H, W)`` on the CPU: the finest prediction (metres),
    the true depth and the valid mask of every sample."""
    _check_dataset(dataset, "predict_depth")
    if isinstance(model_or_fn, nn.Module):
        model_or_fn.eval()
    parts = {"pred": [], "depth": [], "valid": []}
    for batch in _batches(dataset, (image_key, "depth", "valid"), batch_size):
        pred = _run(model_or_fn, [batch[image_key]])
        parts["pred"].append(pred[:, 0] if pred.dim() == 4 else pred)
        parts["depth"].append(batch["depth"])
        parts["valid"].append(batch["valid"])
    return tuple(torch.cat(parts[key]) for key in ("pred", "depth", "valid"))


def evaluate_depth(model_or_fn: nn.Module | Callable, dataset, *, batch_size: int = 32,
                   image_key: str = "image", **metric_options) -> dict[str, float]:
    """:func:`course_lib.metrics.depth.depth_metrics` of an estimator over a dataset.

    ``metric_options`` go to ``depth_metrics`` (``median_scaling``, ``eigen_crop``,
    ``average="image" | "pixel"``).
    """
    return depth_metrics(*predict_depth(model_or_fn, dataset, batch_size=batch_size,
                                        image_key=image_key), **metric_options)
