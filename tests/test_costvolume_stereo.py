"""CostVolumeStereo and its pieces: the group-wise volume against its definition, soft argmin in
closed form, the forward contracts, the cascade loss against PyTorch's smooth L1, and the
real-camera nuisances of StereoScenes (pictures change, geometry and labels do not)."""

import numpy as np
import pytest
import torch

from course_lib.datasets import StereoScenes
from course_lib.experiments import stereo
from course_lib.losses.disparity import cascade_disparity_loss
from course_lib.models import CostVolumeStereo
from course_lib.models.costvolume import groupwise_cost_volume, soft_argmin
from course_lib.synthetic.scenes import TEXTURELESS_CONTRAST, texture_pool


def test_groupwise_volume_matches_its_definition_pixel_by_pixel():
    left, right = torch.randn(2, 2, 6, 3, 9, dtype=torch.float64).unbind(0)
    volume = groupwise_cost_volume(left, right, levels=4, groups=3)
    assert volume.shape == (2, 3, 4, 3, 9)
    for g in range(3):
        for k in range(4):
            for x in range(9):
                channels = slice(2 * g, 2 * g + 2)
                expected = ((left[:, channels, :, x] * right[:, channels, :, x - k]).mean(dim=1)
                            if x - k >= 0 else torch.zeros(2, 3, dtype=torch.float64))
                torch.testing.assert_close(volume[:, g, k, :, x], expected)


def test_groupwise_volume_peaks_at_the_true_shift():
    """left(x) = right(x - 3): disparity 3 everywhere (where x - 3 is inside the image)."""
    features = torch.randn(1, 64, 5, 40, generator=torch.Generator().manual_seed(0))
    left = features[..., :-3]
    right = features[..., 3:]
    volume = groupwise_cost_volume(left, right, levels=7, groups=1)[0, 0]  # (K, H, W)
    assert (volume[:, :, 6:].argmax(dim=0) == 3).all()


def test_groupwise_volume_refuses_channels_that_do_not_split_into_groups():
    with pytest.raises(ValueError, match="divisible by groups"):
        groupwise_cost_volume(torch.zeros(1, 6, 2, 8), torch.zeros(1, 6, 2, 8), 3, 4)


def test_soft_argmin_in_closed_form_and_differentiable():
    scores = torch.full((1, 5, 1, 2), -1e4, dtype=torch.float64)
    scores[0, 3, 0, 0] = 0.0                       # one clear winner: exactly its index
    scores[0, 1, 0, 1] = scores[0, 2, 0, 1] = 0.0  # two equal winners: half way between
    torch.testing.assert_close(soft_argmin(scores)[0, 0, 0],
                               torch.tensor([3.0, 1.5], dtype=torch.float64))
    flat = torch.zeros(1, 5, 1, 1, requires_grad=True)  # uniform: the mean candidate, 2
    value = soft_argmin(flat)
    assert value.item() == pytest.approx(2.0)
    value.backward()
    # d/ds_k sum_j j softmax_j = p_k (k - E[k]) = (k - 2) / 5
    torch.testing.assert_close(flat.grad.flatten(), (torch.arange(5.0) - 2) / 5)


def test_training_forward_gives_refined_then_coarse_and_an_untrained_refinement_changes_nothing():
    model = CostVolumeStereo(max_disparity=16, features=8, groups=4, volume_channels=4,
                             refine_channels=4)
    left, right = torch.rand(2, 2, 3, 32, 48).unbind(0)
    refined, coarse = model.train()(left, right)
    assert refined.shape == coarse.shape == (2, 1, 32, 48)
    torch.testing.assert_close(refined, coarse.clamp(min=0))  # zero-initialised residual
    assert ((coarse >= 0) & (coarse <= 16)).all()  # a soft argmin stays inside the candidates


def test_eval_forward_pads_any_size_and_training_needs_multiples_of_four():
    model = CostVolumeStereo(max_disparity=8, features=8, groups=2, volume_channels=4,
                             refine_channels=4).eval()
    left, right = torch.rand(2, 1, 3, 30, 45).unbind(0)
    with torch.no_grad():
        assert model(left, right).shape == (1, 1, 30, 45)
    with pytest.raises(ValueError, match="multiples of 4"):
        model.train()(left, right)
    with pytest.raises(ValueError, match="multiple of 4"):
        CostVolumeStereo(max_disparity=30)


