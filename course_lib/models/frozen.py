"""An encoder reused as a fixed feature extractor: the "frozen" half of transfer learning.

Freezing takes two things, and forgetting the second is a classic mistake:

* no gradient reaches the encoder's parameters (``requires_grad = False``), so an optimiser
  built from the trainable parameters leaves them as they were loaded;
* its batch-normalisation layers stay in evaluation mode: in training mode a BN layer
  normalises with the batch's statistics and *updates* its running mean and variance,

  .. math:: \\hat\\mu \\leftarrow (1 - m)\\,\\hat\\mu + m\\,\\mu_{batch}, \\quad m = 0.1,

  so a "frozen" encoder in training mode still drifts away from what it learnt.

:class:`FrozenEncoder` does both, whatever ``model.train()`` the training loop calls.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["FrozenEncoder"]


class FrozenEncoder(nn.Module):
    """``encoder`` with its weights and BN statistics fixed; the same ``feature_maps`` and
    ``feature_channels``, so any depth decoder takes it in place of a trainable encoder."""

    def __init__(self, encoder: nn.Module):
        super().__init__()
        self.encoder = encoder.requires_grad_(False).eval()
        self.feature_channels = list(encoder.feature_channels)

    def train(self, mode: bool = True) -> "FrozenEncoder":
        super().train(mode)
        self.encoder.eval()  # BN keeps its running statistics
        return self

    def feature_maps(self, x: torch.Tensor) -> list[torch.Tensor]:
        return self.encoder.feature_maps(x)
