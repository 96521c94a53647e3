"""From a depth map to a plan on the floor, and what depth errors do to the plan.

``plan_on_depth`` chains the pieces of :mod:`course_lib.planning`: the occupancy grid of one
depth map (:func:`~course_lib.planning.occupancy.grid_from_depth`), the obstacles grown by the
robot's radius (:func:`~course_lib.planning.grids.inflate`) and an A* path from the camera's
cell to a goal cell. Unknown cells (never seen) are treated as free: the *free-space
assumption* of navigation in unknown terrain (Koenig & Likhachev, "D* Lite", AAAI 2002), which
a robot can afford because it re-plans as it sees more. Blocking them is the cautious
alternative: the robot then drives only where rays have passed (``plan.blocked |
plan.grid.unknown``; exercise 4 of notebook 08 compares the two).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from course_lib.planning.grids import inflate
from course_lib.planning.occupancy import OccupancyGrid, far_goal, grid_from_depth
from course_lib.planning.search import grid_search

__all__ = ["DepthPlan", "plan_on_depth", "compare_plans", "COMPARISON_COLUMNS"]


@dataclass
class DepthPlan:
    """One plan on one depth map.

    Attributes:
        grid: what the depth map says about the floor.
        blocked: ``(H, W)`` bool, the occupied cells grown by the robot's radius.
        start, goal: cells ``(row, col)``; ``goal`` is ``None`` when none was reachable.
        path: A* cells from start to goal, ``[]`` when the goal is unreachable.
        length: metres along the path (``inf`` when there is none).
        expanded: nodes A* expanded.
    """

    grid: OccupancyGrid
    blocked: np.ndarray
    start: tuple[int, int]
    goal: tuple[int, int] | None
    path: list[tuple[int, int]]
    length: float
    expanded: int

    @property
    def detour(self) -> float:
        """Path length over the straight-line distance from start to goal (``inf`` if none)."""
        if not self.path:
            return math.inf
        ends = self.grid.to_ground([self.start, self.goal])
        return self.length / max(float(np.linalg.norm(ends[1] - ends[0])), self.grid.cell)


def plan_on_depth(depth, camera, pose, *, robot_radius: float = 0.2, goal=None,
                  valid=None, **grid_options) -> DepthPlan:
    """Occupancy grid -> inflated grid -> A* from the camera's cell to ``goal``.

    Args:
        depth, camera, pose, valid: as for :func:`~course_lib.planning.occupancy.grid_from_depth`,
            whose other options (``cell``, ``height_band``, ``max_range``) pass through.
        robot_radius: metres; obstacles grow by ``robot_radius / cell`` cells.
        goal: a cell ``(row, col)``, or ``None`` for
            :func:`~course_lib.planning.occupancy.far_goal` (the farthest reachable seen-free
            cell).
    """
    grid = grid_from_depth(depth, camera, pose, valid=valid, **grid_options)
    blocked = inflate(grid.occupied, robot_radius / grid.cell)
    start = grid.camera_cell
    blocked[start] = False  # the robot stands there: its own cell is free by definition
    goal = far_goal(grid, blocked) if goal is None else tuple(goal)
    if goal is None:
        return DepthPlan(grid, blocked, start, None, [], math.inf, 0)
    result = grid_search(blocked, start, goal)
    return DepthPlan(grid, blocked, start, goal, result.path, result.cost * grid.cell,
                     result.expanded)


def compare_plans(plans: dict[str, list[DepthPlan]], truth: str) -> list[dict]:
    """How each depth source's plans compare with the plans on ``truth``, room by room.

    For every source (e.g. "true depth", "predicted") the row holds: ``IoU`` of its occupied
    cells with the truth's (over all rooms), ``found`` plans, their mean ``length`` (m) and
    ``length_ratio`` to the true plan's length in the same rooms, and ``unsafe``: plans
    that enter a cell blocked in the truth's inflated grid (they would hit, or brush, an obstacle
    that the true depth shows).
    """
    rows = []
    for name, source in plans.items():
        intersection = union = found = unsafe = 0
        lengths, ratios = [], []
        for plan, true_plan in zip(source, plans[truth]):
            intersection += np.sum(plan.grid.occupied & true_plan.grid.occupied)
            union += np.sum(plan.grid.occupied | true_plan.grid.occupied)
            if not plan.path:
                continue
            found += 1
            lengths.append(plan.length)
            if true_plan.path:
                ratios.append(plan.length / true_plan.length)
            rows_, cols_ = np.asarray(plan.path).T
            unsafe += bool(true_plan.blocked[rows_, cols_].any())
        rows.append({"source": name, "rooms": len(source), "IoU": intersection / max(union, 1),
                     "found": found, "length": float(np.mean(lengths)) if lengths else math.nan,
                     "length_ratio": float(np.mean(ratios)) if ratios else math.nan,
                     "unsafe": unsafe})
    return rows


COMPARISON_COLUMNS = [
    ("source", "depth source", ""), ("IoU", "occupied IoU", ".2f"),
    (lambda row: f"{row['found']}/{row['rooms']}", "plans", ""),
    ("length", "mean length m", ".2f"), ("length_ratio", "vs true", ".2f"),
    ("unsafe", "unsafe", "d"),
]
"""The columns of :func:`compare_plans`'s rows for :func:`course_lib.tables.format_table`."""
