"""Numeric conventions that several parts of the course share, defined once.

A constant lives here when two layers that must not import each other both need it: a loss
and a model (``DIV_FLOW``, ``DIV_DISPARITY``), a classical algorithm and an augmentation
(``LUMA_WEIGHTS``), a speed method and the reader of speed labels (``MPH_IN_MS``); so does the
check of a tensor convention that a loss and a metric both apply (:func:`depth_batch`).
"""

from __future__ import annotations

import torch

__all__ = ["DIV_FLOW", "DIV_DISPARITY", "LUMA_WEIGHTS", "MPH_IN_MS", "NVIDIA_INPUT_SIZE",
           "depth_batch"]

# FlowNet's released models predict flow in pixels divided by 20 at every scale (Dosovitskiy
# et al. 2015; the ``div_flow`` of their training files): the models multiply their estimate
# by it, the multi-scale loss divides the ground truth by it.
DIV_FLOW = 20.0

# DispNet follows FlowNet: every scale predicts the disparity in pixels of the input image
# divided by 20; the model multiplies by it, the multi-scale disparity loss divides by it.
DIV_DISPARITY = 20.0

# ITU-R BT.601 luma weights (R, G, B), the ones OpenCV's RGB -> grey conversion uses:
# Y = 0.299 R + 0.587 G + 0.114 B.
LUMA_WEIGHTS = (0.299, 0.587, 0.114)

# One mile per hour in metres per second, exact: the international mile is 1609.344 m, so
# 1 mph = 1609.344 m / 3600 s. The course speaks m/s; speed labels may come in mph.
MPH_IN_MS = 0.44704

# (H, W) of the NVIDIA end-to-end driving net's input, as the speed regressors read it: the
# speed paper's preprocessing resizes the frames to it (a transform), the regressors' inputs
# are resized to it (a model's preprocessing). PilotNet's own is 66 x 200.
NVIDIA_INPUT_SIZE = (66, 220)


def depth_batch(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor):
    """Check a (prediction, target, valid) triple and return it as ``(B, H, W)`` tensors.

    Accepts ``pred`` as ``(B, 1, H, W)`` or ``(B, H, W)``; raises ``ValueError`` on any other
    shape or a non-bool mask. The checks read shapes and dtypes only, never values, so they
    cost no GPU synchronisation.
    """
    if pred.dim() == 4 and pred.shape[1] == 1:
        pred = pred[:, 0]
    if pred.dim() != 3 or pred.shape != target.shape or valid.shape != target.shape:
        raise ValueError(f"expected pred (B, 1, H, W) or (B, H, W), target and valid (B, H, W) "
                         f"of one size; got {tuple(pred.shape)}, {tuple(target.shape)}, "
                         f"{tuple(valid.shape)}")
    if valid.dtype != torch.bool:
        raise ValueError(f"valid must be a bool mask, got dtype {valid.dtype}")
    return pred, target, valid
