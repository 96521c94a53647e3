"""DispNet's multi-scale L1 loss on disparity, and its loss-weight schedule.

Source: Mayer et al. 2016, "A Large Dataset to Train Convolutional Networks for Disparity,
Optical Flow, and Scene Flow Estimation" (CVPR), Sec. 4 and 5. Every one of DispNet's six
predictions ``pr1`` (1/2) ... ``pr6`` (1/64) is compared with the ground truth averaged down to
its size and divided by ``div_disparity = 20`` (the unit the nets predict in,
:mod:`course_lib.models.dispnet`); the error of scale ``s`` is the L1 error averaged over its
valid cells, and the scales are weighted:

.. math:: L = \\sum_{s=1}^{6} \\lambda_s \\,
          \\frac{\\sum_x m_s(x)\\, |\\hat d_s(x) - \\bar d_s(x) / 20|}{\\sum_x m_s(x)}

with :math:`\\bar d_s` the mean true disparity of the valid pixels of each cell and
:math:`m_s` the cell's fraction of valid pixels (:func:`course_lib.losses.flow.downsample_target`).
(FlowNet's loss sums over pixels instead; a mean per scale makes the weights say directly how
much each scale counts.)

The weight schedule. The paper (Sec. 5) starts with all weight on the coarsest loss and then
"progressively increase[s] the weights of losses with higher resolution and deactivate[s] the
low resolution loss", so that the net first learns a coarse disparity and then refines it. The
paper gives no numbers in its text; ours, in four stages over the fraction of training steps
done, are :data:`LOSS_WEIGHT_SCHEDULE` (finest first):

==============  =====  =====  =====  =====  =====  =====
steps done      pr1    pr2    pr3    pr4    pr5    pr6
==============  =====  =====  =====  =====  =====  =====
0 - 10 %        0      0      0      0.2    0.6    1
10 - 25 %       0      0.2    0.6    1      0.6    0.2
25 - 50 %       0.6    1      0.6    0.2    0      0
50 - 100 %      1      0.6    0.2    0      0      0
==============  =====  =====  =====  =====  =====  =====

The last stage (:data:`FINAL_WEIGHTS`) is also the loss reported on the validation set.
"""

from __future__ import annotations

import torch

from course_lib.losses.flow import downsample_target
from course_lib.conventions import DIV_DISPARITY

__all__ = ["LOSS_WEIGHT_SCHEDULE", "FINAL_WEIGHTS", "scheduled_weights", "multiscale_disparity_l1",
           "CASCADE_WEIGHTS", "cascade_disparity_loss", "ScheduledDisparityLoss", "CascadeLoss"]

LOSS_WEIGHT_SCHEDULE = (  # (fraction of the training steps from which it applies, weights pr1..pr6)
    (0.00, (0.0, 0.0, 0.0, 0.2, 0.6, 1.0)),
    (0.10, (0.0, 0.2, 0.6, 1.0, 0.6, 0.2)),
    (0.25, (0.6, 1.0, 0.6, 0.2, 0.0, 0.0)),
    (0.50, (1.0, 0.6, 0.2, 0.0, 0.0, 0.0)),
)
FINAL_WEIGHTS = LOSS_WEIGHT_SCHEDULE[-1][1]


def scheduled_weights(progress: float) -> tuple[float, ...]:
    """The weights ``(pr1, ..., pr6)`` of :data:`LOSS_WEIGHT_SCHEDULE` after ``progress``
    (0 to 1) of the training steps."""
    if not 0.0 <= progress <= 1.0:
        raise ValueError(f"progress must lie in [0, 1] (fraction of training steps), got {progress}")
    return [weights for start, weights in LOSS_WEIGHT_SCHEDULE if progress >= start][-1]


def multiscale_disparity_l1(predictions: list[torch.Tensor], disparity: torch.Tensor,
                            valid: torch.Tensor | None = None,
                            weights: tuple[float, ...] = FINAL_WEIGHTS,
                            div_disparity: float = DIV_DISPARITY) -> torch.Tensor:
    """DispNet's weighted multi-scale L1 loss (the module docstring has the equation).

    Args:
        predictions: ``[pr1, ..., pr6]`` finest first, each ``(B, 1, h_s, w_s)`` in pixels of
            the input image / ``div_disparity`` (a DispNet's training output).
        disparity: ground truth ``(B, H, W)`` or ``(B, 1, H, W)`` in pixels.
        valid: ``(B, H, W)`` bool, True where the ground truth counts; None = every pixel.
        weights: one per prediction, finest first; a scale with weight 0 is skipped.

    Returns:
        A 0-d tensor (pixels / ``div_disparity``, weighted).
    """
    if disparity.dim() == 3:
        disparity = disparity.unsqueeze(1)
    if disparity.dim() != 4 or disparity.shape[1] != 1:
        raise ValueError(f"disparity must be (B, H, W) or (B, 1, H, W), got {tuple(disparity.shape)}")
    if len(predictions) != len(weights):
        raise ValueError(f"got {len(predictions)} predictions but {len(weights)} weights")
    if valid is not None and valid.shape != (disparity.shape[0], *disparity.shape[-2:]):
        raise ValueError(f"valid must be (B, H, W) = {(disparity.shape[0], *disparity.shape[-2:])}, "
                         f"got {tuple(valid.shape)}")
    total = disparity.new_zeros(())
    for prediction, weight in zip(predictions, weights):
        if weight == 0:
            continue
        target, fraction = downsample_target(disparity, valid, tuple(prediction.shape[-2:]))
        error = (prediction - target / div_disparity).abs()[:, 0]
        total = total + weight * (error * fraction).sum() / fraction.sum().clamp(min=1e-6)
    return total


