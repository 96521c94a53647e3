"""Self-supervised losses for depth from a rectified stereo pair: no ground truth, only images.

Source: Godard, Mac Aodha and Brostow, "Unsupervised Monocular Depth Estimation with Left-Right
Consistency", CVPR 2017 (MonoDepth), Sec. 3.2 and 3.3. A net predicts a disparity map for each
view; warping the other view by it reconstructs the view, and the loss asks the reconstruction
to look like the image (appearance), the disparity to be smooth except at image edges
(smoothness), and the two disparity maps to agree (left-right consistency):

.. math:: C = \\alpha_{ap}(C_{ap}^l + C_{ap}^r) + \\alpha_{ds}(C_{ds}^l + C_{ds}^r)
          + \\alpha_{lr}(C_{lr}^l + C_{lr}^r), \\qquad
          \\alpha_{ap} = 1,\\; \\alpha_{ds} = 0.1,\\; \\alpha_{lr} = 1.

Sign convention (the course's): disparity is in pixels, and a left-image pixel ``(x, y)`` with
disparity ``d`` is the same point as the right-image pixel ``(x - d, y)``; points in front of
the cameras have ``d > 0`` (``d = 0`` at infinity). A negative disparity is computed as given
(it would be a point behind the cameras). Images are ``(B, 3, H, W)`` in [0, 1]; disparities
``(B, H, W)`` or ``(B, 1, H, W)``.

Three differences from the paper, each on purpose:

* Disparity is in pixels, MonoDepth's is a fraction of the image width, so a consistency weight
  of 1 would be ``W`` times the paper's: the default, ``consistency = 1 / W``, reproduces the
  paper's balance.
* Pixels whose match falls outside the other image have no reconstruction and are left out of
  the appearance and consistency terms (the ``in_frame`` mask of
  :func:`course_lib.geometry.backward_warp`).
* The smoothness term acts on the disparity divided by its mean (MonoDepth2, Godard et al.,
  ICCV 2019): otherwise the cheapest way to lower it is to shrink all the disparities.

The paper sums the loss over four output scales; :func:`stereo_self_supervised_loss` is the loss
of one scale (call it once per scale, with the images resized to that scale).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from course_lib.geometry import backward_warp
from course_lib.losses.depth import masked_mean

__all__ = ["warp_by_disparity", "box_ssim_map", "appearance_loss", "disparity_smoothness",
           "left_right_consistency", "stereo_self_supervised_loss", "SelfSupervisedStereoLoss"]

_FLOW_SIGN = {"right_to_left": -1.0, "left_to_right": 1.0}  # the sign of the horizontal flow
_SSIM_WINDOW = 3


def _check_image(name: str, image: torch.Tensor) -> None:
    if image.dim() != 4:
        raise ValueError(f"{name} must be a (B, C, H, W) batch, got {tuple(image.shape)}")


def _disparity_batch(name: str, disparity: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """``disparity`` as ``(B, H, W)`` (also from ``(B, 1, H, W)``), matching ``image``'s B, H, W."""
    if disparity.dim() == 4 and disparity.shape[1] == 1:
        disparity = disparity[:, 0]
    expected = (image.shape[0],) + tuple(image.shape[-2:])
    if tuple(disparity.shape) != expected:
        raise ValueError(f"{name} must be (B, H, W) or (B, 1, H, W) pixels with B, H, W = "
                         f"{expected} of the image, got {tuple(disparity.shape)}")
    return disparity


