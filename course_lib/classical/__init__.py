"""Classical (non-learned) optical flow and stereo, the methods the networks are compared with.

* :mod:`course_lib.classical.flow` (notebook 02): Lucas-Kanade and Horn-Schunck written out,
  coarse to fine, and OpenCV's Farneback and DIS; each returns a flow ``(2, H, W)`` in pixels.
* :mod:`course_lib.classical.stereo` (notebook 05): block matching (SAD, NCC, census) and
  semi-global matching written out, and OpenCV's SGBM and StereoBM; each returns
  ``(disparity, valid)``, both ``(H, W)``.
* :mod:`course_lib.classical.sceneflow` (notebook 07): DIS flow and SGBM at both times, the
  four scene-flow maps.
* :mod:`course_lib.classical.images`: the grey images that both work on.

``from course_lib.classical import dis`` imports only the submodule it needs
(:mod:`course_lib._lazy`).
"""

from course_lib._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "images": ["to_grey"],
    "flow": ["DERIVATIVE_TAPS", "HS_AVERAGE", "DIS_PRESETS", "gaussian_blur", "image_derivatives",
             "structure_tensor", "min_eigenvalue", "lucas_kanade_increment", "horn_schunck_step",
             "median_filter", "default_levels", "coarse_to_fine", "lucas_kanade", "horn_schunck",
             "farneback", "dis"],
    "stereo": ["STEREO_COSTS", "shifted_right", "box_sum", "window_inside", "census_transform",
               "stereo_cost_volume", "right_cost_volume", "winner_takes_all",
               "left_right_consistent", "block_matching", "SGM_DIRECTIONS", "scanline_costs",
               "sgm_aggregate", "semi_global_matching", "opencv_num_disparities", "sgbm",
               "stereo_bm", "classical_stereo_methods"],
    "sceneflow": ["classical_sceneflow"],
})
