"""Object detection: boxes, IoU, NMS, anchors, the box coder, matching, RoI pool / align, mAP,
and a detector's evaluation (``evaluate_detector``) and failure cases (``object_outcomes``).

Pure torch, with the semantics of ``torchvision.ops`` and ``torchvision.models.detection`` so
that a student can switch to torchvision later without surprises. The models (R-CNN, Fast
R-CNN, Faster R-CNN) live in :mod:`course_lib.models.detection`.
"""

from course_lib.detection.anchors import cell_anchors, grid_anchors, sliding_windows
from course_lib.detection.boxes import (box_area, box_intersection, box_iou, clip_boxes_to_image,
                                        remove_small_boxes)
from course_lib.detection.coder import BBOX_XFORM_CLIP, BoxCoder
from course_lib.detection.evaluation import (DETECTOR_COLUMNS, DetectorResult, average_precision,
                                             coco_average_precision, evaluate_detector,
                                             mean_average_precision, precision_recall)
from course_lib.detection.matching import Matcher, balanced_sample
from course_lib.detection.nms import batched_nms, nms
from course_lib.detection.outcomes import anchor_coverage, object_outcomes
from course_lib.detection.roi import crop_and_resize, roi_align, roi_pool, rois_to_tensor

__all__ = [
    "BBOX_XFORM_CLIP", "BoxCoder", "DETECTOR_COLUMNS", "DetectorResult", "Matcher",
    "anchor_coverage", "average_precision", "balanced_sample", "evaluate_detector",
    "object_outcomes",
    "batched_nms", "box_area", "box_intersection", "box_iou", "cell_anchors", "coco_average_precision",
    "clip_boxes_to_image", "crop_and_resize", "grid_anchors", "mean_average_precision", "nms",
    "precision_recall", "remove_small_boxes", "roi_align", "roi_pool", "rois_to_tensor",
    "sliding_windows",
]
