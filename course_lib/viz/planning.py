"""Plans drawn: grids with expanded nodes and paths, RRT trees, occupancy seen from depth,
a ground path drawn back onto the camera image, and weighted A* to explore with a slider.

Every grid is drawn with ``origin="lower"`` so that rows (``y`` or forward ``z``) go up, with a
legend for its categorical colours (free, blocked, unknown, expanded) instead of a colour bar.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap
from matplotlib.patches import Patch, Rectangle

from course_lib.planning.search import grid_search
from course_lib.viz.images import to_numpy_image

__all__ = ["STATE_COLOURS", "show_grid_search", "draw_obstacles", "show_tree", "show_roadmap",
           "show_occupancy", "show_drive_frame", "explore_drive",
           "show_path_on_image", "plot_length_curves", "explore_weighted_astar"]

STATE_COLOURS = {"free": "#ffffff", "unknown": "#b8b8b8", "blocked": "#202020",
                 "inflated": "#7a6a9a", "expanded": "#9ecae1"}


def _legend(axis, names, below: bool = False) -> None:
    """Patches for the grid's colours, inside the top-left corner or below the axes."""
    handles = [Patch(facecolor=STATE_COLOURS[name], edgecolor="grey", label=name)
               for name in names]
    if below:
        axis.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.01),
                    ncol=len(names), fontsize=7, frameon=False)
    else:
        axis.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.85)


def show_grid_search(axis, grid, result=None, start=None, goal=None, extent=None,
                     title: str = "") -> None:
    """A bool grid (True = blocked) with the search's expanded cells and its path.

    ``result``: a :class:`course_lib.planning.search.SearchResult` (or ``None``); ``extent``:
    ``(left, right, bottom, top)`` in metres, else cell units. Cells ``(row, col)`` are drawn at
    their centres.
    """
    height, width = grid.shape
    extent = extent or (-0.5, width - 0.5, -0.5, height - 0.5)
    state = grid.astype(int)
    names = ["free", "blocked"]
    if result is not None:
        state = np.where(result.expanded_mask & ~grid, 2, state)
        names.append("expanded")
    colours = ListedColormap([STATE_COLOURS[name] for name in ("free", "blocked", "expanded")])
    axis.imshow(state, origin="lower", extent=extent, cmap=colours, vmin=0, vmax=2,
                interpolation="nearest")
    cell_x, cell_y = (extent[1] - extent[0]) / width, (extent[3] - extent[2]) / height

    def centres(cells):
        cells = np.asarray(cells, dtype=float).reshape(-1, 2)
        return extent[0] + (cells[:, 1] + 0.5) * cell_x, extent[2] + (cells[:, 0] + 0.5) * cell_y

    if result is not None and result.path:
        axis.plot(*centres(result.path), color="tab:red", linewidth=2, label="path")
    for cell, marker, label in ((start, "o", "start"), (goal, "*", "goal")):
        if cell is not None:
            axis.plot(*centres([cell]), marker, color="tab:green", markersize=9,
                      markeredgecolor="black", label=label)
    axis.set_title(title, fontsize=9)
    axis.set_xticks([])
    axis.set_yticks([])
    _legend(axis, names, below=True)


def draw_obstacles(axis, boxes, margin: float = 0.0) -> None:
    """Rectangles ``(x0, y0, x1, y1)`` in black, and their grown outline when ``margin > 0``."""
    for x0, y0, x1, y1 in np.asarray(boxes).reshape(-1, 4):
        axis.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=STATE_COLOURS["blocked"]))
        if margin > 0:
            axis.add_patch(Rectangle((x0 - margin, y0 - margin), x1 - x0 + 2 * margin,
                                     y1 - y0 + 2 * margin, fill=False, linestyle=":",
                                     edgecolor="grey"))


