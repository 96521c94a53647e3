"""The capstone of notebook 10: a robot drives through a crossing with moving cars, seeing it
through a stereo camera, and plans each frame.

What it reuses and what it trains (:data:`RUNS`):

* notebook 05's ``CostVolumeStereo`` (:func:`course_lib.experiments.stereo.train_stereo_net`,
  the same cache entry) turns each stereo pair into a depth map, ``Z = f B / d``;
* a Faster R-CNN of notebook 09's recipe (:func:`course_lib.experiments.detection.train_detector`)
  trained on this world's frames (:class:`course_lib.datasets.crossing.CrossingFrames`), with
  anchors for cars seen from the side (wide boxes, 16-128 px);
* notebook 08's occupancy grid from depth and A*, with the moving objects of
  :mod:`course_lib.planning.moving`.

Each frame (:func:`drive_episode`) a camera planner (:data:`CAMERA_PLANNERS`) renders the pair,
estimates depth and builds the occupancy grid; then, by planner (:data:`PLANNERS`),

* ``"current depth"``: plan on the grid alone: a car is an obstacle where it is now;
* ``"detected, not moving"``: the control of ``"estimated motion"``: the same detections and
  tracks, each blocking only where it was last seen (what the detector adds without motion);
* ``"estimated motion"``: detect the cars, place each box on the ground with the estimated
  depth (:func:`ground_rectangles`), follow them over frames (stereo over two frames gives each
  car's motion), and block the way each will sweep within ``horizon`` seconds;
* ``"true motion, in view"``: an oracle of perception: the true position and velocity of every
  car that lies in the camera's field of view and range (:func:`in_view`), or did within the
  tracks' ``memory``; what perfect detection, depth and tracking through this camera would
  know;
* ``"true motion"``: every car's true position and velocity, seen or not (an oracle of
  everything).

The oracles render nothing; all five planners know the crates from the robot's map. Then the
robot moves ``speed * step`` metres along the plan, and the true world says whether it touched a
car or a crate on the way.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from course_lib import config
from course_lib.datasets.crossing import CrossingFrames
from course_lib.experiments import stereo
from course_lib.experiments.detection import train_detector
from course_lib.fingerprint import code_digest, describe, key_of, weights_digest
from course_lib.io import atomic_write_bytes
from course_lib.models.registry import build
from course_lib.planning.grids import grid_shape
from course_lib.planning.moving import (Track, advance_along, distance_to_rectangles, plan_among,
                                        swept_rectangles, track_rectangles, update_tracks)
from course_lib.planning.occupancy import OccupancyGrid, grid_from_depth
from course_lib.synthetic.crossing import (BASELINE, CAMERA_HEIGHT, CAR_FOOTPRINT, Crossing,
                                           crossing_textures)

__all__ = ["PLANNERS", "CAMERA_PLANNERS", "TRACKING_PLANNERS", "RUNS", "DETECTOR_RUN",
           "EPISODE_SEED", "LEVEL_POSE",
           "CapstoneSettings", "settings", "detector_sets", "build_car_detector",
           "train_car_detector", "stereo_net", "train_all", "estimate_depth", "box_range",
           "ground_rectangles", "detect_cars", "in_view", "Episode", "drive_episode",
           "drive_episodes", "episodes_file", "EPISODE_FIELDS", "episode_summary",
           "EPISODE_COLUMNS"]

PLANNERS = ("current depth", "detected, not moving", "estimated motion", "true motion, in view",
            "true motion")
CAMERA_PLANNERS = PLANNERS[:3]
"""The planners that see through the stereo camera; the two oracles plan on the map and the
true cars, without a picture."""
TRACKING_PLANNERS = PLANNERS[1:3]
"""The camera planners that detect and track the cars."""
DETECTOR_RUN = "det10-faster"
RUNS = ("costvolumestereo", DETECTOR_RUN)
"""Checkpoint names: notebook 05's CostVolumeStereo (reused), and the crossing's detector."""
EPISODE_SEED = 0  # episode e is Crossing(EPISODE_SEED + e); the detector's frames use seeds >= 1e6
LEVEL_POSE = {"rotation": torch.eye(3), "height": CAMERA_HEIGHT}
"""The camera looks level along ``+Y`` from ``CAMERA_HEIGHT`` (1.5 m): camera = level frame."""


@dataclass(frozen=True)
class CapstoneSettings:
    """The capstone's sizes: frames ``size = (H, W)``, the detector's frames and epochs, the
    episodes and the planner's constants (metres, seconds)."""

    size: tuple[int, int]
    n_train: int
    n_val: int
    n_test: int
    epochs: int
    episodes: int
    max_steps: int
    step: float = 0.25  # seconds between frames (4 Hz)
    speed: float = 4.0  # m/s, the robot's top speed
    robot_radius: float = 0.7  # metres
    horizon: float = 2.0  # seconds of predicted motion that block the grid
    cell: float = 0.5
    max_range: float = 20.0
    height_band: tuple[float, float] = (0.3, 2.0)
    min_points: int = 3
    score_threshold: float = 0.5
    gate: float = 2.5  # metres: a detection continues a track whose prediction is this close
    memory: float = 1.0  # seconds a track (or a car the oracle saw) coasts unseen
    batch_size: int = 4
    seeds: tuple[int, int, int] = (0, 1, 2)  # the detector's training, validation, test frames
    anchor_sizes: tuple[int, ...] = (16, 32, 64, 128)  # pixels, at a width of 192
    aspect_ratios: tuple[float, ...] = (0.25, 0.5, 1.0)  # heights / widths: cars seen side-on


