"""The shared evaluation loops, sync-free loss checks, and viz helpers on batches and ``ax``.

Independent truths: the naive float64 definitions in numpy (pooled and per-image EPE, KITTI's
outlier rule, abs rel of a prediction off by a known factor), a network and the plain function
it wraps giving identical scores, and a tensor subclass that fails on any host synchronisation
(``.item()``, ``bool(t)``, boolean-mask indexing) inside the losses.
"""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from course_lib.losses import (dense_depth_loss, masked_l1, masked_l2,  # noqa: E402
                               masked_smooth_l1, scale_invariant_log_loss)
from course_lib.metrics import (at_lower_resolution, epe, evaluate_depth,  # noqa: E402
                                evaluate_flow, flow_results_table, predict_depth)
from course_lib.viz import (flow_to_color, plot_flow, plot_quiver,  # noqa: E402
                            show_depth_predictions)

SIZE = (6, 7)


def flow_samples(count=4, seed=0):
    rng = np.random.default_rng(seed)
    samples = []
    for i in range(count):  # denser masks with larger flows: pooled and per-image means differ
        valid = torch.from_numpy(rng.random(SIZE) > 0.8 - 0.2 * i)
        flow = rng.normal(0, 1 + 3 * i, (2, *SIZE)).astype(np.float32)
        samples.append({"image1": torch.from_numpy(rng.random((3, *SIZE)).astype(np.float32)),
                        "image2": torch.from_numpy(rng.random((3, *SIZE)).astype(np.float32)),
                        "flow": torch.from_numpy(flow), "valid": valid})
    return samples


def offset_estimate(image1, image2):
    """A fake estimator: a constant flow that depends on the images, (2, H, W)."""
    return (image1[:2] - image2[:2]) * 3 + 1.0


class OffsetNet(nn.Module):
    """The same estimator as a batched network, with a parameter so it has a device."""

    def __init__(self):
        super().__init__()
        self.scale = nn.Parameter(torch.tensor(3.0))

    def forward(self, image1, image2):
        assert not self.training, "evaluation runs in eval mode"
        return (image1[:, :2] - image2[:, :2]) * self.scale + 1.0


def naive_scores(samples, estimate):
    errors, outliers, per_image = [], [], []
    for s in samples:
        pred = estimate(s["image1"], s["image2"]).double().numpy()
        truth, valid = s["flow"].double().numpy(), s["valid"].numpy()
        error = np.sqrt(((pred - truth) ** 2).sum(0))[valid]
        magnitude = np.sqrt((truth ** 2).sum(0))[valid]
        errors.append(error)
        outliers.append((error > 3) & (error > 0.05 * magnitude))
        per_image.append(error.mean())
    return (np.concatenate(errors).mean(), np.concatenate(outliers).mean(), np.mean(per_image))


def test_evaluate_flow_matches_the_float64_definition_pooled_and_per_image():
    samples = flow_samples()
    pooled_epe, pooled_fl, image_epe = naive_scores(samples, offset_estimate)
    pooled = evaluate_flow(offset_estimate, samples)
    assert pooled["epe"] == pytest.approx(pooled_epe, rel=1e-5)
    assert pooled["fl"] == pytest.approx(pooled_fl, rel=1e-6)
    assert pooled["samples"] == 4 and pooled["seconds_per_sample"] >= 0
    assert evaluate_flow(offset_estimate, samples, average="image")["epe"] == \
        pytest.approx(image_epe, rel=1e-5)
    assert pooled["epe"] != pytest.approx(image_epe, rel=1e-3)  # the two averages differ


def test_a_network_and_the_function_it_wraps_score_the_same():
    samples, net = flow_samples(5), OffsetNet().train()
    for batch_size in (1, 2, 8):
        scores = evaluate_flow(net, samples, batch_size=batch_size)
        assert scores["epe"] == pytest.approx(evaluate_flow(offset_estimate, samples)["epe"],
                                              rel=1e-6)
    assert not net.training