def warp_by_disparity(image: torch.Tensor, disparity: torch.Tensor,
                      direction: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Reconstruct one view of a rectified pair from the other, by horizontal bilinear sampling.

    .. math:: \\hat I^l(x, y) = I^r(x - d^l(x, y),\\, y) \\quad \\text{("right_to_left")},
              \\qquad \\hat I^r(x, y) = I^l(x + d^r(x, y),\\, y) \\quad \\text{("left_to_right")}

    Args:
        image: ``(B, C, H, W)``, the view sampled from (the right image for "right_to_left").
        disparity: ``(B, H, W)`` or ``(B, 1, H, W)`` pixels, the disparity of the view being
            reconstructed (the left disparity for "right_to_left").
        direction: "right_to_left" or "left_to_right".

    Returns:
        ``(reconstructed, in_frame)``: ``(B, C, H, W)`` and a bool ``(B, H, W)`` mask, True where
        the sampled point lies inside ``image`` (elsewhere ``reconstructed`` is 0).
    """
    if direction not in _FLOW_SIGN:
        raise ValueError(f"direction must be one of {sorted(_FLOW_SIGN)}, got {direction!r}")
    _check_image("image", image)
    disparity = _disparity_batch("disparity", disparity, image)
    horizontal = _FLOW_SIGN[direction] * disparity
    return backward_warp(image, torch.stack([horizontal, torch.zeros_like(horizontal)], dim=1))


def box_ssim_map(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """SSIM over 3x3 windows of equal weights, MonoDepth's, valid windows only.

    .. math:: \\mathrm{SSIM}(x, y) = \\frac{(2\\mu_x\\mu_y + C_1)(2\\sigma_{xy} + C_2)}
              {(\\mu_x^2 + \\mu_y^2 + C_1)(\\sigma_x^2 + \\sigma_y^2 + C_2)},\\qquad
              C_1 = 0.01^2,\\; C_2 = 0.03^2,

    with ``mu``, ``sigma^2``, ``sigma_xy`` the mean, population variance and covariance of the
    9 pixels of each window (images in [0, 1]). ``(B, C, H, W)`` -> ``(B, C, H - 2, W - 2)``:
    entry ``[b, c, i, j]`` is the window centred on pixel ``(i + 1, j + 1)``.
    """
    if x.shape != y.shape or x.dim() != 4 or min(x.shape[-2:]) < _SSIM_WINDOW:
        raise ValueError(f"box_ssim_map expects two (B, C, H, W) tensors of one shape, at least "
                         f"3x3 pixels, got {tuple(x.shape)} and {tuple(y.shape)}")
    c1, c2 = 0.01 ** 2, 0.03 ** 2

    def window_mean(values):
        return F.avg_pool2d(values, _SSIM_WINDOW, stride=1)

    mu_x, mu_y = window_mean(x), window_mean(y)
    var_x = window_mean(x * x) - mu_x ** 2
    var_y = window_mean(y * y) - mu_y ** 2
    cov_xy = window_mean(x * y) - mu_x * mu_y
    return ((2 * mu_x * mu_y + c1) * (2 * cov_xy + c2)) / (
        (mu_x ** 2 + mu_y ** 2 + c1) * (var_x + var_y + c2))


def _window_inside(valid: torch.Tensor) -> torch.Tensor:
    """``(B, H, W)`` bool -> ``(B, H - 2, W - 2)``: True where the whole 3x3 window is valid."""
    invalid = (~valid)[:, None].float()
    return F.max_pool2d(invalid, _SSIM_WINDOW, stride=1)[:, 0] == 0


def appearance_loss(image: torch.Tensor, reconstructed: torch.Tensor,
                    valid: torch.Tensor | None = None, alpha: float = 0.85) -> torch.Tensor:
    """MonoDepth's photometric reconstruction error (paper eq. 2), over the valid pixels.

    .. math:: C_{ap} = \\frac{1}{|V|} \\sum_{p \\in V} \\frac{1}{C} \\sum_c \\Big[
              \\alpha\\, \\frac{1 - \\mathrm{SSIM}(I, \\hat I)_{p,c}}{2}
              + (1 - \\alpha)\\, |I_{p,c} - \\hat I_{p,c}| \\Big]

    SSIM uses :func:`box_ssim_map`'s 3x3 windows, as MonoDepth does: a disparity error then
    shows at the pixels it affects (an 11x11 window would smear it over 121 pixels), and only a
    1-pixel border is lost, which matters at the coarse scales of a multi-scale loss. Both
    terms are averaged over the same pixels ``V``: the centres of the 3x3 windows that lie
    inside the image and contain only valid pixels (MonoDepth averages its L1 term over the
    whole image and its SSIM term over the interior).

    Args:
        image, reconstructed: ``(B, C, H, W)`` in [0, 1].
        valid: bool ``(B, H, W)`` (e.g. the ``in_frame`` of :func:`warp_by_disparity`), or None
            for all pixels.
        alpha: the weight of the SSIM term, 0.85 in the paper.
    """
    _check_image("image", image)
    if reconstructed.shape != image.shape:
        raise ValueError(f"image {tuple(image.shape)} and reconstructed "
                         f"{tuple(reconstructed.shape)} differ in shape")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1], got {alpha}")
    if valid is None:
        valid = torch.ones_like(image[:, 0], dtype=torch.bool)
    elif valid.shape != image[:, 0].shape:
        raise ValueError(f"valid must be a bool (B, H, W) mask {tuple(image[:, 0].shape)}, "
                         f"got {tuple(valid.shape)}")
    structure = (1 - box_ssim_map(image, reconstructed)) / 2
    absolute = (image - reconstructed).abs()[..., 1:-1, 1:-1]
    per_pixel = (alpha * structure + (1 - alpha) * absolute).mean(dim=1)
    return masked_mean(per_pixel, _window_inside(valid))


def disparity_smoothness(disparity: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of the mean-normalised disparity (paper eq. 3, MonoDepth2's norm).

    .. math:: C_{ds} = \\mathrm{mean}\\Big(|\\partial_x d^*|\\, e^{-\\overline{|\\partial_x I|}}
              \\Big) + \\mathrm{mean}\\Big(|\\partial_y d^*|\\, e^{-\\overline{|\\partial_y I|}}
              \\Big), \\qquad d^* = \\frac{d}{\\mathrm{mean}_{\\text{image}}(|d|)},

    with forward differences (``(H, W - 1)`` values for ``x``, ``(H - 1, W)`` for ``y``, each
    term averaged over its own values), :math:`\\overline{|\\partial I|}` the absolute image
    gradient averaged over the colour channels, and the mean of ``|d|`` taken per image (for
    positive disparities it is MonoDepth2's mean disparity). A disparity jump costs less where
    the image has an edge, where depth discontinuities usually are. The normalisation makes
    the term blind to the scale of ``d``, so it cannot pull the disparities towards 0.

    Args:
        disparity: ``(B, H, W)`` or ``(B, 1, H, W)`` pixels. image: ``(B, C, H, W)`` in [0, 1],
            the view the disparity belongs to.
    """
    _check_image("image", image)
    disparity = _disparity_batch("disparity", disparity, image)
    scale = disparity.abs().mean(dim=(1, 2), keepdim=True) + 1e-7
    normalised = disparity / scale
    terms = []
    for dim in (2, 1):  # x, then y, of the (B, H, W) disparity
        disparity_step = normalised.diff(dim=dim).abs()
        image_step = image.diff(dim=dim + 1).abs().mean(dim=1)
        terms.append((disparity_step * torch.exp(-image_step)).mean())
    return terms[0] + terms[1]


def left_right_consistency(disparity_left: torch.Tensor, disparity_right: torch.Tensor,
                           reference: str = "left") -> torch.Tensor:
    """Agreement of the two disparity maps (paper eq. 4), over the in-frame pixels.

    .. math:: C_{lr}^l = \\frac{1}{|V|} \\sum_{(x, y) \\in V}
              \\big|d^l(x, y) - d^r(x - d^l(x, y),\\, y)\\big| \\quad (\\text{reference "left"}),
              \\qquad C_{lr}^r = \\frac{1}{|V|} \\sum_{(x, y) \\in V}
              \\big|d^r(x, y) - d^l(x + d^r(x, y),\\, y)\\big| \\quad (\\text{"right"}),

    the other map sampled bilinearly where the reference disparity points to, ``V`` the pixels
    whose sampled point lies inside the map; the result is in pixels.

    Args:
        disparity_left, disparity_right: ``(B, H, W)`` or ``(B, 1, H, W)`` pixels.
        reference: "left" or "right", the view whose pixels are averaged over.
    """
    if reference not in ("left", "right"):
        raise ValueError(f"reference must be 'left' or 'right', got {reference!r}")
    if disparity_left.shape != disparity_right.shape or disparity_left.dim() not in (3, 4):
        raise ValueError(f"disparity_left {tuple(disparity_left.shape)} and disparity_right "
                         f"{tuple(disparity_right.shape)} must be one (B, H, W) or (B, 1, H, W) "
                         f"shape")
    if disparity_left.dim() == 3:
        disparity_left, disparity_right = disparity_left[:, None], disparity_right[:, None]
    if reference == "left":
        own, other, direction = disparity_left, disparity_right, "right_to_left"
    else:
        own, other, direction = disparity_right, disparity_left, "left_to_right"
    other_sampled, in_frame = warp_by_disparity(other, own, direction)
    return masked_mean((own - other_sampled).abs()[:, 0], in_frame)


def stereo_self_supervised_loss(disp_left: torch.Tensor, disp_right: torch.Tensor,
                                left: torch.Tensor, right: torch.Tensor, alpha: float = 0.85,
                                smoothness: float = 0.1,
                                consistency: float | None = None) -> dict[str, torch.Tensor]:
    """MonoDepth's training loss of one scale, both views (the module's equation for ``C``).

    .. math:: L = (C_{ap}^l + C_{ap}^r) + \\lambda_{ds}(C_{ds}^l + C_{ds}^r)
              + \\lambda_{lr}(C_{lr}^l + C_{lr}^r)

    with the left view reconstructed from the right by ``disp_left`` and the right view from
    the left by ``disp_right`` (:func:`warp_by_disparity`), each appearance term over its
    in-frame pixels.

    Args:
        disp_left, disp_right: ``(B, H, W)`` or ``(B, 1, H, W)`` pixels, positive for points in
            front of the cameras.
        left, right: ``(B, 3, H, W)`` in [0, 1], a rectified pair.
        alpha: the SSIM weight of :func:`appearance_loss`.
        smoothness, consistency: ``lambda_ds`` and ``lambda_lr`` (pixels; see the module's note
            on the paper's units); ``consistency=None`` is ``1 / W`` for images ``W`` pixels
            wide, the paper's balance.

    Returns:
        ``{"loss": L, "appearance": ..., "smoothness": ..., "consistency": ...}``, the parts
        unweighted (each the sum over both views), as :func:`course_lib.train.fit` records them.
    """
    if left.shape != right.shape:
        raise ValueError(f"left {tuple(left.shape)} and right {tuple(right.shape)} differ in "
                         f"shape")
    left_hat, left_in_frame = warp_by_disparity(right, disp_left, "right_to_left")
    right_hat, right_in_frame = warp_by_disparity(left, disp_right, "left_to_right")
    appearance = (appearance_loss(left, left_hat, left_in_frame, alpha)
                  + appearance_loss(right, right_hat, right_in_frame, alpha))
    smooth = disparity_smoothness(disp_left, left) + disparity_smoothness(disp_right, right)
    if consistency is None:
        consistency = 1.0 / left.shape[-1]
    agreement = (left_right_consistency(disp_left, disp_right, "left")
                 + left_right_consistency(disp_left, disp_right, "right"))
    total = appearance + smoothness * smooth + consistency * agreement
    return {"loss": total, "appearance": appearance, "smoothness": smooth,
            "consistency": agreement}


class SelfSupervisedStereoLoss:
    """A stereo net's training loss without labels, for :func:`course_lib.train.fit`.

    The net gives the left view's disparities from ``(left, right)`` (``model.multiscale``:
    the ``[refined, coarse]`` maps of a cost-volume net). The right view's come from the same
    net run on the mirrored pair ``(flip(right), flip(left))``, flipped back: mirrored, the
    right view becomes a left view whose match lies ``d`` pixels to its left, the course's
    convention, so one net serves both views (MonoDepth's net outputs the two maps instead).
    The loss is :func:`stereo_self_supervised_loss` of each output, weighted by ``weights``,
    at full resolution. The batch's labels (``disparity``, ``valid``) are never read: they may
    only score the net afterwards.

    ``consistency=None`` (the default, as for :func:`stereo_self_supervised_loss`) weighs the
    left-right term by ``1 / W`` for images ``W`` pixels wide, the paper's balance (see the
    module's note on units). With a weight of 1 per pixel the term is ``W`` times stronger, and
    two maps agree best when both are constant: a net that outputs one disparity everywhere
    satisfies it at no appearance cost it can see.
    """

    def __init__(self, weights: tuple[float, ...] = (1.0, 0.5), *, alpha: float = 0.85,
                 smoothness: float = 0.1, consistency: float | None = None):
        self.weights, self.alpha = tuple(weights), alpha
        self.smoothness, self.consistency = smoothness, consistency

    @staticmethod
    def disparities(model, left: torch.Tensor, right: torch.Tensor):
        """``(lefts, rights)``: the net's disparity maps of the left view, and of the right view
        from the mirrored pair (each a list, one map per output of ``model.multiscale``)."""
        lefts = model.multiscale(left, right)
        rights = [d.flip(-1) for d in model.multiscale(right.flip(-1), left.flip(-1))]
        return lefts, rights

    def __call__(self, model, batch: dict) -> dict[str, torch.Tensor]:
        left, right = batch["left"], batch["right"]
        lefts, rights = self.disparities(model, left, right)
        if len(lefts) != len(self.weights):
            raise ValueError(f"the net gives {len(lefts)} disparity maps but the loss has "
                             f"{len(self.weights)} weights")
        parts = [stereo_self_supervised_loss(disp_left, disp_right, left, right, self.alpha,
                                             self.smoothness, self.consistency)
                 for disp_left, disp_right in zip(lefts, rights)]
        total = sum(weight * part["loss"] for weight, part in zip(self.weights, parts))
        return {"loss": total, **{key: parts[0][key].detach()
                                  for key in ("appearance", "smoothness", "consistency")}}

    def describe(self) -> dict:
        return {"call": type(self).__call__, "weights": self.weights, "alpha": self.alpha,
                "smoothness": self.smoothness, "consistency": self.consistency}
