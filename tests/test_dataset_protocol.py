"""The synthetic datasets' shared contract: constructor checks, torch-like indices, the transform
protocol ``transform(sample, rng)`` with ``rng = default_rng([seed, index])``, and ``describe()``.

Independent truths: a dataset rebuilt from its own description gives the same samples; a fresh
``np.random.default_rng([seed, i])`` replays the generator a transform receives; torch's own
Dataset indexing rules (an int-like tensor works, 1.5 does not).
"""

import numpy as np
import pytest
import torch

from course_lib import transforms as T
from course_lib.datasets import (DEPTH_SAMPLE_KEYS, DetectionShapes, FlyingShapes, IndoorScenes,
                                 KeptSamples, SceneFlowScenes, ShapesClassification, StereoScenes)

SIZE = (16, 24)
SMALL = {"num_textures": 4}
FACTORIES = {
    "FlyingShapes": lambda **kw: FlyingShapes(3, SIZE, **kw),
    "ShapesClassification": lambda **kw: ShapesClassification(3, SIZE, **kw),
    "IndoorScenes": lambda **kw: IndoorScenes(3, SIZE, **SMALL, **kw),
    "StereoScenes": lambda **kw: StereoScenes(3, SIZE, **SMALL, **kw),
    "SceneFlowScenes": lambda **kw: SceneFlowScenes(3, SIZE, **SMALL, **kw),
    "DetectionShapes": lambda **kw: DetectionShapes(3, (32, 48), **kw),  # needs 32 px at least
}
CLASSES = {"FlyingShapes": FlyingShapes, "ShapesClassification": ShapesClassification,
           "IndoorScenes": IndoorScenes, "StereoScenes": StereoScenes,
           "SceneFlowScenes": SceneFlowScenes, "DetectionShapes": DetectionShapes}


def same_sample(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        same_sample(a[k], b[k]) if isinstance(a[k], dict) else torch.equal(a[k], b[k]) for k in a)


class Recorder:
    """A transform that records a draw from the generator it is given, and marks the sample."""

    def __init__(self):
        self.draws = []

    def __call__(self, sample, rng):
        self.draws.append(rng.random())
        return {**sample, "marked": torch.tensor(True)}


@pytest.mark.parametrize("name", FACTORIES)
def test_transform_gets_the_samples_own_generator_so_augmentation_is_pure(name):
    recorder = Recorder()
    dataset = FACTORIES[name](seed=5, transform=recorder)
    first = dataset[2]["marked"]
    dataset[0], dataset[2]  # another order of access
    assert first and recorder.draws[0] == recorder.draws[2] != recorder.draws[1]
    again = FACTORIES[name](seed=5, transform=Recorder())
    again[2]
    assert again.transform.draws == [recorder.draws[0]]  # a new object, the same augmentation


def test_transform_generator_replays_default_rng_seed_index():
    """ShapesClassification draws its picture first; replaying that from a fresh generator
    leaves exactly the state the transform receives."""
    from course_lib.synthetic.shape_images import shape_image
    recorder = Recorder()
    ShapesClassification(4, SIZE, seed=9, transform=recorder)[3]
    replay = np.random.default_rng([9, 3])
    shape_image(replay, 3 % 4, SIZE)
    assert recorder.draws == [replay.random()]


@pytest.mark.parametrize("name", FACTORIES)
def test_describe_rebuilds_the_same_dataset(name):
    dataset = FACTORIES[name](seed=3)
    description = dataset.describe()
    assert description["class"].endswith(f".{name}") and description["seed"] == 3
    assert description["transform"] is None
    rebuilt = CLASSES[name](**description["arguments"], seed=description["seed"],
                            **description["options"])
    assert same_sample(rebuilt[1], dataset[1])
    assert rebuilt.describe() == description
    assert "0x" not in repr(dataset) and repr(rebuilt) == repr(dataset)


@pytest.mark.parametrize("name, option", [("FlyingShapes", {"max_translation": 3.0}),
                                          ("IndoorScenes", {"noise_std": 0.01}),
                                          ("StereoScenes", {"baseline": 0.5}),
                                          ("SceneFlowScenes", {"motion_scale": 0.5})])
def test_describe_changes_with_seed_options_and_transform(name, option):
    base = FACTORIES[name]().describe()
    assert FACTORIES[name](seed=1).describe()["seed"] != base["seed"]
    changed = FACTORIES[name](**option).describe()
    assert changed["options"] != base["options"] and changed["arguments"] == base["arguments"]
    flip = T.HorizontalFlip()
    assert FACTORIES[name](transform=flip).describe()["transform"] is flip


def test_describe_covers_options_a_subclass_adds_later():
    class ShiftedShapes(FlyingShapes):
        def __init__(self, num_samples, size=(16, 24), seed=0, *, shift=0.0, **options):
            super().__init__(num_samples, size, seed, **options)
            self.shift = shift

    description = ShiftedShapes(2, seed=4, shift=1.5, max_rotation=3.0).describe()
    assert description["options"] == {"shift": 1.5, "max_rotation": 3.0}
    assert description["arguments"] == {"num_samples": 2, "size": (16, 24)}


