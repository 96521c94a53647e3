"""Plots: training curves, flow colour wheel and quivers, depth maps, image grids, and figures
to explore with sliders.

``from course_lib.viz import flow_to_color`` imports only the module it needs. Figures of one
sample also take a batch of one; functions that draw on one set of axes take ``ax=None``. Each
``explore_*`` function draws one figure at its keyword arguments; :func:`explore` (module
``widgets``) puts ipywidgets controls in front of it.
"""

from course_lib._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "flow": ["flow_to_color", "color_wheel", "max_magnitude", "plot_color_wheel", "plot_quiver",
             "plot_flow", "compare_flows"],
    "depth": ["show_depth_predictions", "plot_row_profiles", "shared_depth_limit"],
    "images": ["show_images", "show_feature_maps", "plot_confusion_matrix", "to_numpy_image"],
    "training": ["plot_history", "plot_histories"],
    "planning": ["show_grid_search", "show_occupancy", "show_path_on_image", "show_roadmap",
                 "show_tree", "plot_length_curves", "explore_weighted_astar", "show_drive_frame", "explore_drive"],
    "detection": ["draw_boxes", "plot_precision_recall", "show_detections", "explore_nms"],
    "sceneflow": ["plot_birds_eye", "plot_point_cloud", "plot_sceneflow_rows"],
    "widgets": ["explore"],
    "explore_conv": ["explore_conv_geometry"],
    "explore_flow": ["explore_aperture", "explore_correlation_range", "explore_forward_flow"],
    "explore_depth": ["explore_smooth_l1", "explore_block_matching", "explore_disparity_error"],
})
