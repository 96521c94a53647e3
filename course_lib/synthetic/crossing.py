"""A crossing for the capstone (notebook 10): cars drive across a robot's way while a stereo
camera on the robot looks ahead.

World frame as in the driving world (:class:`~course_lib.synthetic.scenes.DrivingRoute`):
``X`` right, ``Y`` forward, ``Z`` up, the ground at ``Z = 0``. The robot starts at ``(0, 0)``
and must reach ``(0, GOAL_Y)``. Across its way run :data:`LANES` crossing roads (one every
6 m), and on each a car of the driving world drives along ``X`` at a constant velocity,

.. math:: x_k(t) = x_{k,0} + v_k t, \\qquad y_k(t) = y_k,

timed so that it passes ``X = 0`` about when a robot driving straight at
:data:`ROBOT_SPEED` would arrive there (``t = y_k / v_{robot}`` plus up to
:data:`TIMING_JITTER` seconds either way). Between the lanes stand crates that never move. A
row of buildings closes the view 50 m ahead. Every choice is drawn from
``default_rng([seed, CROSSING_KEY])``, so an episode is a pure function of its seed.

The stereo camera rides ``CAMERA_HEIGHT`` metres above the robot, always looking along ``+Y``
(the robot moves in any direction without turning), with the baseline (:data:`BASELINE`) and
the field of view of notebook 05's stereo scenes, so that its networks see the disparities they
were trained on: 1.5 m away a point has a disparity of 27 px, 15 m away 2.7 px. (KITTI's rig,
0.54 m apart, would put a car 2.5 m ahead at 30 px, at the edge of the networks' 32 px range.)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from course_lib.synthetic.scenes import (CAMERA_HEIGHT, CAR_HALF_SIZE, STEREO_HORIZONTAL_FOV,
                                         _car, driving_textures, texture_side)
from course_lib.synthetic.world import (DTYPE, Faces, Motion, Render, Scene, TextureAtlas, View,
                                        box, look_at, rectangle, render, rotation)
from course_lib.geometry import PinholeCamera

__all__ = ["Crossing", "CrossingCars", "crossing_textures", "CROSSING_KEY", "LANES", "GOAL_Y",
           "ROBOT_SPEED", "BASELINE", "CAR_FOOTPRINT", "TIMING_JITTER"]

CROSSING_KEY = 2**41  # the generator of episode ``seed`` is default_rng([seed, CROSSING_KEY])
LANES = (8.0, 14.0, 20.0, 26.0)  # metres ahead: the crossing roads' centre lines
GOAL_Y = 32.0  # metres: the robot's goal is (0, GOAL_Y)
ROBOT_SPEED = 4.0  # m/s, the speed the cars are timed against
TIMING_JITTER = 1.2  # seconds: a car passes X = 0 within this of the robot's straight arrival
CAR_SPEEDS = (3.0, 7.0)  # m/s along X
BASELINE = 0.3  # metres between the cameras: notebook 05's StereoScenes rig
CAR_FOOTPRINT = (CAR_HALF_SIZE[1], CAR_HALF_SIZE[0])  # half sizes along X and Y: it drives along X
LANE_HALF_WIDTH = 2.0  # metres: the crossing roads' half width


@dataclass(frozen=True)
class CrossingCars:
    """The moving cars of one episode: car ``k`` is at ``(x0_k + vx_k t, y_k)`` at time ``t``."""

    x0: np.ndarray  # (C,) metres at t = 0
    y: np.ndarray  # (C,) metres, its lane
    vx: np.ndarray  # (C,) m/s along X
    texture: np.ndarray  # (C,) atlas indices

    def centres(self, t: float) -> np.ndarray:
        """``(C, 2)`` ground positions ``(X, Y)`` at time ``t`` seconds."""
        return np.stack([self.x0 + self.vx * t, self.y], axis=1)

    @property
    def velocities(self) -> np.ndarray:
        """``(C, 2)`` m/s, constant."""
        return np.stack([self.vx, np.zeros_like(self.vx)], axis=1)

    def footprints(self, t: float) -> np.ndarray:
        """``(C, 4)`` ground rectangles ``(x0, y0, x1, y1)`` of the cars' bodies at ``t``."""
        half = np.array(CAR_FOOTPRINT)
        centres = self.centres(t)
        return np.concatenate([centres - half, centres + half], axis=1)


def crossing_textures(seed: int, size: tuple[int, int], count: int = 32) -> TextureAtlas:
    """The texture pool of the crossings of ``seed``: ``count`` random textures for the roads,
    cars, crates and buildings, then the driving world's road, sky, grass and hood."""
    rng = np.random.default_rng([seed, CROSSING_KEY + 1])
    return driving_textures(rng, count, texture_side(size))