def show_tree(axis, plan, boxes, bounds, start, goal, title: str = "", smooth=None,
              margin: float = 0.0) -> None:
    """An RRT / RRT* tree (thin grey edges), its path (red) and a smoothed path (blue)."""
    draw_obstacles(axis, boxes, margin)
    nodes, parents = plan.nodes, plan.parents
    has_parent = parents >= 0
    edges = np.stack([nodes[has_parent], nodes[parents[has_parent]]], axis=1)
    axis.add_collection(LineCollection(edges, colors="0.6", linewidths=0.5))
    if len(plan.path):
        axis.plot(*plan.path.T, color="tab:red", linewidth=2,
                  label=f"path {plan.length:.2f} m")
    if smooth is not None:
        length = float(np.linalg.norm(np.diff(smooth, axis=0), axis=1).sum())
        axis.plot(*smooth.T, color="tab:blue", linewidth=2, label=f"smoothed {length:.2f} m")
    axis.plot(*start, "o", color="tab:green", markeredgecolor="black", markersize=8)
    axis.plot(*goal, "*", color="tab:green", markeredgecolor="black", markersize=12)
    axis.set(xlim=(bounds[0], bounds[2]), ylim=(bounds[1], bounds[3]), aspect="equal")
    axis.set_title(title, fontsize=9)
    axis.legend(loc="lower right", fontsize=7)


def show_roadmap(axis, roadmap, boxes, bounds, queries: dict, title: str = "",
                 margin: float = 0.0) -> None:
    """A PRM (thin grey edges, its nodes as dots) and the paths of several queries,
    ``queries = {label: (start, goal, path (K, 2))}``, one colour each."""
    draw_obstacles(axis, boxes, margin)
    axis.add_collection(LineCollection(roadmap.nodes[roadmap.edges], colors="0.75", linewidths=0.3))
    axis.plot(*roadmap.nodes.T, ".", color="0.5", markersize=2)
    for colour, (label, (start, goal, path)) in zip(plt.cm.tab10.colors, queries.items()):
        if len(path):
            length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
            axis.plot(*np.asarray(path).T, color=colour, linewidth=2, label=f"{label}: {length:.2f} m")
        axis.plot(*start, "o", color=colour, markeredgecolor="black", markersize=7)
        axis.plot(*goal, "*", color=colour, markeredgecolor="black", markersize=11)
    axis.set(xlim=(bounds[0], bounds[2]), ylim=(bounds[1], bounds[3]), aspect="equal")
    axis.set_title(title, fontsize=9)
    axis.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=len(queries), fontsize=7)


def show_occupancy(axis, grid, blocked=None, path=None, goal=None, title: str = "") -> None:
    """An :class:`course_lib.planning.occupancy.OccupancyGrid` seen from above (camera at the
    bottom centre, looking up), the inflated cells of ``blocked`` and a cell path."""
    state = np.full(grid.occupied.shape, 1)  # unknown
    state[grid.free] = 0
    names = ["free", "unknown", "blocked"]
    if blocked is not None:
        state[blocked & ~grid.occupied] = 3
        names.append("inflated")
    state[grid.occupied] = 2
    colours = ListedColormap([STATE_COLOURS[n] for n in ("free", "unknown", "blocked",
                                                          "inflated")])
    axis.imshow(state, origin="lower", extent=grid.extent(), cmap=colours, vmin=0, vmax=3,
                interpolation="nearest")
    if path:
        axis.plot(*grid.to_ground(path).T, color="tab:red", linewidth=2, label="A* path")
    axis.plot(0, 0, "^", color="tab:green", markeredgecolor="black", markersize=9)
    if goal is not None:
        axis.plot(*grid.to_ground([goal])[0], "*", color="tab:green", markeredgecolor="black",
                  markersize=12)
    seen_columns = np.flatnonzero((grid.free | grid.occupied).any(axis=0))
    if len(seen_columns):  # show the seen part of the floor, not the whole square
        x = grid.bounds[0] + grid.cell * np.array([seen_columns[0], seen_columns[-1] + 1])
        axis.set_xlim(x[0] - 0.5, x[1] + 0.5)
    axis.set(xlabel="x (m, right)", ylabel="z (m, forward)", aspect="equal")
    axis.set_title(title, fontsize=9)
    _legend(axis, names)


