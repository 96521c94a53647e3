"""Shortest paths on an occupancy grid: breadth-first search, Dijkstra and A*; depth-first search
and iterative deepening, for what they do and do not guarantee.

The grid is a graph. Cell ``(row, col)`` is a node; it is blocked where ``grid[row, col]`` is
True. With ``connectivity=4`` a cell links to its four side neighbours at cost 1; with
``connectivity=8`` also to its four diagonal neighbours at cost ``sqrt(2)``, but a diagonal
move is allowed only when both cells it passes between are free (no *corner cutting*: a robot
cannot squeeze between two blocked cells that touch at a corner).

A* (Hart, Nilsson & Raphael, "A Formal Basis for the Heuristic Determination of Minimum Cost
Paths", IEEE Trans. SSC 1968) expands the open node of smallest

.. math:: f(n) = g(n) + w\\,h(n),

where ``g`` is the cost from the start and ``h`` estimates the cost to the goal. With ``w = 1``
and an *admissible* ``h`` (never above the true remaining cost) the first time the goal is
expanded its cost is optimal; a *consistent* ``h`` (``h(n) <= c(n, m) + h(m)`` for every edge)
also means no node is expanded twice. ``h = 0`` is Dijkstra's algorithm. For 8-connected grids
the exact cost of an obstacle-free move of ``dr`` rows and ``dc`` columns is the *octile*
distance

.. math:: h_{oct} = \\max(|dr|, |dc|) + (\\sqrt 2 - 1) \\min(|dr|, |dc|),

admissible and consistent; the Manhattan distance ``|dr| + |dc|`` overestimates diagonal moves
there, so it is inadmissible and may return a longer path after fewer expansions.

The open set is a binary heap (``heapq``): ``O(log n)`` per push and pop, where a linear scan
for the smallest ``f`` would cost ``O(n)`` per expansion. Stale heap entries (a node pushed
again with a smaller ``g``) are skipped when popped ("lazy deletion"). Among equal ``f`` the
node with the larger ``g`` (nearer the goal) goes first, which saves expansions on open ground.

In the code, cell ``(r, c)`` of an ``H x W`` grid is the number ``r * W + c``: the heap holds
``(f, -g, number)``, and ``g``, the parents and the expanded set are flat lists. The moves
allowed out of every cell (its edges) and the heuristic of every cell are computed once with
numpy, so the search loop only looks them up (``benchmarks/planning.py`` times it against
scipy's Dijkstra, which is written in C).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from heapq import heappop, heappush
from typing import Callable

import numpy as np

__all__ = ["SQRT2", "Cell", "octile", "euclidean", "manhattan", "zero", "HEURISTICS",
           "SearchResult", "grid_search", "astar", "dijkstra", "breadth_first", "depth_first",
           "iterative_deepening", "path_cost", "distance_map", "consistency_violations"]

SQRT2 = math.sqrt(2.0)
Cell = tuple[int, int]


def octile(delta_rows, delta_cols):
    """Octile distance ``max + (sqrt 2 - 1) min`` of ``|dr|, |dc|``: exact without obstacles.

    Like the other heuristics it works elementwise on numpy arrays of offsets as well."""
    dr, dc = np.abs(delta_rows), np.abs(delta_cols)
    return np.maximum(dr, dc) + (SQRT2 - 1.0) * np.minimum(dr, dc)


def euclidean(delta_rows, delta_cols):
    """Straight-line distance ``sqrt(dr^2 + dc^2)``: admissible, weaker than octile on grids."""
    return np.hypot(delta_rows, delta_cols)


def manhattan(delta_rows, delta_cols):
    """``|dr| + |dc|``: exact on 4-connected grids, inadmissible on 8-connected ones."""
    return np.abs(delta_rows) + np.abs(delta_cols)


def zero(delta_rows, delta_cols):
    """``h = 0``: A* becomes Dijkstra's algorithm."""
    return 0.0


HEURISTICS: dict[str, Callable[[int, int], float]] = {
    "octile": octile, "euclidean": euclidean, "manhattan": manhattan, "zero": zero}


