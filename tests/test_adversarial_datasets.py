"""The synthetic datasets refuse arguments that no scene can have, with the argument's name.

Found by the adversarial run of issue 27: ``DrivingSequence(num_frames=2.5)``, a string seed,
float sizes and ``fps=inf`` used to fail deep inside the renderer (or not at all), and an
infinite motion or a NaN noise was drawn into every picture without a word.
"""

import math

import numpy as np
import torch

import pytest

from course_lib.datasets import DrivingSequence, FlyingShapes, SceneFlowScenes, StereoScenes

SMALL = (16, 24)


@pytest.mark.parametrize("arguments, error, message", [
    ({"num_frames": 2.5}, TypeError, "num_frames to be an integer >= 2"),
    ({"num_frames": 1}, ValueError, "num_frames >= 2"),
    ({"seed": "abc"}, TypeError, "seed to be an integer"),
    ({"size": (16.0, 24.0)}, TypeError, r"size = \(H, W\), two integers"),
    ({"size": 16}, TypeError, r"for a square image write \(16, 16\)"),
    ({"fps": math.inf}, ValueError, "fps to be a finite number, got inf"),
    ({"fps": 0.0}, ValueError, "fps > 0"),
    ({"noise_std": math.nan}, ValueError, "noise_std to be a finite number, got nan"),
    ({"brightness_change": "0.1"}, TypeError, "brightness_change to be a real number"),
])
def test_driving_sequence_names_the_bad_argument(arguments, error, message):
    call = {"num_frames": 3, "size": SMALL, "num_textures": 2, **arguments}
    with pytest.raises(error, match=message):
        DrivingSequence(**call)


@pytest.mark.parametrize("option", ["max_translation", "max_rotation", "noise_std",
                                    "brightness_change", "photo_probability"])
@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_flying_shapes_refuses_options_that_are_not_finite(option, value):
    with pytest.raises(ValueError, match="finite numbers"):
        FlyingShapes(2, SMALL, **{option: value})


@pytest.mark.parametrize("dataset", [StereoScenes, SceneFlowScenes])
@pytest.mark.parametrize("argument", ["noise_std", "blur_sigma", "brightness_change",
                                      "textureless", "baseline"])
def test_rendered_scenes_refuse_nan_and_infinite_arguments(dataset, argument):
    for value in (math.nan, math.inf):
        with pytest.raises(ValueError, match=f"{argument} to be a finite number"):
            dataset(2, SMALL, num_textures=2, **{argument: value})


def test_the_checked_arguments_still_build_the_same_drive():
    """An int-like numpy size and seed are accepted and give the drive of the plain ints."""

    plain = DrivingSequence(3, SMALL, 4, num_textures=2)
    numpy_typed = DrivingSequence(np.int64(3), (np.int32(16), np.int64(24)), np.int64(4),
                                  num_textures=2)
    assert numpy_typed.size == (16, 24) and type(numpy_typed.size[0]) is int
    assert torch.equal(plain[1]["image1"], numpy_typed[1]["image1"])
    assert np.array_equal(plain.speeds, numpy_typed.speeds)
