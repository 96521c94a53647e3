"""Torch datasets rendered from the 3D world of textured planes and boxes.

Every sample ``i`` is a pure function of ``(seed, i)``: its scene is drawn from
``np.random.default_rng([seed, i])`` and rendered by ray casting (``course_lib.synthetic.world``),
so labels are exact by construction. Each dataset draws one pool of textures from its seed, and
its scenes pick their surfaces' textures from that pool.

Sample dicts follow the README's "Conventions" (images ``(3, H, W)`` float32 in ``[0, 1]``, depth
``(H, W)`` metres, disparity and flow in pixels, masks ``(H, W)`` bool). The stereo datasets add
the extra ``camera``, a dict of scalar float32 tensors ``fx, fy, cx, cy`` (pixels) and ``baseline``
(metres); every dataset also has the attribute ``camera`` (a ``PinholeCamera``, the same for all
its samples). ``transform(sample, rng)`` (e.g. from ``course_lib.transforms``) is applied to each
sample with the sample's own generator, so an augmented sample stays a pure function of
``(seed, i)``.
"""

from __future__ import annotations

from typing import Callable

import cv2
import numpy as np
import torch

from course_lib.datasets.procedural import ProceduralDataset, check_count, check_real, check_size
from course_lib.geometry import PinholeCamera
from course_lib.synthetic.scenes import (NYU_DEPTH_RANGE, NYU_HORIZONTAL_FOV, STEREO_HORIZONTAL_FOV,
                                         DrivingRoute, driving_textures,
                                         floating_objects, indoor_room, moved_camera,
                                         random_motion, texture_pool, texture_side)
from course_lib.synthetic.world import Motion, Render, View, render, transfer, visible

__all__ = ["IndoorScenes", "StereoScenes", "SceneFlowScenes", "DrivingSequence",
           "TEXTURE_POOL_KEY"]

TEXTURE_POOL_KEY = 2**40  # the texture pool's generator is rng([seed, KEY]), no sample's index


def camera_dict(camera: PinholeCamera, baseline: float) -> dict[str, torch.Tensor]:
    """Intrinsics and the stereo baseline as scalar float32 tensors, so that batches collate."""
    values = {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
              "baseline": baseline}
    return {key: torch.tensor(value, dtype=torch.float32) for key, value in values.items()}


def level_pose(view: View) -> dict[str, torch.Tensor]:
    """The camera's pose above the floor ``Z = 0``: ``rotation (3, 3)`` float32 from camera to
    *level* coordinates (the camera's heading with ``y`` straight down, ``x`` right, ``z``
    forward, both horizontal) and ``height`` (scalar float32, metres above the floor).

    With world ``X`` right, ``Y`` forward, ``Z`` up and the camera-to-world rotation ``R``, the
    level axes in the world are ``x = (R e_z) \\times e_Z`` (normalised), ``y = -e_Z`` and
    ``z = x \\times y``; the rotation is ``[x\\ y\\ z]^T R`` (see ``course_lib.planning``).
    """
    forward = view.rotation[:, 2]
    right = torch.linalg.cross(forward, torch.tensor([0.0, 0.0, 1.0], dtype=forward.dtype))
    right = right / right.norm()
    down = torch.tensor([0.0, 0.0, -1.0], dtype=forward.dtype)
    level = torch.stack([right, down, torch.linalg.cross(right, down)], dim=1)  # level -> world
    return {"rotation": (level.T @ view.rotation).float(),
            "height": torch.tensor(float(view.centre[2]), dtype=torch.float32)}


def add_noise(image: torch.Tensor, rng: np.random.Generator, noise_std: float) -> torch.Tensor:
    """Gaussian sensor noise of standard deviation ``noise_std``, then clipped to ``[0, 1]``."""
    if noise_std == 0:
        return image
    noise = torch.from_numpy(rng.normal(0.0, noise_std, tuple(image.shape)).astype(np.float32))
    return (image + noise).clamp(0, 1)


