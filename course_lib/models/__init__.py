"""Neural networks of the course. Each model takes and returns tensors in the course's conventions.

``from course_lib.models import FlowNetS`` imports only the module it needs;
``build("FlowNetS", width=0.5)`` builds any of them by name (:mod:`~course_lib.models.registry`); building blocks
(``blocks.conv``, ``resnet.BasicBlock``, ...) stay in their submodules. Every exported name
means one thing: the downsampling factors of the predictions are ``FLOWNET_SCALES`` and
``DISPNET_SCALES``, not one ``SCALES``.
"""

from course_lib._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "cnn": ["LeNet", "conv_output_size", "receptive_field"],
    "correlation": ["correlation", "correlation_1d"],
    "flownet": ["FlowNetS", "FlowNetC", "FlowNet2CSS", "TwoViewNet", "TwoFrameFlowNet",
                "FLOWNET_SCALES", "stacked_input"],
    "resnet": ["ResNet", "resnet18", "resnet34", "resnet50", "load_weights"],
    "densenet": ["DenseNet", "densenet121", "densenet169"],
    "depth": ["ResNetFCBaseline", "UNetDepth", "FPNDepth", "MultiScaleDepth", "DenseDepth",
              "MIN_DEPTH"],
    "detection": ["RCNN", "FastRCNN", "FasterRCNN", "default_windows"],
    "dispnet": ["DispNetC", "DispNetS", "DISPNET_SCALES"],
    "costvolume": ["CostVolumeStereo", "groupwise_cost_volume", "soft_argmin"],
    "pwcnet": ["PWCNet"],
    "sceneflow": ["SceneFlowNet", "SceneFlowRefinement", "disparity_as_flow", "apply_correction",
                  "refinement_inputs", "warping_errors", "base_maps"],
    "speed": ["FlowSpeedNet", "NvidiaSpeedNet"],
    "speed_regressors": ["SPEED_REGRESSORS", "NVIDIA_FLOW_SCALE", "hsv_flow_picture",
                         "nvidia_input", "build_speed_regressor", "speed_regressor_output",
                         "speed_regressor_loss", "predict_speeds"],
    "registry": ["MODELS", "build"],
    "inspection": ["predictions", "frozen_parts"],
    "frozen": ["FrozenEncoder"],
})
