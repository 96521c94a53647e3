"""Depth losses and SSIM against scikit-image, closed forms and naive float64 definitions."""

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from course_lib.losses.depth import (CODE_BETA, PAPER_BETA, dense_depth_loss, masked_l1,
                                     masked_l2, masked_smooth_l1, scale_invariant_log_loss,
                                     smooth_l1_per_image)
from course_lib.losses.ssim import ssim, ssim_map


def random_depth(seed, shape=(2, 24, 32), invalid_fraction=0.2):
    rng = np.random.default_rng(seed)
    target = torch.from_numpy(rng.uniform(0.5, 10.0, shape))
    pred = torch.from_numpy(rng.uniform(0.5, 10.0, shape))
    valid = torch.from_numpy(rng.random(shape) > invalid_fraction)
    return pred, target, valid


@pytest.mark.parametrize("data_range", [1.0, 20.0])
def test_ssim_matches_scikit_image(data_range):
    rng = np.random.default_rng(1)
    x = rng.random((3, 40, 52)) * data_range
    y = np.clip(x + rng.normal(0, 0.2 * data_range, x.shape), 0, data_range)
    expected = structural_similarity(x, y, gaussian_weights=True, sigma=1.5, channel_axis=0,
                                     use_sample_covariance=False, data_range=data_range)
    ours = ssim(torch.from_numpy(x)[None], torch.from_numpy(y)[None], data_range)
    assert abs(float(ours) - expected) < 1e-4


def test_ssim_of_an_image_with_itself_is_one_and_map_drops_a_5_pixel_border():
    x = torch.rand(2, 1, 30, 40, dtype=torch.float64)
    similarity = ssim_map(x, x, 1.0)
    assert similarity.shape == (2, 1, 20, 30)
    assert torch.allclose(similarity, torch.ones_like(similarity))


def test_pixel_losses_equal_naive_means_over_valid_pixels():
    pred, target, valid = random_depth(0)
    errors = (pred - target).numpy()[valid.numpy()]
    assert np.isclose(float(masked_l1(pred, target, valid)), np.abs(errors).mean())
    assert np.isclose(float(masked_l2(pred[:, None], target, valid)), (errors ** 2).mean())


@pytest.mark.parametrize("beta", [CODE_BETA, PAPER_BETA])
def test_smooth_l1_is_quadratic_below_beta_and_linear_above(beta):
    pred, target, valid = random_depth(1)
    e = np.abs((pred - target).numpy()[valid.numpy()])
    naive = np.where(e < beta, 0.5 * e ** 2 / beta, e - 0.5 * beta).mean()
    assert np.isclose(float(masked_smooth_l1(pred, target, valid, beta=beta)), naive)


def test_invalid_pixels_do_not_change_any_loss():
    pred, target, valid = random_depth(2)
    corrupted = torch.where(valid, target, torch.full_like(target, 1e6))
    for loss in (masked_l1, masked_l2, masked_smooth_l1, scale_invariant_log_loss,
                 dense_depth_loss):
        assert torch.isclose(loss(pred, target, valid), loss(pred, corrupted, valid)), loss


def test_scale_invariant_loss_with_lambda_one_ignores_a_global_scale():
    pred, target, valid = random_depth(3)
    base = scale_invariant_log_loss(pred, target, valid, lam=1.0)
    assert torch.isclose(scale_invariant_log_loss(3.7 * pred, target, valid, lam=1.0), base)


def test_scale_invariant_loss_equals_eigen_equation_4_per_image():
    pred, target, valid = random_depth(4)
    per_image = []
    for b in range(pred.shape[0]):
        g = np.log(pred[b].numpy()[valid[b].numpy()]) - np.log(target[b].numpy()[valid[b].numpy()])
        per_image.append((g ** 2).mean() - 0.5 * g.mean() ** 2)
    assert np.isclose(float(scale_invariant_log_loss(pred, target, valid)), np.mean(per_image))


def test_dense_depth_loss_is_zero_for_a_perfect_prediction_and_positive_otherwise():
    pred, target, valid = random_depth(5, invalid_fraction=0.0)
    assert float(dense_depth_loss(target, target, valid)) == pytest.approx(0.0, abs=1e-9)
    assert float(dense_depth_loss(pred, target, valid)) > 0.1


def test_dense_depth_loss_terms_on_a_constant_offset_in_normalised_depth():
    # Both maps constant: no gradient difference; SSIM has a closed form for constant windows:
    # (2 a b + C1) / (a^2 + b^2 + C1), with y = 10 / d.
    shape = (1, 16, 16)
    valid = torch.ones(shape, dtype=torch.bool)
    pred, target = torch.full(shape, 2.0, dtype=torch.float64), torch.full(shape, 4.0, dtype=torch.float64)
    a, b, c1 = 10 / 2.0, 10 / 4.0, (0.01 * 10 / 0.1) ** 2
    expected = 0.1 * abs(a - b) + (1 - (2 * a * b + c1) / (a * a + b * b + c1)) / 2
    assert float(dense_depth_loss(pred, target, valid)) == pytest.approx(expected, rel=1e-9)


def test_losses_reject_a_wrong_shape_with_a_clear_message():
    pred, target, valid = random_depth(6)
    with pytest.raises(ValueError, match="expected pred"):
        masked_l1(pred[:, :10], target, valid)
    with pytest.raises(ValueError, match="bool"):
        masked_l1(pred, target, valid.float())


def test_smooth_l1_per_image_weighs_each_image_the_same_as_the_metrics_do():
    """Two images, errors 0.5 m on one valid pixel and 3 m on three: per image 0.125 and
    2.5 (beta = 1: e^2 / 2 below 1 m, |e| - 1/2 above), mean 1.3125; pooling the four pixels would
    give 1.90625. An image without a valid pixel is skipped, as evaluate_depth skips it."""
    depth_map = torch.full((3, 1, 4), 2.0)
    pred = depth_map + torch.tensor([0.5, 3.0, 3.0, 3.0])
    valid = torch.tensor([[[True, False, False, False]], [[False, True, True, True]],
                          [[False, False, False, False]]])
    assert smooth_l1_per_image(pred, depth_map, valid) == pytest.approx((0.125 + 2.5) / 2)
    assert smooth_l1_per_image(pred, depth_map, valid, beta=2.0) == pytest.approx(
        (0.0625 + 2.0) / 2)
