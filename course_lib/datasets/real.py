"""Loaders for the real datasets in their official folder layouts, returning the course's samples.

==========================  ===============================================  ====================
class                       sample keys                                      fetch with
==========================  ===============================================  ====================
``FlyingChairs``            image1, image2, flow, valid                      ``flyingchairs``
``Sintel``                  image1, image2, flow, valid (+ occlusion)        ``sintel``
``KittiFlow2015``           image1, image2, flow, valid                      ``kitti2015``
``KittiStereo2015``         left, right, disparity, valid                    ``kitti2015``
``KittiSceneFlow2015``      left1, right1, left2, right2, flow, disp1,       ``kitti2015``
                            disp2, valid
``NYUDepthV2``              image, depth, valid                              ``nyu``
``CommaSpeed``              image1, image2, speed                            ``comma``
``MiddleburyMotorcycle``    left, right, disparity, valid                    (ships with skimage)
==========================  ===============================================  ====================

"fetch with" names the sub-command of ``python data_scripts/download.py``, which puts each
dataset in the default folder under :func:`course_lib.config.data_root`; rerunning it
re-verifies an installed copy and repairs missing files. Tensors follow the README's
"Conventions": images ``(3, H, W)`` float32 in [0, 1] RGB, flow ``(2, H, W)`` pixels, disparity
``(H, W)`` pixels, depth ``(H, W)`` metres, masks ``(H, W)`` bool, speed a scalar in m/s.
Invalid pixels carry label 0 and ``valid = False``. Real images differ in size between samples
(KITTI) and are large; crop or resize them with ``course_lib.transforms`` before batching. The
files of one sample must have one size: else :class:`course_lib.io.FormatError` names two of
them and their sizes. A dataset folder without any sample raises :class:`DatasetNotFoundError`.

Every class takes ``transform`` and ``seed`` like the synthetic datasets: sample ``i`` is
``transform(sample, rng)`` with ``rng = np.random.default_rng([seed, i])``, so a random
augmentation is a pure function of the seed and the index. Indices follow torch (an int, a
numpy integer or a 0-d integer tensor; negative from the end). ``describe()`` returns the
class, its paths and arguments, the seed and the transform, which the checkpoint cache hashes.
"""

from __future__ import annotations

import operator
import re
from pathlib import Path

import numpy as np
import torch
from skimage.data import stereo_motorcycle
from torch.utils.data import Dataset

from course_lib import config, io
from course_lib.datasets import formats
from course_lib.datasets.base import sample_index

__all__ = ["FlyingChairs", "Sintel", "KittiFlow2015", "KittiStereo2015", "KittiSceneFlow2015",
           "NYUDepthV2", "CommaSpeed", "MiddleburyMotorcycle", "DatasetNotFoundError"]


class DatasetNotFoundError(FileNotFoundError):
    """A dataset's folder or files are missing; the message names the command that fetches it."""


