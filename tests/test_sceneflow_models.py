"""SceneFlowNet's pipeline, its refinement and the classical scene-flow pipeline."""

import pytest
import torch
from torch import nn

from course_lib.classical import classical_sceneflow
from course_lib.datasets.scenes3d import SceneFlowScenes
from course_lib.geometry import pixel_grid
from course_lib.models.sceneflow import SceneFlowNet, SceneFlowRefinement, warping_errors

SIZE = (48, 64)


@pytest.fixture(scope="module")
def sample():
    return SceneFlowScenes(1, size=SIZE, seed=4, num_textures=8)[0]


def batched(sample, keys):
    return [sample[key][None] for key in keys]


def test_warping_errors_vanish_where_the_exact_maps_are_valid(sample):
    images = batched(sample, ("left1", "right1", "left2", "right2"))
    flow, disp1, disp2 = sample["flow"][None], sample["disp1"][None, None], sample["disp2"][None, None]
    exact = warping_errors(*images, flow, disp1, disp2)[0]
    wrong = warping_errors(*images, torch.zeros_like(flow), torch.zeros_like(disp1),
                           torch.zeros_like(disp2))[0]
    valid = sample["valid"]
    assert exact.shape == (3, *SIZE)
    assert exact[:, valid].mean() < 0.03
    assert wrong[:, valid].mean() > 2 * exact[:, valid].mean()


def test_an_untrained_refinement_returns_its_input_maps(sample):
    images = batched(sample, ("left1", "right1", "left2", "right2"))
    maps = {"flow": sample["flow"][None], "disp1": sample["disp1"][None, None],
            "disp2": sample["disp2"][None, None]}
    refined = SceneFlowRefinement(channels=4)(*images, maps)
    for key in maps:
        assert torch.equal(refined[key], maps[key])


class ConstantFlow(nn.Module):
    def estimate(self, image1, image2):
        flow = torch.zeros(image1.shape[0], 2, *image1.shape[-2:])
        flow[:, 0], flow[:, 1] = 1.5, -1.0
        return flow


class RampDisparity(nn.Module):
    """d(x, y) = x / 10 + 1 for any pair: bilinear sampling of it is exact."""

    def estimate(self, left, right):
        x = pixel_grid(*left.shape[-2:])[0]
        return (x / 10 + 1).expand(left.shape[0], 1, *left.shape[-2:])


def test_disp2_is_the_disparity_at_t_plus_1_read_where_the_flow_points(sample):
    images = batched(sample, ("left1", "right1", "left2", "right2"))
    model = SceneFlowNet(ConstantFlow(), RampDisparity())
    maps = model(*images)
    assert maps["flow"].shape == (1, 2, *SIZE)
    assert maps["disp1"].shape == maps["disp2"].shape == (1, 1, *SIZE)
    x, y = pixel_grid(*SIZE)
    inside = (x + 1.5 <= SIZE[1] - 1) & (y - 1.0 >= 0)
    assert torch.equal(maps["valid_disp2"][0], inside)
    assert torch.allclose(maps["disp2"][0, 0][inside], ((x + 1.5) / 10 + 1)[inside], atol=1e-5)
    assert torch.allclose(maps["disp1"][0, 0], x / 10 + 1)


def test_classical_pipeline_marks_sgbm_holes_and_flows_out_of_the_frame(sample):
    views = [sample[key] for key in ("left1", "right1", "left2", "right2")]
    maps = classical_sceneflow(*views, max_disparity=16)
    assert maps["flow"].shape == (2, *SIZE) and maps["disp1"].shape == SIZE
    assert not maps["valid_disp1"][:, :8].any()  # SGBM cannot match left of its search range
    x, y = pixel_grid(*SIZE) + maps["flow"]
    leaving = (x < 0) | (x > SIZE[1] - 1) | (y < 0) | (y > SIZE[0] - 1)
    assert not (maps["valid_disp2"] & leaving).any()
    good = maps["valid_disp1"] & sample["valid"]
    assert (maps["disp1"][good] - sample["disp1"][good]).abs().median() < 1.0


def test_a_mirrored_batch_keeps_the_flow_consistent_with_its_frames(sample):
    from course_lib.geometry import backward_warp
    from course_lib.transforms import random_batch_flip

    # the left frames as a flow sample (image1, image2): mirroring them makes no right view
    batch = {"image1": sample["left1"][None], "image2": sample["left2"][None],
             "flow": sample["flow"][None], "valid_flow": sample["valid_flow"][None]}
    torch.manual_seed(0)
    draws = [random_batch_flip(batch) for _ in range(8)]
    mirrored = [d for d in draws if not torch.equal(d["image1"], batch["image1"])]
    assert 0 < len(mirrored) < len(draws)  # about half of the draws mirror
    flipped = mirrored[0]
    assert torch.equal(flipped["image1"], batch["image1"].flip(-1))
    # the mirrored flow still carries left1 onto left2: left1(x) = left2(x + w(x))
    warped, in_frame = backward_warp(flipped["image2"], flipped["flow"])
    mask = flipped["valid_flow"] & in_frame
    assert (warped - flipped["image1"]).abs().mean(1)[mask].mean() < 0.03
    unflipped_u, _ = backward_warp(flipped["image2"], flipped["flow"] * torch.tensor([-1.0, 1.0])[:, None, None])
    assert (unflipped_u - flipped["image1"]).abs().mean(1)[mask].mean() > 0.05


def test_a_batch_with_a_stereo_view_is_never_mirrored(sample):
    from course_lib.transforms import random_batch_flip

    batch = {key: sample[key][None] for key in ("left1", "left2", "flow")}  # a scene-flow sample
    with pytest.raises(ValueError, match="stereo"):
        random_batch_flip(batch)


def test_warmup_cosine_ramps_linearly_then_decays_as_a_cosine_to_zero():
    import math

    from functools import partial

    from course_lib.train import warmup_cosine

    warmup, total = 10, 110
    schedule = partial(warmup_cosine, warmup=warmup, total=total, final=0.0)  # notebook 07's
    assert [schedule(s) for s in (0, 4, 9)] == [0.1, 0.5, 1.0]
    for step in (10, 35, 60, 85, 110):
        expected = 0.5 * (1 + math.cos(math.pi * (step - warmup) / (total - warmup)))
        assert schedule(step) == pytest.approx(expected, abs=1e-12)
    assert schedule(60) == pytest.approx(0.5)
    assert schedule(500) == 0.0