def test_evaluate_flow_exact_estimate_scores_zero_and_masks_pick_pixels():
    samples = flow_samples()
    by_pixel = {float(s["image1"][0, 0, 0]): s["flow"] for s in samples}
    exact = evaluate_flow(lambda image1, image2: by_pixel[float(image1[0, 0, 0])], samples)
    assert exact["epe"] == 0 and exact["fl"] == 0
    for s in samples:
        s["corner"] = torch.zeros(SIZE, dtype=torch.bool)
        s["corner"][0, 0] = True
    zero = evaluate_flow(lambda a, b: torch.zeros(2, *SIZE), samples, mask="corner")
    assert zero["epe"] == pytest.approx(np.mean([s["flow"][:, 0, 0].norm().item()
                                                 for s in samples]), rel=1e-6)


def test_evaluate_flow_rejects_bad_input_clearly():
    samples = flow_samples(2)
    with pytest.raises(ValueError, match="average"):
        evaluate_flow(offset_estimate, samples, average="median")
    with pytest.raises(ValueError, match="empty dataset"):
        evaluate_flow(offset_estimate, [])
    with pytest.raises(KeyError, match="lack the keys"):
        evaluate_flow(offset_estimate, samples, mask="occlusion")
    with pytest.raises(ValueError, match=r"returns \(2, H, W\)"):
        evaluate_flow(lambda a, b: torch.zeros(2, 3, 3), samples)


def depth_samples(count=3):
    rng = np.random.default_rng(1)
    return [{"image": torch.from_numpy(rng.random((3, *SIZE)).astype(np.float32)),
             "depth": torch.from_numpy(rng.uniform(1, 5, SIZE).astype(np.float32)),
             "valid": torch.from_numpy(rng.random(SIZE) > 0.3)} for _ in range(count)]


class TooFar(nn.Module):
    """Predicts 1.2 x the true depth (it is told the truth through a lookup), as a list."""

    def __init__(self, samples):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(()))
        self.truth = {float(s["image"][0, 0, 0]): s["depth"] for s in samples}

    def forward(self, image):
        depth = torch.stack([self.truth[float(i[0, 0, 0])] for i in image])
        return [1.2 * depth[:, None] * self.weight, depth[:, None]]  # finest first


def test_evaluate_depth_of_a_prediction_off_by_a_factor_is_the_closed_form():
    samples = depth_samples()
    scores = evaluate_depth(TooFar(samples), samples, batch_size=2)
    assert scores["abs_rel"] == pytest.approx(0.2, rel=1e-6)  # |1.2 d - d| / d
    assert scores["sq_rel"] == pytest.approx(0.04 * np.mean(  # (0.2 d)^2 / d, per image
        [s["depth"][s["valid"]].double().mean().item() for s in samples]), rel=1e-6)
    assert scores["delta1"] == 1.0  # the ratio 1.2 is below 1.25 everywhere
    truth = {float(s["image"][0, 0, 0]): s["depth"] for s in samples}
    function = evaluate_depth(lambda image: 1.2 * truth[float(image[0, 0, 0])], samples)
    assert function == pytest.approx(scores)
    pred, depth, valid = predict_depth(TooFar(samples), samples)
    assert pred.shape == depth.shape == valid.shape == (3, *SIZE)


class NoSync(torch.Tensor):
    """Fails on every operation that would wait for a GPU: reading a value on the host."""

    SYNCING = {torch.Tensor.item, torch.Tensor.__bool__, torch.Tensor.tolist,
               torch.Tensor.nonzero, torch.nonzero, torch.Tensor.__float__, torch.Tensor.__int__,
               torch.Tensor.any, torch.Tensor.all, torch.masked_select}

    @classmethod
    def __torch_function__(cls, func, types, args=(), kwargs=None):
        indexing = func is torch.Tensor.__getitem__ and any(
            isinstance(a, torch.Tensor) and a.dtype == torch.bool for a in
            (args[1] if isinstance(args[1], tuple) else (args[1],)))
        if func in cls.SYNCING or indexing:
            raise AssertionError(f"{getattr(func, '__name__', func)} synchronises with the host")
        return super().__torch_function__(func, types, args, kwargs or {})