class Crossing:
    """One episode's world (the module docstring): static scenery, crossing cars, a camera.

    Args:
        seed: the episode's layout and cars. size: ``(H, W)`` of the rendered views.
        atlas: the texture pool (:func:`crossing_textures`); by default the pool of ``seed``.
            Many crossings can share one pool: drawing textures costs more than a layout.
        horizontal_fov: the cameras' field of view, degrees (notebook 05's by default).

    Attributes: ``cars`` (:class:`CrossingCars`), ``crates`` ``(K, 4)`` ground rectangles of the
    static obstacles, ``camera`` (``PinholeCamera``), ``goal`` ``(2,)`` metres.
    """

    def __init__(self, seed: int, size: tuple[int, int] = (128, 192),
                 atlas: TextureAtlas | None = None,
                 horizontal_fov: float = STEREO_HORIZONTAL_FOV):
        self.seed, self.size = seed, tuple(size)
        self.atlas = crossing_textures(seed, self.size) if atlas is None else atlas
        num_textures = len(self.atlas) - 4
        _, self.sky, grass, _ = range(num_textures, num_textures + 4)  # road, sky, grass, hood
        self.camera = PinholeCamera.from_fov(self.size, horizontal_fov)
        self.goal = np.array([0.0, GOAL_Y])
        rng = np.random.default_rng([seed, CROSSING_KEY])

        def pick() -> int:
            return int(rng.integers(num_textures))

        x_axis, y_axis, z_axis = np.eye(3)
        parts = [rectangle((0, 30, 0), x_axis, y_axis, (60, 60), grass, (3.0, 3.0),
                           two_sided=False)]
        for lane in LANES:  # paved, with a texture that stereo can match (no lane markings)
            parts.append(rectangle((0, lane, 0.01), x_axis, y_axis, (60, LANE_HALF_WIDTH), pick(),
                                   (2.0, 2.0), two_sided=False))
        crates = []
        for low, high in zip(LANES[:-1], LANES[1:]):  # one crate between two lanes
            half = rng.uniform(0.4, 1.0, 3)
            centre = (rng.uniform(-4.0, 4.0), (low + high) / 2 + rng.uniform(-0.5, 0.5))
            parts.append(box((*centre, half[2]), np.eye(3), half, pick(), (1.0, 1.0)))
            crates.append([centre[0] - half[0], centre[1] - half[1],
                           centre[0] + half[0], centre[1] + half[1]])
        self.crates = np.array(crates)
        x = -40.0
        while x < 40.0:  # buildings 50-60 m ahead
            width, height = rng.uniform(6, 14), rng.uniform(6, 18)
            parts.append(box((x + width / 2, 55.0, height / 2), np.eye(3),
                             (width / 2, 5.0, height / 2), pick(), (4.0, 4.0)))
            x += width + rng.uniform(0, 3)
        self.static = Faces.concat(parts)
        speed = rng.uniform(*CAR_SPEEDS, len(LANES)) * rng.choice([-1.0, 1.0], len(LANES))
        crossing_time = np.array(LANES) / ROBOT_SPEED + rng.uniform(-TIMING_JITTER, TIMING_JITTER,
                                                                    len(LANES))
        self.cars = CrossingCars(x0=-speed * crossing_time, y=np.array(LANES), vx=speed,
                                 texture=np.array([pick() for _ in LANES]))
        self._car_shape = rotation(z_axis, np.pi / 2)  # the driving world's car, turned to X

    def scene(self, t: float) -> Scene:
        """The world at time ``t``: object 0 is the static scenery, object ``k + 1`` car ``k``."""
        parts = [self.static]
        for k, (x, y) in enumerate(self.cars.centres(t)):
            car = _car(int(self.cars.texture[k])).moved(
                Motion(self._car_shape[None], torch.tensor([[x, y, 0.0]], dtype=DTYPE)))
            parts.append(replace(car, obj=torch.full_like(car.obj, k + 1)))
        return Scene(Faces.concat(parts), self.atlas, self.sky)

    def view(self, position) -> View:
        """The left camera above the robot at ground ``position (X, Y)``, looking along ``+Y``."""
        eye = (float(position[0]), float(position[1]), CAMERA_HEIGHT)
        rotation_matrix, centre = look_at(eye, (eye[0], eye[1] + 1.0, eye[2]))
        return View(self.camera, rotation_matrix, centre, self.size)

    def stereo(self, position, t: float) -> tuple[Render, Render]:
        """The left and right renders (:data:`BASELINE` apart) at ``position`` and time ``t``."""
        scene, left = self.scene(t), self.view(position)
        return render(scene, left), render(scene, left.shifted((BASELINE, 0.0, 0.0)))
