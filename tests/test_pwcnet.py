"""PWCNet: the forward contracts, a calm start, and warping in the right units (a coarse flow
that is exactly right leaves nothing for the next level's cost volume to find)."""

import pytest
import torch

from course_lib.geometry import backward_warp
from course_lib.models import PWCNet
from course_lib.models.correlation import correlation
from course_lib.models.flownet import normalize_pair


def test_training_forward_returns_every_level_finest_first():
    model = PWCNet(levels=4).train()
    image1, image2 = torch.rand(2, 2, 3, 64, 96).unbind(0)
    predictions = model(image1, image2)
    assert [tuple(p.shape) for p in predictions] == [(2, 2, 16, 24), (2, 2, 8, 12), (2, 2, 4, 6)]


def test_an_untrained_net_says_no_motion_and_eval_takes_any_size():
    model = PWCNet(levels=3).eval()
    image1, image2 = torch.rand(2, 1, 3, 37, 53).unbind(0)
    with torch.no_grad():
        flow = model(image1, image2)
    assert flow.shape == (1, 2, 37, 53) and torch.equal(flow, torch.zeros_like(flow))
    with pytest.raises(ValueError, match="multiples of 8"):
        model.train()(image1, image2)


def test_the_finer_level_warps_frame_2_by_the_coarse_flow_in_its_own_pixels():
    """Make the coarsest estimator answer a constant flow (u, v) = (8, -4) input pixels; the
    next level (1/4, ``levels=3``) must then see frame 2's features sampled at x + (2, -1)."""
    model = PWCNet(levels=3).eval()
    coarse = model.estimators[0].predict
    coarse.bias.data = torch.tensor([8.0, -4.0]) / model.div_flow
    seen = {}
    model.estimators[1].register_forward_pre_hook(lambda module, args: seen.update(x=args[0]))
    image1, image2 = torch.rand(2, 1, 3, 32, 48).unbind(0)
    with torch.no_grad():
        model.multiscale(image1, image2)
        n1, n2 = normalize_pair(image1, image2)
        f1, f2 = model.pyramid_features(n1)[1], model.pyramid_features(n2)[1]
        shift = torch.tensor([2.0, -1.0]).view(1, 2, 1, 1).expand(1, 2, *f2.shape[-2:])
        warped, _ = backward_warp(f2, shift)
        unit1, unit2 = (torch.nn.functional.normalize(f, dim=1) for f in (f1, warped))
        expected = correlation(unit1, unit2, model.radius, 1) * f1.shape[1]
    volume = seen["x"][:, :expected.shape[1]]
    torch.testing.assert_close(volume, expected)