def show_path_on_image(axis, image, pixels, depth, seen=None, title: str = "") -> None:
    """The camera image ``(3, H, W)`` with a ground path's pixels ``(K, 2)`` drawn over it: the
    points of depth ``(K,)`` > 0 (in front of the camera), solid where ``seen (K,)`` (the floor
    is visible there) and dashed where something nearer hides the floor."""
    axis.imshow(to_numpy_image(image))
    height, width = image.shape[-2:]
    front = depth > 0
    seen = np.ones(len(pixels), dtype=bool) if seen is None else np.asarray(seen)
    axis.plot(*pixels[front].T, color="tab:red", linewidth=1.5, linestyle="--",
              label="behind something nearer")
    visible = np.where((seen & front)[:, None], pixels, np.nan)  # gaps where hidden
    axis.plot(*visible.T, color="tab:red", linewidth=3, label="on the seen floor")
    if not seen[front].all():
        axis.legend(loc="upper right", fontsize=7)
    axis.set(xlim=(-0.5, width - 0.5), ylim=(height - 0.5, -0.5))
    axis.set_title(title, fontsize=9)
    axis.axis("off")


def plot_length_curves(runs: dict, reference: float | None = None, end: int | None = None,
                       axis=None, title: str = "best path length vs samples"):
    """Best path length against samples drawn, one colour per planner.

    ``runs``: ``{planner: [history, ...]}``, each history ``[(iteration, length), ...]`` as in
    :class:`course_lib.planning.sampling.TreePlan`. A run that stopped at its first path (RRT)
    is one marker; a run that kept improving (RRT*) is a step curve, drawn on to ``end``.
    ``reference``: a horizontal line (e.g. the grid optimum).
    """
    if axis is None:
        _, axis = plt.subplots(figsize=(6, 3.6))
    for (planner, histories), colour in zip(runs.items(), plt.rcParams["axes.prop_cycle"]):
        colour = colour["color"]
        for k, history in enumerate(histories):
            label = planner if k == 0 else None
            its, lengths = zip(*history) if history else ((), ())
            if len(history) == 1:
                axis.plot(its, lengths, "o", color=colour, label=label)
            elif history:
                its, lengths = list(its) + [end or its[-1]], list(lengths) + [lengths[-1]]
                axis.step(its, lengths, where="post", color=colour, alpha=0.8, label=label)
    if reference is not None:
        axis.axhline(reference, color="black", linestyle="--", linewidth=1,
                     label=f"A* on 5 cm cells ({reference:.2f} m)")
    axis.set(xlabel="samples drawn", ylabel="path length (m)", title=title)
    axis.legend(fontsize=7)
    return axis


def explore_weighted_astar(grid, start, goal, *, weight: float = 1.0,
                           sweep=(1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0)):
    """Weighted A* at ``weight`` against A* (``w = 1``), with the octile heuristic ``h``:

    .. math:: f(n) = g(n) + w\\, h(n), \\qquad C_w \\le w\\, C^* \\ \\text{for an admissible } h.

    A larger ``w`` pulls the search towards the goal: fewer expanded cells, a path that may be
    longer (never by more than the factor ``w``). Left: the search at ``weight``
    (:func:`show_grid_search`); right: expanded cells and path cost over the optimum for every
    ``w`` of ``sweep`` (:func:`course_lib.planning.grid_search`), the chosen one marked.

    Args:
        grid: ``(H, W)`` bool, True = blocked; start, goal: cells ``(row, col)``.
    """
    runs = {w: grid_search(grid, start, goal, weight=w) for w in sorted({1.0, weight, *sweep})}
    optimal, result = runs[1.0], runs[weight]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), layout="constrained")
    title = (f"w = {weight:.2f}: {result.expanded} expanded (A*: {optimal.expanded}), "
             f"path {result.cost / optimal.cost:.3f} x optimal (bound {weight:.2f})\n"
             "dashed: A*'s optimal path")
    show_grid_search(axes[0], grid, result, start, goal, title=title)
    rows, cols = np.array(optimal.path, dtype=float).reshape(-1, 2).T
    axes[0].plot(cols, rows, "k--", linewidth=1)
    weights = list(runs)
    axes[1].plot(weights, [run.expanded for run in runs.values()], "o-", color="tab:blue")
    axes[1].set(xlabel="heuristic weight w", ylabel="expanded cells", ylim=(0, None),
                title="fewer expansions, longer paths")
    axes[1].yaxis.label.set_color("tab:blue")
    ratio = axes[1].twinx()
    ratio.plot(weights, [run.cost / optimal.cost for run in runs.values()], "s-", color="tab:red")
    ratio.set_ylabel("path cost / optimal", color="tab:red")
    axes[1].axvline(weight, color="0.4", linestyle="--")
    return fig


