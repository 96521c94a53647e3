"""A*, Dijkstra and BFS on grids against scipy's shortest paths on the same graph."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra as scipy_dijkstra

from course_lib.planning.problems import reachable, wall_grid
from course_lib.planning.search import (astar, breadth_first, consistency_violations,
                                        depth_first, dijkstra, distance_map, euclidean,
                                        grid_search, iterative_deepening, manhattan, octile,
                                        path_cost)


def scipy_distances(grid, start, connectivity=8, unit_costs=False):
    """Shortest-path lengths from ``start`` to every cell (float64), built independently:
    an edge between free neighbours, diagonals only when both side cells are free."""
    height, width = grid.shape
    rows, cols, costs = [], [], []
    moves = [(0, 1), (1, 0), (1, 1), (1, -1)] if connectivity == 8 else [(0, 1), (1, 0)]
    for r in range(height):
        for c in range(width):
            for dr, dc in moves:
                rr, cc = r + dr, c + dc
                if not (0 <= rr < height and 0 <= cc < width) or grid[r, c] or grid[rr, cc]:
                    continue
                if dr and dc and (grid[r + dr, c] or grid[r, c + dc]):
                    continue
                cost = 1.0 if (unit_costs or not (dr and dc)) else math.sqrt(2.0)
                rows += [r * width + c, rr * width + cc]
                cols += [rr * width + cc, r * width + c]
                costs += [cost, cost]
    graph = coo_matrix((costs, (rows, cols)), shape=(height * width,) * 2).tocsr()
    return scipy_dijkstra(graph, indices=start[0] * width + start[1]).reshape(height, width)


@st.composite
def grid_problems(draw):
    height, width = draw(st.integers(2, 10)), draw(st.integers(2, 10))
    density = draw(st.sampled_from([0.0, 0.2, 0.35, 0.5]))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    grid = rng.random((height, width)) < density
    start = (int(rng.integers(height)), int(rng.integers(width)))
    goal = (int(rng.integers(height)), int(rng.integers(width)))
    grid[start] = grid[goal] = False
    return grid, start, goal


def assert_valid_path(grid, path, start, goal, cost, connectivity=8):
    assert path[0] == start and path[-1] == goal
    for (r0, c0), (r1, c1) in zip(path, path[1:]):
        dr, dc = r1 - r0, c1 - c0
        assert max(abs(dr), abs(dc)) == 1 and (connectivity == 8 or abs(dr) + abs(dc) == 1)
        assert not grid[r1, c1]
        if dr and dc:
            assert not grid[r0 + dr, c0] and not grid[r0, c0 + dc], "corner cut"
    assert not grid[start]
    assert math.isclose(path_cost(path), cost, rel_tol=1e-12, abs_tol=1e-12)


@settings(max_examples=60, deadline=None)
@given(grid_problems())
def test_astar_cost_equals_scipy_shortest_path_and_path_is_valid(problem):
    grid, start, goal = problem
    truth = scipy_distances(grid, start)[goal]
    path, cost = astar(grid, start, goal)
    if math.isinf(truth):
        assert path == [] and math.isinf(cost)
    else:
        assert math.isclose(cost, truth, rel_tol=1e-9)
        assert_valid_path(grid, path, start, goal, cost)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("density", [0.2, 0.35])
@pytest.mark.parametrize("connectivity, heuristic",
                         [(8, "octile"), (4, "manhattan"), (4, "octile")])
def test_astar_cost_equals_scipy_on_larger_random_grids_and_path_is_valid(seed, density,
                                                                          connectivity, heuristic):
    rng = np.random.default_rng(seed)
    grid = rng.random((37, 53)) < density  # not square: rows and columns cannot be swapped
    start, goal = (int(rng.integers(37)), 0), (int(rng.integers(37)), 52)  # edge to edge
    grid[start] = grid[goal] = False
    truth = scipy_distances(grid, start, connectivity)[goal]
    result = grid_search(grid, start, goal, connectivity=connectivity, heuristic=heuristic)
    assert result.expanded == result.expanded_mask.sum()
    if math.isinf(truth):
        assert result.path == [] and math.isinf(result.cost)
    else:
        assert math.isclose(result.cost, truth, rel_tol=1e-9)
        assert_valid_path(grid, result.path, start, goal, result.cost, connectivity)
        assert all(result.expanded_mask[cell] for cell in result.path)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("heuristic, weight",
                         [("octile", 2.0), ("octile", 3.0), ("manhattan", 1.0)])
def test_inadmissible_search_on_larger_grids_returns_a_valid_path_of_the_cost_it_reports(
        seed, heuristic, weight):
    # w * h or Manhattan is inconsistent here: an expanded node can be reached more cheaply
    # later, and must not be re-parented then (its descendants' costs were computed from it).
    rng = np.random.default_rng(seed)
    grid = rng.random((60, 90)) < 0.3
    start, goal = (int(rng.integers(60)), 0), (int(rng.integers(60)), 89)
    grid[start] = grid[goal] = False
    optimal = scipy_distances(grid, start)[goal]
    result = grid_search(grid, start, goal, heuristic=heuristic, weight=weight)
    if math.isinf(optimal):
        assert result.path == [] and math.isinf(result.cost)
    else:
        assert optimal - 1e-9 <= result.cost
        assert heuristic != "octile" or result.cost <= weight * optimal + 1e-9
        assert_valid_path(grid, result.path, start, goal, result.cost)


def test_moves_do_not_wrap_around_the_grid_edges():
    # Cell (r, W - 1) and cell (r + 1, 0) are neighbours in r * W + c numbering, not on the grid.
    grid = np.zeros((4, 5), dtype=bool)
    grid[:, 2] = True
    for start, goal in (((1, 4), (2, 0)), ((1, 4), (1, 0)), ((2, 0), (1, 4)), ((0, 4), (3, 0))):
        for connectivity in (4, 8):
            assert astar(grid, start, goal, connectivity=connectivity) == ([], math.inf)


def test_named_heuristics_work_on_arrays_and_equal_their_definition():
    d_rows, d_cols = np.meshgrid(np.arange(-4, 5), np.arange(-6, 3), indexing="ij")
    for h, definition in ((octile, lambda r, c: max(r, c) + (math.sqrt(2) - 1) * min(r, c)),
                          (euclidean, lambda r, c: math.sqrt(r * r + c * c)),
                          (manhattan, lambda r, c: r + c)):
        expected = np.vectorize(definition)(np.abs(d_rows), np.abs(d_cols))
        np.testing.assert_allclose(h(d_rows, d_cols), expected, rtol=1e-15)
        assert math.isclose(h(-3, 2), definition(3, 2))


def test_a_heuristic_function_for_single_cells_gives_the_optimal_cost():
    def chebyshev(d_rows, d_cols):  # admissible; max() takes single numbers, not arrays
        return max(abs(d_rows), abs(d_cols))

    rng = np.random.default_rng(5)
    grid = rng.random((20, 30)) < 0.25
    grid[0, 0] = grid[19, 29] = False
    truth = scipy_distances(grid, (0, 0))[19, 29]
    path, cost = astar(grid, (0, 0), (19, 29), heuristic=chebyshev)
    assert math.isfinite(truth) and math.isclose(cost, truth, rel_tol=1e-9)
    assert_valid_path(grid, path, (0, 0), (19, 29), cost)


@settings(max_examples=30, deadline=None)
@given(grid_problems(), st.sampled_from(["euclidean", "zero"]))
def test_other_admissible_heuristics_and_dijkstra_find_the_same_cost(problem, heuristic):
    grid, start, goal = problem
    truth = scipy_distances(grid, start)[goal]
    costs = [astar(grid, start, goal, heuristic=heuristic)[1], dijkstra(grid, start, goal)[1]]
    for cost in costs:
        assert (math.isinf(cost) and math.isinf(truth)) or math.isclose(cost, truth, rel_tol=1e-9)


@settings(max_examples=30, deadline=None)
@given(grid_problems())
def test_four_connected_astar_and_bfs_match_scipy(problem):
    grid, start, goal = problem
    truth = scipy_distances(grid, start, connectivity=4)[goal]
    path, cost = astar(grid, start, goal, connectivity=4, heuristic="manhattan")
    bfs = breadth_first(grid, start, goal, connectivity=4)
    for found_path, found_cost in ((path, cost), (bfs.path, bfs.cost)):
        if math.isinf(truth):
            assert found_path == [] and math.isinf(found_cost)
        else:
            assert math.isclose(found_cost, truth, rel_tol=1e-9)
            assert_valid_path(grid, found_path, start, goal, found_cost, connectivity=4)


@settings(max_examples=30, deadline=None)
@given(grid_problems(), st.sampled_from([1.5, 3.0]))
def test_weighted_astar_is_at_most_weight_times_optimal(problem, weight):
    grid, start, goal = problem
    optimal = scipy_distances(grid, start)[goal]
    result = grid_search(grid, start, goal, weight=weight)
    if math.isinf(optimal):
        assert math.isinf(result.cost)
    else:
        assert optimal - 1e-9 <= result.cost <= weight * optimal + 1e-9
        assert_valid_path(grid, result.path, start, goal, result.cost)


def test_bfs_on_eight_connected_grid_minimises_moves_not_cost():
    grid = np.zeros((3, 6), dtype=bool)
    bfs = breadth_first(grid, (0, 0), (1, 5), connectivity=8)
    moves = scipy_distances(grid, (0, 0), unit_costs=True)[1, 5]
    assert len(bfs.path) - 1 == moves == 5
    assert bfs.cost >= astar(grid, (0, 0), (1, 5))[1] - 1e-12


def test_octile_is_the_exact_cost_on_an_empty_grid():
    grid = np.zeros((9, 13), dtype=bool)
    distances = scipy_distances(grid, (2, 3))
    rows, cols = np.indices(grid.shape)
    expected = np.vectorize(octile)(rows - 2, cols - 3)
    np.testing.assert_allclose(distances, expected, rtol=1e-12)


def test_unreachable_goal_behind_a_wall_gives_empty_path_and_inf():
    grid = np.zeros((8, 8), dtype=bool)
    grid[:, 4] = True
    assert astar(grid, (0, 0), (7, 7)) == ([], math.inf)
    assert dijkstra(grid, (0, 0), (7, 7)) == ([], math.inf)
    result = grid_search(grid, (0, 0), (7, 7))
    assert result.expanded == 32  # the whole left half, and nothing else
    assert result.expanded_mask[:, :4].all() and not result.expanded_mask[:, 4:].any()


def test_diagonal_between_two_blocked_corners_is_not_allowed():
    grid = np.array([[False, True], [True, False]])
    assert astar(grid, (0, 0), (1, 1)) == ([], math.inf)
    grid[0, 1] = False  # one side free: go round it, two side moves
    assert astar(grid, (0, 0), (1, 1)) == ([(0, 0), (0, 1), (1, 1)], 2.0)
    grid[1, 0] = False  # both sides free: the diagonal
    assert astar(grid, (0, 0), (1, 1)) == ([(0, 0), (1, 1)], pytest.approx(math.sqrt(2)))


def test_blocked_start_or_goal_is_unreachable():
    grid = np.zeros((4, 4), dtype=bool)
    grid[3, 3] = True
    assert astar(grid, (0, 0), (3, 3)) == ([], math.inf)
    assert astar(grid, (3, 3), (0, 0)) == ([], math.inf)
    assert grid_search(grid, (3, 3), (0, 0)).expanded == 0


def test_start_equal_to_goal_is_a_path_of_one_cell():
    grid = np.zeros((3, 4), dtype=bool)
    assert astar(grid, (1, 2), (1, 2)) == ([(1, 2)], 0.0)


def test_astar_expands_fewer_nodes_than_dijkstra_on_open_ground():
    grid = np.zeros((40, 40), dtype=bool)
    informed = grid_search(grid, (0, 0), (39, 39))
    blind = grid_search(grid, (0, 0), (39, 39), heuristic="zero")
    assert informed.cost == pytest.approx(blind.cost)
    assert informed.expanded == 40  # straight down the diagonal
    assert blind.expanded > 1000


def test_bad_grid_or_cell_raises_clear_error():
    with pytest.raises(ValueError, match="bool array"):
        astar(np.zeros((3, 3), dtype=int), (0, 0), (2, 2))
    with pytest.raises(ValueError, match="goal must be a cell"):
        astar(np.zeros((3, 3), dtype=bool), (0, 0), (3, 0))
    with pytest.raises(ValueError, match="connectivity"):
        astar(np.zeros((3, 3), dtype=bool), (0, 0), (2, 2), connectivity=6)


@settings(max_examples=20, deadline=None)
@given(grid_problems())
def test_distance_map_equals_scipy_everywhere(problem):
    grid, start, _ = problem
    np.testing.assert_allclose(distance_map(grid, start), scipy_distances(grid, start),
                               rtol=1e-12)


def test_octile_is_consistent_and_manhattan_is_not_on_eight_connected_grids():
    rng = np.random.default_rng(3)
    grid = rng.random((12, 15)) < 0.25
    rows, cols = np.indices(grid.shape)
    octile_map = np.vectorize(octile)(rows - 5, cols - 7)
    manhattan_map = np.abs(rows - 5) + np.abs(cols - 7)
    assert consistency_violations(octile_map, grid) == 0
    assert consistency_violations(manhattan_map, grid, connectivity=4) == 0
    # naive count: a free diagonal move where Manhattan drops by 2 > sqrt 2
    naive = 0
    for r in range(12):
        for c in range(15):
            for dr, dc in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                rr, cc = r + dr, c + dc
                if (0 <= rr < 12 and 0 <= cc < 15 and not grid[r, c] and not grid[rr, cc]
                        and not grid[rr, c] and not grid[r, cc]
                        and manhattan_map[r, c] > math.sqrt(2) + manhattan_map[rr, cc]):
                    naive += 1
    assert consistency_violations(manhattan_map, grid) == naive > 0


@settings(max_examples=40, deadline=None)
@given(grid_problems())
def test_four_connected_labelling_decides_eight_connected_reachability(problem):
    grid, start, goal = problem
    assert reachable(grid, start, goal) == math.isfinite(astar(grid, start, goal)[1])


def test_wall_grid_is_solvable_open_and_unsolvable_closed():
    grid, start, goal = wall_grid(60, seed=1)
    assert math.isfinite(astar(grid, start, goal)[1])
    closed, start, goal = wall_grid(60, seed=1, closed=True)
    assert closed[30].all() and astar(closed, start, goal) == ([], math.inf)


# --- depth-first search and iterative deepening (issue 26, item 5) --------------------------

@settings(max_examples=80, deadline=None)
@given(grid_problems(), st.sampled_from([4, 8]))
def test_dfs_and_iterative_deepening_reach_exactly_what_scipy_reaches(problem, connectivity):
    """Both are complete: a path exists exactly when scipy's independent graph reaches the goal.
    Iterative deepening's path has the fewest moves (scipy with unit costs); DFS's is valid,
    never shorter, and may be longer."""
    grid, start, goal = problem
    fewest = scipy_distances(grid, start, connectivity, unit_costs=True)[goal]
    deep, iddfs = (search(grid, start, goal, connectivity=connectivity)
                   for search in (depth_first, iterative_deepening))
    for result in (deep, iddfs):
        assert bool(result.path) == np.isfinite(fewest)
        if result.path:
            assert_valid_path(grid, result.path, start, goal, result.cost, connectivity)
    if np.isfinite(fewest):
        assert len(iddfs.path) - 1 == fewest
        assert len(deep.path) - 1 >= fewest


def test_dfs_takes_a_long_way_that_bfs_and_iterative_deepening_do_not():
    """On an open 9 x 9 grid from the centre to a neighbour: DFS dives down its first move
    (up) and sweeps the grid before it reaches the goal; the others take one move."""
    grid = np.zeros((9, 9), dtype=bool)
    start, goal = (4, 4), (4, 5)
    deep = depth_first(grid, start, goal)
    assert len(deep.path) - 1 > 10 and deep.expanded > 10
    assert len(iterative_deepening(grid, start, goal).path) - 1 == 1
    assert len(breadth_first(grid, start, goal).path) - 1 == 1


def test_iterative_deepening_searches_the_shallow_cells_again():
    """Its expansions are the sum over the limits: more than BFS's on the same problem, and
    exactly 1 + 5 + 13 = 19 for a goal two moves away on an open 4-connected grid (the cells
    within 0, 1 and 2 moves of the start, each limit expanding the diamond of its radius)."""
    grid = np.zeros((9, 9), dtype=bool)
    result = iterative_deepening(grid, (4, 4), (4, 6))
    bfs = breadth_first(grid, (4, 4), (4, 6))
    assert len(result.path) - 1 == 2
    # limits 0 and 1 expand all 1 and 5 cells; limit 2 stops as soon as it pops the goal
    assert 1 + 5 < result.expanded <= 1 + 5 + 13 and result.expanded > bfs.expanded
    far = iterative_deepening(grid, (4, 4), (8, 8))  # 8 moves: 9 limits, each a larger diamond
    assert len(far.path) - 1 == 8
    assert far.expanded > 4 * breadth_first(grid, (4, 4), (8, 8)).expanded


def test_iterative_deepening_stops_at_max_depth_and_on_unreachable_goals():
    grid = np.zeros((5, 5), dtype=bool)
    grid[:, 2] = True  # a wall across
    assert iterative_deepening(grid, (0, 0), (0, 4)).path == []
    assert depth_first(grid, (0, 0), (0, 4)).path == []
    open_grid = np.zeros((5, 5), dtype=bool)
    assert iterative_deepening(open_grid, (0, 0), (4, 4), max_depth=7).path == []
    assert len(iterative_deepening(open_grid, (0, 0), (4, 4), max_depth=8).path) == 9