def _image(array: np.ndarray) -> torch.Tensor:
    """``uint8 (H, W, 3)`` -> ``float32 (3, H, W)`` in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(array.transpose(2, 0, 1))).float() / 255.0


def _flow(array: np.ndarray) -> torch.Tensor:
    """``(H, W, 2)`` -> ``float32 (2, H, W)``."""
    return torch.from_numpy(np.ascontiguousarray(array.transpose(2, 0, 1), np.float32))


def _map(array: np.ndarray) -> torch.Tensor:
    """A per-pixel map ``(H, W)`` (float or bool) as a tensor of the same dtype."""
    return torch.from_numpy(np.ascontiguousarray(array))


def _same_size(*files) -> None:
    """Raise :class:`course_lib.io.FormatError` unless every ``(path, array)`` in ``files`` has
    the height and width of the first; the message names both files and both sizes."""
    first_path, first = files[0]
    for path, array in files[1:]:
        if tuple(array.shape[:2]) != tuple(first.shape[:2]):
            raise io.FormatError(f"{path} is {_size(array)} pixels but {first_path} is "
                                 f"{_size(first)}; the files of one sample must have one size")


def _size(array) -> str:
    """``"width x height"`` of an image or map ``(H, W, ...)``."""
    return f"{array.shape[1]} x {array.shape[0]}"


def _flo_sample(image1_path, image2_path, flow_path) -> dict:
    image1, image2 = io.read_image(image1_path), io.read_image(image2_path)
    flow = io.read_flo(flow_path)
    _same_size((image1_path, image1), (image2_path, image2), (flow_path, flow))
    valid = io.flo_valid(flow)
    flow[~valid] = 0.0
    return {"image1": _image(image1), "image2": _image(image2), "flow": _flow(flow),
            "valid": _map(valid)}


class _RealDataset(Dataset):
    """What every loader shares: index checks, ``transform(sample, rng)``, ``describe()``, and
    messages that name the download command (``FETCH``) when files are missing."""

    TITLE = ""  # the dataset's name in messages
    FETCH = ""  # its sub-command of data_scripts/download.py

    def __init__(self, transform=None, seed: int = 0):
        try:
            if isinstance(seed, (bool, np.bool_)):
                raise TypeError
            seed = operator.index(seed)
        except TypeError:
            raise TypeError(f"seed must be a non-negative integer, got {seed!r}") from None
        if seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed}")
        self.transform, self.seed = transform, seed

    def _require(self, paths) -> None:
        missing = [str(path) for path in paths if not Path(path).exists()]
        if missing:
            raise DatasetNotFoundError(
                f"{self.TITLE} not found: missing {', '.join(missing)}. {self._fetch_hint()}")

    def _require_samples(self, count: int, folder, expected: str) -> None:
        """Raise DatasetNotFoundError when ``folder`` holds no sample (``count`` is 0), naming
        it and the files ``expected`` there, rather than make an empty dataset."""
        if count == 0:
            raise DatasetNotFoundError(
                f"{self.TITLE}: no samples in {folder}, expected {expected}. {self._fetch_hint()}")

    def _fetch_hint(self) -> str:
        return (f"Fetch it with `python data_scripts/download.py {self.FETCH}`, which installs it "
                f"under the data root {config.data_root()} (set COURSE_DATA to move it), or pass "
                f"the folder you keep it in")

    def _arguments(self) -> dict:
        """The paths (as strings) and options that select this dataset's samples."""
        return {}

    def describe(self) -> dict:
        """What the checkpoint cache hashes, with the same keys as the synthetic datasets'::

            {"class": "course_lib.datasets.real.FlyingChairs",
             "arguments": {"root": "/home/me/course_data/FlyingChairs_release", "split": "train"},
             "seed": 0, "options": {}, "transform": <the transform object itself>}
        """
        cls = type(self)
        return {"class": f"{cls.__module__}.{cls.__qualname__}", "arguments": self._arguments(),
                "seed": self.seed, "options": {}, "transform": self.transform}

    def _sample(self, index: int) -> dict:
        raise NotImplementedError

    def __getitem__(self, index) -> dict:
        index = sample_index(index, len(self), type(self).__name__)
        try:
            sample = self._sample(index)
        except FileNotFoundError as error:  # the folder was there when the loader was made
            if isinstance(error, DatasetNotFoundError) or not self.FETCH:
                raise
            raise DatasetNotFoundError(
                f"{self.TITLE}: {error}, although the dataset's folder exists: the installed copy "
                f"is damaged. Rerun `python data_scripts/download.py {self.FETCH}`, which "
                f"re-verifies the installed files and repairs what is missing") from None
        if self.transform is None:
            return sample
        return self.transform(sample, np.random.default_rng([self.seed, index]))


# ---------------------------------------------------------------- optical flow


