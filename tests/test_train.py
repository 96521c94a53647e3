import functools
import math
import sys

import matplotlib
import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset

from course_lib import config
from course_lib.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from course_lib.train import (EarlyStopping, History, TrainingDiverged, evaluate, fit,
                              warmup_cosine)
from course_lib.viz.training import plot_histories, plot_history


def regression_loaders(seed=0, n=64, shuffle=True):
    """y = 3 x0 - 2 x1 + 0.5 plus a little noise: a linear model can learn it exactly."""
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 2, generator=generator)
    y = (3 * x[:, :1] - 2 * x[:, 1:] + 0.5) + 0.01 * torch.randn(n, 1, generator=generator)
    train = DataLoader(TensorDataset(x[:48], y[:48]), batch_size=8, shuffle=shuffle,
                       generator=torch.Generator().manual_seed(seed))
    val = DataLoader(TensorDataset(x[48:], y[48:]), batch_size=16)
    return train, val


def mse(model, batch):
    x, y = batch
    return torch.nn.functional.mse_loss(model(x), y)


def new_model(seed=0):
    torch.manual_seed(seed)
    return torch.nn.Linear(2, 1)


def test_fit_learns_a_linear_map_and_records_history():
    train, val = regression_loaders()
    model = new_model()
    history = fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=0.1), epochs=20,
                  metrics={"mae": lambda m, b: (m(b[0]) - b[1]).abs().mean()}, progress=False,
                  device="cpu")
    assert history.epochs_run == 20 and len(history["val_mae"]) == 20
    assert history["val_loss"][-1] < 1e-3 < history["val_loss"][0]
    assert torch.allclose(model.weight.detach(), torch.tensor([[3.0, -2.0]]), atol=0.05)


def test_early_stopping_really_stops_and_restores_the_best_weights():
    train, val = regression_loaders()
    model = new_model()
    # lr large enough to learn fast; huge min_delta makes every epoch after the first "stale".
    history = fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=0.05),
                  epochs=50, early_stopping=EarlyStopping(patience=3, min_delta=1e6),
                  progress=False, device="cpu")
    assert history.epochs_run == 4  # the best epoch 1, then 3 epochs without improvement
    assert history.best_epoch == 1 and "early stop" in history.stop_reason
    # the model holds epoch 1's weights: re-evaluating gives epoch 1's validation loss
    with torch.no_grad():
        x, y = val.dataset.tensors
        val_loss = torch.nn.functional.mse_loss(model(x), y).item()
    assert math.isclose(val_loss, history["val_loss"][0], rel_tol=1e-5)
    assert val_loss > history["val_loss"][-1]  # training went on improving, but not by 1e6


def test_early_stopping_min_delta_rule():
    stopper = EarlyStopping(min_delta=0.23)
    assert stopper.improves(1.0, None)
    assert stopper.improves(0.76, 1.0) and not stopper.improves(0.77, 1.0)
    assert EarlyStopping(mode="max", min_delta=0.1).improves(1.2, 1.0)


def test_nan_guard_names_the_step_and_saves_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    train, val = regression_loaders(shuffle=False)
    model = new_model()
    calls = {"n": 0}

    def explodes_at_step_5(model, batch):
        calls["n"] += 1
        loss = mse(model, batch)
        return loss * float("nan") if calls["n"] == 5 else loss

    with pytest.raises(TrainingDiverged, match=r"epoch 1, step 5 \(optimizer step 5\)"):
        fit(model, train, val, explodes_at_step_5, torch.optim.SGD(model.parameters(), lr=0.01),
            epochs=3, checkpoint="nan_run", use_cache=True, progress=False, device="cpu")
    assert not list(tmp_path.rglob("*.pt")), "a diverged run must not leave a checkpoint"
    assert torch.isfinite(model.weight).all()


def test_diverging_learning_rate_stops_with_a_message():
    train, val = regression_loaders()
    model = new_model()
    with pytest.raises(TrainingDiverged, match="lower learning rate"):
        fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=1e4), epochs=50,
            progress=False, device="cpu")


