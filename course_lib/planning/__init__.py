"""Path planning around what the camera sees: occupancy grids (also from a depth map), A*,
Dijkstra, breadth-first and depth-first search and iterative deepening on grids, RRT, RRT* and
PRM in a continuous world, smoothing, and planning among moving obstacles (tracks, predicted
paths)."""

from course_lib.planning.grids import cell_centres, cell_of, grid_from_boxes, inflate
from course_lib.planning.occupancy import (OccupancyGrid, far_goal, grid_from_depth,
                                           ground_to_image, level_points, seen_in_depth)
from course_lib.planning.moving import (MovingPlan, Track, advance_along, distance_to_rectangles,
                                        plan_among, swept_rectangles, track_rectangles,
                                        update_tracks)
from course_lib.planning.pipeline import COMPARISON_COLUMNS, DepthPlan, compare_plans, plan_on_depth
from course_lib.planning.problems import TIMING_COLUMNS, reachable, time_planners, wall_grid
from course_lib.planning.roadmap import Roadmap, prm, roadmap_path
from course_lib.planning.sampling import (TreePlan, free_space, gamma_lower_bound, path_length,
                                          robot_margin, rrt, rrt_star, segment_clearance,
                                          segment_is_free, shortcut_smooth)
from course_lib.planning.search import (HEURISTICS, SearchResult, astar, breadth_first,
                                        consistency_violations, depth_first, dijkstra,
                                        distance_map, grid_search, iterative_deepening,
                                        manhattan, octile, path_cost)

__all__ = ["COMPARISON_COLUMNS", "DepthPlan", "MovingPlan", "Track", "advance_along",
           "distance_to_rectangles", "plan_among", "swept_rectangles", "track_rectangles",
           "update_tracks", "HEURISTICS", "OccupancyGrid", "Roadmap",
           "SearchResult", "TIMING_COLUMNS", "TreePlan", "astar", "breadth_first", "cell_centres",
           "cell_of", "compare_plans", "consistency_violations", "depth_first", "dijkstra",
           "distance_map", "iterative_deepening",
           "far_goal", "free_space", "gamma_lower_bound", "grid_from_boxes", "grid_from_depth",
           "grid_search", "ground_to_image", "inflate", "level_points", "manhattan", "octile",
           "path_cost", "path_length",
           "plan_on_depth", "prm", "reachable", "roadmap_path", "robot_margin", "rrt", "rrt_star",
           "seen_in_depth", "segment_clearance", "segment_is_free", "shortcut_smooth",
           "time_planners", "wall_grid"]
