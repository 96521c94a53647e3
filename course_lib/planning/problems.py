"""Test problems for the grid planners and a timing table of them (notebook 08, benchmarks).

The problem: an ``n x n`` grid with a fraction ``density`` of random blocked cells and a long
wall across its middle row, from the left edge to 90 % of the width, so that a plan from the
top-left to the bottom-right corner must find the gap at the wall's end. With
``closed=True`` the wall spans the whole row and the goal is unreachable.

Reachability shortcut: without corner cutting, a diagonal move needs both side cells free, so
it can be replaced by two side moves; two cells are therefore connected 8-wise exactly when
they are connected 4-wise, and one connected-component labelling (``scipy.ndimage.label``, a
single vectorised pass) tells whether a goal is reachable before any search runs.
"""

from __future__ import annotations

import time
from functools import partial
from typing import Callable

import numpy as np
from scipy import ndimage

from course_lib.planning.search import breadth_first, grid_search

__all__ = ["PLANNERS", "wall_grid", "reachable", "time_planners", "TIMING_COLUMNS"]

PLANNERS: dict[str, Callable] = {  # planner(grid, start, goal) -> SearchResult
    "BFS (fewest moves)": partial(breadth_first, connectivity=8),
    "Dijkstra": partial(grid_search, heuristic="zero"),
    "A* octile": partial(grid_search, heuristic="octile"),
    "A* Manhattan (inadmissible)": partial(grid_search, heuristic="manhattan"),
    "weighted A* (w = 2)": partial(grid_search, heuristic="octile", weight=2.0),
}


def wall_grid(size: int, density: float = 0.2, seed: int = 0,
              closed: bool = False) -> tuple[np.ndarray, tuple[int, int], tuple[int, int]]:
    """``(grid, start, goal)``: the module docstring's problem; the 3 x 3 corners are kept free.

    The random obstacles come from ``np.random.default_rng([seed, attempt])`` for
    ``attempt = 0, 1, ...``, the first draw whose goal is reachable through the gap (at 20 %
    obstacles, random cells now and then wall a corner off); ``closed=True`` then closes the gap.
    """
    if size < 8 or not 0 <= density < 1:
        raise ValueError(f"wall_grid expects size >= 8 and 0 <= density < 1, got size={size}, "
                         f"density={density}")
    start, goal = (0, 0), (size - 1, size - 1)
    for attempt in range(100):
        grid = np.random.default_rng([seed, attempt]).random((size, size)) < density
        grid[size // 2, :int(0.9 * size)] = True
        grid[:3, :3] = grid[-3:, -3:] = False
        if reachable(grid, start, goal):
            break
    else:
        raise ValueError(f"wall_grid found no solvable grid at density {density}")
    if closed:
        grid[size // 2] = True
    return grid, start, goal


def reachable(grid: np.ndarray, start, goal) -> bool:
    """Whether ``goal`` is reachable from ``start`` (8 moves without corner cutting), by
    4-connected component labelling (module docstring)."""
    labels, _ = ndimage.label(~grid)  # default structure: the 4-neighbourhood
    return bool(labels[tuple(start)] and labels[tuple(start)] == labels[tuple(goal)])


def time_planners(sizes, planners=None, density: float = 0.2, seed: int = 0,
                  closed: bool = False) -> list[dict]:
    """Run each planner once on :func:`wall_grid` of every size; one row per (size, planner).

    Rows hold ``size, planner, ms`` (wall-clock time of the call), ``cpu_ms`` (the process's CPU
    time, which other jobs on a busy machine do not inflate), ``expanded`` (nodes), ``cost`` and
    ``ratio`` (cost over Dijkstra's optimal cost when Dijkstra is among the planners).
    """
    planners = planners or PLANNERS
    rows = []
    for size in sizes:
        grid, start, goal = wall_grid(size, density, seed, closed)
        results = {}
        for name, planner in planners.items():
            started, started_cpu = time.perf_counter(), time.process_time()
            result = planner(grid, start, goal)
            results[name] = (1000 * (time.perf_counter() - started),
                             1000 * (time.process_time() - started_cpu), result)
        optimal = results["Dijkstra"][-1].cost if "Dijkstra" in results else float("nan")
        for name, (ms, cpu_ms, result) in results.items():
            rows.append({"size": size, "planner": name, "ms": ms, "cpu_ms": cpu_ms,
                         "expanded": result.expanded, "cost": result.cost,
                         "ratio": result.cost / optimal})
    return rows


TIMING_COLUMNS = [
    (lambda row: f"{row['size']} x {row['size']}", "grid", ""), ("planner", "planner", ""),
    ("ms", "wall ms", ".1f"), ("cpu_ms", "CPU ms", ".1f"), ("expanded", "expanded", ",d"),
    ("cost", "cost", ".1f"), ("ratio", "cost/opt", ".3f"),
]
"""The columns of :func:`time_planners`'s rows for :func:`course_lib.tables.format_table`."""