def settings() -> CapstoneSettings:
    """The active preset's settings (class: 50 episodes at 128 x 192, notebook 05's size). The
    anchors are 16-128 px at a width of 192 and grow with the frames (a car is as many pixels
    wide as the frame is, relative to 192)."""
    size = stereo.settings().size
    return CapstoneSettings(
        size=size,
        anchor_sizes=tuple(round(side * size[1] / 192) for side in (16, 32, 64, 128)),
        n_train=config.choose(tiny=8, class_=1200, full=8000),
        n_val=config.choose(tiny=4, class_=48, full=400),
        n_test=config.choose(tiny=4, class_=120, full=1000),
        epochs=config.choose(tiny=1, class_=6, full=20),
        episodes=config.choose(tiny=2, class_=50, full=500),
        max_steps=config.choose(tiny=3, class_=60, full=60))


def detector_sets(chosen: CapstoneSettings) -> tuple[CrossingFrames, ...]:
    """The detector's training, validation and test frames (disjoint crossings)."""
    return tuple(CrossingFrames(count, chosen.size, seed=seed) for count, seed in
                 zip((chosen.n_train, chosen.n_val, chosen.n_test), chosen.seeds))


def build_car_detector(chosen: CapstoneSettings) -> torch.nn.Module:
    """Faster R-CNN for one class (car), with the settings' anchors, built right after
    ``config.seed_everything(0)`` as notebook 09's detectors are: the proposals the training
    samples come from the global generator, so the run must not depend on what ran before it in
    the process (notebook 05's CostVolumeStereo, trained first from an empty data root)."""
    config.seed_everything(0)
    return build("Faster R-CNN", num_classes=len(CrossingFrames.classes),
                 anchor_sizes=chosen.anchor_sizes, aspect_ratios=chosen.aspect_ratios)


def train_car_detector(chosen: CapstoneSettings | None = None, **fit_options):
    """Train (or reload) the detector on the crossing's frames; ``(model in eval mode,
    history)``."""
    chosen = chosen or settings()
    train_set, val_set, _ = detector_sets(chosen)
    model = build_car_detector(chosen)
    history = train_detector(DETECTOR_RUN, model, train_set, val_set, chosen.epochs,
                             batch_size=chosen.batch_size, **fit_options)
    return model.eval(), history