def blur(image: torch.Tensor, sigma: float) -> torch.Tensor:
    """Gaussian blur of standard deviation ``sigma`` pixels (a lens out of focus), ``(3, H, W)``.

    Labels stay exact: a blur moves no point, it only mixes each pixel with its neighbours."""
    if sigma == 0:
        return image
    pixels = cv2.GaussianBlur(image.permute(1, 2, 0).numpy(), (0, 0), sigma,
                              borderType=cv2.BORDER_REFLECT)
    return torch.from_numpy(pixels).permute(2, 0, 1).contiguous()


def brighten(image: torch.Tensor, gain_change: float) -> torch.Tensor:
    """``clip((1 + g) image, 0, 1)``: the second view or frame is brighter (``g > 0``) or darker."""
    return image if gain_change == 0 else ((1 + gain_change) * image).clamp(0, 1)


def correspondence(seen: Render, view: View, other: Render,
                   motion: Motion | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Flow ``(2, H, W)`` float32 from ``seen`` into ``view`` after ``motion``, and where it is
    visible, ``(H, W)`` bool (``other`` is the render of ``view``)."""
    flow, depth = transfer(seen, view, motion)
    return flow.float(), visible(flow, depth, other)


class _RenderedDataset(ProceduralDataset):
    """Common checks and state: ``num_samples``, ``size = (H, W)``, ``seed`` and the textures."""

    def __init__(self, num_samples: int, size: tuple[int, int], seed: int, noise_std: float,
                 num_textures: int, brightness_change: float, transform: Callable | None,
                 blur_sigma: float = 0.0, textureless: float = 0.0):
        super().__init__(num_samples, size, seed, transform)
        name = type(self).__name__
        noise_std = check_real(name, "noise_std", noise_std)
        brightness_change = check_real(name, "brightness_change", brightness_change)
        blur_sigma = check_real(name, "blur_sigma", blur_sigma)
        textureless = check_real(name, "textureless", textureless)
        if brightness_change <= -1:
            raise ValueError(f"{name} expects brightness_change > -1 (a gain 1 + g > 0), "
                             f"got {brightness_change}")
        if noise_std < 0 or blur_sigma < 0:
            raise ValueError(f"{name} expects noise_std >= 0 and blur_sigma >= 0, "
                             f"got noise_std={noise_std}, blur_sigma={blur_sigma}")
        if not 0 <= textureless <= 1:
            raise ValueError(f"{name} expects textureless in [0, 1] (a fraction of the texture "
                             f"pool), got {textureless}")
        self.noise_std, self.brightness_change = noise_std, brightness_change
        self.blur_sigma, self.textureless = blur_sigma, textureless
        self.textures = texture_pool(np.random.default_rng([self.seed, TEXTURE_POOL_KEY]),
                                     check_count(name, "num_textures", num_textures, 1),
                                     texture_side(self.size), textureless)


class IndoorScenes(_RenderedDataset):
    """Furnished rooms for monocular depth, like NYU Depth v2 (Silberman et al., ECCV 2012).

    Rooms 3-7 m wide and 3.5-9 m long with walls, floor, ceiling, furniture boxes at random
    poses and pictures on the walls, seen by a camera with the Kinect's field of view (about
    63 degrees horizontally) held 1-1.7 m high.

    Sample: ``image (3, H, W)``, ``depth (H, W)`` metres (exact everywhere) and ``valid (H, W)``
    True where the depth lies in the Kinect's range 0.5-10 m (NYU has no depth outside it); with
    ``with_pose=True`` also the extra ``pose``: the camera's ``rotation`` to level coordinates
    and its ``height`` above the floor (:func:`level_pose`), for planning on the floor (it is
    off by default because the geometric transforms refuse keys they cannot keep consistent).

    Args:
        num_samples: length of the dataset.
        size: ``(H, W)`` of the images.
        seed: sample ``i`` is a pure function of ``(seed, i)``.
        noise_std: Gaussian noise added to the image (then clipped), ``0`` for none.
        num_textures: size of the texture pool drawn once from ``seed``.
        transform: optional ``transform(sample, rng)``.
        with_pose: add the extra ``pose``.
    """

    def __init__(self, num_samples: int, size: tuple[int, int] = (96, 128), seed: int = 0, *,
                 noise_std: float = 0.0, num_textures: int = 96, transform: Callable | None = None,
                 with_pose: bool = False):
        super().__init__(num_samples, size, seed, noise_std, num_textures, 0.0, transform)
        self.camera = PinholeCamera.from_fov(self.size, NYU_HORIZONTAL_FOV)
        self.with_pose = with_pose

    def __getitem__(self, index: int) -> dict:
        rng = self._rng(index)
        scene, view = indoor_room(rng, self.size, self.textures)
        seen = render(scene, view)
        depth = seen.depth.float()
        low, high = NYU_DEPTH_RANGE
        sample = {"image": add_noise(seen.image, rng, self.noise_std), "depth": depth,
                  "valid": (depth >= low) & (depth <= high)}
        if self.with_pose:
            sample["pose"] = level_pose(view)
        return self._finish(sample, rng)


class StereoScenes(_RenderedDataset):
    """Rectified stereo pairs of floating boxes and panels in a hall (the FlyingThings3D recipe).

    The right camera sits ``baseline`` metres to the right of the left one, same orientation,
    so ``disparity = x_left - x_right = f_x b / Z`` (pixels, positive) and
    ``left[y, x] = right[y, x - d]``. Objects lie 1.5-15 m away in a hall 20-45 m deep.

    Sample: ``left, right (3, H, W)``, ``disparity (H, W)`` (defined everywhere), ``valid (H, W)``
    False where the left pixel is occluded in the right view or leaves its frame, and the extras
    ``depth (H, W)`` metres (left view) and ``camera`` (with ``baseline``).

    Args:
        num_samples, size, seed, noise_std, num_textures, transform: as for ``IndoorScenes``.
        baseline: metres between the camera centres.
        brightness_change: gain ``g`` on the right image, ``clip((1 + g) right)``.
        blur_sigma: Gaussian blur (pixels) of the right image, a lens out of focus.
        textureless: fraction of the texture pool made nearly flat
            (:func:`course_lib.synthetic.scenes.texture_pool`).

    The real-camera nuisances (``brightness_change``, ``blur_sigma``, ``noise_std``,
    ``textureless``) change the pictures only: scene ``i`` has the same geometry and labels
    with and without them. The right image is blurred, then brightened, then both get noise.
    """

    def __init__(self, num_samples: int, size: tuple[int, int] = (96, 128), seed: int = 0, *,
                 baseline: float = 0.3, brightness_change: float = 0.0, noise_std: float = 0.0,
                 blur_sigma: float = 0.0, textureless: float = 0.0, num_textures: int = 96,
                 transform: Callable | None = None):
        super().__init__(num_samples, size, seed, noise_std, num_textures, brightness_change,
                         transform, blur_sigma, textureless)
        self.baseline = check_real("StereoScenes", "baseline", baseline)
        if self.baseline <= 0:
            raise ValueError(f"StereoScenes expects baseline > 0 metres, got {baseline}")
        self.camera = PinholeCamera.from_fov(self.size, STEREO_HORIZONTAL_FOV)

    def __getitem__(self, index: int) -> dict:
        rng = self._rng(index)
        scene, view, _ = floating_objects(rng, self.size, self.textures)
        right_view = view.shifted((self.baseline, 0.0, 0.0))
        left, right = render(scene, view), render(scene, right_view)
        flow, valid = correspondence(left, right_view, right)
        return self._finish({
            "left": add_noise(left.image, rng, self.noise_std),
            "right": add_noise(brighten(blur(right.image, self.blur_sigma), self.brightness_change),
                               rng, self.noise_std),
            "disparity": -flow[0], "valid": valid, "depth": left.depth.float(),
            "camera": camera_dict(view.camera, self.baseline)}, rng)


class SceneFlowScenes(_RenderedDataset):
    """Two stereo pairs over time of moving floating objects seen by a moving stereo rig.

    Between ``t`` and ``t + 1`` the rig moves forward by up to 0.4 m (and up to 0.1 m sideways
    and vertically) and turns by up to 1.5 degrees; every object turns about its centre by up to
    6 degrees and shifts by up to 0.3 m per axis, all times ``motion_scale``.

    Sample (KITTI 2015's convention, Menze & Geiger, CVPR 2015): ``left1, right1, left2, right2
    (3, H, W)``; ``flow (2, H, W)`` from ``left1`` to ``left2``; ``disp1 (H, W)`` the disparity at
    ``t``; ``disp2 (H, W)`` the disparity at ``t + 1`` of the same physical point, stored at its
    ``t`` pixel (so ``right2[y + v, x + u - disp2] = left1[y, x]``); one mask per map,
    ``valid_flow``, ``valid_disp1``, ``valid_disp2`` (the point is visible there: not occluded,
    in frame), and ``valid`` where all three are; ``obj_map (H, W)`` int64, the object index
    of each ``left1`` pixel (0 for the static hall, ``k >= 1`` for the floating objects, KITTI's
    "0 = background"); extras ``depth`` (left view at ``t``, metres) and ``camera``, which also
    holds the rig's motion from ``t`` to ``t + 1`` in camera coordinates,
    ``camera["motion_rotation"] (3, 3)`` and ``camera["motion_translation"] (3,)`` metres: a
    static point ``P`` (left camera at ``t``) is at ``R P + t`` in the left camera at ``t + 1``.

    Args:
        num_samples, size, seed, noise_std, num_textures, baseline, transform: as for
            ``StereoScenes``.
        motion_scale: multiplies all motions; large values give large displacements.
        brightness_change: gain ``g`` on both frames at ``t + 1`` (the light changed).
        blur_sigma, textureless: as for ``StereoScenes``: the right lens out of focus (both
            right views), a share of the texture pool nearly flat.
    """

    def __init__(self, num_samples: int, size: tuple[int, int] = (96, 128), seed: int = 0, *,
                 baseline: float = 0.3, motion_scale: float = 1.0, brightness_change: float = 0.0,
                 noise_std: float = 0.0, blur_sigma: float = 0.0, textureless: float = 0.0,
                 num_textures: int = 96, transform: Callable | None = None):
        super().__init__(num_samples, size, seed, noise_std, num_textures, brightness_change,
                         transform, blur_sigma, textureless)
        self.baseline = check_real("SceneFlowScenes", "baseline", baseline)
        self.motion_scale = check_real("SceneFlowScenes", "motion_scale", motion_scale)
        if self.baseline <= 0 or self.motion_scale < 0:
            raise ValueError(f"SceneFlowScenes expects baseline > 0 and motion_scale >= 0, "
                             f"got baseline={baseline}, motion_scale={motion_scale}")
        self.camera = PinholeCamera.from_fov(self.size, STEREO_HORIZONTAL_FOV)

    def __getitem__(self, index: int) -> dict:
        rng = self._rng(index)
        scene1, view1, centres = floating_objects(rng, self.size, self.textures)
        motion = random_motion(rng, centres, 0.3 * self.motion_scale,
                               np.radians(6) * self.motion_scale)
        scene2 = scene1.moved(motion)
        view2 = moved_camera(rng, view1, self.motion_scale)
        stereo = (self.baseline, 0.0, 0.0)
        right1_view, right2_view = view1.shifted(stereo), view2.shifted(stereo)
        left1, right1 = render(scene1, view1), render(scene1, right1_view)
        left2, right2 = render(scene2, view2), render(scene2, right2_view)
        flow, valid_flow = correspondence(left1, view2, left2, motion)
        to_right1, valid_disp1 = correspondence(left1, right1_view, right1)
        to_right2, valid_disp2 = correspondence(left1, right2_view, right2, motion)
        images = {"left1": left1.image, "right1": blur(right1.image, self.blur_sigma),
                  "left2": brighten(left2.image, self.brightness_change),
                  "right2": brighten(blur(right2.image, self.blur_sigma), self.brightness_change)}
        sample = {key: add_noise(image, rng, self.noise_std) for key, image in images.items()}
        # rig motion in camera coordinates: P_2 = R2^T (R1 P_1 + c1 - c2) = R P_1 + t
        rig_rotation = (view2.rotation.T @ view1.rotation).float()
        rig_translation = (view2.rotation.T @ (view1.centre - view2.centre)).float()
        camera = {**camera_dict(view1.camera, self.baseline), "motion_rotation": rig_rotation,
                  "motion_translation": rig_translation}
        return self._finish({
            **sample, "flow": flow, "disp1": -to_right1[0], "disp2": flow[0] - to_right2[0],
            "valid_flow": valid_flow, "valid_disp1": valid_disp1, "valid_disp2": valid_disp2,
            "valid": valid_flow & valid_disp1 & valid_disp2, "obj_map": left1.obj.clamp(min=0),
            "depth": left1.depth.float(), "camera": camera}, rng)


class DrivingSequence(ProceduralDataset):
    """One continuous dashcam drive down a four-lane road, for speed estimation (comma.ai-like).

    The drive alternates city driving (8-14 m/s), stops and highway stretches (22-33 m/s) with
    smooth accelerations (``course_lib.synthetic.scenes.speed_profile``), or follows a given
    speed log ``frame_speeds``; buildings, lamps and parked cars line the city, trees and guard
    rails the highway, and cars drive on the other three lanes at their own speeds. The road is
    straight and the camera only moves forward, so the flow of the static world is the radial
    field of a forward translation; with ``curves=True`` the car weaves gently inside its lane
    and the camera turns with it (yaw rates up to about 10 deg/s), which adds a rotational flow.

    Item ``k`` pairs frame ``k`` with frame ``k + 1``: ``image1, image2 (3, H, W)``, ``speed``
    (scalar float32, m/s of the camera between the two frames: the length of its displacement
    times ``fps``), and extras ``flow (2, H, W)`` from frame ``k`` to ``k + 1``, ``depth (H, W)``
    metres of frame ``k`` (``inf`` on the sky, which is infinitely far: mask with
    ``torch.isfinite``), and ``valid`` where the flow is known (not occluded in frame ``k + 1``,
    inside it; the sky counts as valid, its flow is exactly 0 on a straight drive). With
    ``curves=True`` items carry ``yaw_rate`` (scalar float32, rad/s, positive = turning left:
    the heading change between the frames times ``fps``). With ``occluder=True`` a dark hood
    fixed to the camera covers the bottom of both frames: it moves with the camera, so its flow
    is exactly 0 (and valid) and its depth is 1-3 m; it tempts a speed model to look at the
    wrong pixels, and items carry its mask ``hood (H, W)`` bool so that callers can exclude it.

    With ``frame_speeds`` (m/s, one per frame) the positions are the trapezoid integral of the
    log, so item ``k``'s speed is ``(frame_speeds[k] + frame_speeds[k + 1]) / 2`` (the
    convention of ``CommaSpeed``), and the segments' kind follows the speed (below 0.5 m/s a
    stop, from 18 m/s highway, city in between). With ``curves=True`` too, the log is followed
    along the road and the labelled speed is that of the (slightly longer) weaving path, at
    most 0.3 % more.

    Attributes: ``speeds (num_frames - 1,)`` float32 m/s (``speeds[k]`` is item ``k``'s speed),
    ``positions (num_frames,)`` metres travelled along the road, ``times (num_frames,)``
    seconds, ``yaw_rates (num_frames - 1,)`` float32 rad/s (zeros without curves), and
    ``segments``: ``(kind, start_s, end_s)`` with kind ``"city"``, ``"stop"`` or ``"highway"``.

    Args:
        num_frames: frames in the drive (``num_frames - 1`` items).
        size: ``(H, W)``. seed: the whole drive is a pure function of ``seed``.
        fps: frame rate (frames per second).
        occluder: add the hood (and the ``hood`` mask). traffic: add the other cars.
        frame_speeds: optional ``(num_frames,)`` m/s, finite and non-negative: drive this log.
        curves: weave and turn; items get ``yaw_rate``.
        scenery: ``"independent"`` (the default): city and highway scenery alternate along each
            side of the road whatever the speed, so that no single frame tells the speed;
            ``"coupled"``: city while slow, highway while fast, a shortcut that a regressor can
            read without seeing any motion (kept to measure it, as notebook 06 does).
        brightness_change: gain ``g`` on ``image2``. noise_std: Gaussian noise on both images,
            drawn from ``rng([seed, k])``.
        num_textures: random textures for buildings, trees and cars.
        transform: optional ``transform(sample, rng)``, with ``rng([seed, k])``.
    """

    def __init__(self, num_frames: int, size: tuple[int, int] = (96, 128), seed: int = 0,
                 fps: float = 20.0, occluder: bool = False, *, traffic: bool = True,
                 frame_speeds=None, curves: bool = False, scenery: str = "independent",
                 brightness_change: float = 0.0, noise_std: float = 0.0, num_textures: int = 48,
                 transform: Callable | None = None):
        num_frames = check_count("DrivingSequence", "num_frames", num_frames, 2)
        seed = check_count("DrivingSequence", "seed", seed)
        size = check_size("DrivingSequence", size)
        fps = check_real("DrivingSequence", "fps", fps)
        brightness_change = check_real("DrivingSequence", "brightness_change", brightness_change)
        noise_std = check_real("DrivingSequence", "noise_std", noise_std)
        if fps <= 0 or brightness_change <= -1 or noise_std < 0:
            raise ValueError(f"DrivingSequence expects fps > 0, brightness_change > -1 and "
                             f"noise_std >= 0, got fps={fps}, brightness_change="
                             f"{brightness_change}, noise_std={noise_std}")
        if frame_speeds is not None:
            frame_speeds = np.asarray(frame_speeds, dtype=np.float64)
            if (frame_speeds.shape != (num_frames,) or not np.isfinite(frame_speeds).all()
                    or (frame_speeds < 0).any()):
                raise ValueError(f"DrivingSequence expects frame_speeds of shape ({num_frames},) "
                                 f"(one finite speed >= 0 m/s per frame), got shape "
                                 f"{frame_speeds.shape}, min {frame_speeds.min(initial=0):.3g}")
        self.num_frames, self.seed, self.fps = num_frames, seed, fps
        self.occluder, self.traffic, self.curves = occluder, traffic, curves
        self.frame_speeds = frame_speeds
        self.size = size
        self.brightness_change, self.noise_std = brightness_change, noise_std
        self.transform = transform
        rng = np.random.default_rng([seed, TEXTURE_POOL_KEY])
        textures = driving_textures(rng, num_textures, texture_side(self.size))
        self.scenery = scenery
        self.route = DrivingRoute(rng, num_frames, fps, self.size, textures, occluder, traffic,
                                  frame_speeds, curves, scenery)
        self.positions = self.route.profile.positions
        centres = np.stack([self.route.view(k).centre.numpy() for k in range(num_frames)])
        self.speeds = (np.linalg.norm(np.diff(centres, axis=0), axis=1) * fps).astype(np.float32)
        headings = np.array([self.route.heading(k) for k in range(num_frames)])
        self.yaw_rates = (np.diff(headings) * fps).astype(np.float32)
        self.times = np.arange(num_frames) / fps
        self.segments = self.route.profile.segments
        self.camera = self.route.camera

    def __len__(self) -> int:
        return self.num_frames - 1

    def __getitem__(self, index: int) -> dict:
        if not -len(self) <= index < len(self):
            raise IndexError(f"DrivingSequence has {len(self)} items (frame pairs), "
                             f"asked for {index}")
        index = int(index) % len(self)
        rng = np.random.default_rng([self.seed, index])
        scene1, view1, scene2, view2, motion = self.route.frame_pair(index)
        frame1, frame2 = render(scene1, view1), render(scene2, view2)
        flow, valid = correspondence(frame1, view2, frame2, motion)
        image2 = brighten(frame2.image, self.brightness_change)
        sample = {"image1": add_noise(frame1.image, rng, self.noise_std),
                  "image2": add_noise(image2, rng, self.noise_std),
                  "speed": torch.tensor(self.speeds[index]), "flow": flow,
                  "depth": frame1.depth.float(), "valid": valid}
        if self.curves:
            sample["yaw_rate"] = torch.tensor(self.yaw_rates[index])
        if self.occluder:
            sample["hood"] = frame1.obj == len(motion.rotation) - 1  # the hood is the last object
        return sample if self.transform is None else self.transform(sample, rng)