def test_gradient_clipping_bounds_the_step():
    train, val = regression_loaders(shuffle=False)
    model = new_model()
    before = model.weight.detach().clone()
    lr, max_norm = 1.0, 1e-3
    optimizer = torch.optim.SGD(model.parameters(), lr=lr)
    one_batch = [next(iter(train))]
    fit(model, one_batch, val, mse, optimizer, epochs=1, clip_grad_norm=max_norm, progress=False,
        device="cpu")
    assert (model.weight.detach() - before).norm() <= lr * max_norm * (1 + 1e-5)


def interrupt_after(steps):
    calls = {"n": 0}

    def loss_fn(model, batch):
        calls["n"] += 1
        if calls["n"] > steps:
            raise KeyboardInterrupt
        return mse(model, batch)
    return loss_fn


def test_resume_after_interruption_gives_the_same_weights(tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))

    def run(loss_fn, name):
        config.seed_everything(0)
        train, val = regression_loaders()
        model = new_model()
        optimizer = torch.optim.Adam(model.parameters(), lr=0.01)
        history = fit(model, train, val, loss_fn, optimizer, epochs=5, checkpoint=name,
                      use_cache=True, progress=False, device="cpu")
        return model, history

    straight, straight_history = run(mse, "straight")
    # 6 batches per epoch: the interruption falls inside epoch 3, after 2 saved epochs.
    with pytest.raises(KeyboardInterrupt):
        run(interrupt_after(15), "resumed")
    saved = load_checkpoint(next(tmp_path.rglob("resumed-*.pt")))
    assert len(saved["history"]["columns"]["epoch"]) == 2 and not saved["finished"]
    resumed, resumed_history = run(mse, "resumed")
    assert torch.equal(resumed.weight, straight.weight) and torch.equal(resumed.bias, straight.bias)
    assert resumed_history["val_loss"] == straight_history["val_loss"]


def test_finished_run_is_reloaded_from_cache_without_training(tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    monkeypatch.setenv("COURSE_PRESET", "class")

    def run():
        train, val = regression_loaders()
        model = new_model()
        history = fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=0.1),
                      epochs=3, checkpoint="cached", progress=False, device="cpu")
        return model, history

    model, first = run()

    def must_not_train(self, closure=None):
        raise AssertionError("a cached run must not train")

    monkeypatch.setattr(torch.optim.SGD, "step", must_not_train)
    reloaded_model, second = run()
    assert second.from_cache and second["val_loss"] == first["val_loss"]
    assert torch.equal(reloaded_model.weight, model.weight)
    assert len(list(tmp_path.rglob("*.pt"))) == 1
    # COURSE_RETRAIN forces training
    monkeypatch.setenv("COURSE_RETRAIN", "1")
    with pytest.raises(AssertionError, match="must not train"):
        run()


def test_tiny_preset_never_reads_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    train, val = regression_loaders()
    model = new_model()
    fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=0.1), epochs=2,
        checkpoint="tiny_run", progress=False, device="cpu")
    assert not list(tmp_path.rglob("*.pt"))


def test_atomic_save_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "run.pt"
    save_checkpoint(path, {"model": {"w": torch.ones(2)}, "history": {}})

    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        save_checkpoint(path, {"model": Unpicklable(), "history": {}})
    assert torch.equal(load_checkpoint(path)["model"]["w"], torch.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["run.pt"], "temp file left behind"


def test_damaged_checkpoint_is_a_clear_error(tmp_path):
    path = tmp_path / "broken.pt"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="broken.pt"):
        load_checkpoint(path)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")


def test_plot_history_draws_every_curve():
    matplotlib.use("Agg")
    train, val = regression_loaders()
    model = new_model()
    history = fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=0.1), epochs=3,
                  metrics={"mae": lambda m, b: (m(b[0]) - b[1]).abs().mean()}, progress=False,
                  device="cpu")
    figure = plot_history(history)
    loss_axis, mae_axis = figure.axes
    assert len(loss_axis.lines) == 3 and len(mae_axis.lines) == 2  # curves + best-epoch line
    assert list(loss_axis.lines[1].get_ydata()) == history["val_loss"]


