"""Planning among moving obstacles: follow each object over frames, predict where it will be,
and plan on a grid in which it blocks the whole way it is about to sweep.

Frames. As in :mod:`course_lib.planning.occupancy`, the planner works on the ground plane of
the robot's level frame, ``(x, z)`` metres: ``x`` right, ``z`` forward, the robot at
``(0, 0)``. The tracks live in a fixed world frame on the ground, ``(X, Y)``; a robot at
``(X_r, Y_r)`` that faces ``+Y`` sees world point ``(X, Y)`` at ``(x, z) = (X - X_r, Y - Y_r)``.

1. **Tracking** (:func:`update_tracks`): each frame's detections (ground rectangles) are
   matched to the tracks of the frame before, nearest centre first, when the centre lies within
   ``gate`` metres of where the track's constant velocity puts it now; a detection that matches
   nothing starts a track; a track that matches nothing coasts on its velocity for ``memory``
   seconds, then ends.
2. **Velocity** (:attr:`Track.velocity`): the least-squares slope of the track's last
   ``window`` centres against time,

   .. math:: \\hat v = \\frac{\\sum_i (t_i - \\bar t)(p_i - \\bar p)}{\\sum_i (t_i - \\bar t)^2},

   which over two frames is the difference quotient ``(p_2 - p_1) / (t_2 - t_1)``: stereo over
   two frames gives each object's 3D motion (its scene flow), here on the ground.
3. **Prediction** (:func:`swept_rectangles`): constant velocity, ``p(t + tau) = p(t) + v tau``;
   the rectangle at ``tau = 0, step, ..., horizon`` blocks the cells it covers (the obstacle
   *grown along its predicted path*).
4. **Planning** (:func:`plan_among`): the occupancy grid's obstacles and the swept rectangles,
   inflated by the robot's radius; A* to the goal, or, when the goal is blocked or out of the
   grid, to the reachable cell nearest to it (the robot waits when that is its own cell). The
   robot re-plans at every frame, so a wrong prediction costs one frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from course_lib.planning.grids import cell_centres, grid_from_boxes, inflate
from course_lib.planning.occupancy import OccupancyGrid
from course_lib.planning.search import grid_search

__all__ = ["Track", "update_tracks", "track_rectangles", "swept_rectangles", "MovingPlan",
           "plan_among", "advance_along", "distance_to_rectangles"]


def _centre(rectangle) -> np.ndarray:
    x0, y0, x1, y1 = rectangle
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2])


@dataclass
class Track:
    """One object followed over frames: its ground rectangles ``(x0, y0, x1, y1)`` (world
    frame, metres) at the frames' times (seconds)."""

    times: list[float] = field(default_factory=list)
    rectangles: list[np.ndarray] = field(default_factory=list)
    window: int = 3

    @property
    def centre(self) -> np.ndarray:
        """The last centre ``(X, Y)``."""
        return _centre(self.rectangles[-1])

    @property
    def half_size(self) -> np.ndarray:
        """Half sizes along ``X`` and ``Y`` of the last rectangle."""
        x0, y0, x1, y1 = self.rectangles[-1]
        return np.array([(x1 - x0) / 2, (y1 - y0) / 2])

    @property
    def velocity(self) -> np.ndarray:
        """m/s: the least-squares slope of the last ``window`` centres (module docstring);
        zero for a track seen once (nothing says yet that it moves)."""
        times = np.array(self.times[-self.window:])
        if len(times) < 2:
            return np.zeros(2)
        centres = np.array([_centre(r) for r in self.rectangles[-self.window:]])
        dt = times - times.mean()
        return (dt[:, None] * (centres - centres.mean(axis=0))).sum(axis=0) / (dt ** 2).sum()

    def predicted_centre(self, time: float) -> np.ndarray:
        """Where constant velocity puts the centre at ``time``."""
        return self.centre + self.velocity * (time - self.times[-1])


def update_tracks(tracks: list[Track], rectangles, time: float, gate: float = 2.5,
                  window: int = 3, memory: float = 0.0) -> list[Track]:
    """The tracks after the detections ``rectangles (N, 4)`` (world ground frame) at ``time``.

    Greedy nearest-neighbour association (step 1 of the module docstring): pairs (track,
    detection) are taken in order of the distance between the detection's centre and the
    track's predicted centre, each track and detection at most once, up to ``gate`` metres.
    Returns the continued tracks, the unmatched tracks last seen at most ``memory`` seconds
    ago (they *coast*: an object that left the view or was missed once is still predicted),
    and one new track per unmatched detection.
    """
    rectangles = np.asarray(rectangles, dtype=np.float64).reshape(-1, 4)
    centres = np.array([_centre(r) for r in rectangles]).reshape(-1, 2)
    predicted = np.array([track.predicted_centre(time) for track in tracks]).reshape(-1, 2)
    distance = np.linalg.norm(predicted[:, None] - centres[None], axis=2)
    pairs = sorted(zip(*np.nonzero(distance <= gate)), key=lambda pair: distance[pair])
    used_tracks, used_detections, result = set(), set(), []
    for track_index, detection in pairs:
        if track_index in used_tracks or detection in used_detections:
            continue
        used_tracks.add(track_index)
        used_detections.add(detection)
        track = tracks[track_index]
        result.append(Track(track.times + [time], track.rectangles + [rectangles[detection]],
                            window))
    result += [track for index, track in enumerate(tracks)
               if index not in used_tracks and time - track.times[-1] <= memory + 1e-9]
    for detection in range(len(rectangles)):
        if detection not in used_detections:
            result.append(Track([time], [rectangles[detection]], window))
    return result


