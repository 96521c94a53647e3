"""Grid planners on growing grids: ms per plan, expanded nodes, and how A*'s time grows.

Run as ``python benchmarks/planning.py [--sizes 125 250 500 1000] [--seed 0] [--repeats 3]
[--baseline-rev REV]``. The problem (``course_lib.planning.problems.wall_grid``): an n x n grid
with 20 % random obstacles and a wall across the middle row with a gap at its right end, planned
corner to corner. On the largest grid, A* is then timed against scipy's Dijkstra
(``scipy.sparse.csgraph.dijkstra`` on the same grid built as a sparse graph, edges costing 1 and
sqrt 2, no corner cutting), and the path costs must agree within 1e-9 relative;
``--baseline-rev`` also times ``astar`` of ``course_lib/planning/search.py`` as it was at a git
revision (loaded into a temporary module), to measure a change of the search. Then the
unreachable case (the wall closed): the search must exhaust the start's component before it can
answer ``([], inf)``, while a connected-component labelling answers in one vectorised pass.
Last, RRT and RRT* on notebook 08's continuous world. Timings are in wall-clock and in CPU time
of this process (``time.process_time``): on a machine shared with other jobs the CPU time is
what the planner itself costs. The table's are single runs; the comparison with scipy takes the
fastest of ``--repeats`` runs.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra as scipy_dijkstra

from course_lib.planning.problems import TIMING_COLUMNS, reachable, time_planners, wall_grid
from course_lib.tables import format_table
from course_lib.planning.sampling import free_space, path_length, rrt, rrt_star, shortcut_smooth
from course_lib.planning.search import astar, grid_search

WORLD_BOXES = np.array([[3.0, 0.0, 3.4, 7.0], [6.0, 3.0, 6.4, 10.0], [1.0, 8.0, 2.0, 9.0],
                        [7.5, 1.0, 9.0, 2.0], [4.5, 8.0, 5.5, 9.5]])  # notebook 08's world
ROBOT_RADIUS = 0.25  # metres, as in notebook 08


def timed(fn):
    """``(result, wall ms, CPU ms)`` of one call."""
    started, started_cpu = time.perf_counter(), time.process_time()
    result = fn()
    wall, cpu = time.perf_counter() - started, time.process_time() - started_cpu
    return result, 1000 * wall, 1000 * cpu


def fastest(fn, repeats: int):
    """:func:`timed` of the run with the least CPU time among ``repeats`` runs."""
    return min((timed(fn) for _ in range(repeats)), key=lambda run: run[2])


def scipy_grid_graph(grid: np.ndarray):
    """The 8-connected grid graph as a sparse matrix on flat indices ``r * W + c``, built
    independently of ``course_lib``: one entry per pair of free neighbours, cost 1 for a side
    move and sqrt 2 for a diagonal one when both cells it passes between are free."""
    height, width = grid.shape
    index, free = np.arange(grid.size).reshape(grid.shape), ~grid

    def span(step, n):  # the cells i with i + step in 0..n-1, and those i + step
        return slice(max(-step, 0), n - max(step, 0)), slice(max(step, 0), n - max(-step, 0))

    sources, targets, costs = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):  # each undirected edge once
        (rows, to_rows), (cols, to_cols) = span(dr, height), span(dc, width)
        edge = free[rows, cols] & free[to_rows, to_cols]
        if dr and dc:
            edge &= free[to_rows, cols] & free[rows, to_cols]  # no corner cutting
        sources.append(index[rows, cols][edge])
        targets.append(index[to_rows, to_cols][edge])
        costs.append(np.full(int(edge.sum()), math.sqrt(2.0) if dr and dc else 1.0))
    return coo_matrix((np.concatenate(costs), (np.concatenate(sources), np.concatenate(targets))),
                      shape=(grid.size, grid.size)).tocsr()


def search_module_at(revision: str):
    """``course_lib/planning/search.py`` as it was at a git revision, imported as a temporary
    module (for timing the search before a change against the search after it)."""
    root = Path(__file__).resolve().parent.parent
    source = subprocess.run(["git", "show", f"{revision}:course_lib/planning/search.py"],
                            cwd=root, check=True, capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "search_at_revision.py"
        path.write_text(source)
        spec = importlib.util.spec_from_file_location(path.stem, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
    return module


def compare_with_scipy(size: int, seed: int, repeats: int, baseline_rev: str | None) -> None:
    """A* (and the A* at ``baseline_rev``) against scipy's Dijkstra on one wall grid."""
    grid, start, goal = wall_grid(size, seed=seed)
    planners = {"A* octile (course_lib)": astar}
    if baseline_rev:
        planners[f"A* octile (search.py at {baseline_rev})"] = search_module_at(baseline_rev).astar
    print(f"\nA* against scipy's Dijkstra, {size} x {size} wall grid (seed {seed}), corner to "
          f"corner, fastest of {repeats} runs:")
    print(f"  {'planner':<40}{'wall s':>8}{'CPU s':>8}{'cost':>14}")
    costs = {}
    for name, plan in planners.items():
        (path, costs[name]), ms, cpu = fastest(lambda: plan(grid, start, goal), repeats)
        assert path[0] == start and path[-1] == goal
        print(f"  {name:<40}{ms / 1000:>8.3f}{cpu / 1000:>8.3f}{costs[name]:>14.6f}")
    graph, ms, cpu = fastest(lambda: scipy_grid_graph(grid), repeats)
    print(f"  {'scipy: building the sparse graph':<40}{ms / 1000:>8.3f}{cpu / 1000:>8.3f}")
    width = grid.shape[1]
    distances, ms, cpu = fastest(lambda: scipy_dijkstra(graph, directed=False,
                                                        indices=start[0] * width + start[1]),
                                 repeats)
    costs["scipy"] = float(distances[goal[0] * width + goal[1]])
    print(f"  {'scipy csgraph.dijkstra (to every cell)':<40}{ms / 1000:>8.3f}{cpu / 1000:>8.3f}"
          f"{costs['scipy']:>14.6f}")
    for name, cost in costs.items():
        assert math.isclose(cost, costs["scipy"], rel_tol=1e-9), (name, cost, costs["scipy"])
    print("  every path cost equals scipy's within 1e-9 relative")


