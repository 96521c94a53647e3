"""Notebook 10's capstone: the crossing world, its detection frames, tracking and prediction,
planning among moving obstacles, and one episode (issue 26, item 4)."""

import json
import math

import numpy as np
import pytest
import torch

from course_lib.datasets import CrossingFrames, car_boxes
from course_lib.datasets.crossing import MIN_BOX_PIXELS
from course_lib.experiments import capstone
from course_lib.planning import (OccupancyGrid, Track, advance_along, distance_to_rectangles,
                                 plan_among, swept_rectangles, track_rectangles, update_tracks)
from course_lib.synthetic.crossing import (CAR_FOOTPRINT, LANES, ROBOT_SPEED, TIMING_JITTER,
                                           Crossing, crossing_textures)
from course_lib.synthetic.world import render
from course_lib.train import dry_run

SIZE = (64, 96)


@pytest.fixture(scope="module")
def atlas():
    return crossing_textures(0, SIZE)


# ------------------------------------------------------------------------------ the world

def test_each_car_crosses_the_robots_way_near_its_straight_arrival(atlas):
    for seed in range(20):
        cars = Crossing(seed, SIZE, atlas).cars
        crossing_time = -cars.x0 / cars.vx  # x0 + vx t = 0
        arrival = np.array(LANES) / ROBOT_SPEED
        assert np.all(np.abs(crossing_time - arrival) <= TIMING_JITTER + 1e-9)
        assert np.all((np.abs(cars.vx) >= 3.0) & (np.abs(cars.vx) <= 7.0))


def test_the_rendered_car_pixels_lie_inside_the_footprint_the_world_reports(atlas):
    """Physical consistency: every world point the renderer hit on car k lies over car k's
    footprint at that time, between the ground and the cabin's roof (2.05 m)."""
    crossing = Crossing(3, (96, 144), atlas)
    checked = 0
    for t in (0.5, 1.5, 2.5, 3.5):
        view = render(crossing.scene(t), crossing.view((0.0, 0.0)))
        for k, (x0, y0, x1, y1) in enumerate(crossing.cars.footprints(t)):
            mask = view.obj == k + 1
            if not mask.any():
                continue
            x, y, z = (view.points[i][mask] for i in range(3))
            assert torch.all((x >= x0 - 1e-6) & (x <= x1 + 1e-6))
            assert torch.all((y >= y0 - 1e-6) & (y <= y1 + 1e-6))
            assert torch.all((z >= 0.25 - 1e-6) & (z <= 2.05 + 1e-6))
            checked += 1
    assert checked >= 2


def test_a_crossing_is_a_pure_function_of_its_seed(atlas):
    a, b = Crossing(5, SIZE, atlas), Crossing(5, SIZE, atlas)
    assert np.array_equal(a.cars.x0, b.cars.x0) and np.array_equal(a.crates, b.crates)
    assert not np.array_equal(a.cars.x0, Crossing(6, SIZE, atlas).cars.x0)


# ------------------------------------------------------------------------- detection frames

def test_car_boxes_are_the_bounding_boxes_of_the_object_index():
    class Fake:
        obj = torch.full((20, 30), -1)
    Fake.obj[2:12, 5:25] = 1  # 200 px of car 0
    Fake.obj[15:17, 0:3] = 2  # 6 px of car 1: too few
    Fake.obj[0:10, 26:30] = 0  # scenery
    boxes, cars = car_boxes(Fake)
    assert boxes.tolist() == [[5.0, 2.0, 25.0, 12.0]] and cars.tolist() == [0]
    assert car_boxes(Fake, min_pixels=6)[1].tolist() == [0, 1]


def test_crossing_frames_are_detection_samples_with_cars():
    frames = CrossingFrames(6, SIZE, seed=4)
    with_cars = 0
    for index in range(len(frames)):
        sample = frames[index]
        assert sample["image"].shape == (3, *SIZE) and sample["image"].dtype == torch.float32
        assert sample["boxes"].shape == (len(sample["labels"]), 4)
        assert torch.all(sample["labels"] == 1)
        boxes = sample["boxes"]
        assert torch.all((boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]))
        areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
        assert torch.all(areas >= MIN_BOX_PIXELS)
        with_cars += len(boxes) > 0
    assert with_cars == len(frames)
    assert torch.equal(frames[2]["image"], CrossingFrames(6, SIZE, seed=4)[2]["image"])


