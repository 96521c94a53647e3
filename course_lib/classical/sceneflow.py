"""Classical scene flow (notebook 07): DIS optical flow plus SGBM at both times.

The four maps of KITTI's convention from two classical methods,

.. math:: w = \\mathrm{DIS}(L_1, L_2), \\qquad d_1 = \\mathrm{SGBM}(L_1, R_1), \\qquad
          d_2(x) = \\mathrm{SGBM}(L_2, R_2)\\big(x + w(x)\\big),

the disparity at ``t + 1`` brought back to the reference pixels at ``t`` by backward warping
with the flow (as :class:`course_lib.models.SceneFlowNet` does with its networks).
"""

from __future__ import annotations

import torch

from course_lib.classical.flow import dis
from course_lib.classical.stereo import sgbm
from course_lib.geometry import backward_warp

__all__ = ["classical_sceneflow"]


def classical_sceneflow(left1, right1, left2, right2, max_disparity: int) -> dict:
    """DIS flow + SGBM at ``t`` + SGBM at ``t + 1`` warped by the flow, one sample ``(3, H, W)``.

    Returns ``flow (2, H, W)``, ``disp1, disp2 (H, W)`` and the estimate's masks
    ``valid_disp1`` (SGBM's accepted matches) and ``valid_disp2`` (accepted at ``t + 1``, at a
    point the flow keeps inside the frame, all four bilinear neighbours accepted).
    """
    flow = dis(left1, left2)
    disp1, valid1 = sgbm(left1, right1, max_disparity)
    disp_t2, valid_t2 = sgbm(left2, right2, max_disparity)
    planes = torch.stack([disp_t2, valid_t2.float()])
    warped, in_frame = backward_warp(planes, flow)
    return {"flow": flow, "disp1": disp1, "disp2": warped[0], "valid_disp1": valid1,
            "valid_disp2": in_frame & (warped[1] > 1 - 1e-4)}