def track_rectangles(tracks: list[Track], time: float, horizon: float, step: float,
                     moving: bool = True) -> np.ndarray:
    """What the tracks block at ``time``: each track's rectangle at its predicted centre, swept
    along its velocity for ``horizon`` seconds (:func:`swept_rectangles`); with
    ``moving=False`` the rectangle where the track was last seen, not swept."""
    if not tracks:
        return np.zeros((0, 4))
    if not moving:
        return np.array([track.rectangles[-1] for track in tracks])
    return swept_rectangles([track.predicted_centre(time) for track in tracks],
                            [track.velocity for track in tracks],
                            [track.half_size for track in tracks], horizon, step)


def swept_rectangles(centres, velocities, half_sizes, horizon: float,
                     step: float) -> np.ndarray:
    """``(N * T, 4)`` rectangles ``(x0, y0, x1, y1)``: each object's rectangle at
    ``tau = 0, step, ..., horizon`` seconds under constant velocity, ``c + v tau``."""
    centres, velocities, half_sizes = (np.asarray(a, dtype=np.float64).reshape(-1, 2)
                                       for a in (centres, velocities, half_sizes))
    taus = np.arange(0.0, horizon + 1e-9, step)
    moved = centres[:, None] + velocities[:, None] * taus[None, :, None]  # (N, T, 2)
    half = np.broadcast_to(half_sizes[:, None], moved.shape)
    return np.concatenate([moved - half, moved + half], axis=2).reshape(-1, 4)


@dataclass
class MovingPlan:
    """One frame's plan: ``blocked`` the inflated grid, ``path`` A* cells from ``start`` to
    ``target`` (the goal's cell, or the reachable cell nearest to the goal), ``points`` the
    path's ground points ``(K, 2)`` (level frame, metres)."""

    blocked: np.ndarray
    start: tuple[int, int]
    target: tuple[int, int]
    path: list[tuple[int, int]]
    points: np.ndarray


def plan_among(grid: OccupancyGrid, goal, obstacles=(), robot_radius: float = 0.7) -> MovingPlan:
    """Plan from the robot's cell towards ``goal (x, z)`` (level frame, metres) on ``grid``'s
    occupied cells plus the ground rectangles ``obstacles (M, 4)`` (level frame), both grown by
    ``robot_radius`` (step 4 of the module docstring)."""
    obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 4)
    occupied = grid.occupied | (grid_from_boxes(obstacles, grid.bounds, grid.cell)
                                if len(obstacles) else False)
    blocked = inflate(occupied, robot_radius / grid.cell)
    start = grid.camera_cell
    blocked[start] = False  # the robot stands there
    labels, _ = ndimage.label(~blocked, structure=np.ones((3, 3)))
    rows, cols = np.nonzero(labels == labels[start])
    cells = np.stack([rows, cols], axis=1)
    gaps = np.linalg.norm(cell_centres(cells, grid.bounds, grid.cell) - np.asarray(goal), axis=1)
    target = tuple(int(v) for v in cells[np.argmin(gaps)])
    path = grid_search(blocked, start, target).path if target != start else [start]
    return MovingPlan(blocked, start, target, path, cell_centres(path, grid.bounds, grid.cell))


def advance_along(points, distance: float) -> np.ndarray:
    """The point ``distance`` metres along the polyline ``points (K, 2)`` from its first point
    (its last point if the polyline is shorter)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    for a, b in zip(points[:-1], points[1:]):
        length = float(np.linalg.norm(b - a))
        if distance <= length:
            return a + (b - a) * (distance / length if length else 0.0)
        distance -= length
    return points[-1].copy()


def distance_to_rectangles(point, rectangles) -> float:
    """Euclidean distance from ``point (2,)`` to the nearest of ``rectangles (M, 4)``
    (0 inside one; ``inf`` when there is none)."""
    rectangles = np.asarray(rectangles, dtype=np.float64).reshape(-1, 4)
    if not len(rectangles):
        return math.inf
    dx = np.maximum(rectangles[:, 0] - point[0], 0) + np.maximum(point[0] - rectangles[:, 2], 0)
    dy = np.maximum(rectangles[:, 1] - point[1], 0) + np.maximum(point[1] - rectangles[:, 3], 0)
    return float(np.hypot(dx, dy).min())
