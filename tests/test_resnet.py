"""ResNet encoders: torchvision's key names and shapes, parameter counts, feature strides."""

import functools

import pytest
import torch

from course_lib.models.resnet import resnet18, resnet34, resnet50

# Published totals (torchvision model documentation, "num_params").
PUBLISHED_PARAMETERS = {resnet18: 11_689_512, resnet34: 21_797_672, resnet50: 25_557_032}


def bn(prefix, channels):
    return {f"{prefix}.weight": (channels,), f"{prefix}.bias": (channels,),
            f"{prefix}.running_mean": (channels,), f"{prefix}.running_var": (channels,),
            f"{prefix}.num_batches_tracked": ()}


def expected_resnet_shapes(layers, bottleneck, width=64, classes=1000):
    """torchvision's state-dict layout, written from the architecture table (He et al. Table 1)."""
    expansion = 4 if bottleneck else 1
    shapes = {"conv1.weight": (width, 3, 7, 7), **bn("bn1", width)}
    channels = width
    for stage, count in enumerate(layers, start=1):
        planes = width * 2 ** (stage - 1)
        for index in range(count):
            p = f"layer{stage}.{index}"
            stride = 2 if stage > 1 and index == 0 else 1
            if bottleneck:
                shapes[f"{p}.conv1.weight"] = (planes, channels, 1, 1)
                shapes.update(bn(f"{p}.bn1", planes))
                shapes[f"{p}.conv2.weight"] = (planes, planes, 3, 3)
                shapes.update(bn(f"{p}.bn2", planes))
                shapes[f"{p}.conv3.weight"] = (planes * 4, planes, 1, 1)
                shapes.update(bn(f"{p}.bn3", planes * 4))
            else:
                shapes[f"{p}.conv1.weight"] = (planes, channels, 3, 3)
                shapes.update(bn(f"{p}.bn1", planes))
                shapes[f"{p}.conv2.weight"] = (planes, planes, 3, 3)
                shapes.update(bn(f"{p}.bn2", planes))
            if stride != 1 or channels != planes * expansion:
                shapes[f"{p}.downsample.0.weight"] = (planes * expansion, channels, 1, 1)
                shapes.update(bn(f"{p}.downsample.1", planes * expansion))
            channels = planes * expansion
    shapes["fc.weight"] = (classes, channels)
    shapes["fc.bias"] = (classes,)
    return shapes


@functools.cache
def built(builder):
    """Each full-size network once per session (construction is the slow part)."""
    return builder()


CASES = [(resnet18, (2, 2, 2, 2), False), (resnet34, (3, 4, 6, 3), False),
         (resnet50, (3, 4, 6, 3), True)]


@pytest.mark.parametrize("builder, layers, bottleneck", CASES)
def test_state_dict_keys_and_shapes_are_torchvisions(builder, layers, bottleneck):
    actual = {k: tuple(v.shape) for k, v in built(builder).state_dict().items()}
    expected = expected_resnet_shapes(layers, bottleneck)
    assert sorted(actual) == sorted(expected)
    assert actual == expected


@pytest.mark.parametrize("builder", PUBLISHED_PARAMETERS)
def test_parameter_count_matches_published_total(builder):
    assert sum(p.numel() for p in built(builder).parameters()) == PUBLISHED_PARAMETERS[builder]


def test_strict_load_of_a_state_dict_built_from_the_architecture(tmp_path):
    generator = torch.Generator().manual_seed(0)
    state = {k: (torch.randn(s, generator=generator) if s else torch.tensor(0))
             for k, s in expected_resnet_shapes((2, 2, 2, 2), False, width=16).items()}
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    model = resnet18(width=16, weights=path)
    assert torch.equal(model.layer3[1].conv2.weight,
                       state["layer3.1.conv2.weight"])


def test_load_of_a_mismatched_file_names_the_file(tmp_path):
    path = tmp_path / "wrong.pth"
    torch.save(resnet18(width=8).state_dict(), path)
    with pytest.raises(ValueError, match="wrong.pth"):
        resnet18(weights=path)


@pytest.mark.parametrize("builder, channels", [
    (resnet18, [8, 8, 16, 32, 64]), (resnet50, [8, 32, 64, 128, 256])])
def test_feature_maps_have_strides_2_to_32_and_documented_channels(builder, channels):
    model = builder(width=8).eval()
    maps = model.feature_maps(torch.rand(1, 3, 64, 96))
    assert [m.shape[1] for m in maps] == channels == model.feature_channels
    assert [(m.shape[2], m.shape[3]) for m in maps] == [(64 // s, 96 // s) for s in (2, 4, 8, 16, 32)]


def test_small_width_keeps_torchvisions_key_names():
    assert list(resnet18(width=16).state_dict()) == list(built(resnet18).state_dict())
