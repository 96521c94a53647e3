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
    "evaluation": ["evaluate_flow", "flow_results_table", "predict_flow", "evaluate_depth", "predict_depth",
                   "at_lower_resolution", "predict_batches"],
    "stereo": ["bad_pixel_rate", "density"],
    "depth_comparison": ["REPORT_COLUMNS", "DepthComparison"],
    "depth_checks": ["vertically_flipped", "flip_test", "integer_target_metrics", "epoch_loss"],
    "sceneflow": ["interpolate_background", "fill_holes", "kitti_rates", "kitti_sceneflow_counts",
                  "kitti_sceneflow_errors"],
    "stereo_evaluation": ["StereoMethod", "dense_method", "evaluate_stereo", "STEREO_COLUMNS",
                          "stereo_table", "evaluate_kitti_stereo", "KITTI_STEREO_COLUMNS"],
    "sceneflow_evaluation": ["sceneflow_network_method", "evaluate_sceneflow",
                             "KITTI_SCENEFLOW_COLUMNS", "kitti_sceneflow_table", "failure_masks",
                             "evaluate_cases"],
})