@pytest.mark.parametrize("loss", [masked_l1, masked_l2, masked_smooth_l1,
                                  scale_invariant_log_loss, dense_depth_loss],
                         ids=lambda f: f.__name__)
def test_losses_check_their_input_without_a_host_synchronisation(loss):
    rng = np.random.default_rng(2)
    target = torch.from_numpy(rng.uniform(1, 5, (2, 16, 16)))
    pred = (target * 1.1).as_subclass(NoSync)
    valid = torch.from_numpy(rng.random((2, 16, 16)) > 0.2).as_subclass(NoSync)
    with pytest.raises(AssertionError, match="synchronises"):
        bool(valid)  # the detector works
    value = loss(pred, target.as_subclass(NoSync), valid)
    plain = loss(pred.as_subclass(torch.Tensor), target, valid.as_subclass(torch.Tensor))
    assert torch.allclose(value.as_subclass(torch.Tensor), plain)


def test_masked_losses_match_boolean_indexing_and_ignore_inf_outside_the_mask():
    rng = np.random.default_rng(3)
    target = torch.from_numpy(rng.uniform(1, 5, (2, 8, 8)))
    pred = target + torch.from_numpy(rng.normal(0, 2, (2, 8, 8)))
    valid = torch.from_numpy(rng.random((2, 8, 8)) > 0.3)
    target_with_sky = torch.where(valid, target, torch.tensor(math.inf, dtype=torch.float64))
    error = (pred - target)[valid]
    assert masked_l1(pred, target_with_sky, valid).item() == \
        pytest.approx(error.abs().mean().item())
    assert masked_l2(pred, target_with_sky, valid).item() == \
        pytest.approx((error ** 2).mean().item())
    huber = torch.where(error.abs() < 1, error ** 2 / 2, error.abs() - 0.5).mean()
    assert masked_smooth_l1(pred, target_with_sky, valid).item() == pytest.approx(huber.item())
    assert math.isnan(masked_l1(pred, target, torch.zeros_like(valid)).item())


def test_flow_metric_of_an_empty_mask_is_nan_without_raising():
    assert math.isnan(epe(torch.ones(2, 3, 3), torch.zeros(2, 3, 3),
                          torch.zeros(3, 3, dtype=torch.bool)).item())


def test_flow_viz_takes_batches_and_draws_on_the_current_axes_by_default():
    flow = torch.randn(2, 2, 8, 10)
    colours = flow_to_color(flow)
    assert colours.shape == (2, 8, 10, 3)
    largest = flow.norm(dim=1).max().item()
    assert np.array_equal(colours[1], flow_to_color(flow[1], max_flow=largest))  # one scale
    fig, ax = plt.subplots()
    shown = plot_flow(flow[:1])  # a batch of one, on the current axes
    assert shown.axes is ax and shown.get_array().shape == (8, 10, 3)
    quiver = plot_quiver(flow[0], ax=ax, step=2)
    old_order = plot_quiver(ax, flow[0], step=2)  # the older (ax, flow) order still works
    assert quiver.axes is ax and np.allclose(quiver.U, old_order.U)
    with pytest.raises(ValueError, match=r"batch of 2.*flow\[0\]"):
        plot_flow(flow)
    plt.close(fig)


def test_depth_figure_takes_a_single_sample():
    sample = depth_samples(1)[0]
    figure = show_depth_predictions(sample["image"], sample["depth"],
                                    {"model": sample["depth"] * 1.1}, sample["valid"])
    assert len(figure.axes) >= 4
    plt.close(figure)


# ------------------------------------------------------------- real sizes (issue 23)

def flow_pair(height, width, error):
    """A pair whose estimate below is off by ``error`` px: the true flow is 0, the estimate
    reads ``u`` from the first image's red channel."""
    return {"image1": torch.full((3, height, width), error), "image2": torch.zeros(3, height, width),
            "flow": torch.zeros(2, height, width), "valid": torch.ones(height, width, dtype=torch.bool)}


def red_as_u(image1, image2):
    return torch.stack([image1[0], torch.zeros_like(image1[0])])