@dataclass
class SearchResult:
    """What a grid search found, and how much work it took.

    Attributes:
        path: cells ``(row, col)`` from start to goal, both included; ``[]`` if unreachable.
        cost: sum of the move costs along ``path`` (1 and ``sqrt 2``); ``inf`` if unreachable.
        expanded: number of nodes taken off the open set and expanded.
        expanded_mask: ``(H, W)`` bool, True at the expanded cells.
    """

    path: list[Cell]
    cost: float
    expanded: int
    expanded_mask: np.ndarray


def _moves(connectivity: int) -> list[tuple[int, int, float]]:
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
    sides = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0)]
    diagonals = [(-1, -1, SQRT2), (-1, 1, SQRT2), (1, -1, SQRT2), (1, 1, SQRT2)]
    return sides + (diagonals if connectivity == 8 else [])


def _allowed_moves(grid: np.ndarray, delta_row: int, delta_col: int) -> np.ndarray:
    """``(H, W)`` bool, True at the cells from which the move ``(dr, dc)`` is an edge: the cell
    and the cell it moves to are free and inside the grid, and a diagonal move also needs both
    cells it passes between free (no corner cutting)."""
    height, width = grid.shape
    free = np.pad(~grid, 1, constant_values=False)  # outside the grid counts as blocked

    def free_at(row_step, col_step):  # at (r, c): is cell (r + row_step, c + col_step) free?
        return free[1 + row_step:1 + row_step + height, 1 + col_step:1 + col_step + width]

    allowed = free_at(0, 0) & free_at(delta_row, delta_col)
    if delta_row and delta_col:
        allowed &= free_at(delta_row, 0) & free_at(0, delta_col)
    return allowed


def _edges(grid: np.ndarray, connectivity: int) -> list[tuple[tuple[int, float], ...]]:
    """The grid graph as adjacency lists on flat cell indices ``i = r * W + c``: ``edges[i]``
    holds ``(j - i, cost)`` for every move ``i -> j`` allowed out of cell ``i``.

    With 8 moves a cell has one of only ``2^8`` different lists, so numpy gives each cell a
    code whose bit ``k`` says whether move ``k`` of :func:`_moves` is allowed, and the cells
    of one code share one list.
    """
    width = grid.shape[1]
    moves = _moves(connectivity)
    codes = np.zeros(grid.size, dtype=np.intp)
    for bit, (dr, dc, _) in enumerate(moves):
        codes |= _allowed_moves(grid, dr, dc).ravel().astype(np.intp) << bit
    lists = np.empty(2 ** len(moves), dtype=object)
    for code in range(len(lists)):
        lists[code] = tuple((dr * width + dc, cost) for bit, (dr, dc, cost) in enumerate(moves)
                            if code >> bit & 1)
    return lists[codes].tolist()


def _heuristic_map(h: Callable, shape: tuple[int, int], goal: Cell) -> np.ndarray:
    """``h(row - goal_row, col - goal_col)`` at every cell, ``(H, W)`` float64, in one call on
    numpy arrays of offsets (``h = 0`` is broadcast)."""
    delta_rows = np.arange(shape[0])[:, None] - goal[0]
    delta_cols = np.arange(shape[1])[None, :] - goal[1]
    return np.broadcast_to(np.asarray(h(delta_rows, delta_cols), dtype=np.float64), shape)


def _best_first(edges, h_map: list[float], source: int, target: int):
    """Best-first search on flat cell indices: expand the open node of smallest
    ``f = g + h_map``, ties to the larger ``g``, until ``target`` is expanded (``target = -1``:
    until the open set is empty). ``edges`` as :func:`_edges`.

    Returns ``(g, parent, closed, expanded)``: lists over the cells of the cost from
    ``source`` (``inf`` where not reached) and the previous cell on that path (``-1`` where
    none), the expanded cells (a bytearray, 1 = expanded) and their number.
    """
    size = len(edges)
    g_cost, parent, closed = [math.inf] * size, [-1] * size, bytearray(size)
    g_cost[source] = 0.0
    open_heap = [(h_map[source], -0.0, source)]  # (f, -g, cell): a tie in f goes to larger g
    expanded = 0
    while open_heap:
        _, minus_g, node = heappop(open_heap)
        if closed[node]:
            continue  # a stale entry: the node was reached more cheaply and expanded already
        closed[node] = 1
        expanded += 1
        if node == target:
            break
        for offset, cost in edges[node]:
            neighbour = node + offset
            if not closed[neighbour]:
                g = cost - minus_g
                if g < g_cost[neighbour]:
                    g_cost[neighbour], parent[neighbour] = g, node
                    heappush(open_heap, (g + h_map[neighbour], -g, neighbour))
    return g_cost, parent, closed, expanded


