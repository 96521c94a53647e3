"""Evaluation metrics: endpoint error, outlier rates, depth metrics, accuracy, and the shared
evaluation loops (``evaluate_flow``, ``evaluate_depth``) that take a model or a plain function.

``from course_lib.metrics import epe`` imports only the module it needs. Metrics import no
model and no dataset.
"""

from course_lib._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "flow": ["epe", "endpoint_error", "outlier_rate"],
    "depth": ["depth_metrics", "median_scale", "eigen_crop_mask", "METRIC_NAMES",
              "LOWER_IS_BETTER"],
    "classification": ["accuracy", "confusion_matrix", "predict_classes"],
    "evaluation": ["evaluate_flow", "predict_flow", "evaluate_depth", "predict_depth",
                   "at_lower_resolution"],
    "stereo": ["bad_pixel_rate", "density"],
    "sceneflow": ["interpolate_background", "kitti_rates", "kitti_sceneflow_counts", "kitti_sceneflow_errors"],
})