def test_plot_histories_draws_each_run_and_marks_its_best_epoch():
    matplotlib.use("Agg")
    runs = {}
    for label, columns, best in (("a", [3.0, 1.0, 2.0], 2), ("b", [4.0, 3.5, 3.0], 3)):
        runs[label] = History(columns={"epoch": [1.0, 2.0, 3.0], "val_loss": columns},
                              best_epoch=best)
    axis = plot_histories(runs)
    curve_a, dot_a, curve_b, dot_b = axis.lines
    assert list(curve_a.get_ydata()) == [3.0, 1.0, 2.0] and list(curve_b.get_ydata()) == [4.0, 3.5, 3.0]
    assert (list(dot_a.get_xydata()[0]), list(dot_b.get_xydata()[0])) == ([2.0, 1.0], [3.0, 3.0])
    assert [text.get_text() for text in axis.get_legend().get_texts()] == ["a", "b"]


def test_without_validation_the_model_keeps_its_last_weights():
    train, _ = regression_loaders()
    model = new_model()
    history = fit(model, train, None, mse, torch.optim.SGD(model.parameters(), lr=0.1), epochs=3,
                  progress=False, device="cpu")
    assert history.epochs_run == 3 and "val_loss" not in history
    assert history.best_epoch == history.weights_epoch == 3
    with pytest.raises(ValueError, match="no val_loader"):
        fit(model, train, None, mse, torch.optim.SGD(model.parameters(), lr=0.1), epochs=3,
            early_stopping=EarlyStopping(), progress=False, device="cpu")


def test_max_steps_stops_mid_epoch_after_exactly_that_many_steps():
    train, val = regression_loaders()  # 6 batches per epoch
    model = new_model()
    steps = {"n": 0}

    def counted(model, batch):
        if model.training:
            steps["n"] += 1
        return mse(model, batch)

    history = fit(model, train, val, counted, torch.optim.SGD(model.parameters(), lr=0.1),
                  epochs=10, max_steps=9, progress=False, device="cpu")
    assert steps["n"] == 9 and history["steps"] == [6, 9] and history.epochs_run == 2
    assert "max_steps=9" in history.stop_reason


def test_epoch_bar_reaches_n_of_n_and_restoring_the_best_epoch_is_announced(capsys):
    train, val = regression_loaders(shuffle=False)
    model = new_model()
    # a learning rate that makes training worse after the first epoch: the best is epoch 1
    history = fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=0.3,
                                                          momentum=0.95), epochs=4,
                  device="cpu")
    out = capsys.readouterr()
    assert "4/4" in out.err
    assert history.best_epoch != 4
    assert f"Restored the weights of epoch {history.best_epoch}" in out.out
    assert history.weights_epoch == history.best_epoch


def test_restore_best_false_keeps_the_last_epoch():
    def run(restore_best):
        train, val = regression_loaders(shuffle=False)
        model = new_model()
        history = fit(model, train, val, mse,
                      torch.optim.SGD(model.parameters(), lr=0.3, momentum=0.95), epochs=4,
                      restore_best=restore_best, progress=False, device="cpu")
        x, y = val.dataset.tensors
        with torch.no_grad():
            return history, torch.nn.functional.mse_loss(model(x), y).item()

    best, best_loss = run(True)
    last, last_loss = run(False)
    assert last.weights_epoch == 4 and best.weights_epoch == best.best_epoch != 4
    assert math.isclose(last_loss, last["val_loss"][-1], rel_tol=1e-5)
    assert math.isclose(best_loss, best["val_loss"][best.best_epoch - 1], rel_tol=1e-5)