@pytest.mark.parametrize("name", FACTORIES)
def test_indices_follow_torch_an_int_like_tensor_works_a_float_does_not(name):
    dataset = FACTORIES[name]()
    reference = dataset[1]
    for index in (torch.tensor(1), np.int64(1), torch.tensor(-2)):
        assert same_sample(dataset[index], reference)
    with pytest.raises(TypeError, match="integers"):
        dataset[1.5]
    with pytest.raises(TypeError, match="integers"):
        dataset[torch.tensor(1.0)]
    with pytest.raises(IndexError, match="3 samples"):
        dataset[3]


@pytest.mark.parametrize("name", FACTORIES)
@pytest.mark.parametrize("arguments, error, message", [
    ((4, 64), TypeError, r"size = \(H, W\).*write \(64, 64\)"),
    ((4, (16.0, 24)), TypeError, r"size = \(H, W\), two integers"),
    ((4, (4, 24)), ValueError, r"size = \(H, W\)"),
    ((2.0, (16, 24)), TypeError, "num_samples to be an integer"),
    ((True, (16, 24)), TypeError, "num_samples to be an integer"),
    ((-1, (16, 24)), ValueError, "num_samples >= 0"),
    ((2, (16, 24), -1), ValueError, "seed >= 0"),
    ((2, (16, 24), 0.5), TypeError, "seed to be an integer"),
])
def test_constructors_reject_wrong_types_with_one_clear_message(name, arguments, error, message):
    with pytest.raises(error, match=message) as raised:
        CLASSES[name](*arguments)
    assert name in str(raised.value)


@pytest.mark.parametrize("name, option", [("IndoorScenes", {"num_textures": 2.5}),
                                          ("StereoScenes", {"baseline": "far"}),
                                          ("SceneFlowScenes", {"noise_std": None})])
def test_rendered_datasets_reject_non_numeric_options(name, option):
    with pytest.raises(TypeError, match=f"{name} expects {next(iter(option))}"):
        CLASSES[name](2, SIZE, **option)


def test_shapes_take_a_rectangular_size_and_a_transform():
    dataset = ShapesClassification(4, (24, 40), seed=2, transform=T.Grayscale())
    image = dataset[1]["image"]
    assert image.shape == (3, 24, 40) and torch.equal(image[0], image[2])
    assert [int(dataset[i]["label"]) for i in range(4)] == [0, 1, 2, 3]


def test_one_transform_works_on_every_synthetic_task_and_in_float64():
    augment = T.Compose([T.RandomCrop((12, 16)), T.RandomApply(T.HorizontalFlip(), p=0.5),
                         T.RandomBrightness(0.2)])
    flow = FlyingShapes(2, SIZE, seed=1, transform=augment)[0]
    depth = IndoorScenes(2, SIZE, seed=1, transform=augment, **SMALL)[0]
    assert flow["flow"].shape == (2, 12, 16) and depth["depth"].shape == (12, 16)

    def as_float64(sample, rng):
        return {k: v.double() if v.is_floating_point() else v for k, v in sample.items()}

    double = FlyingShapes(2, SIZE, seed=1, transform=T.Compose([as_float64, augment]))[0]
    assert double["flow"].dtype == torch.float64 and double["image1"].dtype == torch.float64
    assert torch.allclose(double["flow"].float(), flow["flow"], atol=1e-5)  # the same draws
    assert torch.equal(double["valid"], flow["valid"])


def test_kept_samples_augment_anew_each_access_yet_reproducibly():
    source = IndoorScenes(2, SIZE, seed=0, **SMALL)

    def shift(sample, rng):
        return {**sample, "image": sample["image"] + float(rng.random())}

    first = KeptSamples(source, DEPTH_SAMPLE_KEYS, shift, seed=7)
    second = KeptSamples(source, DEPTH_SAMPLE_KEYS, shift, seed=7)
    epoch1, epoch2 = first[0]["image"], first[0]["image"]
    assert not torch.equal(epoch1, epoch2)  # a new augmentation per epoch
    assert torch.equal(second[0]["image"], epoch1) and torch.equal(second[0]["image"], epoch2)
    description = first.describe()
    assert description["arguments"]["dataset"] is source and description["transform"] is shift
    assert description["seed"] == 7


def test_driving_sequence_is_described_through_the_base_class():
    from course_lib.datasets import DrivingSequence
    drive = DrivingSequence(3, SIZE, seed=2, num_textures=4, traffic=False)
    description = drive.describe()
    assert description["class"].endswith(".DrivingSequence") and description["seed"] == 2
    assert description["arguments"]["num_frames"] == 3
    assert description["options"]["traffic"] is False and description["transform"] is None
    rebuilt = DrivingSequence(**description["arguments"], seed=2, **description["options"])
    assert same_sample(rebuilt[1], drive[1]) and repr(rebuilt) == repr(drive)
