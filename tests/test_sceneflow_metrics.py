"""KITTI 2015 scene-flow metrics on hand-built cases with known counts, and on KITTI files."""

import math

import numpy as np
import pytest
import torch

from course_lib import io
from course_lib.datasets import formats, real
from course_lib.metrics.sceneflow import (interpolate_background, kitti_rates,
                                          kitti_sceneflow_counts, kitti_sceneflow_errors)

H, W = 4, 5  # 20 pixels


def truth(valid=True):
    flow = torch.stack([torch.full((H, W), 10.0), torch.full((H, W), -4.0)])
    sample = {"flow": flow, "disp1": torch.full((H, W), 20.0), "disp2": torch.full((H, W), 18.0)}
    sample["valid"] = torch.full((H, W), valid)
    return sample


def exact(sample):
    return {key: sample[key].clone() for key in ("flow", "disp1", "disp2")}


def test_one_outlier_per_map_gives_one_in_twenty_and_three_for_sf():
    target = truth()
    pred = exact(target)
    pred["disp1"][0, 0] += 10.0  # 10 px > 3 px and > 5 % of 20
    pred["disp2"][1, 1] -= 10.0
    pred["flow"][0, 2, 2] += 10.0
    errors = kitti_sceneflow_errors(pred, target)
    for name in ("D1", "D2", "Fl"):
        assert errors[name]["all"] == pytest.approx(1 / 20)
    assert errors["SF"]["all"] == pytest.approx(3 / 20)


def test_overlapping_outliers_are_counted_once_in_sf():
    target = truth()
    pred = exact(target)
    pred["disp1"][0, 0] += 10.0
    pred["disp2"][0, 0] += 10.0
    pred["flow"][:, 0, 0] += 10.0
    assert kitti_sceneflow_errors(pred, target)["SF"]["all"] == pytest.approx(1 / 20)


def test_pixels_invalid_in_one_map_are_left_out_of_sf_but_not_out_of_the_others():
    target = truth()
    target["valid_flow"], target["valid_disp1"] = target["valid"].clone(), target["valid"].clone()
    target["valid_disp2"] = target["valid"].clone()
    target["valid_disp2"][0, 0] = False
    del target["valid"]
    pred = exact(target)
    pred["flow"][0, 0, 0] += 10.0  # an outlier where disp2 has no ground truth
    pred["flow"][0, 3, 4] += 10.0
    errors = kitti_sceneflow_errors(pred, target)
    assert errors["Fl"]["all"] == pytest.approx(2 / 20)
    assert errors["D2"]["all"] == 0.0
    assert errors["SF"]["all"] == pytest.approx(1 / 19)


def test_an_outlier_needs_both_three_pixels_and_five_percent():
    target = truth()
    target["disp1"][0, :3] = torch.tensor([100.0, 10.0, 10.0])
    pred = exact(target)
    pred["disp1"][0, :3] += torch.tensor([3.5, 3.5, 3.0])  # 3.5 < 5 % of 100; 3.0 is not > 3
    assert kitti_sceneflow_errors(pred, target)["D1"]["all"] == pytest.approx(1 / 20)


def test_background_and_foreground_follow_obj_map():
    target = truth()
    obj_map = torch.zeros(H, W, dtype=torch.int64)
    obj_map[:, :2] = 3  # 8 foreground pixels
    pred = exact(target)
    pred["disp1"][0, 0] += 10.0  # foreground
    pred["disp1"][3, 4] += 10.0  # background
    pred["disp1"][2, 4] += 10.0  # background
    errors = kitti_sceneflow_errors(pred, target, obj_map)
    assert errors["D1"]["fg"] == pytest.approx(1 / 8)
    assert errors["D1"]["bg"] == pytest.approx(2 / 12)
    assert errors["D1"]["all"] == pytest.approx(3 / 20)
    assert math.isnan(kitti_sceneflow_errors(pred, target)["D1"]["fg"])  # no obj_map: no objects


def test_the_dataset_rate_pools_pixels_and_is_not_a_mean_of_image_rates():
    first, second = truth(), truth()
    second["valid"][:, 1:] = False  # 4 valid pixels
    pred_first, pred_second = exact(first), exact(second)
    pred_first["disp1"][0, 0] += 10.0  # 1 / 20
    pred_second["disp1"][:2, 0] += 10.0  # 2 / 4
    counts = (kitti_sceneflow_counts(pred_first, first)
              + kitti_sceneflow_counts(pred_second, second))
    pooled = kitti_rates(counts)["D1"]["all"]
    assert pooled == pytest.approx(3 / 24)
    assert pooled != pytest.approx((1 / 20 + 2 / 4) / 2)
    batch = {key: torch.stack([first[key], second[key]]) for key in first}
    pred = {key: torch.stack([pred_first[key], pred_second[key]]) for key in pred_first}
    pred["disp1"], pred["disp2"] = pred["disp1"][:, None], pred["disp2"][:, None]  # (B, 1, H, W)
    assert torch.equal(kitti_sceneflow_counts(pred, batch), counts)