class FlyingChairs(_RealDataset):
    """Flying Chairs (Dosovitskiy et al., "FlowNet", ICCV 2015): 22 872 rendered pairs, 512 x 384.

    Layout: ``root/data/NNNNN_img1.ppm``, ``NNNNN_img2.ppm``, ``NNNNN_flow.flo`` (``NNNNN`` from
    00001) and ``root/FlyingChairs_train_val.txt``, whose line ``k`` is 1 (train) or 2 (val) for
    sample ``k``. The flow is dense: ``valid`` is True except where the .flo marks "unknown".
    """

    SPLITS = {"train": 1, "val": 2}
    TITLE, FETCH = "Flying Chairs", "flyingchairs"

    def __init__(self, root=None, split: str = "train", transform=None, seed: int = 0):
        super().__init__(transform, seed)
        if split not in self.SPLITS:
            raise ValueError(f"split must be one of {sorted(self.SPLITS)}, got {split!r}")
        self.root = Path(root) if root is not None else config.data_root() / "FlyingChairs_release"
        self.split = split
        split_file = self.root / "FlyingChairs_train_val.txt"
        self._require([self.root / "data", split_file])
        labels = formats.read_chairs_split(split_file)
        self.numbers = np.flatnonzero(labels == self.SPLITS[split]) + 1

    def _arguments(self) -> dict:
        return {"root": str(self.root), "split": self.split}

    def __len__(self) -> int:
        return len(self.numbers)

    def _sample(self, index: int) -> dict:
        stem = self.root / "data" / f"{self.numbers[index]:05d}"
        return _flo_sample(f"{stem}_img1.ppm", f"{stem}_img2.ppm", f"{stem}_flow.flo")


class Sintel(_RealDataset):
    """MPI Sintel (Butler et al., ECCV 2012): frames of an animated film, 1024 x 436.

    Layout: ``root/training/{clean,final}/SCENE/frame_NNNN.png``, flow from frame ``N`` to
    ``N + 1`` in ``root/training/flow/SCENE/frame_NNNN.flo``, masks in ``invalid/`` (flow not
    defined) and ``occlusions/`` (occluded in frame 2). Only ``training`` has ground truth.
    ``valid`` excludes the ``invalid`` mask; occluded pixels keep their (correct) flow and are
    flagged in the extra key ``occlusion`` (bool ``(H, W)``) when the folder exists.
    """

    PASSES = ("clean", "final")
    TITLE, FETCH = "MPI Sintel", "sintel"
    FLOW_NAME = re.compile(r"frame_(\d{4})\.flo")

    def __init__(self, root=None, split: str = "training", pass_name: str = "clean",
                 transform=None, seed: int = 0):
        super().__init__(transform, seed)
        if split != "training":
            raise ValueError(f"only split='training' has ground-truth flow, got {split!r}")
        if pass_name not in self.PASSES:
            raise ValueError(f"pass_name must be one of {self.PASSES}, got {pass_name!r}")
        self.root = Path(root) if root is not None else config.data_root() / "sintel"
        self.folder, self.split = self.root / split, split
        self._require([self.folder / pass_name, self.folder / "flow"])
        self.pass_name = pass_name
        self.pairs = []  # (scene, frame number N) for flow N -> N + 1
        for flo in sorted(self.folder.glob("flow/*/*.flo")):
            name = self.FLOW_NAME.fullmatch(flo.name)
            if name is None:
                raise io.FormatError(f"{flo}: Sintel's flow files are named frame_NNNN.flo; move "
                                     f"other files out of {flo.parent}")
            self.pairs.append((flo.parent.name, int(name.group(1))))
        self._require_samples(len(self.pairs), self.folder / "flow",
                              "flow files SCENE/frame_NNNN.flo")

    def _arguments(self) -> dict:
        return {"root": str(self.root), "split": self.split, "pass_name": self.pass_name}

    def __len__(self) -> int:
        return len(self.pairs)

    def _sample(self, index: int) -> dict:
        scene, number = self.pairs[index]
        stem = f"frame_{number:04d}"
        images = self.folder / self.pass_name / scene
        flow = self.folder / "flow" / scene / f"{stem}.flo"
        sample = _flo_sample(images / f"{stem}.png", images / f"frame_{number + 1:04d}.png", flow)
        invalid = self.folder / "invalid" / scene / f"{stem}.png"
        if invalid.exists():
            sample["valid"] &= _map(~self._mask(invalid, flow, sample["valid"]))
        occlusion = self.folder / "occlusions" / scene / f"{stem}.png"
        if occlusion.exists():
            sample["occlusion"] = _map(self._mask(occlusion, flow, sample["valid"]))
        return sample

    @staticmethod
    def _mask(path, flow_path, valid) -> np.ndarray:
        """The mask at ``path``, once it has the size of the flow (``valid`` is its mask)."""
        mask = io.read_mask(path)
        _same_size((flow_path, valid), (path, mask))
        return mask


