"""FlowNetS / FlowNetC / FlowNet2-CSS: the papers' layer facts, the forward contracts, training."""

import pytest
import torch
from torch.utils.data import DataLoader

from course_lib.losses.flow import multiscale_epe
from course_lib.metrics.flow import epe
from course_lib.models.flownet import (FlowNet2CSS, FlowNetC, FlowNetS, stacked_input,
                                       upsample_prediction)
from course_lib.train import TrainingDiverged, fit

SMALL_C = dict(width=0.125, max_displacement=2, stride=1)


def parameter_count(model):
    return sum(p.numel() for p in model.parameters())


def test_full_width_parameter_counts_match_the_papers():
    """FlowNet 2.0, Table 1 / Sec. 4: FlowNetS ~38 M and FlowNetC ~39 M parameters."""
    assert 38.0e6 < parameter_count(FlowNetS()) < 39.0e6
    assert 39.0e6 < parameter_count(FlowNetC()) < 40.0e6


@pytest.mark.parametrize("model", [FlowNetS(width=0.125), FlowNetC(**SMALL_C),
                                   FlowNet2CSS(**SMALL_C)], ids=["S", "C", "CSS"])
def test_training_forward_returns_five_scales_finest_first(model):
    images = torch.rand(2, 3, 3, 64, 128).unbind(0)
    predictions = model.train()(*images)
    assert [tuple(p.shape) for p in predictions] == [(3, 2, 64 // s, 128 // s)
                                                     for s in (4, 8, 16, 32, 64)]


@pytest.mark.parametrize("model", [FlowNetS(width=0.125), FlowNet2CSS(**SMALL_C)],
                         ids=["S", "CSS"])
def test_eval_forward_gives_full_resolution_flow_at_any_size(model):
    image1, image2 = torch.rand(2, 1, 3, 50, 77).unbind(0)
    with torch.no_grad():
        flow = model.eval()(image1, image2)
    assert flow.shape == (1, 2, 50, 77)


def test_eval_forward_is_twenty_times_the_upsampled_finest_prediction():
    model = FlowNetS(width=0.125)
    for parameter in model.refinement.predict.parameters():  # untrained predictors output 0
        torch.nn.init.normal_(parameter, std=0.1)
    image1, image2 = torch.rand(2, 1, 3, 64, 64).unbind(0)
    with torch.no_grad():
        finest = model.multiscale(image1, image2)[0]
        flow = model.eval()(image1, image2)
    expected = torch.nn.functional.interpolate(20 * finest, size=(64, 64), mode="bilinear")
    torch.testing.assert_close(flow, expected)
    torch.testing.assert_close(upsample_prediction(finest), expected)


def test_training_forward_rejects_sizes_that_are_not_multiples_of_64():
    with pytest.raises(ValueError, match="multiples of 64"):
        FlowNetS(width=0.125).train()(torch.rand(1, 3, 50, 64), torch.rand(1, 3, 50, 64))


def test_stacked_input_warp_with_the_true_shift_reproduces_frame1():
    """Frame 2 = frame 1 moved right by 3 px, flow u = 3: warped frame 2 = frame 1 inside."""
    image1 = torch.rand(1, 3, 16, 20)
    image2 = torch.roll(image1, shifts=3, dims=-1)
    flow = torch.zeros(1, 2, 16, 20)
    flow[:, 0] = 3.0
    inputs = stacked_input(image1, image2, flow)
    assert inputs.shape == (1, 12, 16, 20)
    torch.testing.assert_close(inputs[:, 6:9, :, :-3], image1[..., :-3])
    torch.testing.assert_close(inputs[:, 9:11], flow / 20)
    assert inputs[:, 11, :, :-3].abs().max() < 1e-5  # brightness error vanishes


def test_untrained_residual_refiners_keep_flownetc_answer():
    css = FlowNet2CSS(**SMALL_C)
    torch.nn.init.normal_(css.flownetc.refinement.predict[0].weight, std=0.1)
    image1, image2 = torch.rand(2, 1, 3, 64, 64).unbind(0)
    with torch.no_grad():
        torch.testing.assert_close(css.eval()(image1, image2),
                                   css.flownetc.eval()(image1, image2))


def test_train_stage_freezes_all_nets_but_the_last_active_one():
    css = FlowNet2CSS(**SMALL_C)
    trainable = css.train_stage(2)
    assert {id(p) for p in trainable} == {id(p) for p in css.flownets1.parameters()}
    loss = multiscale_epe(css.train()(*torch.rand(2, 1, 3, 64, 64).unbind(0)),
                          torch.ones(1, 2, 64, 64))
    loss.backward()
    assert all(p.grad is None for p in css.flownetc.parameters())
    assert all(p.grad is None for p in css.flownets2.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in trainable)


def shift_pairs(count, seed, size=64, max_shift=3):
    """Random textures moved by a random whole-pixel shift: flow is that constant shift.

    The shifts ``u in [1, 3], v in [-3, -1]`` have a non-zero mean, so that even the first
    steps of training, which learn the typical flow, must lower the EPE of the zero start.
    """
    generator = torch.Generator().manual_seed(seed)
    samples = []
    for _ in range(count):
        shift = torch.randint(1, max_shift + 1, (2,), generator=generator) * torch.tensor([1, -1])
        texture = torch.rand(3, size // 4, size // 4, generator=generator)
        image1 = torch.nn.functional.interpolate(texture[None], size=(size, size),
                                                 mode="bicubic", align_corners=False)[0]
        image2 = torch.roll(image1, shifts=(int(shift[1]), int(shift[0])), dims=(1, 2))
        flow = shift.float().view(2, 1, 1).expand(2, size, size).clone()
        valid = torch.zeros(size, size, dtype=torch.bool)
        valid[max_shift:-max_shift, max_shift:-max_shift] = True  # away from the wrap-around
        samples.append({"image1": image1.clamp(0, 1), "image2": image2.clamp(0, 1),
                        "flow": flow, "valid": valid})
    return samples


def flow_loss(model, batch):
    return multiscale_epe(model.multiscale(batch["image1"], batch["image2"]), batch["flow"],
                          batch["valid"])


def flow_epe(model, batch):
    return epe(model(batch["image1"], batch["image2"]), batch["flow"], batch["valid"])


def test_training_lowers_the_validation_epe():
    torch.manual_seed(0)
    model = FlowNetC(**SMALL_C)
    train = DataLoader(shift_pairs(32, seed=1), batch_size=8, shuffle=True)
    val = DataLoader(shift_pairs(16, seed=2), batch_size=16)
    before = flow_epe(model.eval(), next(iter(val))).item()
    history = fit(model, train, val, flow_loss, torch.optim.Adam(model.parameters(), 1e-3),
                  epochs=4, metrics={"epe": flow_epe}, clip_grad_norm=10.0, device="cpu",
                  progress=False)
    assert min(history["val_epe"]) < 0.7 * before


def test_nan_guard_stops_a_diverging_flownet_run():
    model = FlowNetS(width=0.125)
    loader = DataLoader(shift_pairs(8, seed=3), batch_size=4)
    optimizer = torch.optim.SGD(model.parameters(), lr=1e8)  # far beyond any stable step
    with pytest.raises(TrainingDiverged):
        fit(model, loader, loader, flow_loss, optimizer, epochs=3, device="cpu", progress=False)


def test_notebook_03s_data_interleave_hard_pairs_with_the_same_flows():
    """Half of the training pairs (every second one) are seen with HARD_FLOW; the hard test set
    is the clean test scenes with the same flows and other pixels."""
    from course_lib.datasets import FlyingShapes
    from course_lib.experiments.flow import HARD_FLOW, FlowSettings, flow_data

    settings = FlowSettings(size=(32, 32), n_train=4, n_val=2, n_test=2, width=0.125,
                            displacement=2, epochs=1, stage_epochs=1, warmup=2)
    data = flow_data(settings)
    clean = FlyingShapes(4, size=(32, 32), seed=settings.seeds[0])
    hard = FlyingShapes(4, size=(32, 32), seed=settings.seeds[0], **HARD_FLOW)
    for i, expected in enumerate([clean[0], hard[1], clean[2], hard[3]]):
        assert torch.equal(data.train_set[i]["image2"], expected["image2"])
    for clean_pair, hard_pair in zip(data.test_set, data.test_hard_set):
        assert torch.equal(clean_pair["flow"], hard_pair["flow"])
        assert (clean_pair["image2"] - hard_pair["image2"]).abs().mean() > 0.01