# ------------------------------------------------------------------- tracking and prediction

def test_velocity_is_the_least_squares_slope_and_over_two_frames_the_difference_quotient():
    half = np.array([1.0, 0.5])

    def rect(centre):
        return np.concatenate([np.asarray(centre) - half, np.asarray(centre) + half])
    track = Track([0.0, 0.25], [rect((0, 10)), rect((1.5, 10.2))])
    assert track.velocity == pytest.approx([6.0, 0.8])
    noisy = Track([0.0, 1.0, 2.0], [rect((0, 0)), rect((1, 1)), rect((4, 1))])
    assert noisy.velocity == pytest.approx([2.0, 0.5])  # slope of (0, 1, 4) and (0, 1, 1)
    assert Track([0.0], [rect((3, 3))]).velocity.tolist() == [0.0, 0.0]
    assert track.predicted_centre(1.25) == pytest.approx([1.5 + 6.0, 10.2 + 0.8])


def test_tracks_keep_their_objects_when_the_detections_come_in_another_order():
    def rects(centres):
        return [[x - 1, y - 0.5, x + 1, y + 0.5] for x, y in centres]
    tracks = update_tracks([], rects([(0, 10), (10, 20)]), 0.0)
    tracks = update_tracks(tracks, rects([(9, 20), (1, 10)]), 0.25)  # reversed order
    tracks = update_tracks(tracks, rects([(2, 10), (8, 20), (30, 5)]), 0.5)
    velocities = sorted(track.velocity[0] for track in tracks)
    assert velocities == pytest.approx([-4.0, 0.0, 4.0])  # the new one at 30 is seen once
    assert sorted(len(track.times) for track in tracks) == [1, 3, 3]


def test_a_detection_beyond_the_gate_starts_a_new_track():
    tracks = update_tracks([], [[0, 0, 2, 1]], 0.0)
    tracks = update_tracks(tracks, [[5, 0, 7, 1]], 0.25, gate=2.5)
    assert [len(track.times) for track in tracks] == [1]


def test_an_unseen_track_coasts_for_its_memory_then_ends():
    tracks = update_tracks([], [[0, 0, 2, 1]], 0.0)
    tracks = update_tracks(tracks, [[1, 0, 3, 1]], 0.25)  # 4 m/s along x
    for t in (0.5, 0.75, 1.0, 1.25):
        tracks = update_tracks(tracks, [], t, memory=1.0)
        assert len(tracks) == 1
    assert tracks[0].predicted_centre(1.25) == pytest.approx([2.0 + 4.0, 0.5])
    coasted = track_rectangles(tracks, 1.25, horizon=0.5, step=0.5)
    assert np.allclose(coasted, [[5, 0, 7, 1], [7, 0, 9, 1]])
    assert track_rectangles(tracks, 1.25, 0.5, 0.5, moving=False).tolist() == [[1, 0, 3, 1]]
    assert update_tracks(tracks, [], 1.5, memory=1.0) == []  # last seen 1.25 s ago


def test_swept_rectangles_follow_constant_velocity():
    swept = swept_rectangles([[0.0, 5.0]], [[4.0, 0.0]], [[2.0, 1.0]], horizon=1.0, step=0.5)
    assert swept.tolist() == [[-2, 4, 2, 6], [0, 4, 4, 6], [2, 4, 6, 6]]