def test_a_dict_loss_gives_loss_and_metrics_from_one_forward_pass():
    train, val = regression_loaders()
    model = new_model()
    forwards = {"n": 0}
    model.register_forward_hook(lambda *args: forwards.__setitem__("n", forwards["n"] + 1))

    def loss_and_mae(model, batch):
        x, y = batch
        error = model(x) - y
        return {"loss": (error ** 2).mean(), "mae": error.abs().mean()}

    history = fit(model, train, val, loss_and_mae, torch.optim.SGD(model.parameters(), lr=0.1),
                  epochs=2, progress=False, device="cpu")
    assert forwards["n"] == 2 * (len(train) + len(val))  # one forward per batch, no more
    x, y = val.dataset.tensors
    with torch.no_grad():
        assert math.isclose(history["val_mae"][-1], (model(x) - y).abs().mean().item(),
                            rel_tol=1e-5)
    assert len(history["train_mae"]) == 2


def test_evaluate_needs_no_loss_and_weights_batches_by_their_size():
    _, val = regression_loaders()
    model = new_model()
    uneven = DataLoader(val.dataset, batch_size=5)  # 16 samples: 5 + 5 + 5 + 1
    x, y = val.dataset.tensors
    result = evaluate(model, uneven, metrics={"sq": lambda m, b: ((m(b[0]) - b[1]) ** 2).mean()})
    with torch.no_grad():
        truth = ((model(x) - y) ** 2).double().mean().item()
    assert set(result) == {"sq"} and math.isclose(result["sq"], truth, rel_tol=1e-5)
    with pytest.raises(ValueError, match="loss_fn or at least one metric"):
        evaluate(model, uneven)


@pytest.mark.parametrize("step_on, expected_lrs", [("batch", [0.1 * 0.5 ** 6, 0.1 * 0.5 ** 12]),
                                                   ("epoch", [0.1 * 0.5, 0.1 * 0.25])])
def test_scheduler_steps_per_batch_or_per_epoch(step_on, expected_lrs):
    train, val = regression_loaders()  # 6 batches per epoch
    model = new_model()
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    halve = torch.optim.lr_scheduler.StepLR(optimizer, step_size=1, gamma=0.5)
    history = fit(model, train, val, mse, optimizer, epochs=2, scheduler=halve,
                  scheduler_step=step_on, progress=False, device="cpu")
    assert history["lr"] == pytest.approx(expected_lrs)


def test_reduce_on_plateau_steps_on_the_monitored_value():
    train, val = regression_loaders()
    model = new_model()
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    plateau = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, factor=0.1, patience=0)
    # monitoring a column that never improves: the rate drops after every epoch but the first
    history = fit(model, train, val, lambda m, b: {"loss": mse(m, b), "one": torch.ones(())},
                  optimizer, epochs=3, scheduler=plateau, scheduler_monitor="val_one",
                  progress=False, device="cpu")
    assert history["lr"] == pytest.approx([0.1, 0.01, 0.001])
    with pytest.raises(ValueError, match="ReduceLROnPlateau"):
        fit(model, train, val, mse, optimizer, epochs=1, scheduler=plateau,
            scheduler_step="batch", progress=False, device="cpu")


def test_the_loop_reads_the_device_about_once_per_step(monkeypatch):
    train, val = regression_loaders()
    model = new_model()
    reads = {"n": 0}
    for method in ("item", "tolist", "__bool__", "__float__"):
        original = getattr(torch.Tensor, method)

        def counting(self, *args, _original=original, **kwargs):
            if "course_lib" in sys._getframe(1).f_code.co_filename:  # not the DataLoader's
                reads["n"] += 1
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, method, counting)
    epochs = 3
    fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=0.1), epochs=epochs,
        progress=False, device="cpu")
    steps = epochs * len(train)
    assert reads["n"] <= steps + 4 * epochs, f"{reads['n']} device reads for {steps} steps"


def test_the_docstring_examples_run():
    import doctest

    from course_lib import train

    failures, attempted = doctest.testmod(train, optionflags=doctest.ELLIPSIS)
    assert attempted >= 10 and failures == 0


# ----------------------------------------------------------------------------- warmup_cosine
# The learning-rate schedules that warmup_cosine replaced, copied as they were: the reference.

def stereo_learning_rate_factor(step, warmup, total_steps, decay, final=0.02):
    """experiments/stereo.py: learning_rate_factor (FINAL_LR_FACTOR = 0.02)."""
    if step < warmup or decay == "none":
        return min(1.0, (step + 1) / warmup)
    done = min(1.0, (step - warmup) / max(1, total_steps - warmup))
    return final + (1 - final) * 0.5 * (1 + math.cos(math.pi * done))