def test_interpolate_background_follows_the_devkits_rules():
    disparity = torch.tensor([[5.0, 0.0, 0.0, 3.0, 0.0],   # gap takes min(5, 3); end copies 3
                              [0.0, 0.0, 0.0, 0.0, 0.0],   # between two rows: stays a hole
                              [0.0, 2.0, 0.0, 7.0, 9.0],   # start copies 2; gap min(2, 7)
                              [0.0, 0.0, 0.0, 0.0, 0.0]])  # last rows copy the row above
    known = disparity > 0
    filled = interpolate_background(disparity[None, None], known[None])[0, 0]
    expected = torch.tensor([[5.0, 3.0, 3.0, 3.0, 3.0],
                             [0.0, 0.0, 0.0, 0.0, 0.0],
                             [2.0, 2.0, 2.0, 7.0, 9.0],
                             [2.0, 2.0, 2.0, 7.0, 9.0]])
    assert torch.equal(filled, expected)
    top_hole = interpolate_background(disparity.flip(0)[None, None], known.flip(0)[None])[0, 0]
    assert torch.equal(top_hole[0], expected[2])  # the first rows copy the first estimated row
    flow = torch.tensor([[[4.0, 0.0, 1.0]], [[-1.0, 0.0, 6.0]]])  # u and v take their own min
    filled_flow = interpolate_background(flow[None], torch.tensor([[[True, False, True]]]))[0]
    assert torch.equal(filled_flow[:, 0, 1], torch.tensor([1.0, -1.0]))


def test_holes_are_filled_and_density_counts_the_estimated_pixels():
    target = truth()
    target["disp1"][:, :] = torch.tensor([30.0, 30.0, 30.0, 10.0, 10.0])  # a near and a far surface
    pred = exact(target)
    pred["valid_disp1"] = torch.ones(H, W, dtype=torch.bool)
    pred["valid_disp1"][:, 2] = False  # a hole column on the near surface, next to the far one
    pred["disp1"][:, 2] = -1.0
    errors = kitti_sceneflow_errors(pred, target)
    # the hole takes min(30, 10) = 10 (background): 4 outliers of 20
    assert errors["D1"]["all"] == pytest.approx(4 / 20)
    assert errors["density"]["D1"] == pytest.approx(16 / 20)
    assert errors["density"]["SF"] == pytest.approx(16 / 20)  # SF follows disp1's estimate
    assert errors["density"]["Fl"] == 1.0
    only_estimated = kitti_sceneflow_errors(pred, target, interpolate=False)
    assert only_estimated["D1"]["all"] == 0.0


def test_missing_maps_and_masks_raise_naming_what_is_expected():
    target = truth()
    with pytest.raises(KeyError, match="flow, disp1, disp2"):
        kitti_sceneflow_errors({"flow": target["flow"]}, target)
    with pytest.raises(KeyError, match="valid_flow, valid_disp1"):
        kitti_sceneflow_errors(exact(target), exact(target))
    with pytest.raises(ValueError, match=r"disp1'\] must be"):
        kitti_sceneflow_errors({**exact(target), "disp1": torch.ones(3, 3)}, target)


def devkit_counts(gt: dict, est: dict, obj_map: np.ndarray) -> dict:
    """The devkit's loops over pixels, written out with numpy (float32, as in its C++)."""
    def outlier(error, magnitude):
        with np.errstate(divide="ignore", invalid="ignore"):  # a zero flow divides by 0, as in C++
            return (error > 3.0) & (error / magnitude > 0.05)

    d1 = outlier(np.abs(gt["disp1"] - est["disp1"]), np.abs(gt["disp1"]))
    d2 = outlier(np.abs(gt["disp2"] - est["disp2"]), np.abs(gt["disp2"]))
    fl = outlier(np.linalg.norm(gt["flow"] - est["flow"], axis=2), np.linalg.norm(gt["flow"], axis=2))
    sf_valid = gt["disp1_valid"] & gt["disp2_valid"] & gt["flow_valid"]
    rows = {"D1": (d1, gt["disp1_valid"]), "D2": (d2, gt["disp2_valid"]),
            "Fl": (fl, gt["flow_valid"]), "SF": (d1 | d2 | fl, sf_valid)}
    out = {}
    for name, (err, valid) in rows.items():
        out[name] = {"bg": (err & valid & (obj_map == 0)).sum() / (valid & (obj_map == 0)).sum(),
                     "fg": (err & valid & (obj_map > 0)).sum() / (valid & (obj_map > 0)).sum(),
                     "all": (err & valid).sum() / valid.sum()}
    return out


