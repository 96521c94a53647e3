"""The training loss of the scene-flow refinement (notebook 07): the error of all four maps."""

from __future__ import annotations

import torch

from course_lib.losses.flow import robust_epe

__all__ = ["refinement_loss"]


def refinement_loss(refinement, batch: dict) -> torch.Tensor:
    """The refinement's loss for :func:`course_lib.train.fit`, on the items of
    :class:`course_lib.datasets.RefinementCrops`: its refined maps
    ``refinement.refine(inputs, maps)`` against the ground truth, in pixels,

    .. math:: L = \\mathrm{robust\\_epe}(\\hat w, w; V_w) + \\sum_{k = 1, 2}
              \\frac{\\sum_x V_k(x)\\, |\\hat d_k(x) - d_k(x)|}{\\max(1, \\sum_x V_k(x))}

    (:func:`~course_lib.losses.flow.robust_epe` of the flow, the mean absolute error of each
    disparity), each term over its ground truth's valid pixels ``V``.
    """
    refined = refinement.refine(batch["inputs"], batch)
    loss = robust_epe(refined["flow"], batch["true_flow"], batch["valid_flow"])
    for key in ("disp1", "disp2"):
        mask = batch[f"valid_{key}"][:, None].float()
        error = (refined[key] - batch[f"true_{key}"]).abs()
        loss = loss + (error * mask).sum() / mask.sum().clamp(min=1.0)
    return loss