def stereo_net(**fit_options) -> torch.nn.Module:
    """Notebook 05's CostVolumeStereo, trained (or reloaded) with notebook 05's settings; in the
    tiny preset (which never reads the cache) one epoch on 8 pairs, to run the code only."""
    training = stereo.settings()
    if config.preset() == "tiny":
        training = replace(training, n_train=8, n_val=4, epochs=1)
    return stereo.train_stereo_net("CostVolumeStereo", training, **fit_options)[0]


def train_all(**fit_options) -> dict[str, torch.nn.Module]:
    """Train (or reload) what notebook 10 uses: the stereo net and the detector."""
    return {"CostVolumeStereo": stereo_net(**fit_options),
            "Faster R-CNN": train_car_detector(**fit_options)[0]}


@torch.no_grad()
def estimate_depth(net: torch.nn.Module, left: torch.Tensor, right: torch.Tensor,
                   fx: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(depth (H, W) metres, valid (H, W))`` from the predicted disparity, ``Z = f_x B / d``;
    disparities under 0.25 px (farther than ``4 f_x B``) are not valid. The net runs on its
    own device; the maps come back on the CPU."""
    device = next(net.parameters()).device
    disparity = net(left[None].to(device), right[None].to(device))[0].reshape(left.shape[-2:]).cpu()
    valid = disparity > 0.25
    return fx * BASELINE / disparity.clamp(min=0.25), valid


def box_range(depth: torch.Tensor, box, valid: torch.Tensor | None = None) -> float:
    """The range of the object in ``box`` (xyxy pixels): the 25th percentile of the depth of its
    pixels (``valid`` ones only, if given; ``nan`` if none is); the object is the nearest thing
    in its box, and the percentile ignores the far background around it."""
    x0, y0, x1, y1 = (int(v) for v in box)
    rows, cols = slice(y0, max(y1, y0 + 1)), slice(x0, max(x1, x0 + 1))
    values = depth[rows, cols] if valid is None else depth[rows, cols][valid[rows, cols]]
    return float(torch.quantile(values.reshape(-1).double(), 0.25)) if values.numel() else math.nan


def ground_rectangles(boxes: torch.Tensor, depth: torch.Tensor, camera, position) -> np.ndarray:
    """World ground rectangles ``(N, 4)`` of detected car boxes ``(N, 4)`` xyxy.

    Each box's range ``Z`` (to the car's near side) is its :func:`box_range`; its far side is
    ``Z' = Z + 2 h_y`` (a car's depth, ``h_y = CAR_FOOTPRINT[1]``). A box edge at column ``u``
    is the ray ``X = (u - c_x) Z / f_x`` through one corner of the footprint: the near corner
    when the edge looks away from the optical axis (``u`` left of ``c_x`` for the left edge),
    the far corner (``Z'``) when it looks towards it. A box cut by the image's left or right
    edge gets a car's length ``2 h_x`` from its other edge; a box narrower than the two corners
    allow (a car seen end on, or half hidden) is the near face alone. The robot at
    ``position`` looks along ``+Y``.
    """
    rectangles, width = [], depth.shape[-1]
    length, car_depth = 2 * CAR_FOOTPRINT[0], 2 * CAR_FOOTPRINT[1]
    for box in boxes.tolist():
        x0, _, x1, _ = box
        z = box_range(depth, box)
        left = (x0 - camera.cx) * (z + car_depth if x0 > camera.cx else z) / camera.fx
        right = (x1 - camera.cx) * (z + car_depth if x1 < camera.cx else z) / camera.fx
        if right <= left:  # a box too narrow for a car's side (seen end on): its near face
            left, right = ((u - camera.cx) * z / camera.fx for u in (x0, x1))
        if x0 <= 1 and x1 < width - 1:
            left = right - length
        elif x1 >= width - 1 and x0 > 1:
            right = left + length
        rectangles.append([position[0] + left, position[1] + z,
                           position[0] + right, position[1] + z + car_depth])
    return np.array(rectangles, dtype=np.float64).reshape(-1, 4)


@torch.no_grad()
def detect_cars(detector: torch.nn.Module, image: torch.Tensor,
                score_threshold: float) -> torch.Tensor:
    """The boxes ``(N, 4)`` the detector finds in ``image`` with a score of at least
    ``score_threshold``."""
    found = detector(image[None].to(next(detector.parameters()).device))[0]
    return found["boxes"][found["scores"] >= score_threshold].cpu()


@dataclass
class Episode:
    """One drive: ``positions`` ``(T + 1, 2)`` world metres at every frame, ``reached`` the goal,
    ``collided`` (with a car or a crate), ``time`` seconds driven, ``length`` metres driven,
    and, when recorded, ``frames``: per frame the robot's position, the plan's ``blocked`` grid
    (with its world ``bounds``) and ``path`` (world metres), the true cars' footprints
    (``cars``), the rectangles the planner blocked for them (``obstacles``) and the tracks'
    centres."""

    seed: int
    planner: str
    positions: np.ndarray
    reached: bool
    collided: bool
    time: float
    length: float
    frames: list = field(default_factory=list)


def in_view(crossing: Crossing, position, rectangles, max_range: float) -> np.ndarray:
    """``(M,)`` bool: a ground rectangle ``(M, 4)`` (world) has a corner ahead of the robot at
    ``position``, within ``max_range`` metres and inside the camera's horizontal field of view,
    ``|X - X_r| <= (Y - Y_r) c_x / f_x`` (occlusion is not checked)."""
    rectangles = np.asarray(rectangles, dtype=np.float64).reshape(-1, 4)
    x = rectangles[:, [0, 2, 0, 2]] - position[0]
    y = rectangles[:, [1, 1, 3, 3]] - position[1]
    half_fov = crossing.camera.cx / crossing.camera.fx  # tan of half the field of view
    return ((y > 0) & (np.abs(x) <= y * half_fov) & (np.hypot(x, y) <= max_range)).any(axis=1)


def _car_obstacles(planner: str, crossing: Crossing, tracks: list[Track], last_seen: np.ndarray,
                   t: float, chosen: CapstoneSettings) -> np.ndarray:
    """World rectangles that ``planner`` blocks for the moving cars at time ``t``."""
    if planner == "current depth":
        return np.zeros((0, 4))
    if planner in TRACKING_PLANNERS:
        return track_rectangles(tracks, t, chosen.horizon, chosen.step,
                                moving=planner == "estimated motion")
    cars = crossing.cars
    known = t - last_seen <= chosen.memory + 1e-9 if planner == "true motion, in view" else \
        np.ones(len(cars.y), dtype=bool)
    return swept_rectangles(cars.centres(t)[known], cars.velocities[known],
                            np.tile(CAR_FOOTPRINT, (int(known.sum()), 1)), chosen.horizon,
                            chosen.step)


def _touches(crossing: Crossing, start, end, t: float, chosen: CapstoneSettings) -> bool:
    """Whether the robot, moving straight from ``start`` to ``end`` over one frame from time
    ``t``, comes within its radius of a car or a crate (checked at 8 instants)."""
    for s in np.linspace(0.0, 1.0, 9)[1:]:
        point = start + s * (end - start)
        nearest = min(distance_to_rectangles(point, crossing.cars.footprints(t + s * chosen.step)),
                      distance_to_rectangles(point, crossing.crates))
        if nearest < chosen.robot_radius:
            return True
    return False


def drive_episode(seed: int, planner: str, net: torch.nn.Module | None,
                  detector: torch.nn.Module | None, chosen: CapstoneSettings, atlas=None,
                  record: bool = False, horizontal_fov: float | None = None) -> Episode:
    """Drive crossing ``EPISODE_SEED + seed`` with ``planner`` (one of :data:`PLANNERS`) until
    the robot is within 1 m of the goal, touches something, or ``max_steps`` frames pass.

    ``net`` and ``detector`` are needed by the :data:`CAMERA_PLANNERS` only (the detector by the
    two that detect); ``atlas`` is the texture pool (by default ``crossing_textures(0)``);
    ``horizontal_fov`` another camera's field of view (degrees); ``record`` keeps every frame
    (:class:`Episode`)."""
    if planner not in PLANNERS:
        raise ValueError(f"unknown planner {planner!r}; expected one of {PLANNERS}")
    crossing = Crossing(EPISODE_SEED + seed, chosen.size,
                        atlas if atlas is not None else crossing_textures(0, chosen.size),
                        **({} if horizontal_fov is None else {"horizontal_fov": horizontal_fov}))
    position, tracks, frames = np.zeros(2), [], []
    last_seen = np.full(len(crossing.cars.y), -np.inf)
    positions, collided, reached, t = [position], False, False, 0.0
    bounds = (-chosen.max_range, 0.0, chosen.max_range, chosen.max_range)
    for _ in range(chosen.max_steps):
        if planner in CAMERA_PLANNERS:
            left, right = crossing.stereo(position, t)
            depth, valid = estimate_depth(net, left.image, right.image, crossing.camera.fx)
            grid = grid_from_depth(depth, crossing.camera, LEVEL_POSE, cell=chosen.cell,
                                   height_band=chosen.height_band, max_range=chosen.max_range,
                                   min_points=chosen.min_points, valid=valid)
        else:  # the oracles: nothing seen, the map and the true cars only
            empty = np.zeros(grid_shape(bounds, chosen.cell), dtype=bool)
            grid = OccupancyGrid(empty, empty, bounds, chosen.cell)
        if planner in TRACKING_PLANNERS:
            boxes = detect_cars(detector, left.image, chosen.score_threshold)
            rectangles = ground_rectangles(boxes, depth, crossing.camera, position)
            tracks = update_tracks(tracks, rectangles, t, chosen.gate, memory=chosen.memory)
        if planner == "true motion, in view":
            seen = in_view(crossing, position, crossing.cars.footprints(t), chosen.max_range)
            last_seen[seen] = t
        cars = _car_obstacles(planner, crossing, tracks, last_seen, t, chosen)
        obstacles = np.vstack([crossing.crates, cars])  # the crates are on the robot's map
        plan = plan_among(grid, crossing.goal - position, obstacles - np.tile(position, 2),
                          chosen.robot_radius)
        route = np.vstack([np.zeros(2), plan.points[1:]])
        target = position + advance_along(route, chosen.speed * chosen.step)
        if record:
            frames.append({"time": t, "position": position, "blocked": plan.blocked,
                           "bounds": np.array(grid.bounds) + np.tile(position, 2),
                           "path": route + position, "cars": crossing.cars.footprints(t),
                           "obstacles": cars,
                           "tracks": np.array([track.predicted_centre(t)
                                               for track in tracks]).reshape(-1, 2)})
        collided = _touches(crossing, position, target, t, chosen)
        position, t = target, t + chosen.step
        positions.append(position)
        if collided:
            break
        if np.linalg.norm(crossing.goal - position) < 1.0:
            reached = True
            break
    positions = np.array(positions)
    length = float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())
    return Episode(seed, planner, positions, reached, collided, t, length, frames)


EPISODE_FIELDS = ("seed", "planner", "positions", "reached", "collided", "time", "length")
"""What a stored episode holds (:func:`drive_episodes`); recorded frames are not stored."""


def episodes_file(planner: str, seeds, net, detector, chosen: CapstoneSettings,
                  horizontal_fov: float | None = None) -> Path:
    """Where :func:`drive_episodes` keeps these episodes: ``results/`` under the data root, named
    by the planner, the preset and the key of everything that changes them (seeds, settings,
    field of view, the two networks' weights, the code of this module and what it imports)."""
    description = {"planner": planner, "seeds": [int(seed) for seed in seeds],
                   "settings": describe(chosen), "horizontal_fov": horizontal_fov,
                   "net": weights_digest(net) if net is not None else None,
                   "detector": weights_digest(detector) if detector is not None else None,
                   "code": code_digest(__name__)}
    slug = "".join(c if c.isalnum() else "-" for c in planner)
    return (config.data_root() / "results"
            / f"episodes-{slug}-{config.preset()}-{key_of(description)[:12]}.json")


def _read_episodes(path: Path, count: int) -> list[Episode] | None:
    """The episodes stored at ``path``, or ``None`` (with a note) if it is not what
    :func:`drive_episodes` writes: ``count`` objects with :data:`EPISODE_FIELDS`."""
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
        if not (isinstance(stored, list) and len(stored) == count
                and all(isinstance(e, dict) and set(e) == set(EPISODE_FIELDS) for e in stored)):
            raise ValueError(f"expected a list of {count} episodes with {EPISODE_FIELDS}")
        return [Episode(int(e["seed"]), str(e["planner"]),
                        np.asarray(e["positions"], dtype=np.float64).reshape(-1, 2),
                        bool(e["reached"]), bool(e["collided"]), float(e["time"]),
                        float(e["length"])) for e in stored]
    except (OSError, ValueError, TypeError) as error:
        print(f"{path}: not a stored list of episodes ({error}); driving them again")
        return None


def drive_episodes(planner: str, seeds, net, detector, chosen: CapstoneSettings,
                   horizontal_fov: float | None = None, progress: bool = True) -> list[Episode]:
    """:func:`drive_episode` for every seed of ``seeds``, with a progress bar.

    In the class and full presets the episodes are kept in :func:`episodes_file` and read back
    the next time (``COURSE_RETRAIN=1`` drives them again), as the checkpoint cache keeps
    trained runs: driving 50 episodes costs minutes, reading them milliseconds."""
    seeds = list(seeds)
    path = episodes_file(planner, seeds, net, detector, chosen, horizontal_fov)
    cached = config.uses_checkpoint_cache() and not config.retrain_requested()
    if cached and path.exists():
        episodes = _read_episodes(path, len(seeds))
        if episodes is not None:
            print(f"Read {len(episodes)} '{planner}' episodes from {path}")
            return episodes
    atlas = crossing_textures(0, chosen.size)
    episodes = [drive_episode(seed, planner, net, detector, chosen, atlas,
                              horizontal_fov=horizontal_fov)
                for seed in tqdm(seeds, desc=planner, unit="episode", disable=not progress)]
    if config.uses_checkpoint_cache():
        path.parent.mkdir(parents=True, exist_ok=True)
        stored = [{**{name: getattr(e, name) for name in EPISODE_FIELDS},
                   "positions": e.positions.tolist()} for e in episodes]
        atomic_write_bytes(path, json.dumps(stored).encode())
    return episodes


def episode_summary(planner: str, episodes: list[Episode]) -> dict:
    """One row of the episode table: ``episodes``, ``collisions``, ``reached``, ``timeouts``
    (neither: out of frames), and over the episodes that reached the goal the mean ``length``
    (metres driven) and ``time`` (seconds)."""
    reached = [episode for episode in episodes if episode.reached]
    return {"planner": planner, "episodes": len(episodes),
            "collisions": sum(episode.collided for episode in episodes),
            "reached": len(reached),
            "timeouts": sum(not (e.collided or e.reached) for e in episodes),
            "length": float(np.mean([e.length for e in reached])) if reached else float("nan"),
            "time": float(np.mean([e.time for e in reached])) if reached else float("nan")}


EPISODE_COLUMNS = [("planner", "planner", ""), ("episodes", "episodes", "d"),
                   ("collisions", "collisions", "d"), ("reached", "reached goal", "d"),
                   ("timeouts", "timeouts", "d"), ("length", "mean path m", ".1f"),
                   ("time", "mean time s", ".2f")]
"""The columns of :func:`episode_summary` rows for :func:`course_lib.tables.format_table`
(path length and time over the episodes that reached the goal)."""