def test_motion_predicted_from_true_stereo_frames_matches_the_worlds_motion(atlas):
    """The capstone's prediction against the world's true motion: boxes from the renderer,
    placed on the ground with the true depth by ``ground_rectangles`` and tracked over three
    frames (0.5 s), give every car in full view its true velocity and its position 1 s later
    within what whole-pixel box edges allow. An edge is off by at most one pixel, ``p = Z' / f``
    metres at the car's far side; the least-squares slope over three frames ``dt`` apart is then
    off by at most ``p / dt``, and the prediction 1 s ahead by ``p + 1 s * p / dt``."""
    crossing = Crossing(2, (96, 144), atlas)  # three cars in full view, one at each start
    camera, step, checked = crossing.camera, 0.25, 0
    for start in (0.5, 1.5, 2.5):
        tracks = []
        for t in start + step * np.arange(3):
            view = render(crossing.scene(t), crossing.view((0.0, 0.0)))
            boxes, cars = car_boxes(view)
            inside = (boxes[:, 0] > 1) & (boxes[:, 2] < 143)  # whole cars: their length is seen
            tracks = update_tracks(tracks, capstone.ground_rectangles(
                boxes[inside], view.depth.float(), camera, (0.0, 0.0)), t)
        now = start + 2 * step
        for track in (track for track in tracks if len(track.times) == 3):
            car = int(np.argmin(np.linalg.norm(crossing.cars.centres(now) - track.centre, axis=1)))
            pixel = (crossing.cars.y[car] + CAR_FOOTPRINT[1]) / camera.fx
            assert np.abs(track.velocity - crossing.cars.velocities[car]).max() <= pixel / step
            error = np.linalg.norm(track.predicted_centre(now + 1.0)
                                   - crossing.cars.centres(now + 1.0)[car])
            assert error <= pixel + 1.0 * pixel / step
            checked += 1
    assert checked >= 2


# --------------------------------------------------------------------------- planning

def empty_grid(size=20.0, cell=0.5):
    shape = (int(size / cell), int(2 * size / cell))
    bounds = (-size, 0.0, size, size)
    return OccupancyGrid(np.zeros(shape, bool), np.ones(shape, bool), bounds, cell)


def test_on_an_empty_grid_the_plan_goes_straight_to_the_goal():
    plan = plan_among(empty_grid(), goal=(0.25, 10.25))  # the centre of cell (20, 40)
    assert plan.start == (0, 40) and plan.target == (20, 40)
    assert plan.points[-1] == pytest.approx([0.25, 10.25])
    assert len(plan.path) == 21


def test_a_swept_car_across_the_way_makes_the_robot_wait_in_front_of_its_path():
    car = swept_rectangles([[-25.0, 5.0]], [[6.0, 0.0]], [CAR_FOOTPRINT], horizon=8.0, step=0.25)
    plan = plan_among(empty_grid(), goal=(0.0, 10.0), obstacles=car, robot_radius=0.7)
    reached = np.array(plan.points)[:, 1].max()
    assert reached < 5.0 - CAR_FOOTPRINT[1]  # stops before the band the car sweeps
    without = plan_among(empty_grid(), goal=(0.0, 10.0), obstacles=car[:1], robot_radius=0.7)
    assert without.points[-1][1] > 9.5  # the car where it is now blocks nothing on the way


def test_a_robot_walled_in_waits_where_it_is():
    grid = empty_grid()
    walls = [[-2.0, 1.0, 2.0, 1.5], [-2.0, -1.0, -1.5, 1.5], [1.5, -1.0, 2.0, 1.5]]
    plan = plan_among(grid, goal=(0.0, 10.0), obstacles=walls, robot_radius=0.3)
    assert plan.points[:, 1].max() < 1.0


def test_advance_along_walks_the_polyline():
    points = [[0, 0], [3, 0], [3, 4]]
    assert advance_along(points, 2.0) == pytest.approx([2, 0])
    assert advance_along(points, 5.0) == pytest.approx([3, 2])
    assert advance_along(points, 50.0) == pytest.approx([3, 4])


def test_distance_to_rectangles_is_euclidean_and_zero_inside():
    rectangles = [[0, 0, 2, 1], [10, 10, 11, 11]]
    assert distance_to_rectangles((5, 5), rectangles) == pytest.approx(math.hypot(3, 4))
    assert distance_to_rectangles((1, 0.5), rectangles) == 0.0
    assert distance_to_rectangles((1, 0.5), []) == math.inf