def test_cascade_loss_is_weighted_smooth_l1_over_representable_pixels():
    target = torch.tensor([[[0.5, 3.0, 40.0]]])  # (B, H, W); 40 px lies beyond max 32
    refined = torch.tensor([[[[1.0, 0.0, 0.0]]]])
    coarse = torch.tensor([[[[0.5, 2.5, 0.0]]]])
    # smooth L1 (beta 1): |e| < 1 -> e^2 / 2, else |e| - 1/2; the 40 px pixel does not count
    expected = 1.0 * (0.125 + 2.5) / 2 + 0.5 * (0.0 + 0.125) / 2
    assert cascade_disparity_loss([refined, coarse], target, 32).item() == pytest.approx(expected)


def test_nuisances_change_the_pictures_but_not_the_scenes():
    clean = StereoScenes(2, size=(32, 48), seed=5)
    hard = StereoScenes(2, size=(32, 48), seed=5, **stereo.HARD_CAMERA)
    for i in range(2):
        a, b = clean[i], hard[i]
        assert torch.equal(a["disparity"], b["disparity"]) and torch.equal(a["valid"], b["valid"])
        assert (a["right"] - b["right"]).abs().mean() > 0.02
    blurred = StereoScenes(1, size=(32, 48), seed=5, blur_sigma=1.5)[0]
    assert torch.equal(blurred["left"], clean[0]["left"])  # only the right lens is out of focus
    # a blur lowers the right view's high frequencies: its horizontal differences shrink
    assert blurred["right"].diff(dim=2).abs().mean() < 0.7 * clean[0]["right"].diff(dim=2).abs().mean()


def test_textureless_flattens_exactly_the_first_share_of_the_pool():
    full = texture_pool(np.random.default_rng(0), 8, 16)
    flat = texture_pool(np.random.default_rng(0), 8, 16, textureless=0.25)
    texels = lambda atlas: atlas._texels[:8 * 16 * 16].reshape(8, 16 * 16, 3)
    a, b = texels(full), texels(flat)
    assert torch.equal(a[2:], b[2:])
    spread = lambda t: float((t - t.mean(dim=0)).abs().mean())
    for i in range(2):
        assert spread(b[i]) == pytest.approx(TEXTURELESS_CONTRAST * spread(a[i]), rel=1e-3)
    with pytest.raises(ValueError, match="textureless"):
        StereoScenes(1, textureless=1.5)


def test_mixed_training_split_interleaves_clean_and_hard_versions_of_its_scenes():
    training = stereo.StereoSettings(size=(32, 64), n_train=4, n_val=2, n_test=2, width=0.125,
                                     max_displacement=2, epochs=1, hard_fraction=0.5)
    mixed = stereo.stereo_split(training, "train")
    clean = StereoScenes(4, size=(32, 64), seed=training.seeds[0])
    hard = StereoScenes(4, size=(32, 64), seed=training.seeds[0], **stereo.HARD_CAMERA)
    # every second scene is hard (1 and 3), each scene appears once
    expected = [clean[0], clean[2], hard[1], hard[3]]
    for got, want in zip((mixed[i] for i in range(4)), expected):
        assert torch.equal(got["right"], want["right"])
    test_hard = stereo.stereo_split(training, "test_hard")[1]
    assert torch.equal(test_hard["disparity"], stereo.stereo_split(training, "test")[1]["disparity"])


def test_spread_share_picks_an_evenly_spread_share_of_the_indices():
    from course_lib.datasets.procedural import spread_share
    assert spread_share(4, 0.5) == [1, 3] and spread_share(10, 0.3) == [3, 6, 9]
    assert spread_share(5, 1.0) == list(range(5)) and spread_share(5, 0.0) == []
    with pytest.raises(ValueError, match="share"):
        spread_share(3, 1.5)
