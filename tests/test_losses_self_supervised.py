"""MonoDepth's self-supervised stereo losses against closed forms, hand computations and skimage.

Independent truths: images shifted by a known disparity (exact for integer shifts, and for a
half-pixel shift of a linear ramp, which bilinear interpolation reproduces exactly), SSIM written
out with numpy and scikit-image's ``structural_similarity``, the smoothness of a single
disparity step worked out by hand, and finite differences for the gradients.
"""

import math
import re

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from course_lib.losses.self_supervised import (SelfSupervisedStereoLoss, appearance_loss,
                                               box_ssim_map, disparity_smoothness,
                                               left_right_consistency,
                                               stereo_self_supervised_loss, warp_by_disparity)

ALPHA = 0.85


def textured(seed, shape=(2, 3, 16, 24), dtype=torch.float32):
    return torch.from_numpy(np.random.default_rng(seed).random(shape)).to(dtype)


def right_from_left(left, shift, seed=99):
    """``right(x) = left(x + shift)``; the last ``shift`` columns (unseen by the left) random."""
    right = textured(seed, left.shape, left.dtype)
    right[..., :-shift] = left[..., shift:]
    return right


def constant_disparity(image, value):
    return torch.full_like(image[:, 0], value)


def columns(image):
    return torch.arange(image.shape[-1]).expand_as(image[:, 0])


def test_an_integer_shift_reconstructs_the_left_view_exactly():
    shift = 3
    left = textured(0)
    right = right_from_left(left, shift)
    reconstructed, in_frame = warp_by_disparity(right, constant_disparity(left, shift),
                                                "right_to_left")
    assert torch.equal(in_frame, columns(left) >= shift)
    inside = in_frame[:, None].expand_as(left)
    assert torch.allclose(reconstructed[inside], left[inside], atol=1e-6, rtol=0)
    assert float(appearance_loss(left, reconstructed, in_frame)) < 1e-6
    wrong, wrong_in_frame = warp_by_disparity(right, constant_disparity(left, shift + 1),
                                              "right_to_left")
    assert float(appearance_loss(left, wrong, wrong_in_frame)) > 0.1


def test_the_appearance_loss_is_lowest_at_the_true_disparity():
    shift = 4
    left = textured(1)
    right = right_from_left(left, shift)
    losses = {}
    for candidate in range(shift - 2, shift + 3):
        reconstructed, in_frame = warp_by_disparity(right, constant_disparity(left, candidate),
                                                    "right_to_left")
        losses[candidate] = float(appearance_loss(left, reconstructed, in_frame))
    assert min(losses, key=losses.get) == shift
    assert sorted(losses.values())[1] > 0.1


@pytest.mark.parametrize("direction", ["right_to_left", "left_to_right"])
def test_a_half_pixel_shift_of_a_ramp_reconstructs_exactly(direction):
    height, width, shift = 5, 12, 0.5
    slopes = torch.tensor([0.05, -0.03, 0.07], dtype=torch.float64).view(1, 3, 1, 1)
    offsets = torch.tensor([0.1, 0.8, 0.2], dtype=torch.float64).view(1, 3, 1, 1)
    x = torch.arange(width, dtype=torch.float64).expand(1, 1, height, width)
    left = slopes * x + offsets
    right = slopes * (x + shift) + offsets  # right(x) = left(x + d)
    source, target = (right, left) if direction == "right_to_left" else (left, right)
    reconstructed, in_frame = warp_by_disparity(source, constant_disparity(left, shift),
                                                direction)
    expected_in_frame = columns(left) >= 1 if direction == "right_to_left" else (
        columns(left) <= width - 2)
    assert torch.equal(in_frame, expected_in_frame)
    inside = in_frame[:, None].expand_as(left)
    assert torch.allclose(reconstructed[inside], target[inside], atol=1e-12, rtol=0)