def test_in_view_is_the_cameras_horizontal_field_of_view(atlas):
    crossing = Crossing(0, SIZE, atlas, horizontal_fov=90.0)  # |x| <= 0.99 y at 90 degrees

    def square(x, y):
        return [x - 0.5, y - 0.5, x + 0.5, y + 0.5]
    rectangles = [square(0, 5), square(6.6, 5), square(5.4, 5), square(0, -3), square(0, 30)]
    assert capstone.in_view(crossing, (0.0, 0.0), rectangles, 20.0).tolist() == [
        True, False, True, False, False]
    assert capstone.in_view(crossing, (5.0, 0.0), rectangles, 20.0).tolist()[1]


# ------------------------------------------------------------------------- one episode

class FlatWorld(torch.nn.Module):
    """A stand-in stereo net that sees nothing (zero disparity: everything infinitely far)."""

    def __init__(self):
        super().__init__()
        self.unused = torch.nn.Parameter(torch.zeros(1))  # a device to run on, as a net has

    def forward(self, left, right):
        return torch.zeros(len(left), *left.shape[-2:])


def test_an_episode_moves_at_most_the_robots_speed_and_stops_at_a_collision(atlas):
    chosen = capstone.CapstoneSettings(size=SIZE, n_train=4, n_val=2, n_test=2, epochs=1,
                                       episodes=1, max_steps=40)
    blind = capstone.drive_episode(0, "current depth", FlatWorld(), None, chosen, atlas)
    steps = np.linalg.norm(np.diff(blind.positions, axis=0), axis=1)
    assert np.all(steps <= chosen.speed * chosen.step + 1e-9)
    assert blind.positions[0].tolist() == [0.0, 0.0]
    assert blind.collided and not blind.reached  # blind, it drives straight into a car
    oracle = capstone.drive_episode(0, "true motion", FlatWorld(), None, chosen, atlas)
    assert oracle.reached and not oracle.collided
    assert oracle.length == pytest.approx(
        np.linalg.norm(np.diff(oracle.positions, axis=0), axis=1).sum())
    row = capstone.episode_summary("mixed", [blind, oracle])
    assert (row["collisions"], row["reached"], row["timeouts"]) == (1, 1, 0)
    assert row["length"] == oracle.length and row["time"] == oracle.time
    with pytest.raises(ValueError, match="unknown planner"):
        capstone.drive_episode(0, "psychic", FlatWorld(), None, chosen, atlas)


def test_episodes_are_kept_in_the_class_preset_and_read_back(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("COURSE_PRESET", "class")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    chosen = capstone.CapstoneSettings(size=SIZE, n_train=4, n_val=2, n_test=2, epochs=1,
                                       episodes=2, max_steps=12)
    driven = capstone.drive_episodes("true motion", [0, 1], None, None, chosen, progress=False)
    path = capstone.episodes_file("true motion", [0, 1], None, None, chosen)
    assert path.exists() and not list(path.parent.glob(".*tmp*"))
    read = capstone.drive_episodes("true motion", [0, 1], None, None, chosen, progress=False)
    assert "Read 2 'true motion' episodes" in capsys.readouterr().out
    for a, b in zip(driven, read):
        assert np.array_equal(a.positions, b.positions)
        assert (a.seed, a.reached, a.collided, a.time, a.length) == (b.seed, b.reached, b.collided,
                                                                     b.time, b.length)
    longer = capstone.CapstoneSettings(**{**chosen.__dict__, "max_steps": 13})
    assert capstone.episodes_file("true motion", [0, 1], None, None, longer) != path
    path.write_text("[1, 2")  # a broken file is driven again and replaced
    again = capstone.drive_episodes("true motion", [0, 1], None, None, chosen, progress=False)
    assert "not a stored list of episodes" in capsys.readouterr().out
    assert [e.time for e in again] == [e.time for e in driven]
    assert json.loads(path.read_text())[0]["seed"] == 0


def test_the_tiny_preset_keeps_no_episodes(tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    chosen = capstone.CapstoneSettings(size=SIZE, n_train=4, n_val=2, n_test=2, epochs=1,
                                       episodes=1, max_steps=2)
    capstone.drive_episodes("true motion", [0], None, None, chosen, progress=False)
    assert not (tmp_path / "results").exists()


def test_the_capstone_lists_the_reused_stereo_run_and_its_detector(course_data):
    with dry_run() as plan:
        capstone.train_all(progress=False)
    assert [run["name"] for run in plan] == list(capstone.RUNS)