# ---------------------------------------------------------------- KITTI 2015


class _Kitti2015(_RealDataset):
    """KITTI 2015 (Menze and Geiger, CVPR 2015), the ``training`` half of ``data_scene_flow.zip``.

    Layout under ``root/training``: ``image_2`` (left) and ``image_3`` (right) colour frames
    ``NNNNNN_10.png`` (time t) and ``NNNNNN_11.png`` (t + 1); 16-bit ground truth ``flow_occ``
    (flow t -> t + 1), ``disp_occ_0`` (disparity at t) and ``disp_occ_1`` (disparity at t + 1 of
    the point the flow maps each reference pixel to), all named ``NNNNNN_10.png``. The ``occ``
    maps include occluded pixels; ground truth is sparse (LiDAR), so ``valid`` is about 20 %
    of the image. Frames are about 1242 x 375 and differ slightly between sequences.
    """

    FOLDERS: tuple[str, ...] = ()
    TITLE, FETCH = "KITTI 2015", "kitti2015"

    def __init__(self, root=None, transform=None, seed: int = 0):
        super().__init__(transform, seed)
        self.root = Path(root) if root is not None else config.data_root() / "kitti2015"
        self.folder = self.root / "training"
        self._require([self.folder / name for name in self.FOLDERS])
        self.ids = sorted(path.name[:6] for path in (self.folder / "image_2").glob("*_10.png"))
        self._require_samples(len(self.ids), self.folder / "image_2", "images NNNNNN_10.png")

    def _arguments(self) -> dict:
        return {"root": str(self.root)}

    def __len__(self) -> int:
        return len(self.ids)

    def _path(self, folder: str, index: int, time: int = 10) -> Path:
        return self.folder / folder / f"{self.ids[index]}_{time}.png"

    def _read(self, index: int, files: dict) -> dict:
        """``{key: what reader returns}`` for ``files = {key: (reader, folder, time)}`` of
        sample ``index``, once every file has the size of the first (of a reader's
        ``(map, valid)``, the map's size counts)."""
        paths = {key: self._path(folder, index, time) for key, (_, folder, time) in files.items()}
        read = {key: reader(paths[key]) for key, (reader, _, _) in files.items()}
        _same_size(*((paths[key], value[0] if isinstance(value, tuple) else value)
                     for key, value in read.items()))
        return read


class KittiFlow2015(_Kitti2015):
    """KITTI 2015 optical flow: ``image_2`` at t and t + 1 with ``flow_occ``; see :class:`_Kitti2015`."""

    FOLDERS = ("image_2", "flow_occ")

    def _sample(self, index: int) -> dict:
        read = self._read(index, {"image1": (io.read_image, "image_2", 10),
                                  "image2": (io.read_image, "image_2", 11),
                                  "flow": (formats.read_kitti_flow, "flow_occ", 10)})
        flow, valid = read["flow"]
        return {"image1": _image(read["image1"]), "image2": _image(read["image2"]),
                "flow": _flow(flow), "valid": _map(valid)}


class KittiStereo2015(_Kitti2015):
    """KITTI 2015 stereo: ``image_2`` / ``image_3`` at t with ``disp_occ_0``; see :class:`_Kitti2015`."""

    FOLDERS = ("image_2", "image_3", "disp_occ_0")

    def _sample(self, index: int) -> dict:
        read = self._read(index, {"left": (io.read_image, "image_2", 10),
                                  "right": (io.read_image, "image_3", 10),
                                  "disparity": (formats.read_kitti_disparity, "disp_occ_0", 10)})
        disparity, valid = read["disparity"]
        return {"left": _image(read["left"]), "right": _image(read["right"]),
                "disparity": _map(disparity), "valid": _map(valid)}