def test_kitti_files_load_with_their_masks_and_obj_map_and_score_as_the_devkit(tmp_path):
    rng = np.random.default_rng(7)
    h, w = 12, 16
    training = tmp_path / "training"
    gt = {"flow": np.round(rng.normal(0, 20, (h, w, 2)) * 64) / 64,
          "disp1": np.round(rng.uniform(1, 60, (h, w)) * 256) / 256,
          "disp2": np.round(rng.uniform(1, 60, (h, w)) * 256) / 256}
    for key in ("flow", "disp1", "disp2"):
        gt[key + "_valid"] = rng.random((h, w)) > 0.3
    obj_map = np.where(rng.random((h, w)) > 0.6, rng.integers(1, 4, (h, w)), 0)
    for folder in ("image_2", "image_3"):
        for time in (10, 11):
            io.write_image(training / folder / f"000000_{time}.png",
                           rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    formats.write_kitti_flow(training / "flow_occ" / "000000_10.png", gt["flow"], gt["flow_valid"])
    formats.write_kitti_disparity(training / "disp_occ_0" / "000000_10.png", gt["disp1"], gt["disp1_valid"])
    formats.write_kitti_disparity(training / "disp_occ_1" / "000000_10.png", gt["disp2"], gt["disp2_valid"])
    formats.write_kitti_obj_map(training / "obj_map" / "000000_10.png", obj_map)

    sample = real.KittiSceneFlow2015(tmp_path)[0]
    for key in ("flow", "disp1", "disp2"):
        assert torch.equal(sample[f"valid_{key}"], torch.from_numpy(gt[key + "_valid"]))
    assert torch.equal(sample["obj_map"], torch.from_numpy(obj_map))
    est = {"flow": (gt["flow"] + rng.normal(0, 4, (h, w, 2))).astype(np.float32),
           "disp1": (gt["disp1"] + rng.normal(0, 4, (h, w))).astype(np.float32),
           "disp2": (gt["disp2"] + rng.normal(0, 4, (h, w))).astype(np.float32)}
    pred = {"flow": torch.from_numpy(est["flow"]).permute(2, 0, 1),
            "disp1": torch.from_numpy(est["disp1"]), "disp2": torch.from_numpy(est["disp2"])}
    errors = kitti_sceneflow_errors(pred, sample)
    loaded = {**{key: sample[key].numpy() for key in ("disp1", "disp2")},
              "flow": sample["flow"].permute(1, 2, 0).numpy(),
              **{key + "_valid": gt[key + "_valid"] for key in ("flow", "disp1", "disp2")}}
    expected = devkit_counts(loaded, est, obj_map)
    for name in ("D1", "D2", "Fl", "SF"):
        for region in ("bg", "fg", "all"):
            assert errors[name][region] == pytest.approx(expected[name][region], abs=1e-12)
    assert 0 < errors["SF"]["all"] < 1


def test_failure_masks_split_the_pixels_as_their_definitions_say():
    from course_lib.datasets.scenes3d import SceneFlowScenes
    from course_lib.geometry import pixel_grid
    from course_lib.metrics import failure_masks
    sample = SceneFlowScenes(1, size=(48, 64), seed=4, motion_scale=2.0, num_textures=8)[0]
    masks = failure_masks(sample)
    assert masks["all pixels"].all() and torch.equal(masks["visible"], sample["valid"])
    target = pixel_grid(48, 64) + sample["flow"]
    leaving = (target[0] < 0) | (target[0] > 63) | (target[1] < 0) | (target[1] > 47)
    assert torch.equal(masks["leaving the frame"], leaving) and leaving.any()
    assert not (masks["occluded at t+1"] & (sample["valid_flow"] | leaving)).any()
    assert masks["occluded at t+1"].any()
    share = masks["textureless"].sum() / masks["visible"].sum()
    assert not (masks["textureless"] & ~masks["visible"]).any() and 0.18 < share < 0.25