def numpy_ssim(x, y):
    """SSIM of two equal-sized windows, population statistics, data range 1."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    mu_x, mu_y = x.mean(), y.mean()
    covariance = ((x - mu_x) * (y - mu_y)).mean()
    return ((2 * mu_x * mu_y + c1) * (2 * covariance + c2)) / (
        (mu_x ** 2 + mu_y ** 2 + c1) * (x.var() + y.var() + c2))


def test_box_ssim_of_one_3x3_window_matches_a_hand_computation():
    rng = np.random.default_rng(2)
    x, y = rng.random((3, 3)), rng.random((3, 3))
    ours = box_ssim_map(torch.from_numpy(x)[None, None], torch.from_numpy(y)[None, None])
    assert ours.shape == (1, 1, 1, 1)
    assert abs(float(ours) - numpy_ssim(x, y)) < 1e-12


def test_box_ssim_map_matches_scikit_image_with_a_3x3_uniform_window():
    rng = np.random.default_rng(3)
    x = rng.random((3, 14, 17))
    y = np.clip(x + rng.normal(0, 0.2, x.shape), 0, 1)
    ours = box_ssim_map(torch.from_numpy(x)[None], torch.from_numpy(y)[None])[0].numpy()
    for channel in range(3):
        _, expected = structural_similarity(x[channel], y[channel], win_size=3,
                                            gaussian_weights=False, use_sample_covariance=False,
                                            data_range=1.0, full=True)
        np.testing.assert_allclose(ours[channel], expected[1:-1, 1:-1], atol=1e-10)


def test_appearance_loss_averages_both_terms_over_the_same_window_centres():
    rng = np.random.default_rng(4)
    image, reconstructed = rng.random((2, 1, 3, 6, 7))
    valid = np.ones((1, 6, 7), dtype=bool)
    valid[0, 2, 4] = False
    reconstructed[0, :, 2, 4] = 50.0  # garbage where invalid: no window containing it may count
    total, count = 0.0, 0
    for i in range(1, 5):
        for j in range(1, 6):
            if not valid[0, i - 1:i + 2, j - 1:j + 2].all():
                continue
            for c in range(3):
                a, b = image[0, c, i - 1:i + 2, j - 1:j + 2], reconstructed[0, c, i - 1:i + 2,
                                                                             j - 1:j + 2]
                structure = (1 - numpy_ssim(a, b)) / 2
                total += (ALPHA * structure + (1 - ALPHA) * abs(a[1, 1] - b[1, 1])) / 3
            count += 1
    ours = appearance_loss(torch.from_numpy(image), torch.from_numpy(reconstructed),
                           torch.from_numpy(valid), ALPHA)
    assert count == 20 - 9
    assert abs(float(ours) - total / count) < 1e-12


def test_smoothness_of_a_constant_disparity_is_zero():
    image = textured(5)
    assert float(disparity_smoothness(constant_disparity(image, 7.0), image)) == 0.0


@pytest.mark.parametrize("axis", ["x", "y"])
def test_smoothness_of_one_step_is_its_closed_form_and_cheaper_at_an_image_edge(axis):
    height, width, start, low, high, contrast = 8, 10, 4, 2.0, 5.0, 0.6
    x = torch.arange(width, dtype=torch.float64).expand(1, height, width)
    disparity = torch.where(x >= start, high, low)
    edge_image = torch.where(x >= start, contrast, 0.0)[:, None].expand(1, 3, height, width)
    flat_image = torch.zeros_like(edge_image)
    if axis == "y":  # the same step turned by 90 degrees: it is the vertical term's
        disparity, edge_image, flat_image = (t.transpose(-1, -2).contiguous()
                                             for t in (disparity, edge_image, flat_image))
    mean = (start * low + (width - start) * high) / width
    # the jump |high - low| / mean appears once per line, among (width - 1) differences per line
    flat = (high - low) / mean / (width - 1)
    on_edge = disparity_smoothness(disparity, edge_image)
    off_edge = disparity_smoothness(disparity, flat_image)
    assert abs(float(off_edge) - flat) < 1e-6 * flat
    assert abs(float(on_edge) - flat * math.exp(-contrast)) < 1e-6 * flat
    assert float(disparity_smoothness(3 * disparity, edge_image)) == pytest.approx(
        float(on_edge), rel=1e-6)  # the mean normalisation: blind to the disparity scale


@pytest.mark.parametrize("reference", ["left", "right"])
@pytest.mark.parametrize("offset", [0.0, 0.75, -0.75])
def test_left_right_consistency_of_constant_maps_is_their_offset(reference, offset):
    disparity_left = torch.full((2, 6, 12), 2.5)
    disparity_right = disparity_left + offset
    value = left_right_consistency(disparity_left, disparity_right, reference)
    assert float(value) == pytest.approx(abs(offset), abs=1e-6)


def test_left_right_consistency_samples_the_right_map_where_the_left_disparity_points():
    width, left_value, slope, intercept = 12, 3.0, 0.25, 1.0
    x = torch.arange(width, dtype=torch.float64).expand(1, 4, width)
    disparity_left = torch.full_like(x, left_value)
    disparity_right = slope * x + intercept
    in_frame = np.arange(width) >= left_value
    sampled = slope * (np.arange(width)[in_frame] - left_value) + intercept  # d_r(x - d_l)
    expected = np.abs(left_value - sampled).mean()
    ours = left_right_consistency(disparity_left, disparity_right, "left")
    assert float(ours) == pytest.approx(expected, rel=1e-12)


def smooth_pair(shift, height=6, width=9):
    """A smooth left image and its right view ``right(x) = left(x + shift)``, float64."""
    y, x = torch.meshgrid(torch.arange(height, dtype=torch.float64),
                          torch.arange(width, dtype=torch.float64), indexing="ij")
    phases = torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64).view(1, 3, 1, 1)

    def render(x_shift):
        return 0.5 + 0.4 * torch.sin(0.7 * (x + x_shift) + 0.3 * y + phases)

    return render(0.0), render(shift)


def test_appearance_loss_gradients_match_finite_differences():
    left, right = smooth_pair(1.5)

    def loss_of(disparity):
        reconstructed, in_frame = warp_by_disparity(right, disparity, "right_to_left")
        return appearance_loss(left, reconstructed, in_frame)

    per_pixel = (1.2 + 0.3 * textured(10, (1, 6, 9), torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(loss_of, (per_pixel,), eps=1e-6, atol=1e-6)
    constant = torch.tensor(1.3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda d: loss_of(d.expand(1, 6, 9)), (constant,))
    (gradient,) = torch.autograd.grad(loss_of(constant.expand(1, 6, 9)), constant)
    assert float(gradient) < 0  # 1.3 is short of the true 1.5: the loss falls as d grows


def test_the_stereo_loss_is_zero_for_the_true_disparities_and_records_its_parts():
    shift = 2
    left = textured(6)
    right = right_from_left(left, shift)
    true_disparity = constant_disparity(left, shift)
    parts = stereo_self_supervised_loss(true_disparity, true_disparity.clone(), left, right)
    assert set(parts) == {"loss", "appearance", "smoothness", "consistency"}
    assert parts["loss"].item() < 1e-6
    disp_left = (true_disparity + 0.4 * textured(7, true_disparity.shape)).requires_grad_()
    disp_right = (true_disparity + 0.4 * textured(8, true_disparity.shape)).requires_grad_()
    parts = stereo_self_supervised_loss(disp_left, disp_right, left, right, smoothness=0.1,
                                        consistency=2.0)
    weighted = parts["appearance"] + 0.1 * parts["smoothness"] + 2.0 * parts["consistency"]
    assert parts["loss"].item() == pytest.approx(weighted.item(), rel=1e-6)
    assert min(parts[name].item() for name in ("appearance", "smoothness", "consistency")) > 0
    parts["loss"].backward()
    assert disp_left.grad.abs().sum() > 0 and disp_right.grad.abs().sum() > 0


class ChannelAsDisparity(torch.nn.Module):
    """A stand-in stereo net: its ``[refined, coarse]`` maps are the left input's red channel
    times 10 and 5, so which image each call saw can be read off its output."""

    def multiscale(self, left, right):
        return [10 * left[:, :1], 5 * left[:, :1]]


class ConstantNet(torch.nn.Module):
    """A stand-in stereo net that finds the same disparity everywhere."""

    def __init__(self, value):
        super().__init__()
        self.value = value

    def multiscale(self, left, right):
        return [torch.full_like(left[:, :1], float(self.value))] * 2


def test_the_right_view_disparity_is_the_nets_answer_on_the_mirrored_pair():
    left, right = textured(10), textured(11)
    lefts, rights = SelfSupervisedStereoLoss.disparities(ChannelAsDisparity(), left, right)
    assert torch.equal(lefts[0], 10 * left[:, :1]) and torch.equal(lefts[1], 5 * left[:, :1])
    # mirrored, the right view is the net's "left" input; flipped back it is the right view
    assert torch.equal(rights[0], 10 * right[:, :1]) and torch.equal(rights[1], 5 * right[:, :1])


def test_the_label_free_loss_is_the_weighted_stereo_loss_with_the_papers_balance():
    left, right = textured(12), textured(13)
    batch = {"left": left, "right": right}  # no disparity, no valid: the labels are not needed
    values = SelfSupervisedStereoLoss()(ChannelAsDisparity(), batch)
    width = left.shape[-1]
    parts = [stereo_self_supervised_loss(scale * left[:, 0], scale * right[:, 0], left, right,
                                         consistency=1.0 / width) for scale in (10, 5)]
    assert values["loss"].item() == pytest.approx(
        (parts[0]["loss"] + 0.5 * parts[1]["loss"]).item(), rel=1e-6)
    assert values["consistency"].item() == pytest.approx(parts[0]["consistency"].item())
    default = stereo_self_supervised_loss(10 * left[:, 0], 10 * right[:, 0], left, right)
    assert default["loss"].item() == pytest.approx(parts[0]["loss"].item(), rel=1e-6)
    fixed = SelfSupervisedStereoLoss(consistency=1.0)(ChannelAsDisparity(), batch)
    assert fixed["loss"].item() > values["loss"].item()  # W times the paper's weight


def test_a_net_that_finds_the_true_shift_scores_lower_than_one_that_finds_none():
    shift = 3
    left = textured(14)
    batch = {"left": left, "right": right_from_left(left, shift)}
    loss = SelfSupervisedStereoLoss()
    right_answer, no_answer = loss(ConstantNet(shift), batch), loss(ConstantNet(0), batch)
    assert right_answer["appearance"].item() < 0.2 * no_answer["appearance"].item()
    assert right_answer["consistency"].item() == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="gives 2 disparity maps but the loss has 3 weights"):
        SelfSupervisedStereoLoss(weights=(1, 1, 1))(ConstantNet(shift), batch)


def test_disparity_may_carry_a_channel_of_one():
    left, right = textured(8), textured(9)
    disparity = 2.0 + textured(10, (2, 16, 24))
    flat = warp_by_disparity(right, disparity, "right_to_left")
    channel = warp_by_disparity(right, disparity[:, None], "right_to_left")
    assert all(torch.equal(a, b) for a, b in zip(flat, channel))
    assert float(disparity_smoothness(disparity, left)) == float(
        disparity_smoothness(disparity[:, None], left))


@pytest.mark.parametrize("call, message", [
    (lambda: warp_by_disparity(textured(0), torch.ones(2, 16, 24), "up"), "direction"),
    (lambda: warp_by_disparity(textured(0), torch.ones(2, 16, 23), "right_to_left"), "(B, H, W)"),
    (lambda: warp_by_disparity(textured(0)[0], torch.ones(16, 24), "left_to_right"), "(B, C"),
    (lambda: appearance_loss(textured(0), textured(1), alpha=1.5), "alpha"),
    (lambda: appearance_loss(textured(0), textured(1)[:, :2]), "differ in shape"),
    (lambda: appearance_loss(textured(0), textured(1), torch.ones(2, 16, 20, dtype=torch.bool)),
     "valid"),
    (lambda: box_ssim_map(torch.rand(1, 1, 2, 5), torch.rand(1, 1, 2, 5)), "3x3"),
    (lambda: left_right_consistency(torch.ones(2, 5, 6), torch.ones(2, 5, 6), "up"), "reference"),
    (lambda: left_right_consistency(torch.ones(2, 5, 6), torch.ones(2, 5, 7)), "one (B, H, W)"),
    (lambda: stereo_self_supervised_loss(torch.ones(2, 16, 24), torch.ones(2, 16, 24),
                                         textured(0), textured(1)[..., :20]), "differ in shape"),
])
def test_bad_inputs_are_refused_with_a_clear_message(call, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        call()