def _path_to(target: int, parent: list[int], width: int) -> list[Cell]:
    """The cells ``(row, col)`` from the start to ``target``, following ``parent`` back."""
    path, node = [], target
    while node != -1:
        path.append(divmod(node, width))
        node = parent[node]
    return path[::-1]


def _check_query(grid, start, goal) -> np.ndarray:
    grid = np.asarray(grid)
    if grid.ndim != 2 or grid.dtype != bool:
        raise ValueError(f"planning expects grid as a bool array (H, W), True = blocked; got "
                         f"dtype {grid.dtype} and shape {grid.shape}")
    for name, cell in (("start", start), ("goal", goal)):
        if len(cell) != 2 or not (0 <= cell[0] < grid.shape[0] and 0 <= cell[1] < grid.shape[1]):
            raise ValueError(f"{name} must be a cell (row, col) inside the grid of shape "
                             f"{grid.shape}, got {cell}")
    return grid


def grid_search(grid, start: Cell, goal: Cell, *, connectivity: int = 8,
                heuristic: str | Callable = "octile", weight: float = 1.0) -> SearchResult:
    """Best-first search with ``f = g + weight * h`` on the grid graph (module docstring).

    Cell ``(r, c)`` is the node ``r * W + c``; the heuristic of every cell and the moves allowed
    out of every cell are computed once, with numpy, so that the loop only looks them up.

    Args:
        grid: ``(H, W)`` bool, True = blocked.
        start, goal: cells ``(row, col)``; a blocked start or goal is unreachable.
        connectivity: 4 or 8 (8 moves without corner cutting).
        heuristic: a name of :data:`HEURISTICS` (evaluated on the whole grid at once) or a
            function ``h(d_rows, d_cols)`` of the offset from a cell to the goal, in cells
            (called once per cell).
        weight: ``w`` in ``f = g + w h``; ``w > 1`` (weighted A*) expands fewer nodes and
            returns a path at most ``w`` times the optimum when ``h`` is admissible.

    Returns:
        a :class:`SearchResult`.
    """
    grid = _check_query(grid, start, goal)
    edges = _edges(grid, connectivity)
    if isinstance(heuristic, str):
        h = HEURISTICS[heuristic]  # numpy functions: the whole grid in one call
    else:
        h = np.vectorize(heuristic, otypes=[float])  # your function: one call per cell
    h_map = (weight * _heuristic_map(h, grid.shape, goal)).ravel().tolist()
    if grid[tuple(start)] or grid[tuple(goal)]:
        return SearchResult([], math.inf, 0, np.zeros(grid.shape, dtype=bool))
    height, width = grid.shape
    source, target = start[0] * width + start[1], goal[0] * width + goal[1]
    g_cost, parent, closed, expanded = _best_first(edges, h_map, source, target)
    expanded_mask = np.frombuffer(closed, dtype=np.uint8).reshape(grid.shape).astype(bool)
    if not closed[target]:
        return SearchResult([], math.inf, expanded, expanded_mask)
    return SearchResult(_path_to(target, parent, width), g_cost[target], expanded, expanded_mask)


def astar(grid, start: Cell, goal: Cell, *, connectivity: int = 8,
          heuristic: str | Callable = "octile") -> tuple[list[Cell], float]:
    """A* shortest path: ``(path, cost)``, or ``([], inf)`` when the goal is unreachable.

    It expands the open cell of smallest ``f = g + h``: ``g`` the cost from ``start``, ``h``
    the heuristic's estimate of the cost to ``goal``, by default the octile distance
    ``max(|dr|, |dc|) + (sqrt 2 - 1) min(|dr|, |dc|)`` (module docstring).
    ``grid (H, W)`` bool (True = blocked); ``start``, ``goal`` cells ``(row, col)``; moves cost 1
    (sides) and ``sqrt 2`` (diagonals, no corner cutting). The path is optimal when the
    heuristic is admissible (``"octile"``, ``"euclidean"``, ``"zero"``). :func:`grid_search`
    returns the same search with its expanded nodes.
    """
    result = grid_search(grid, start, goal, connectivity=connectivity, heuristic=heuristic)
    return result.path, result.cost