def sceneflow_warmup_cosine(step, warmup, total_steps):
    """experiments/sceneflow.py: warmup_cosine."""
    done = min(1.0, max(0, step - warmup) / max(1, total_steps - warmup))
    return min(1.0, (step + 1) / warmup) * 0.5 * (1.0 + math.cos(math.pi * done))


def flow_linear_warmup(step, steps):
    """experiments/flow.py: linear_warmup."""
    return min(1.0, (step + 1) / steps)


def depth_cosine(step, steps):
    """experiments/depth.py: the lambda of train_depth_model (fit never asks past ``steps``)."""
    return 0.5 * (1 + math.cos(math.pi * step / steps))


def speed_cosine(step, steps):
    """experiments/speed.py: the lambda of _train."""
    return 0.5 * (1 + math.cos(math.pi * min(step, steps) / steps))


def flownet_longer_warmup_then_cosine(step, warmup, total):
    """benchmarks/flownet_longer.py: warmup_then_cosine."""
    return flow_linear_warmup(step, warmup) * 0.5 * (
        1 + math.cos(math.pi * min(step, total) / total))


# (old schedule, the warmup_cosine settings that replace it, the steps compared); the warm-ups
# and totals of the presets, and the tiny preset's scene flow, where the warm-up is the run
SCHEDULES = [
    *[(functools.partial(stereo_learning_rate_factor, warmup=w, total_steps=t, decay=decay),
       {"warmup": w, "total": t, "final": 0.02 if decay == "cosine" else 1.0})
      for w, t in ((4, 8), (200, 1500), (100, 1200)) for decay in ("cosine", "none")],
    *[(functools.partial(sceneflow_warmup_cosine, warmup=w, total_steps=t),
       {"warmup": w, "total": t, "final": 0.0}) for w, t in ((4, 4), (100, 3000), (100, 1000))],
    *[(functools.partial(flow_linear_warmup, steps=w), {"warmup": w, "total": t, "final": 1.0})
      for w, t in ((4, 9), (200, 1800))],
    *[(functools.partial(speed_cosine, steps=t), {"warmup": 0, "total": t, "final": 0.0})
      for t in (1, 16, 400)],
    (functools.partial(flownet_longer_warmup_then_cosine, warmup=200, total=9000),
     {"warmup": 200, "total": 9000, "final": 0.0, "decay_start": 0}),
]


@pytest.mark.parametrize("old, settings", SCHEDULES)
def test_warmup_cosine_gives_every_schedule_it_replaced(old, settings):
    """Every step from 0 past the end: 0, 1, the end of the warm-up, the middle, the total and
    beyond. Equal to the last bit where the old schedule took the cosine of pi times the
    fraction done (stereo, scene flow, flow); within an ulp where it computed pi t / T."""
    total = settings["total"]
    for step in range(total + 50):
        assert warmup_cosine(step, **settings) == pytest.approx(old(step), rel=0, abs=1e-12), step


@pytest.mark.parametrize("total", [6, 480, 960])
def test_warmup_cosine_gives_the_plain_cosine_of_the_depth_runs(total):
    """Depth's cosine ran over exactly the run's steps (it rose again after them; fit never
    asked): the same at every step the run takes."""
    for step in range(total + 1):
        assert warmup_cosine(step, warmup=0, total=total, final=0.0) == pytest.approx(
            depth_cosine(step, total), rel=0, abs=1e-12), step


def test_warmup_cosine_ramps_then_decays_to_its_final_factor():
    schedule = functools.partial(warmup_cosine, warmup=10, total=110, final=0.1)
    assert [schedule(step) for step in (0, 4, 9)] == pytest.approx([0.1, 0.5, 1.0])
    assert schedule(60) == pytest.approx(0.1 + 0.9 * 0.5)  # half way through the cosine
    assert schedule(110) == pytest.approx(0.1) and schedule(1000) == pytest.approx(0.1)