def growth_exponent(sizes, times) -> float:
    """Least-squares slope of log(time) against log(n): time ~ n^k."""
    return float(np.polyfit(np.log(sizes), np.log(times), 1)[0])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[125, 250, 500, 1000])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3,
                        help="runs of each planner in the comparison with scipy (fastest kept)")
    parser.add_argument("--baseline-rev", default=None,
                        help="also time astar of search.py at this git revision")
    args = parser.parse_args()

    rows = time_planners(args.sizes, seed=args.seed)
    print("Reachable goal (20 % obstacles, a long wall), corner to corner:")
    print(format_table(rows, TIMING_COLUMNS))
    astar_ms = [row["cpu_ms"] for row in rows if row["planner"] == "A* octile"]
    print(f"\nA* octile CPU time grows as n^{growth_exponent(args.sizes, astar_ms):.2f} "
          f"(n^2 cells; the heap adds a log factor)")

    size = max(args.sizes)
    compare_with_scipy(size, args.seed, args.repeats, args.baseline_rev)

    print("\nUnreachable goal (the wall closed), largest grid:")
    grid, start, goal = wall_grid(size, seed=args.seed, closed=True)
    result, search_ms, search_cpu = timed(lambda: grid_search(grid, start, goal))
    answer, label_ms, label_cpu = timed(lambda: reachable(grid, start, goal))
    print(f"  A* octile: {search_ms:.0f} ms wall, {search_cpu:.0f} ms CPU, {result.expanded:,} "
          f"nodes expanded, path {result.path}, cost {result.cost}")
    print(f"  4-connected component labelling: {label_ms:.0f} ms wall, {label_cpu:.0f} ms CPU, "
          f"reachable = {answer}")

    print(f"\nRRT / RRT* on the 10 m x 10 m world of notebook 08 (robot radius {ROBOT_RADIUS} m):")
    is_free = free_space(WORLD_BOXES, (0, 0, 10, 10), margin=ROBOT_RADIUS)
    problem = dict(start=(1.0, 1.0), goal=(9.0, 9.0), bounds=(0, 0, 10, 10), step=0.8,
                   goal_tolerance=0.8, resolution=2 * ROBOT_RADIUS)
    print(f"  {'planner':<26}{'wall ms':>9}{'CPU ms':>9}{'nodes':>8}{'length m':>10}")
    for name, plan_fn, iters in (("RRT", rrt, 5000), ("RRT* 500 samples", rrt_star, 500),
                                 ("RRT* 3000 samples", rrt_star, 3000)):
        plan, ms, cpu = timed(lambda: plan_fn(is_free, max_iters=iters, seed=args.seed, **problem))
        print(f"  {name:<26}{ms:>9.0f}{cpu:>9.0f}{len(plan.nodes):>8}{plan.length:>10.2f}")
        if name == "RRT":
            smooth, ms, cpu = timed(lambda: shortcut_smooth(plan.path, is_free, 200, seed=args.seed,
                                                            resolution=2 * ROBOT_RADIUS))
            print(f"  {'RRT + 200 shortcuts':<26}{ms:>9.0f}{cpu:>9.0f}{'':>8}"
                  f"{path_length(smooth):>10.2f}")
    assert math.isinf(result.cost) and not answer


if __name__ == "__main__":
    main()