class KittiSceneFlow2015(_Kitti2015):
    """KITTI 2015 scene flow: both stereo pairs, flow, disp1, disp2; see :class:`_Kitti2015`.

    One mask per map, ``valid_flow``, ``valid_disp1``, ``valid_disp2`` (where each ground truth
    exists), and ``valid``, their intersection. ``obj_map (H, W)`` int64 is KITTI's object map
    ``training/obj_map/NNNNNN_10.png`` (8-bit; 0 on the background, the index of the moving
    car on the foreground), present when that folder is.
    """

    FOLDERS = ("image_2", "image_3", "flow_occ", "disp_occ_0", "disp_occ_1")

    def _sample(self, index: int) -> dict:
        files = {"left1": (io.read_image, "image_2", 10), "right1": (io.read_image, "image_3", 10),
                 "left2": (io.read_image, "image_2", 11), "right2": (io.read_image, "image_3", 11),
                 "flow": (formats.read_kitti_flow, "flow_occ", 10),
                 "disp1": (formats.read_kitti_disparity, "disp_occ_0", 10),
                 "disp2": (formats.read_kitti_disparity, "disp_occ_1", 10)}
        if (self.folder / "obj_map").is_dir():
            files["obj_map"] = (formats.read_kitti_obj_map, "obj_map", 10)
        read = self._read(index, files)
        (flow, flow_valid), (disp1, disp1_valid), (disp2, disp2_valid) = (
            read["flow"], read["disp1"], read["disp2"])
        sample = {key: _image(read[key]) for key in ("left1", "right1", "left2", "right2")}
        sample.update({"flow": _flow(flow), "disp1": _map(disp1), "disp2": _map(disp2),
                       "valid_flow": _map(flow_valid), "valid_disp1": _map(disp1_valid),
                       "valid_disp2": _map(disp2_valid),
                       "valid": _map(flow_valid & disp1_valid & disp2_valid)})
        if "obj_map" in read:
            sample["obj_map"] = _map(read["obj_map"]).long()
        return sample


# ---------------------------------------------------------------- depth


class NYUDepthV2(_RealDataset):
    """NYU Depth v2 labeled set (Silberman et al., ECCV 2012): 1449 indoor RGB-D frames, 640 x 480.

    ``split`` is ``"train"`` (795) or ``"test"`` (654) from the official ``splits.mat``, or
    ``"all"``. Depth is in metres (Kinect range about 0.5 to 10 m); ``valid = depth > 0``.
    """

    TITLE, FETCH = "NYU Depth v2", "nyu"

    def __init__(self, mat_path=None, split: str = "train", splits_path=None, transform=None,
                 seed: int = 0):
        super().__init__(transform, seed)
        if split not in ("train", "test", "all"):
            raise ValueError(f"split must be 'train', 'test' or 'all', got {split!r}")
        folder = config.data_root() / "nyu_depth_v2"
        self.mat_path = Path(mat_path) if mat_path is not None else folder / "nyu_depth_v2_labeled.mat"
        self.split, self.splits_path = split, None
        if split != "all":
            self.splits_path = Path(splits_path or folder / "splits.mat")
        self._require([self.mat_path] + ([self.splits_path] if self.splits_path else []))
        count = formats.count_nyu_samples(self.mat_path)
        if split == "all":
            self.indices = np.arange(count)
        else:
            train, test = formats.read_nyu_splits(self.splits_path)
            self.indices = train if split == "train" else test
            if self.indices.max() >= count:
                raise io.FormatError(f"{self.splits_path}: the {split} split holds index "
                                     f"{self.indices.max() + 1} (1-based), but {self.mat_path} "
                                     f"has {count} samples")

    def _arguments(self) -> dict:
        return {"mat_path": str(self.mat_path), "split": self.split,
                "splits_path": None if self.splits_path is None else str(self.splits_path)}

    def __len__(self) -> int:
        return len(self.indices)

    def _sample(self, index: int) -> dict:
        image, depth = formats.read_nyu_sample(self.mat_path, int(self.indices[index]))
        valid = np.isfinite(depth) & (depth > 0)
        return {"image": _image(image), "depth": _map(np.where(valid, depth, 0.0).astype(np.float32)),
                "valid": _map(valid)}


# ---------------------------------------------------------------- speed


