"""models.build: every model by name, and a seed that makes its weights depend on nothing else."""

import pytest
import torch

from course_lib import models
from course_lib.fingerprint import describe
from course_lib.models import FlowNetC, build


def test_build_gives_the_class_with_the_settings_and_refuses_unknown_ones():
    net = build("FlowNetC", width=0.125, max_displacement=3, stride=1)
    assert type(net) is FlowNetC and net.max_displacement == 3
    with pytest.raises(ValueError, match="unknown model 'FlowNetX'.*FlowNetC"):
        build("FlowNetX")
    with pytest.raises(TypeError, match="widht"):
        build("FlowNetS", widht=0.5)


@pytest.mark.parametrize("name", sorted(models.MODELS))
def test_every_registered_name_points_to_a_model_of_the_library(name):
    constructor = models.registry._constructor(name)
    assert callable(constructor) and constructor.__module__.startswith("course_lib.models.")


def test_a_seeded_build_keys_the_same_run_whatever_ran_before_and_leaves_the_rng_alone():
    torch.manual_seed(1)
    first = describe(build("FlowNetS", seed=0, width=0.125))
    after_first = torch.rand(3)
    torch.manual_seed(1)
    torch.rand(100)  # other work drew random numbers
    second = describe(build("FlowNetS", seed=0, width=0.125))
    assert first == second
    torch.manual_seed(1)
    assert torch.equal(torch.rand(3), after_first)  # the build did not move the global RNG
    assert describe(build("FlowNetS", seed=1, width=0.125)) != first
    # without a seed the key follows whatever the global generator holds
    torch.manual_seed(2)
    assert describe(build("FlowNetS", width=0.125)) != first
