"""Scene recipes for the 3D world: indoor rooms (depth), floating objects (stereo and scene
flow) and a drive down a road with a speed profile (speed from a dashcam).

Each recipe draws every random choice from the generator it is given, so a scene is a pure
function of the generator's seed. Sizes are in metres and follow the real data the recipes
imitate (NYU Depth v2 rooms, FlyingThings3D objects, KITTI-like cameras, comma.ai-like drives).
The torch datasets built on them are in ``course_lib.datasets.scenes3d``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
import torch

from course_lib.geometry import PinholeCamera
from course_lib.synthetic.textures import photo, random_texture, value_noise
from course_lib.synthetic.world import (DTYPE, Faces, Motion, Scene, TextureAtlas, View, box,
                                        look_at, random_rotation, rectangle, rotation)

__all__ = ["NYU_HORIZONTAL_FOV", "NYU_DEPTH_RANGE", "STEREO_HORIZONTAL_FOV", "STEREO_DEPTH_RANGE",
           "DRIVING_HORIZONTAL_FOV", "TEXTURELESS_CONTRAST", "texture_side", "texture_pool", "indoor_room",
           "floating_objects", "random_motion", "moved_camera", "SpeedProfile", "speed_profile",
           "DrivingRoute", "driving_textures", "smooth_speed_log", "repeated_log"]

# NYU Depth v2's Kinect: f = 518.86 px at 640 x 480 (Silberman et al., ECCV 2012, toolbox).
NYU_HORIZONTAL_FOV = 2 * math.degrees(math.atan(320 / 518.86))
NYU_DEPTH_RANGE = (0.5, 10.0)  # metres the Kinect measures


def texture_side(size: tuple[int, int]) -> int:
    """Texture resolution for images of ``size``: a power of two near half the image width."""
    return int(min(256, max(32, 2 ** round(math.log2(size[1] / 2)))))


TEXTURELESS_CONTRAST = 0.03  # a "textureless" surface keeps 3 % of its texture's contrast


def texture_pool(rng: np.random.Generator, count: int, side: int,
                 textureless: float = 0.0) -> TextureAtlas:
    """``count`` textures of ``side x side`` from ``random_texture``, with their mipmaps.

    A dataset draws its pool once (from its seed) and every scene picks its surfaces' textures
    from it: drawing fresh textures for each scene would cost more than rendering it.
    ``textureless``: the fraction of the pool (the first ``round(textureless * count)``
    textures, which are random anyway) made nearly flat, ``t' = m + 0.03 (t - m)`` with ``m``
    the texture's mean colour: painted walls, sky, a car's paint, where a matcher has nothing
    to match. The draws are the same for every ``textureless``, so only those textures change.
    """
    if not 0.0 <= textureless <= 1.0:
        raise ValueError(f"textureless must be a fraction in [0, 1], got {textureless}")
    textures = [random_texture(rng, (side, side)) for _ in range(count)]
    for index in range(round(textureless * count)):
        mean = textures[index].mean(axis=(0, 1), keepdims=True)
        textures[index] = mean + TEXTURELESS_CONTRAST * (textures[index] - mean)
    return TextureAtlas(textures)


# --- Indoor rooms (depth) -------------------------------------------------------------------

FURNITURE = {  # (width, depth, height) ranges in metres
    "table": ((0.8, 2.0), (0.6, 1.6), (0.4, 0.8)),
    "cabinet": ((0.5, 1.5), (0.4, 0.7), (0.8, 2.0)),
    "small": ((0.3, 0.6), (0.3, 0.6), (0.3, 0.6)),
}


def _room_shell(width: float, length: float, height: float, textures: list[int],
                tiles: list[float]) -> Faces:
    """Floor, ceiling and four walls of the room ``|X| <= w/2, 0 <= Y <= l, 0 <= Z <= h``,
    all facing inwards; textures and tile sizes in that order (floor, ceiling, walls)."""
    floor_tex, ceiling_tex, *wall_tex = textures
    floor_tile, ceiling_tile, *wall_tile = tiles
    half_w, half_l, half_h = width / 2, length / 2, height / 2
    x, y, z = np.eye(3)
    return Faces.concat([
        rectangle((0, half_l, 0), x, y, (half_w, half_l), floor_tex, (floor_tile,) * 2,
                  two_sided=False),
        rectangle((0, half_l, height), y, x, (half_l, half_w), ceiling_tex, (ceiling_tile,) * 2,
                  two_sided=False),
        rectangle((0, length, half_h), x, z, (half_w, half_h), wall_tex[0], (wall_tile[0],) * 2,
                  two_sided=False),
        rectangle((0, 0, half_h), -x, z, (half_w, half_h), wall_tex[1], (wall_tile[1],) * 2,
                  two_sided=False),
        rectangle((-half_w, half_l, half_h), y, z, (half_l, half_h), wall_tex[2],
                  (wall_tile[2],) * 2, two_sided=False),
        rectangle((half_w, half_l, half_h), -y, z, (half_l, half_h), wall_tex[3],
                  (wall_tile[3],) * 2, two_sided=False),
    ])


def _furniture(rng: np.random.Generator, width: float, length: float, eye: np.ndarray,
               texture: int) -> Faces | None:
    """One box standing on the floor, against a wall or free, kept clear of the camera."""
    kind = rng.choice(list(FURNITURE))
    half = np.array([rng.uniform(*bounds) for bounds in FURNITURE[kind]]) / 2
    for _ in range(10):
        if rng.random() < 0.5:  # against the back or a side wall, aligned with the walls
            yaw = rng.choice([0.0, math.pi / 2])
            half_x, half_y = (half[0], half[1]) if yaw == 0.0 else (half[1], half[0])
            wall = rng.integers(3)
            if wall == 0:
                x, y = rng.uniform(-width / 2 + half_x, width / 2 - half_x), length - half_y - 0.01
            else:
                side = 1 - 2 * (wall - 1)  # wall 1: right, wall 2: left
                x, y = side * (width / 2 - half_x - 0.01), rng.uniform(half_y, length - half_y)
            radius = math.hypot(half_x, half_y)
        else:  # free standing at any angle
            yaw, radius = rng.uniform(0, 2 * math.pi), math.hypot(half[0], half[1])
            x = rng.uniform(-width / 2 + radius, width / 2 - radius)
            y = rng.uniform(radius, length - radius)
        if math.hypot(x - eye[0], y - eye[1]) > radius + 0.8:
            return box((x, y, half[2]), rotation((0, 0, 1), yaw), half, texture,
                       (rng.uniform(0.4, 1.2),) * 2)
    return None


def indoor_room(rng: np.random.Generator, size: tuple[int, int],
                textures: TextureAtlas) -> tuple[Scene, View]:
    """A furnished room seen by a handheld Kinect-like camera (NYU Depth v2's field of view).

    The room is 3-7 m wide, 3.5-9 m long and 2.4-3.2 m high with 3-7 furniture boxes (tables,
    cabinets, small boxes) and up to three pictures or doors on the walls. The camera stands
    near one end, 1-1.7 m high, looks across the room with a slight pitch and roll.
    """
    width, length, height = rng.uniform(3, 7), rng.uniform(3.5, 9), rng.uniform(2.4, 3.2)
    num_boxes, num_pictures = rng.integers(3, 8), rng.integers(0, 4)
    picks = rng.integers(len(textures), size=6 + num_boxes + num_pictures)
    wall_tile = rng.uniform(1.0, 3.0)
    shell = _room_shell(width, length, height, list(picks[:6]),
                        [rng.uniform(0.8, 2.0), rng.uniform(1.0, 3.0)] + [wall_tile] * 4)
    eye = np.array([rng.uniform(-0.3, 0.3) * width, rng.uniform(0.4, 1.2), rng.uniform(1.0, 1.7)])
    target = (rng.uniform(-0.35, 0.35) * width, length, rng.uniform(0.3, 1.5))
    parts = [shell]
    for k in range(num_boxes):
        furniture = _furniture(rng, width, length, eye, picks[6 + k])
        if furniture is not None:
            parts.append(furniture)
    for k in range(num_pictures):  # thin rectangles 1 cm in front of the back or a side wall
        half = (rng.uniform(0.3, 0.8), rng.uniform(0.3, 1.0))
        z = rng.uniform(half[1] + 0.05, height - half[1] - 0.05)
        if rng.random() < 0.5:
            centre, axis = (rng.uniform(-1, 1) * (width / 2 - half[0]), length - 0.01, z), (1, 0, 0)
        else:
            sign = rng.choice([-1.0, 1.0])
            y = rng.uniform(half[0], length - half[0])
            centre, axis = (sign * (width / 2 - 0.01), y, z), (0, -sign, 0)
        parts.append(rectangle(centre, axis, (0, 0, 1), half, picks[6 + num_boxes + k],
                               (2 * half[0], 2 * half[1]), two_sided=False))
    camera = PinholeCamera.from_fov(size, NYU_HORIZONTAL_FOV)
    R, centre = look_at(eye, target, roll=math.radians(rng.uniform(-4, 4)))
    return Scene(Faces.concat(parts), textures), View(camera, R, centre, size)


# --- Floating objects (stereo and scene flow) ----------------------------------------------

STEREO_HORIZONTAL_FOV = 70.0  # degrees; KITTI's colour cameras see about 81
STEREO_DEPTH_RANGE = (1.5, 15.0)  # metres, where the floating objects are placed


def _hall(rng: np.random.Generator, textures: TextureAtlas) -> Faces:
    """A large room around the camera (it faces +Y): the background of the floating objects."""
    half_x, far = rng.uniform(12, 25), rng.uniform(20, 45)
    floor, ceiling = -rng.uniform(1.5, 3.0), rng.uniform(6, 15)
    hall = box((0.0, (far - 5) / 2, (floor + ceiling) / 2), np.eye(3),
               (half_x, (far + 5) / 2, (ceiling - floor) / 2), 0, (1.0, 1.0), inward=True)
    # each wall its own texture and tile size
    return replace(hall, texture=torch.from_numpy(rng.integers(len(textures), size=6)),
                   tile=torch.from_numpy(rng.uniform(3, 8, (6, 1)).repeat(2, axis=1)))


def floating_objects(rng: np.random.Generator, size: tuple[int, int],
                     textures: TextureAtlas) -> tuple[Scene, View, torch.Tensor]:
    """Boxes and flat panels at random poses in front of the camera, the FlyingThings3D recipe
    (Mayer et al., "A Large Dataset to Train Convolutional Networks for Disparity, Optical Flow,
    and Scene Flow Estimation", CVPR 2016, Sec. 3) in a large textured hall.

    6-12 objects, 0.4-2.4 m in size, are placed with inverse depth uniform over
    ``1 / STEREO_DEPTH_RANGE`` (so that disparities are spread evenly) anywhere in the view, but
    never nearer than the range's start.
    Object ``k = 1 .. n`` carries the object index ``k``; the hall is object 0.

    Returns:
        ``(scene, view, centres)``: ``centres (n + 1, 3)`` are the objects' centres in metres
        (row 0, the hall, is the origin).
    """
    camera = PinholeCamera.from_fov(size, STEREO_HORIZONTAL_FOV)
    R, centre = look_at((0.0, 0.0, 0.0), (0.0, 10.0, 0.0), roll=math.radians(rng.uniform(-3, 3)))
    R = R @ rotation((1, 0, 0), math.radians(rng.uniform(-5, 5)))  # pitch
    view = View(camera, R, centre, size)
    height, width = size
    near, far = STEREO_DEPTH_RANGE
    parts = [_hall(rng, textures)]
    num_objects = int(rng.integers(6, 13))
    centres = torch.zeros(num_objects + 1, 3, dtype=DTYPE)
    for k in range(1, num_objects + 1):
        is_box = rng.random() < 0.7
        half = rng.uniform(0.2, 1.2, 3) if is_box else rng.uniform(0.3, 1.2, 2)
        # no part of an object comes nearer than `near`
        depth = max(1.0 / rng.uniform(1.0 / far, 1.0 / near), near + np.linalg.norm(half))
        x, y = rng.uniform(-0.1, 1.1) * width, rng.uniform(-0.1, 1.1) * height
        ray = torch.tensor([(x - camera.cx) / camera.fx, (y - camera.cy) / camera.fy, 1.0],
                           dtype=DTYPE)
        position = (R @ ray) * depth + centre
        centres[k] = position
        texture, tile = int(rng.integers(len(textures))), (rng.uniform(0.5, 2.0),) * 2
        orientation = random_rotation(rng, math.pi)
        if is_box:
            parts.append(box(position, orientation, half, texture, tile, obj=k))
        else:
            parts.append(rectangle(position, orientation[:, 0], orientation[:, 1], half, texture,
                                   tile, obj=k))
    return Scene(Faces.concat(parts), textures), view, centres


def random_motion(rng: np.random.Generator, centres: torch.Tensor, max_translation: float,
                  max_angle: float) -> Motion:
    """Object 0 (the static world) stays; object ``k >= 1`` turns about its centre ``c_k`` by up
    to ``max_angle`` radians (random axis) and shifts by up to ``max_translation`` metres along
    each axis: ``p -> R_k (p - c_k) + c_k + d_k``."""
    count = len(centres)
    rotations = torch.stack([torch.eye(3, dtype=DTYPE)]
                            + [random_rotation(rng, max_angle) for _ in range(count - 1)])
    shifts = torch.from_numpy(rng.uniform(-max_translation, max_translation, (count, 3)))
    shifts[0] = 0
    return Motion(rotations, centres + shifts - (rotations @ centres[:, :, None])[:, :, 0])


def moved_camera(rng: np.random.Generator, view: View, scale: float = 1.0) -> View:
    """The camera one frame later: forward up to 0.4 m, sideways and up or down up to 0.1 m
    (in its own axes), turned by up to 1.5 degrees about a random axis; all times ``scale``."""
    offset = (rng.uniform(-0.1, 0.1) * scale, rng.uniform(-0.1, 0.1) * scale,
              rng.uniform(0, 0.4) * scale)
    moved = view.shifted(offset)
    turn = random_rotation(rng, math.radians(1.5) * scale)
    return View(view.camera, moved.rotation @ turn, moved.centre, view.size)


# --- Driving (speed from a dashcam) --------------------------------------------------------

DRIVING_HORIZONTAL_FOV = 70.0  # degrees
CAMERA_HEIGHT = 1.5  # metres above the road (KITTI: 1.65)
LANE_WIDTH = 3.5  # metres; four lanes: two oncoming (x < 0) and two in our direction
EGO_LANE = 1.5 * LANE_WIDTH  # we drive in the right-most lane
ROAD_HALF_WIDTH = 2 * LANE_WIDTH
VIEW_DISTANCE = 150.0  # metres; farther objects are not cast (the sky shows there)
SEGMENT_KINDS = {  # target speed (m/s) and duration (s) ranges of the speed profile's segments
    "highway": ((22.0, 33.0), (15.0, 30.0)),
    "city": ((8.0, 14.0), (10.0, 20.0)),
    "stop": ((0.0, 0.0), (3.0, 6.0)),
}
MAX_ACCELERATION = 2.5  # m/s^2, comfortable (the peak of the cosine ramps)


@dataclass(frozen=True)
class SpeedProfile:
    """Forward motion of the camera, sampled at the frames.

    Attributes:
        positions: ``(N,)`` metres travelled at frame ``k`` (time ``k / fps``).
        speeds: ``(N - 1,)`` m/s between frames ``k`` and ``k + 1``:
            ``(positions[k + 1] - positions[k]) * fps``.
        segments: ``(kind, start_s, end_s)`` of each segment, ``kind`` in ``SEGMENT_KINDS``.
    """

    positions: np.ndarray
    speeds: np.ndarray
    segments: list[tuple[str, float, float]]


def _next_kind(rng: np.random.Generator, kind: str) -> str:
    if kind != "city":
        return "city"  # stops and highways are entered and left through the city
    return str(rng.choice(["stop", "highway", "city"], p=[0.35, 0.45, 0.2]))


def speed_profile(rng: np.random.Generator, num_frames: int, fps: float) -> SpeedProfile:
    """Segments of city driving, stops and highway, joined by smooth speed changes.

    Each segment has a target speed (``SEGMENT_KINDS``); the speed moves to it along a cosine
    ramp ``v_0 + (v_1 - v_0)(1 - \\cos(\\pi \\tau / T)) / 2`` whose duration ``T`` keeps the peak
    acceleration ``\\pi |v_1 - v_0| / (2T)`` at most ``MAX_ACCELERATION``; within a segment the
    speed wanders by up to 5 % (a slow sine that vanishes at the segment's ends). Positions
    integrate the speed (10 trapezoid steps per frame).
    """
    duration = num_frames / fps
    steps = 10
    times = np.arange((num_frames - 1) * steps + 1) / (fps * steps)
    base, wander = np.zeros_like(times), np.zeros_like(times)
    segments, kind, start, speed = [], "city", 0.0, 0.0
    while start < duration:
        (low, high), (short, long) = SEGMENT_KINDS[kind]
        target = rng.uniform(low, high)
        ramp = max(2.0, math.pi * abs(target - speed) / (2 * MAX_ACCELERATION))
        end = start + ramp + rng.uniform(short, long)
        inside = (times >= start) & (times < end)
        tau = np.clip((times[inside] - start) / ramp, 0, 1)
        base[inside] = speed + (target - speed) * (1 - np.cos(np.pi * tau)) / 2
        period, phase = rng.uniform(15, 30), rng.uniform(0, 2 * np.pi)
        envelope = np.sin(np.pi * (times[inside] - start) / (end - start))  # 0 at both ends
        wander[inside] = 0.05 * np.sin(2 * np.pi * times[inside] / period + phase) * envelope
        segments.append((kind, start, min(end, duration)))
        kind, start, speed = _next_kind(rng, kind), end, target
    velocity = base * (1 + wander)
    increments = (velocity[1:] + velocity[:-1]) / 2 / (fps * steps)  # trapezoid rule
    travelled = np.concatenate([[0.0], np.cumsum(increments)])
    positions = travelled[::steps]
    return SpeedProfile(positions, np.diff(positions) * fps, segments)


STOP_BELOW, HIGHWAY_FROM = 0.5, 18.0  # m/s: the scenery kind of a given speed


def scenery_kind(speed: float) -> str:
    """``"stop"`` below 0.5 m/s, ``"highway"`` from 18 m/s, ``"city"`` in between."""
    return "stop" if speed < STOP_BELOW else "highway" if speed >= HIGHWAY_FROM else "city"


def profile_from_speeds(frame_speeds: np.ndarray, fps: float) -> SpeedProfile:
    """The drive of a given speed log: ``frame_speeds (N,)`` m/s, one per frame.

    Positions integrate the log by the trapezoid rule,
    ``x_{k+1} = x_k + (s_k + s_{k+1}) / (2 fps)``, so the speed between frames ``k`` and
    ``k + 1`` is ``(s_k + s_{k+1}) / 2`` (``CommaSpeed``'s convention). Segments are the runs
    of frames of one :func:`scenery_kind`.
    """
    speeds = np.asarray(frame_speeds, dtype=np.float64)
    positions = np.concatenate([[0.0], np.cumsum((speeds[1:] + speeds[:-1]) / 2 / fps)])
    kinds = [scenery_kind(speed) for speed in speeds]
    segments, start = [], 0
    for k in range(1, len(kinds) + 1):
        if k == len(kinds) or kinds[k] != kinds[start]:
            segments.append((kinds[start], start / fps, min(k, len(kinds) - 1) / fps))
            start = k
    return SpeedProfile(positions, np.diff(positions) * fps, segments)


def smooth_speed_log(knots, num_frames: int, fps: float) -> np.ndarray:
    """A speed log ``(num_frames,)`` m/s through the knots ``[(time_s, speed), ...]``, joined by
    cosine ramps ``v_0 + (v_1 - v_0)(1 - cos(pi tau)) / 2`` (zero acceleration at each knot);
    constant before the first knot and after the last."""
    times, speeds = np.asarray(knots, dtype=np.float64).T
    if len(times) < 1 or np.any(np.diff(times) <= 0):
        raise ValueError(f"smooth_speed_log expects knots with increasing times, got {knots}")
    t = np.arange(num_frames) / fps
    segment = np.clip(np.searchsorted(times, t, side="right") - 1, 0, max(len(times) - 2, 0))
    if len(times) == 1:
        return np.full(num_frames, speeds[0])
    start, stop = times[segment], times[segment + 1]
    tau = np.clip((t - start) / (stop - start), 0, 1)
    low, high = speeds[segment], speeds[segment + 1]
    return low + (high - low) * (1 - np.cos(np.pi * tau)) / 2


def repeated_log(knots, times: int, pause: float = 5.0) -> tuple:
    """The speed log ``knots`` driven ``times`` times, ``pause`` s of ramp between the runs:
    knot ``(t, v)`` of run ``k`` is at ``t + k (t_last + pause)``."""
    period = knots[-1][0] + pause
    return tuple((time + k * period, speed) for k in range(times) for time, speed in knots)


WEAVE_AMPLITUDE = 0.8  # metres either side of the lane centre (curves=True)
MAX_YAW_RATE = math.radians(10.0)  # rad/s at the drive's top speed
MAX_HEADING = 0.07  # radians (4 degrees): the path is at most 1 / cos(0.07) = 0.25 % longer


@dataclass(frozen=True)
class Weave:
    """A gentle S-shaped path inside our lane: ``X(Y) = EGO_LANE + a sin(k Y + phase)``.

    The heading (yaw, counter-clockwise from ``+Y`` seen from above, radians) is
    ``psi = -atan(dX/dY) = -atan(a k cos(k Y + phase))`` and the yaw rate at speed ``v`` is
    ``d psi / dt = v a k^2 sin(k Y + phase) / (1 + (a k cos(k Y + phase))^2)``, at most
    ``v a k^2``; ``k`` is chosen so that this is ``MAX_YAW_RATE`` at the top speed, unless
    the heading's amplitude ``a k`` would exceed ``MAX_HEADING`` (slow drives turn less).
    """

    amplitude: float  # metres
    wavenumber: float  # rad / m
    phase: float

    @classmethod
    def for_speeds(cls, rng: np.random.Generator, top_speed: float) -> "Weave":
        wavenumber = min(math.sqrt(MAX_YAW_RATE / (WEAVE_AMPLITUDE * max(top_speed, 1.0))),
                         MAX_HEADING / WEAVE_AMPLITUDE)
        return cls(WEAVE_AMPLITUDE, wavenumber, float(rng.uniform(0, 2 * np.pi)))

    def lateral(self, y: np.ndarray) -> np.ndarray:
        """``X(Y)``, metres."""
        return EGO_LANE + self.amplitude * np.sin(self.wavenumber * y + self.phase)

    def heading(self, y: np.ndarray) -> np.ndarray:
        """``psi(Y)``, radians (positive: turned left)."""
        slope = self.amplitude * self.wavenumber * np.cos(self.wavenumber * y + self.phase)
        return -np.arctan(slope)


def road_texture(rng: np.random.Generator, side: int) -> np.ndarray:
    """Asphalt (grey value noise, mirrored so that it repeats seamlessly) with white lane
    markings; one tile is the road's full width (``u``, across) by 12 m (``v``, along): solid
    edge and centre lines, dashed lane lines."""
    noise = value_noise(rng, (side // 2, side)).mean(axis=2, keepdims=True)
    asphalt = 0.25 + 0.2 * np.concatenate([noise, noise[::-1]])  # mirrored: tiles along the road
    texture = np.repeat(asphalt, 3, axis=2)
    across = (np.arange(side) + 0.5) / side * 2 * ROAD_HALF_WIDTH - ROAD_HALF_WIDTH  # metres
    along = (np.arange(side) + 0.5) / side * 12.0
    width = max(0.15, 2 * ROAD_HALF_WIDTH / side)
    solid = (np.abs(np.abs(across) - (ROAD_HALF_WIDTH - 0.3)) < width) | (np.abs(across) < width)
    dashed = np.abs(np.abs(across) - LANE_WIDTH) < width
    # rows run along the road, columns across it
    marks = solid[None, :] | (dashed[None, :] & (along[:, None] < 4.0))
    texture[marks] = 0.9
    return texture.astype(np.float32)


def sky_texture(rng: np.random.Generator, side: int) -> np.ndarray:
    """Blue, paler towards the horizon (last rows), with soft white clouds; mirrored so that it
    wraps around the horizon without a seam."""
    rows = np.linspace(0, 1, side)[:, None, None]  # 0 at the zenith, 1 at the horizon
    blue = (1 - rows) * np.array([0.35, 0.55, 0.9]) + rows * np.array([0.8, 0.88, 0.95])
    noise = value_noise(rng, (side, side // 2), octaves=4)[..., :1]
    clouds = np.clip(2.0 * np.concatenate([noise, noise[:, ::-1]], axis=1) - 1.0, 0, 1)  # tiles
    return (blue * (1 - clouds) + clouds * 0.97).astype(np.float32)


def _y_range(faces: Faces) -> torch.Tensor:
    """``(F, 2)`` smallest and largest world ``Y`` of each face (for culling along the road)."""
    reach = (faces.axis_u[:, 1].abs() * faces.half_size[:, 0]
             + faces.axis_v[:, 1].abs() * faces.half_size[:, 1])
    return torch.stack([faces.centre[:, 1] - reach, faces.centre[:, 1] + reach], dim=1)


def _upright_box(x: float, y: float, half, texture: int, tile, z0: float = 0.0) -> Faces:
    """An axis-aligned box standing at height ``z0`` with its footprint centred at ``(x, y)``."""
    return box((x, y, z0 + half[2]), np.eye(3), half, texture, tile)


def _city_side(rng, side: float, start: float, end: float, pick) -> list[Faces]:
    """Buildings 9-13 m from the road's centre line, street lamps and parked cars."""
    parts, y = [], start
    while y < end:
        length, depth, height = rng.uniform(8, 20), rng.uniform(6, 14), rng.uniform(6, 20)
        x = side * (rng.uniform(9, 13) + depth / 2)
        parts.append(_upright_box(x, y + length / 2, (depth / 2, length / 2, height / 2), pick(),
                                  (rng.uniform(3, 6),) * 2))
        if rng.random() < 0.5:
            parts.append(_upright_box(side * (ROAD_HALF_WIDTH + 0.8), y + rng.uniform(0, length),
                                      (0.1, 0.1, 3.5), pick(), (1.0, 1.0)))
        if rng.random() < 0.3:
            parts.append(_upright_box(side * (ROAD_HALF_WIDTH + 2.2), y + rng.uniform(0, length),
                                      (0.9, 2.2, 0.7), pick(), (2.0, 2.0), z0=0.2))
        y += length + rng.uniform(0, 5)
    return parts


def _highway_side(rng, side: float, start: float, end: float, pick) -> list[Faces]:
    """Trees 9-30 m from the centre line, lamp posts every 40 m and a guard rail."""
    parts = [_upright_box(side * (ROAD_HALF_WIDTH + 0.8), (start + end) / 2,
                          (0.05, (end - start) / 2, 0.15), pick(), (1.0, 4.0), z0=0.55)]
    y = start
    while y < end:
        x, trunk = side * rng.uniform(9, 30), rng.uniform(1.0, 1.6)
        crown = rng.uniform(1.0, 2.2, 3)
        parts.append(_upright_box(x, y, (0.15, 0.15, trunk), pick(), (1.0, 1.0)))
        parts.append(_upright_box(x, y, crown, pick(), (2.0, 2.0), z0=2 * trunk))
        y += rng.uniform(6, 25)
    for y in np.arange(start, end, 40.0):
        parts.append(_upright_box(side * (ROAD_HALF_WIDTH + 1.5), y, (0.1, 0.1, 4.0), pick(),
                                  (1.0, 1.0)))
    return parts


CAR_HALF_SIZE = (0.9, 2.2, 0.55)  # body; the cabin on top is (0.8, 1.1, 0.35)


def _car(texture: int) -> Faces:
    """A car of two boxes (body and cabin), footprint centred at the origin, on the ground."""
    body = _upright_box(0.0, 0.0, CAR_HALF_SIZE, texture, (2.0, 2.0), z0=0.25)
    cabin = _upright_box(0.0, -0.3, (0.8, 1.1, 0.35), texture, (2.0, 2.0), z0=1.35)
    return Faces.concat([body, cabin])


@dataclass(frozen=True)
class Traffic:
    """Cars on the other lanes at constant speeds: car ``c`` is at ``Y = y0_c + v_c t``."""

    x: np.ndarray  # (C,) lane centres, metres
    y0: np.ndarray  # (C,) metres at t = 0
    speed: np.ndarray  # (C,) m/s along +Y (negative: oncoming)
    texture: np.ndarray  # (C,) atlas indices


def _traffic(rng: np.random.Generator, duration: float, route_end: float, pick) -> Traffic:
    """Two oncoming lanes and one lane in our direction, each at its own speed; cars 15-150 m
    apart."""
    lanes = [(-1.5 * LANE_WIDTH, -rng.uniform(12, 25)), (-0.5 * LANE_WIDTH, -rng.uniform(12, 25)),
             (0.5 * LANE_WIDTH, rng.uniform(8, 30))]
    x, y0, speed = [], [], []
    for lane_x, lane_speed in lanes:
        reach = abs(lane_speed) * duration + VIEW_DISTANCE
        y = -reach
        while y < route_end + reach:
            x.append(lane_x)
            y0.append(y)
            speed.append(lane_speed)
            y += rng.uniform(15, 150)
    textures = np.array([pick() for _ in x], dtype=np.int64)
    return Traffic(np.array(x), np.array(y0), np.array(speed), textures)


SCENERY_MODES = ("independent", "coupled")
SCENERY_STRETCH = (10.0, 30.0)  # metres: the length range of one stretch of independent scenery


def alternating_stretches(rng: np.random.Generator, end: float) -> list[tuple[str, float, float]]:
    """Stretches ``(kind, start_y, end_y)`` of one side of the road, from 30 m behind the start
    to ``end``: city and highway in turn (the first a coin flip), each ``SCENERY_STRETCH``
    metres long, drawn without looking at the speed.

    Short alternating stretches make the scenery a poor clue to the speed: every stretch of
    100 m or more is about half city and half highway, at 10 m/s as at 30 m/s. The lengths are
    drawn one after the other from ``rng``, so two drives of one seed share their first
    stretches whatever their length."""
    kinds = ("city", "highway")
    first = int(rng.integers(2))
    stretches, start = [], -30.0
    while start < end:
        stop = min(end, start + rng.uniform(*SCENERY_STRETCH))
        stretches.append((kinds[(first + len(stretches)) % 2], start, stop))
        start = stop
    return stretches


class DrivingRoute:
    """A straight four-lane road driven along ``+Y`` with a speed profile, and its scenery.

    The camera rides ``CAMERA_HEIGHT`` metres above our lane's centre, looking straight down
    the road (the horizon is the middle row); it only translates along its optical axis, so
    the static world's flow is the radial field of a forward motion. With ``curves=True`` it
    follows a gentle S-shaped path inside the lane (:class:`Weave`) and turns with it, which
    rotates the camera as a bend would (yaw rates up to ``MAX_YAW_RATE``). The scenery is city
    (buildings, lamps and parked cars) or highway (trees, lamp posts and guard rails) along
    stretches of the road. With ``scenery="independent"`` (the default) each side of the road
    has its own :func:`alternating_stretches`, so that the scenery says nothing about the
    speed. With ``scenery="coupled"`` it follows the profile (city along city segments and
    stops, highway along highway segments), so that trees mean "fast": a shortcut that a speed
    regressor can read from a single frame (notebook 06 measures it). Cars on the three other
    lanes move at their lane's speed.
    The optional hood is a dark box fixed to the camera at the bottom of the view (it moves
    with the camera, so its flow is exactly zero).

    Args:
        rng: draws everything.
        num_frames, fps: length and frame rate of the sequence.
        size: ``(H, W)`` of the frames.
        textures: atlas whose last four textures are road, sky, grass and hood (in that order);
            the others are picked for the scenery and cars.
        occluder: add the hood. traffic: add the other cars.
        frame_speeds: optional ``(num_frames,)`` m/s to drive instead of a random profile
            (:func:`profile_from_speeds`). curves: weave and turn (:class:`Weave`).
        scenery: ``"independent"`` or ``"coupled"`` (above).

    Attributes: ``stretches``, ``{side: [(kind, start_y, end_y), ...]}`` for the left
    (``side = -1``) and right (``+1``) side of the road.
    """

    def __init__(self, rng: np.random.Generator, num_frames: int, fps: float,
                 size: tuple[int, int], textures: TextureAtlas, occluder: bool = False,
                 traffic: bool = True, frame_speeds: np.ndarray | None = None,
                 curves: bool = False, scenery: str = "independent"):
        if scenery not in SCENERY_MODES:
            raise ValueError(f"DrivingRoute expects scenery in {SCENERY_MODES}, got {scenery!r}")
        self.profile = (speed_profile(rng, num_frames, fps) if frame_speeds is None
                        else profile_from_speeds(frame_speeds, fps))
        self.fps, self.size, self.textures = fps, size, textures
        self.camera = PinholeCamera.from_fov(size, DRIVING_HORIZONTAL_FOV)
        self.rotation, _ = look_at((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
        num_random = len(textures) - 4
        road, self.sky, grass, hood = range(num_random, num_random + 4)

        def pick() -> int:
            return int(rng.integers(num_random))

        end = float(self.profile.positions[-1]) + VIEW_DISTANCE + 20
        length, middle = end + 40, (end - 40) / 2
        parts = [rectangle((0, middle, 0), (1, 0, 0), (0, 1, 0), (ROAD_HALF_WIDTH, length / 2),
                           road, (2 * ROAD_HALF_WIDTH, 12.0), offset=(ROAD_HALF_WIDTH, 0.0),
                           two_sided=False)]
        for side in (-1.0, 1.0):
            parts.append(rectangle((side * (ROAD_HALF_WIDTH + 40), middle, 0), (1, 0, 0), (0, 1, 0),
                                   (40, length / 2), grass, (3.0, 3.0), two_sided=False))
        layout_seed = int(rng.integers(2**32))  # one stream per side: see alternating_stretches
        self.stretches = {side: (self._coupled_stretches(end) if scenery == "coupled" else
                                 alternating_stretches(np.random.default_rng([layout_seed, i]), end))
                          for i, side in enumerate((-1, 1))}
        for side, stretches in self.stretches.items():
            for kind, start_y, end_y in stretches:
                lining = _highway_side if kind == "highway" else _city_side
                parts += lining(rng, float(side), start_y, end_y, pick)
        self.static = Faces.concat(parts)
        self._static_y = _y_range(self.static)
        duration = num_frames / fps
        self.traffic = _traffic(rng, duration, end, pick) if traffic else None
        self.hood = (box((0.0, 1.0, 1.4), np.eye(3), (1.4, 0.2, 1.1), hood, (1.0, 1.0))
                     if occluder else None)  # camera coordinates: 0.8 m below, 0.3-2.5 m ahead
        # drawn last, so that curves=True keeps the scenery and traffic of the straight drive
        top_speed = float(self.profile.speeds.max(initial=0.0))
        self.weave = Weave.for_speeds(rng, top_speed) if curves else None

    def _coupled_stretches(self, end: float) -> list[tuple[str, float, float]]:
        """Road stretches ``(kind, start_y, end_y)`` where the segments are driven (a stop is
        city)."""
        times = np.arange(len(self.profile.positions)) / self.fps
        stretches = []
        for kind, start, stop in self.profile.segments:
            start_y, stop_y = np.interp([start, stop], times, self.profile.positions)
            scenery = "highway" if kind == "highway" else "city"
            stretches.append((scenery, float(start_y), float(stop_y)))
        first, last = stretches[0], stretches[-1]
        stretches[0] = (first[0], -30.0, first[2])
        stretches[-1] = (last[0], last[1], end)
        return stretches

    def heading(self, frame: int) -> float:
        """Yaw of the camera at ``frame``: radians counter-clockwise from ``+Y``, 0 if straight."""
        if self.weave is None:
            return 0.0
        return float(self.weave.heading(self.profile.positions[frame]))

    def view(self, frame: int) -> View:
        y = self.profile.positions[frame]
        x = EGO_LANE if self.weave is None else float(self.weave.lateral(y))
        centre = torch.tensor([x, y, CAMERA_HEIGHT], dtype=DTYPE)
        turn = rotation([0.0, 0.0, 1.0], self.heading(frame))
        return View(self.camera, turn @ self.rotation, centre, self.size)

    def frame_pair(self, frame: int) -> tuple[Scene, View, Scene, View, Motion]:
        """Scenes and views at frames ``k`` and ``k + 1`` and the objects' motion between them.

        Only what lies between 5 m behind the camera and ``VIEW_DISTANCE`` ahead is kept.
        Object 0 is the static world, then one object per car in range, then the hood.
        """
        view1, view2 = self.view(frame), self.view(frame + 1)
        low, high = float(view1.centre[1]) - 5, float(view2.centre[1]) + VIEW_DISTANCE
        keep = (self._static_y[:, 1] > low) & (self._static_y[:, 0] < high)
        parts = [self.static.select(keep)]
        rotations, translations = [torch.eye(3, dtype=DTYPE)], [torch.zeros(3, dtype=DTYPE)]
        if self.traffic is not None:
            cars = self.traffic
            y = cars.y0 + cars.speed * frame / self.fps
            for c in np.flatnonzero((y > low - 5) & (y < high + 5)):
                car = _car(int(cars.texture[c]))
                parts.append(replace(car, centre=car.centre + torch.tensor([cars.x[c], y[c], 0.0]),
                                     obj=torch.full_like(car.obj, len(rotations))))
                rotations.append(torch.eye(3, dtype=DTYPE))
                translations.append(torch.tensor([0.0, cars.speed[c] / self.fps, 0.0], dtype=DTYPE))
        if self.hood is not None:
            hood = self.hood.moved(Motion(view1.rotation[None], view1.centre[None]))
            parts.append(replace(hood, obj=torch.full_like(hood.obj, len(rotations))))
            turn = view2.rotation @ view1.rotation.T  # camera-fixed: p2 = turn (p1 - c1) + c2
            rotations.append(turn)
            translations.append(view2.centre - turn @ view1.centre)
        motion = Motion(torch.stack(rotations), torch.stack(translations))
        scene1 = Scene(Faces.concat(parts), self.textures, self.sky)
        return scene1, view1, scene1.moved(motion), view2, motion


def driving_textures(rng: np.random.Generator, count: int, side: int) -> TextureAtlas:
    """``count`` random textures, then road, sky, grass and hood (``DrivingRoute``'s order)."""
    grass = cv2.resize(photo("grass"), (side, side), interpolation=cv2.INTER_AREA)
    hood = np.clip(0.12 + 0.05 * value_noise(rng, (side, side)), 0, 1)
    return TextureAtlas([random_texture(rng, (side, side)) for _ in range(count)]
                        + [road_texture(rng, side), sky_texture(rng, side), grass, hood])