def test_flow_of_samples_that_differ_in_size_is_pooled_over_all_their_valid_pixels():
    """KITTI's frames differ in size. Sample A (4 x 4) is off by 1 px everywhere, sample B
    (2 x 4) by 4 px: pooled EPE (16 * 1 + 8 * 4) / 24, per image (1 + 4) / 2; only B's pixels
    are outliers (more than 3 px and 5 % of the true motion)."""
    samples = [flow_pair(4, 4, 1.0), flow_pair(2, 4, 4.0)]
    pooled = evaluate_flow(red_as_u, samples, batch_size=1)
    per_image = evaluate_flow(red_as_u, samples, batch_size=1, average="image")
    assert pooled["epe"] == pytest.approx(48 / 24) and per_image["epe"] == pytest.approx(2.5)
    assert pooled["fl"] == pytest.approx(8 / 24) and per_image["fl"] == pytest.approx(0.5)


def test_at_lower_resolution_scales_a_flow_back_by_the_factor():
    """An estimator that answers a constant (1.5, -0.5) px at 1/4 of the size means
    (6, -2) px at full size, on a frame whose sides are not multiples of 4."""
    seen = []

    def constant(image1, image2):
        seen.append(tuple(image1.shape))
        return torch.tensor([1.5, -0.5]).view(2, 1, 1).expand(2, *image1.shape[-2:])
    frame = torch.rand(3, 37, 50)
    flow = at_lower_resolution(constant, 4)(frame, frame)
    assert seen == [(3, 9, 12)] and flow.shape == (2, 37, 50)
    np.testing.assert_allclose(flow[0].numpy(), 6.0, rtol=1e-6)
    np.testing.assert_allclose(flow[1].numpy(), -2.0, rtol=1e-6)


def test_at_lower_resolution_of_a_stereo_method_keeps_its_holes_where_they_were():
    """A method that answers 5 px on the left half of the small view and leaves the right half
    a hole gives 10 px with the left half of the full view estimated, at factor 2."""
    def half_known(left, right):
        known = torch.zeros(left.shape[-2:], dtype=torch.bool)
        known[:, : left.shape[-1] // 2] = True
        return torch.full(left.shape[-2:], 5.0), known
    view = torch.rand(3, 8, 16)
    disparity, known = at_lower_resolution(half_known, 2)(view, view)
    assert disparity.shape == known.shape == (8, 16) and known.dtype == torch.bool
    np.testing.assert_allclose(disparity.numpy(), 10.0, rtol=1e-6)
    assert known[:, :8].all() and not known[:, 8:].any()


class ConstantFlowNet(nn.Module):
    """A two-view network that answers the flow (1, 2) px at every pixel of its input."""

    def forward(self, image1, image2):
        flow = torch.tensor([1.0, 2.0]).view(1, 2, 1, 1)
        return flow.expand(image1.shape[0], 2, *image1.shape[-2:])


def test_at_lower_resolution_runs_a_network_on_a_batch_of_one():
    frames = torch.rand(3, 16, 16)
    flow = at_lower_resolution(ConstantFlowNet(), 4)(frames, frames)
    assert flow.shape == (2, 16, 16)
    np.testing.assert_allclose(flow[1].numpy(), 8.0, rtol=1e-6)


def test_the_flow_results_table_gives_each_method_its_scores_on_each_dataset():
    results = {"Sintel clean": {"zero flow": {"epe": 8.871, "fl": 0.5}, "DIS": {"epe": 0.98, "fl": 0.04}},
               "KITTI 2015": {"DIS": {"epe": 5.1, "fl": 0.3}}}
    title, heading, zero, dis = flow_results_table(results, "real pairs").splitlines()
    assert title == "real pairs" and heading.split() == [
        "method", "Sintel", "clean", "EPE", "Fl", "%", "KITTI", "2015", "EPE", "Fl", "%"]
    assert zero.split() == ["zero", "flow", "8.87", "50.0", "-", "-"]  # not run on KITTI
    assert dis.split() == ["DIS", "0.98", "4.0", "5.10", "30.0"]
