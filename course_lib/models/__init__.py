"""Neural networks of the course. Each model takes and returns tensors in the course's conventions.

``from course_lib.models import FlowNetS`` imports only the module it needs; building blocks
(``flownet.conv``, ``resnet.BasicBlock``, ...) stay in their submodules.
"""

from course_lib._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "cnn": ["LeNet", "conv_output_size", "receptive_field"],
    "correlation": ["correlation", "correlation_1d"],
    "flownet": ["FlowNetS", "FlowNetC", "FlowNet2CSS", "TwoViewNet", "TwoFrameFlowNet", "SCALES",
                "stacked_input"],
    "resnet": ["ResNet", "resnet18", "resnet34", "resnet50", "load_weights"],
    "densenet": ["DenseNet", "densenet121", "densenet169"],
    "depth": ["ResNetFCBaseline", "UNetDepth", "FPNDepth", "MultiScaleDepth", "DenseDepth",
              "MIN_DEPTH"],
    "detection": ["RCNN", "FastRCNN", "FasterRCNN"],
    "dispnet": ["DispNetC", "DispNetS"],
    "costvolume": ["CostVolumeStereo"],
    "pwcnet": ["PWCNet"],
    "sceneflow": ["SceneFlowNet", "SceneFlowRefinement"],
    "speed": ["FlowSpeedNet", "NvidiaSpeedNet"],
})