def show_drive_frame(axis, frame: dict, crates, goal, trajectory=None, title: str = "",
                     limits=((-12.0, 12.0), (-1.0, 34.0))) -> None:
    """One recorded frame of a drive among moving cars, from above (world metres, ``Y`` up).

    ``frame`` holds ``blocked`` (the plan's inflated grid) with its world ``bounds``, the
    ``path`` (K, 2), the robot's ``position``, the true ``cars`` and the ``obstacles`` the
    planner blocked for them (world rectangles ``(M, 4)``); ``crates (M, 4)`` and ``goal (2,)``
    are the map, ``trajectory (T, 2)`` the way driven so far."""
    x0, y0 = frame["bounds"][:2]
    rows, cols = frame["blocked"].shape
    cell = (frame["bounds"][2] - x0) / cols
    shown = np.where(frame["blocked"], 1.0, np.nan)
    axis.imshow(shown, origin="lower", extent=(x0, x0 + cols * cell, y0, y0 + rows * cell),
                cmap=ListedColormap([STATE_COLOURS["inflated"]]), alpha=0.45,
                interpolation="nearest")
    styles = ((frame["obstacles"], dict(fill=False, edgecolor="tab:orange", linewidth=0.6)),
              (crates, dict(facecolor="tab:brown")),
              (frame["cars"], dict(facecolor="tab:red", alpha=0.85)))
    for rectangles, style in styles:
        for rx0, ry0, rx1, ry1 in np.asarray(rectangles).reshape(-1, 4):
            axis.add_patch(Rectangle((rx0, ry0), rx1 - rx0, ry1 - ry0, **style))
    if trajectory is not None and len(trajectory) > 1:
        axis.plot(*np.asarray(trajectory).T, color="tab:green", linewidth=1.5)
    axis.plot(*np.asarray(frame["path"]).T, color="tab:blue", linewidth=1.2)
    axis.plot(*frame["position"], "o", color="tab:green", markeredgecolor="black", markersize=6)
    axis.plot(*goal, "*", color="tab:green", markeredgecolor="black", markersize=11)
    axis.set(xlim=limits[0], ylim=limits[1], aspect="equal")
    axis.set_title(title, fontsize=8)
    axis.tick_params(labelsize=7)


def explore_drive(frames: list, positions, crates, goal, *, frame: int = 0):
    """One frame of a recorded drive (:func:`show_drive_frame`) beside the plan's speed so far:
    ``frames`` and ``positions (T + 1, 2)`` of an episode recorded with ``record=True``; a
    slider over ``frame`` replays it."""
    frame = int(np.clip(frame, 0, len(frames) - 1))
    fig, (axis, speed_axis) = plt.subplots(1, 2, figsize=(9, 5.4), layout="constrained",
                                           gridspec_kw={"width_ratios": [1, 1.2]})
    show_drive_frame(axis, frames[frame], crates, goal, np.asarray(positions)[:frame + 1],
                     title=f"t = {frames[frame]['time']:.2f} s")
    times = np.array([f["time"] for f in frames])
    step = times[1] - times[0] if len(times) > 1 else 1.0  # frames are evenly spaced
    speeds = np.linalg.norm(np.diff(np.asarray(positions), axis=0), axis=1)[:len(times)] / step
    speed_axis.plot(times, speeds, color="tab:green")
    speed_axis.axvline(times[frame], color="black", linewidth=0.8)
    speed_axis.set(xlabel="time (s)", ylabel="robot speed (m/s)", title="speed: 0 while it waits",
                   ylim=(0, speeds.max() * 1.1 + 0.1))
    return fig
