"""Training losses: endpoint error for flow, regression and structure losses for depth.

``from course_lib.losses import multiscale_epe`` imports only the module it needs.
"""

from course_lib._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "flow": ["robust_epe", "robust_epe_map", "multiscale_epe", "downsample_target",
             "MULTISCALE_WEIGHTS"],
    "depth": ["masked_mean", "masked_l1", "masked_l2", "masked_smooth_l1", "smooth_l1_per_image",
              "scale_invariant_log_loss", "log_depth_l1", "dense_depth_loss", "PIXEL_LOSSES",
              "PAPER_BETA", "CODE_BETA"],
    "ssim": ["ssim", "ssim_map"],
    "disparity": ["multiscale_disparity_l1", "scheduled_weights", "cascade_disparity_loss",
                  "LOSS_WEIGHT_SCHEDULE", "FINAL_WEIGHTS", "CASCADE_WEIGHTS",
                  "ScheduledDisparityLoss", "CascadeLoss"],
    "sceneflow": ["refinement_loss"],
    "self_supervised": ["warp_by_disparity", "box_ssim_map", "appearance_loss",
                        "disparity_smoothness", "left_right_consistency",
                        "stereo_self_supervised_loss", "SelfSupervisedStereoLoss"],
})