def dijkstra(grid, start: Cell, goal: Cell, *, connectivity: int = 8,
             heuristic: str | Callable = "zero") -> tuple[list[Cell], float]:
    """Dijkstra's shortest path (A* with ``h = 0``), the same signature and result as
    :func:`astar`; ``heuristic`` is accepted for that symmetry and must stay ``"zero"``."""
    if heuristic not in ("zero", zero):
        raise ValueError(f"dijkstra searches without a heuristic; got heuristic={heuristic!r}, "
                         f"use astar for one")
    return astar(grid, start, goal, connectivity=connectivity, heuristic="zero")


def breadth_first(grid, start: Cell, goal: Cell, *, connectivity: int = 4) -> SearchResult:
    """Breadth-first search: the path with the fewest *moves* (not the cheapest in metres).

    A FIFO queue visits cells in order of their number of moves from the start, so BFS is
    optimal when every move costs the same (4-connected grids) but not when diagonals cost
    ``sqrt 2``. ``cost`` is the path's length in move costs (1 and ``sqrt 2``); ``expanded``
    counts the cells taken off the queue.
    """
    grid = _check_query(grid, start, goal)
    moves = _moves(connectivity)
    parent = {tuple(start): None}
    expanded_mask = np.zeros(grid.shape, dtype=bool)
    queue = deque([tuple(start)] if not (grid[start] or grid[goal]) else [])
    expanded = 0
    while queue:
        cell = queue.popleft()
        expanded_mask[cell] = True
        expanded += 1
        if cell == tuple(goal):
            path = _walk_back(cell, parent)
            return SearchResult(path, path_cost(path), expanded, expanded_mask)
        for neighbour in _neighbours(grid, cell, moves):
            if neighbour not in parent:
                parent[neighbour] = cell
                queue.append(neighbour)
    return SearchResult([], math.inf, expanded, expanded_mask)


def _neighbours(grid: np.ndarray, cell: Cell, moves) -> list[Cell]:
    """The free cells one allowed move away from ``cell`` (inside the grid, no corner cutting)."""
    height, width = grid.shape
    row, col = cell
    found = []
    for dr, dc, _ in moves:
        r, c = row + dr, col + dc
        if not (0 <= r < height and 0 <= c < width) or grid[r, c]:
            continue
        if dr and dc and (grid[row + dr, col] or grid[row, col + dc]):
            continue
        found.append((r, c))
    return found


def _walk_back(goal: Cell, parent: dict) -> list[Cell]:
    """The path from the start (whose parent is ``None``) to ``goal`` through ``parent``."""
    path = [goal]
    while parent[path[-1]] is not None:
        path.append(parent[path[-1]])
    return path[::-1]


def depth_first(grid, start: Cell, goal: Cell, *, connectivity: int = 4) -> SearchResult:
    """Depth-first search: a LIFO stack follows one branch as deep as it goes before it backs up.

    Each cell is expanded at most once (a visited set), so on a finite grid DFS finds a path
    whenever one exists (it is *complete*), in ``O(cells)`` time. It is not *optimal*: the path
    is whatever branch reached the goal first, often far longer than the fewest moves. Its
    memory is the stack (the cells waiting, up to all of them), not better than BFS on a grid.
    ``expanded`` counts the cells taken off the stack and expanded.
    """
    grid = _check_query(grid, start, goal)
    moves = _moves(connectivity)
    start, goal = tuple(start), tuple(goal)
    parent: dict = {}
    expanded_mask = np.zeros(grid.shape, dtype=bool)
    stack = [(start, None)] if not (grid[start] or grid[goal]) else []
    while stack:
        cell, came_from = stack.pop()
        if cell in parent:
            continue  # reached before along another branch
        parent[cell] = came_from
        expanded_mask[cell] = True
        if cell == goal:
            path = _walk_back(goal, parent)
            return SearchResult(path, path_cost(path), len(parent), expanded_mask)
        # pushed in reverse, so that the first move of _moves is tried first
        stack.extend((n, cell) for n in reversed(_neighbours(grid, cell, moves))
                     if n not in parent)
    return SearchResult([], math.inf, len(parent), expanded_mask)


