"""Looking into a model: its outputs as one list, and which of its parts train.

:func:`frozen_parts` is the check worth printing before every run: an optimiser built from
``model.decoder.parameters()`` leaves every other part at its initialisation, without a
warning (the depth paper's segmentation head, notebook 04).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["predictions", "frozen_parts"]


def predictions(model: nn.Module, image: torch.Tensor) -> list[torch.Tensor]:
    """A model's outputs as a list, finest first (one entry for single-scale models)."""
    output = model(image)
    return output if isinstance(output, list) else [output]


def frozen_parts(model: nn.Module) -> dict[str, float]:
    """Fraction of trainable parameters in each top-level part of ``model`` (0 = frozen):

    .. math:: f_{part} = \\frac{\\sum_{p \\in part,\\ p\\ \\text{trains}} |p|}
              {\\sum_{p \\in part} |p|}

    with ``|p|`` the number of entries of parameter ``p``; parts without parameters are left out.
    """
    fractions = {}
    for name, part in model.named_children():
        sizes = [(p.numel(), p.requires_grad) for p in part.parameters()]
        total = sum(n for n, _ in sizes)
        if total:
            fractions[name] = sum(n for n, trains in sizes if trains) / total
    return fractions
