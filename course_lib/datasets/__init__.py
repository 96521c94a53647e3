"""torch Datasets, synthetic and real, all returning the course's sample dicts.

``from course_lib.datasets import FlyingShapes`` imports only the module it needs. Every
dataset calls its transform as ``transform(sample, rng)`` (see :mod:`course_lib.transforms`)
and has ``describe()`` for the checkpoint cache. The real datasets' own file formats (KITTI's
16-bit PNGs, NYU's ``.mat`` files, speed labels, video) are read and written by ``formats``.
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
    "kept": ["KeptSamples"],
    "refinement": ["RefinementCrops"],
    "depth_sets": ["DEPTH_SAMPLE_KEYS", "VAL_SHARE", "DepthSets", "depth_sets", "nyu_depth_file"],
    "drive": ["DriveData", "ESTIMATED_FLOWS", "prepare_drive", "render_drive", "prepare_video"],
    "drive_items": ["inverse_depth", "SpeedItems", "chained_flow", "DrivePairs"],
    "base": ["sample_index", "capped_count"],
    "detection_shapes": ["DetectionShapes", "detection_collate"],
    "crossing": ["CrossingFrames", "car_boxes"],
    "formats": ["read_kitti_flow", "write_kitti_flow", "read_kitti_disparity",
                "write_kitti_disparity", "read_kitti_obj_map", "write_kitti_obj_map",
                "count_nyu_samples", "read_nyu_sample", "read_nyu_splits", "read_chairs_split",
                "read_speed_labels", "write_speed_labels", "VideoInfo", "VideoFrames",
                "read_video_info", "read_video_frames", "KITTI_FLOW_OFFSET", "KITTI_FLOW_SCALE",
                "KITTI_DISPARITY_SCALE", "SPEED_UNITS", "NYU_SPLITS_SHA256"],
})
