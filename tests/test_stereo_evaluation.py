"""Notebook 05's stereo evaluation (``course_lib.metrics.stereo_evaluation``) and its hole fill
(``course_lib.metrics.sceneflow.fill_holes``).

Checked against their naive definitions: the background hole fill pixel by pixel in Python,
KITTI's D1 counted by hand on a small pair.
"""

import numpy as np
import pytest
import torch

from course_lib.metrics import (evaluate_kitti_stereo, evaluate_stereo, fill_holes,
                                interpolate_background)


def naive_fill(disparity, has):
    """Row by row, pixel by pixel: min of the nearest estimates left and right; then columns."""
    d = np.where(has, disparity, np.inf).astype(np.float64)
    rows = d.copy()
    for y in range(d.shape[0]):
        for x in range(d.shape[1]):
            if not has[y, x]:
                left = [d[y, i] for i in range(x - 1, -1, -1) if has[y, i]][:1]
                right = [d[y, i] for i in range(x + 1, d.shape[1]) if has[y, i]][:1]
                rows[y, x] = min(left + right, default=np.inf)
    out = rows.copy()
    for x in range(d.shape[1]):
        for y in range(d.shape[0]):
            if np.isinf(rows[y, x]):
                up = [rows[i, x] for i in range(y - 1, -1, -1) if np.isfinite(rows[i, x])][:1]
                down = [rows[i, x] for i in range(y + 1, d.shape[0]) if np.isfinite(rows[i, x])][:1]
                out[y, x] = min(up + down, default=np.inf)
    return np.where(np.isfinite(out), out, 0.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fill_holes_equals_the_naive_background_fill(seed):
    rng = np.random.default_rng(seed)
    disparity = rng.uniform(0, 30, (9, 13)).astype(np.float32)
    has = rng.uniform(size=(9, 13)) < 0.5
    has[rng.integers(0, 9)] = False  # a row without any estimate
    filled = fill_holes(torch.from_numpy(disparity), torch.from_numpy(has))
    np.testing.assert_allclose(filled.numpy(), naive_fill(disparity, has), rtol=1e-6)
    assert torch.equal(filled[torch.from_numpy(has)], torch.from_numpy(disparity[has]))


def test_an_occlusion_is_filled_from_the_background_not_the_occluder():
    disparity = torch.tensor([[4.0, 4.0, 0.0, 0.0, 12.0, 12.0]])  # far | hole | near
    has = disparity > 0
    assert fill_holes(disparity, has).tolist() == [[4.0, 4.0, 4.0, 4.0, 12.0, 12.0]]


def test_fill_holes_rejects_maps_of_different_shape():
    with pytest.raises(ValueError, match=r"same shape \(H, W\).*\(2, 3\) and \(3, 2\)"):
        fill_holes(torch.zeros(2, 3), torch.ones(3, 2, dtype=torch.bool))


def test_dense_scores_of_a_dense_method_equal_its_own_scores():
    rng = torch.Generator().manual_seed(0)
    samples = [{"left": torch.rand(3, 8, 10, generator=rng), "right": torch.rand(3, 8, 10, generator=rng),
                "disparity": 10 * torch.rand(8, 10, generator=rng),
                "valid": torch.rand(8, 10, generator=rng) > 0.2} for _ in range(2)]
    noisy = lambda left, right: (left[0] * 10, torch.ones(8, 10, dtype=torch.bool))
    row = evaluate_stereo(noisy, samples)
    assert row["density"] == 1.0 and row["bad_holes"] == pytest.approx(row["bad"])
    assert row["epe_dense"] == pytest.approx(row["epe"]) and row["bad_dense"] == pytest.approx(row["bad"])


def test_kitti_d1_fills_holes_with_the_background_and_counts_every_ground_truth_pixel():
    """A 4 x 6 pair with true disparity 10. The first method answers 20 on columns 0-2
    (outliers: 10 px off, more than 3 px and 5 %) and 10 elsewhere, with column 4 a hole
    between two 10s; the second answers 20 on column 2 and leaves column 3 a hole between 20
    and 10, which the devkit fills with the smaller, the background's 10."""
    def pair():
        return {"left": torch.rand(3, 4, 6), "right": torch.rand(3, 4, 6),
                "disparity": torch.full((4, 6), 10.0), "valid": torch.ones(4, 6, dtype=torch.bool)}

    def method(left, right):
        disparity = torch.full((4, 6), 10.0)
        disparity[:, :3] = 20.0
        known = torch.ones(4, 6, dtype=torch.bool)
        known[:, 4] = False
        return disparity, known

    def second(left, right):  # 20 left of the hole at column 3, 10 right of it
        disparity = torch.full((4, 6), 10.0)
        disparity[:, 2] = 20.0
        known = torch.ones(4, 6, dtype=torch.bool)
        known[:, 3] = False
        return disparity, known
    first = evaluate_kitti_stereo(method, [pair()])
    assert first["d1"] == pytest.approx(0.5) and first["epe"] == pytest.approx(5.0)
    assert first["density"] == pytest.approx(20 / 24)
    background = evaluate_kitti_stereo(second, [pair()])
    assert background["d1"] == pytest.approx(4 / 24)  # only column 2 is off; the hole took 10


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fill_holes_differs_from_the_devkit_only_on_empty_rows_between_estimated_rows(seed):
    rng = np.random.default_rng(seed)
    disparity = torch.from_numpy(rng.uniform(0, 30, (9, 13)).astype(np.float32))
    has = torch.from_numpy(rng.uniform(size=(9, 13)) < 0.5)
    has[[0, 8]] = True  # no empty row at the top or bottom
    devkit = lambda known: interpolate_background(disparity[None, None], known[None])[0, 0]
    assert torch.equal(fill_holes(disparity, has), devkit(has))
    has[4] = False  # an empty row between two estimated rows: a hole (0) for the devkit
    assert (devkit(has)[4] == 0).all()
    np.testing.assert_allclose(fill_holes(disparity, has).numpy(),
                               naive_fill(disparity.numpy(), has.numpy()), rtol=1e-6)