CASCADE_WEIGHTS = (1.0, 0.5)  # the refined and the coarse disparity of a CostVolumeStereo


def cascade_disparity_loss(predictions: list[torch.Tensor], disparity: torch.Tensor,
                           max_disparity: float,
                           weights: tuple[float, ...] = CASCADE_WEIGHTS) -> torch.Tensor:
    """Smooth-L1 loss of full-resolution disparities (a cost-volume net's ``[refined, coarse]``).

    .. math:: L = \\sum_s \\lambda_s \\, \\frac{1}{|M|} \\sum_{x \\in M} h(\\hat d_s(x) - d(x)),
              \\qquad h(e) = \\begin{cases} e^2 / 2 & |e| < 1 \\\\ |e| - 1/2 & \\text{else}\\end{cases}

    in pixels (PSMNet's loss, Chang & Chen 2018, Eq. 2), over the pixels
    :math:`M = \\{x : d(x) \\le d_{max}\\}` whose disparity the volume can represent (every
    pixel counts, occluded ones too: the synthetic disparity is exact there). The coarse term
    keeps the volume itself honest, so that the refinement corrects it instead of replacing it.

    Args:
        predictions: ``[refined, coarse]`` (or any list), each ``(B, 1, H, W)`` pixels.
        disparity: ground truth ``(B, H, W)`` or ``(B, 1, H, W)`` pixels.
        max_disparity: the net's largest disparity ``d_max``.
        weights: one per prediction.
    """
    if disparity.dim() == 3:
        disparity = disparity.unsqueeze(1)
    if len(predictions) != len(weights):
        raise ValueError(f"got {len(predictions)} predictions but {len(weights)} weights")
    for prediction in predictions:
        if prediction.shape != disparity.shape:
            raise ValueError(f"each prediction must have the shape of the disparity "
                             f"{tuple(disparity.shape)}, got {tuple(prediction.shape)}")
    inside = disparity <= max_disparity
    count = inside.sum().clamp(min=1)
    total = disparity.new_zeros(())
    for prediction, weight in zip(predictions, weights):
        error = torch.nn.functional.smooth_l1_loss(prediction, disparity, reduction="none", beta=1.0)
        total = total + weight * (error * inside).sum() / count
    return total


class ScheduledDisparityLoss:
    """DispNet's training loss for :func:`course_lib.train.fit`, ``loss(model, batch)``:
    :func:`multiscale_disparity_l1` of ``model.multiscale(left, right)`` against every pixel's
    disparity, weighted by :data:`LOSS_WEIGHT_SCHEDULE` at the progress
    ``min(1, step / total_steps)`` of the current optimizer step, and by :data:`FINAL_WEIGHTS`
    in validation.

    The step is the scheduler's count (``last_epoch``), which a resumed run restores. The cache
    key sees only :meth:`describe` (the code, the schedule and the number of steps), not the
    scheduler and optimizer objects behind it.
    """

    def __init__(self, scheduler: torch.optim.lr_scheduler.LRScheduler, total_steps: int):
        self.scheduler, self.total_steps = scheduler, total_steps

    def __call__(self, model, batch: dict) -> torch.Tensor:
        weights = (scheduled_weights(min(1.0, self.scheduler.last_epoch / self.total_steps))
                   if model.training else FINAL_WEIGHTS)
        predictions = model.multiscale(batch["left"], batch["right"])
        return multiscale_disparity_l1(predictions, batch["disparity"], None, weights)

    def describe(self) -> dict:
        return {"call": type(self).__call__, "total_steps": self.total_steps,
                "schedule": LOSS_WEIGHT_SCHEDULE}


class CascadeLoss:
    """A cost-volume net's training loss for :func:`course_lib.train.fit`:
    :func:`cascade_disparity_loss` of its ``model.multiscale(left, right)``, the
    ``[refined, coarse]`` disparities, up to ``model.max_disparity`` (the same in training and
    in validation)."""

    def __call__(self, model, batch: dict) -> torch.Tensor:
        return cascade_disparity_loss(model.multiscale(batch["left"], batch["right"]),
                                      batch["disparity"], model.max_disparity)

    def describe(self) -> dict:
        return {"call": type(self).__call__, "weights": CASCADE_WEIGHTS}
