"""Tiny copies of the real datasets, in their exact on-disk layouts and formats, with true labels.

Each pair is a real photograph (scikit-image's) and the same photograph moved by a known
whole-pixel shift, so that the ground truth written in the dataset's own format is exact and a
method that works must find it: flow ``(dx, dy)`` from frame 1 to frame 2, a disparity ``d`` from
the left view to the right one. Pixels whose match leaves the frame are marked invalid, as the
datasets do. NYU Depth v2's rooms are rendered by ``IndoorScenes`` and stored like MATLAB v7.3.

Used by ``test_notebooks_real_data.py`` (notebooks 03, 04 and 05 on these folders) and
written under a data root as ``python data_scripts/download.py`` would install them; the file
tests use :func:`write_nyu_mat` alone.
"""

from __future__ import annotations

import hashlib

import cv2
import h5py
import numpy as np
import scipy.io
from skimage import data as skimage_data
from skimage.transform import resize

from course_lib import io
from course_lib.datasets import IndoorScenes, formats

PHOTOS = ("astronaut", "chelsea", "coffee", "rocket")


def photo(index: int, height: int, width: int) -> np.ndarray:
    """scikit-image photograph ``index`` resized to ``(height, width, 3)`` uint8."""
    image = getattr(skimage_data, PHOTOS[index % len(PHOTOS)])()
    return (resize(image, (height, width), anti_aliasing=True) * 255).round().astype(np.uint8)


def shifted(image: np.ndarray, dx: int, dy: int) -> tuple[np.ndarray, np.ndarray]:
    """``image`` moved by ``(dx, dy)`` px (content at x lands at x + dx), and where in the
    original the motion stays inside the frame (the pixels with a ground truth)."""
    height, width = image.shape[:2]
    moved = np.roll(image, shift=(dy, dx), axis=(0, 1))
    inside = np.zeros((height, width), bool)
    inside[max(0, -dy):height - max(0, dy), max(0, -dx):width - max(0, dx)] = True
    return moved, inside


def write_sintel(root, size=(48, 112), shifts=((3, 1), (-2, 2), (4, 0))) -> None:
    """``root/training/{clean,final,flow,invalid}/scene/frame_NNNN.*``: one scene whose frame
    ``n + 1`` is frame ``n`` moved by ``shifts[n - 1]``; the final pass adds noise."""
    training, scene = root / "training", "shifted_1"
    frames = [photo(0, *size)]
    valid = []
    for dx, dy in shifts:
        moved, inside = shifted(frames[-1], dx, dy)
        frames.append(moved)
        valid.append(inside)
    noise = np.random.default_rng(0)
    for number, frame in enumerate(frames, start=1):
        io.write_image(training / "clean" / scene / f"frame_{number:04d}.png", frame)
        noisy = np.clip(frame + noise.normal(0, 6, frame.shape), 0, 255).astype(np.uint8)
        io.write_image(training / "final" / scene / f"frame_{number:04d}.png", noisy)
    for number, ((dx, dy), inside) in enumerate(zip(shifts, valid), start=1):
        flow = np.broadcast_to(np.float32([dx, dy]), (*size, 2))
        io.write_flo(training / "flow" / scene / f"frame_{number:04d}.flo", flow)
        invalid = training / "invalid" / scene / f"frame_{number:04d}.png"
        invalid.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(invalid), np.where(inside, 0, 255).astype(np.uint8))  # 8-bit grey PNG


KITTI_SIZES = ((64, 200), (60, 196))  # two sequences of slightly different sizes, as in KITTI


def write_kitti(root, motions=((5, 0, 6), (-3, 1, 4))) -> None:
    """``root/training/{image_2,image_3,flow_occ,disp_occ_0,disp_occ_1}/NNNNNN_1{0,1}.png``.

    Pair ``k`` moves by ``motions[k] = (dx, dy, d)``: frame t + 1 is frame t moved by
    ``(dx, dy)``, the right view is the left moved by ``-d`` (disparity ``d``, the same at both
    times), and the LiDAR-like ground truth covers every other row, as KITTI's is sparse."""
    training = root / "training"
    for number, ((dx, dy, d), size) in enumerate(zip(motions, KITTI_SIZES)):
        stem = f"{number:06d}"
        left1 = photo(number + 1, *size)
        left2, flow_inside = shifted(left1, dx, dy)
        right1, disparity_inside = shifted(left1, -d, 0)
        right2, _ = shifted(left2, -d, 0)
        sparse = np.zeros(size, bool)
        sparse[::2] = True
        for folder, time, image in (("image_2", 10, left1), ("image_2", 11, left2),
                                    ("image_3", 10, right1), ("image_3", 11, right2)):
            io.write_image(training / folder / f"{stem}_{time}.png", image)
        flow = np.broadcast_to(np.float32([dx, dy]), (*size, 2))
        formats.write_kitti_flow(training / "flow_occ" / f"{stem}_10.png", flow,
                                 sparse & flow_inside)
        disparity = np.full(size, float(d), np.float32)
        for folder in ("disp_occ_0", "disp_occ_1"):
            formats.write_kitti_disparity(training / folder / f"{stem}_10.png", disparity,
                                          sparse & disparity_inside & flow_inside)


def write_nyu_mat(path, images_hw, depths_hw) -> None:
    """Store images ``(N, H, W, 3)`` and depths ``(N, H, W)`` like MATLAB v7.3: column-major,
    i.e. h5py sees ``(N, 3, W, H)`` and ``(N, W, H)``."""
    with h5py.File(path, "w") as mat:
        mat["images"] = np.ascontiguousarray(images_hw.transpose(0, 3, 2, 1))
        mat["depths"] = np.ascontiguousarray(depths_hw.transpose(0, 2, 1))


def write_nyu(folder, train: int = 12, test: int = 6) -> str:
    """``nyu_depth_v2_labeled.mat`` (HDF5 in MATLAB's column-major layout, 480 x 640) and
    ``splits.mat`` (MATLAB v5, 1-based indices): ``train`` rooms then ``test`` rooms, rendered
    at 120 x 160 by IndoorScenes and enlarged 4 times. Returns the SHA-256 of ``splits.mat``
    (a test stands it in for the official one)."""
    folder.mkdir(parents=True, exist_ok=True)
    rooms = IndoorScenes(train + test, (120, 160), seed=5)
    images, depths = [], []
    for index in range(len(rooms)):
        room = rooms[index]
        image = (room["image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        images.append(image.repeat(4, axis=0).repeat(4, axis=1))
        depths.append(room["depth"].numpy().astype(np.float32).repeat(4, axis=0).repeat(4, axis=1))
    write_nyu_mat(folder / "nyu_depth_v2_labeled.mat", np.stack(images), np.stack(depths))
    scipy.io.savemat(folder / "splits.mat",
                     {"trainNdxs": np.arange(1, train + 1).reshape(-1, 1),
                      "testNdxs": np.arange(train + 1, train + test + 1).reshape(-1, 1)})
    return hashlib.sha256((folder / "splits.mat").read_bytes()).hexdigest()