class CommaSpeed(_RealDataset):
    """comma.ai speed challenge (2017): a 20 fps dashcam video, 640 x 480, one speed per frame.

    Sample ``i`` is the frame pair ``(i, i + 1)`` and the mean of their two speeds, in m/s:

    .. math:: s_i = \\tfrac{1}{2}\\,(\\text{label}_i + \\text{label}_{i+1})

    ``label_unit`` names the unit of ``train.txt``. The challenge README does not state it; the
    labels reach 28 on a highway, which fits m/s (100 km/h) and not mph (45 km/h), so "m/s" is
    the default. Pass ``label_unit="mph"`` if you know better: the conversion happens here, once.

    Frames are decoded strictly in order (:class:`course_lib.datasets.formats.VideoFrames`),
    because seeking is inexact with some FFmpeg builds and would shift labels against frames.
    Visiting the samples in order costs one frame decode each (a few ms); jumping back decodes
    from the start (seconds on the 20,400-frame video; ``benchmarks/video_frames.py``). To
    shuffle, read the samples you need in order once, e.g.
    ``samples = [dataset[i] for i in range(0, n, 10)]`` with a resizing transform, and shuffle
    that list.
    """

    TITLE, FETCH = "comma.ai speed challenge", "comma"

    def __init__(self, video_path=None, labels_path=None, label_unit: str = "m/s",
                 transform=None, seed: int = 0):
        super().__init__(transform, seed)
        folder = config.data_root() / "comma_speed"
        self.video_path = Path(video_path) if video_path is not None else folder / "train.mp4"
        self.labels_path = Path(labels_path) if labels_path is not None else folder / "train.txt"
        self.label_unit = label_unit
        self._require([self.video_path, self.labels_path])
        self.speeds = formats.read_speed_labels(self.labels_path, unit=label_unit)
        frames = formats.read_video_info(self.video_path).frames
        if frames != len(self.speeds):
            raise io.FormatError(f"{self.labels_path} has {len(self.speeds)} speeds but "
                                 f"{self.video_path} has {frames} frames; expected one per frame")
        self.video = formats.VideoFrames(self.video_path)  # decodes in order: labels never shift

    def _arguments(self) -> dict:
        return {"video_path": str(self.video_path), "labels_path": str(self.labels_path),
                "label_unit": self.label_unit}

    def __len__(self) -> int:
        return max(len(self.speeds) - 1, 0)

    def _sample(self, index: int) -> dict:
        frame1, frame2 = self.video.read(start=index, count=2)
        speed = 0.5 * (self.speeds[index] + self.speeds[index + 1])
        return {"image1": _image(frame1), "image2": _image(frame2),
                "speed": torch.tensor(speed, dtype=torch.float32)}


# ---------------------------------------------------------------- Middlebury


class MiddleburyMotorcycle(_RealDataset):
    """The Middlebury 2014 "Motorcycle" stereo pair that scikit-image ships (no download), 741 x 500.

    Scharstein et al., "High-Resolution Stereo Datasets with Subpixel-Accurate Ground Truth",
    GCPR 2014. Disparity of the left image in pixels at this resolution; scikit-image marks
    unknown pixels with ``inf``, which become ``valid = False`` and disparity 0. One sample.

    Calibration at this resolution (the dataset's ``calib.txt``, ``f = 3979.911`` and
    ``doffs = 124.343`` px, divided by 4 for this quarter-size copy): focal length
    ``FOCAL_PX``, the x-offset of the two principal points ``DOFFS_PX`` (pixels) and the
    baseline ``BASELINE_M`` (metres); depth in metres is

    .. math:: Z = \\frac{B f}{d + d_{\\mathrm{offs}}}
    """

    TITLE = "Middlebury Motorcycle"
    FOCAL_PX = 994.978
    DOFFS_PX = 31.086
    BASELINE_M = 0.193001

    def __len__(self) -> int:
        return 1

    def _sample(self, index: int) -> dict:
        left, right, disparity = stereo_motorcycle()
        valid = np.isfinite(disparity)
        return {"left": _image(left), "right": _image(right),
                "disparity": _map(np.where(valid, disparity, 0.0).astype(np.float32)),
                "valid": _map(valid)}
