"""The grey images that the classical flow and stereo methods work on.

Inputs are the library's image tensors, ``(3, H, W)`` RGB or ``(1, H, W)`` grey, float in
``[0, 1]``. The methods written out here compute on float32 numpy arrays ``(H, W)``
(:func:`to_grey`); OpenCV's own methods take 8-bit images (:func:`to_uint8_grey`).
"""

from __future__ import annotations

import numpy as np
import torch

from course_lib.conventions import LUMA_WEIGHTS

__all__ = ["to_grey", "to_uint8_grey"]


def to_grey(image: torch.Tensor) -> np.ndarray:
    """Luma ``0.299 R + 0.587 G + 0.114 B`` of a ``(3, H, W)`` image (a ``(1, H, W)`` one is kept).

    Returns a float32 numpy array ``(H, W)`` in the image's range.
    """
    if not (isinstance(image, torch.Tensor) and image.dim() == 3 and image.shape[0] in (1, 3)
            and image.is_floating_point()):
        raise ValueError("expected a float image tensor (3, H, W) or (1, H, W) in [0, 1], got "
                         f"{getattr(image, 'dtype', type(image).__name__)} "
                         f"{tuple(getattr(image, 'shape', ()))}")
    channels = image.detach().cpu().float().numpy()
    if channels.shape[0] == 1:
        return channels[0]
    return np.tensordot(np.array(LUMA_WEIGHTS, np.float32), channels, axes=1)


def to_uint8_grey(image: torch.Tensor) -> np.ndarray:
    """The 8-bit grey image OpenCV's flow and stereo functions expect, ``uint8 (H, W)``:
    ``round(255 * g)`` clipped to ``0 ... 255``, with ``g`` the :func:`to_grey` image."""
    return np.clip(np.round(to_grey(image) * 255), 0, 255).astype(np.uint8)
