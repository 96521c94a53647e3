"""torch Datasets, synthetic and real, all returning the course's sample dicts.

``from course_lib.datasets import FlyingShapes`` imports only the module it needs. Every
dataset calls its transform as ``transform(sample, rng)`` (see :mod:`course_lib.transforms`)
and has ``describe()`` for the checkpoint cache.
"""

from course_lib._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "flying_shapes": ["FlyingShapes"],
    "shapes": ["ShapesClassification"],
    "scenes3d": ["IndoorScenes", "StereoScenes", "SceneFlowScenes", "DrivingSequence"],
    "flow_pairs": ["affine_pair", "photo_pairs", "middlebury_flow_pair", "PHOTO_MOTIONS"],
    "real": ["FlyingChairs", "Sintel", "KittiFlow2015", "KittiStereo2015", "KittiSceneFlow2015",
             "NYUDepthV2", "CommaSpeed", "MiddleburyMotorcycle", "DatasetNotFoundError"],
    "procedural": ["ProceduralDataset"],
    "base": ["sample_index", "capped_count"],
    "detection_shapes": ["DetectionShapes", "detection_collate"],
})