def iterative_deepening(grid, start: Cell, goal: Cell, *, connectivity: int = 4,
                        max_depth: int | None = None) -> SearchResult:
    """Iterative deepening: depth-first searches limited to ``L = 0, 1, 2, ...`` moves.

    The first limit at which the goal is reached is its number of moves from the start, so the
    path has the fewest moves, as breadth-first search's (optimal when moves cost the same),
    while one search holds only its current branch. Within one limit a cell is searched again
    only when reached by fewer moves than before (on a grid, a path that may revisit cells
    would make a limited DFS exponential). The price: every limit searches the shallow cells
    again, so ``expanded`` (the sum over all limits) is several times BFS's. Stops at
    ``max_depth`` moves (default: the number of free cells, beyond which no path can exist).
    """
    grid = _check_query(grid, start, goal)
    moves = _moves(connectivity)
    start, goal = tuple(start), tuple(goal)
    expanded_mask = np.zeros(grid.shape, dtype=bool)
    if grid[start] or grid[goal]:
        return SearchResult([], math.inf, 0, expanded_mask)
    limit_max = int((~grid).sum()) if max_depth is None else max_depth
    expanded = 0
    for limit in range(limit_max + 1):
        moves_to, parent, stack, deepest = {start: 0}, {start: None}, [start], 0
        while stack:
            cell = stack.pop()
            expanded += 1
            expanded_mask[cell] = True
            if cell == goal:
                path = _walk_back(goal, parent)
                return SearchResult(path, path_cost(path), expanded, expanded_mask)
            depth = moves_to[cell]
            deepest = max(deepest, depth)
            if depth == limit:
                continue
            for n in reversed(_neighbours(grid, cell, moves)):
                if depth + 1 < moves_to.get(n, math.inf):
                    moves_to[n], parent[n] = depth + 1, cell
                    stack.append(n)
        if deepest < limit:
            break  # every reachable cell was within the limit: the goal is unreachable
    return SearchResult([], math.inf, expanded, expanded_mask)


def path_cost(path) -> float:
    """Sum of move costs along a cell path: 1 per side move, ``sqrt 2`` per diagonal move."""
    steps = np.abs(np.diff(np.asarray(path, dtype=np.int64).reshape(-1, 2), axis=0))
    return float(np.where(steps.sum(axis=1) == 2, SQRT2, 1.0).sum()) if len(steps) else 0.0


def distance_map(grid, source: Cell, *, connectivity: int = 8) -> np.ndarray:
    """Cost of the shortest path from ``source`` to every cell, ``(H, W)`` float64 (``inf``
    where unreachable or blocked): Dijkstra's algorithm run until the heap is empty.

    The map from the goal is the true cost-to-go ``h*``, against which a heuristic is checked:
    admissible means ``h <= h*`` everywhere.
    """
    grid = _check_query(grid, source, source)
    if grid[tuple(source)]:
        return np.full(grid.shape, math.inf)
    height, width = grid.shape
    no_heuristic = [0.0] * (height * width)
    g_cost, *_ = _best_first(_edges(grid, connectivity), no_heuristic,
                             source[0] * width + source[1], -1)
    return np.array(g_cost).reshape(grid.shape)


def consistency_violations(h_map, grid, *, connectivity: int = 8, tol: float = 1e-9) -> int:
    """Number of moves ``n -> m`` between free cells with ``h(n) > c(n, m) + h(m) + tol``.

    ``h_map (H, W)`` holds the heuristic of every cell (towards one goal); a consistent
    heuristic has none. Moves follow the grid's rules (diagonals without corner cutting).
    """
    h_map, grid = np.asarray(h_map, dtype=np.float64), np.asarray(grid, dtype=bool)
    if h_map.shape != grid.shape:
        raise ValueError(f"h_map {h_map.shape} and grid {grid.shape} must have the same shape")
    count = 0
    for dr, dc, cost in _moves(connectivity):
        rows, cols = np.nonzero(_allowed_moves(grid, dr, dc))  # the moves n -> m of this step
        count += int(np.sum(h_map[rows, cols] > cost + h_map[rows + dr, cols + dc] + tol))
    return count
