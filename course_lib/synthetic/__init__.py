"""Procedural scenes whose labels are exact by construction (no download needed).

Numpy / torch generators behind the datasets of :mod:`course_lib.datasets`: flying shapes
(2D layers), shape pictures, textures, and the ray-cast 3D world with its scene recipes.
``from course_lib.synthetic import render_layers`` imports only the module it needs.
"""

from course_lib._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "flying_shapes": ["FlyingShapesOptions", "Layer", "render_layers", "random_layers",
                      "similarity", "shape_mask", "SHAPE_KINDS"],
    "shape_images": ["shape_image", "SHAPE_CLASSES"],
    "textures": ["photo", "photo_crop", "value_noise", "stripes", "random_texture",
                 "PHOTO_NAMES"],
    "world": ["Scene", "View", "Motion", "Render", "Faces", "TextureAtlas", "render", "box",
              "rectangle", "look_at", "transfer", "visible"],
    "scenes": ["indoor_room", "floating_objects", "speed_profile", "SpeedProfile",
               "DrivingRoute"],
    "detection_shapes": ["DETECTION_CLASSES", "detection_scene"],
    "crossing": ["Crossing", "CrossingCars", "crossing_textures", "LANES", "GOAL_Y",
                 "ROBOT_SPEED", "TIMING_JITTER", "BASELINE", "CAR_FOOTPRINT"],
})
