"""Adversarial cases for the training loop and its checkpoint cache (issue 27, items 1 and 9).

Each test reproduces a failure found by the adversarial run: a monitored metric that is NaN
crowned as the best epoch, and checkpoints that load but were written with another layout.
"""

import math

import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset

from course_lib.checkpoints import CheckpointError, save_checkpoint
from course_lib.train import (RUN_LAYOUT, EarlyStopping, TrainingDiverged, check_run_checkpoint,
                              fit)


def loaders():
    """y = 2 x: a line learns it; 32 training and 16 validation samples."""
    x = torch.linspace(-1, 1, 48)[:, None]
    data = TensorDataset(x, 2 * x)
    train = DataLoader(torch.utils.data.Subset(data, range(32)), batch_size=8)
    val = DataLoader(torch.utils.data.Subset(data, range(32, 48)), batch_size=8)
    return train, val


def mse(model, batch):
    inputs, targets = batch
    return torch.nn.functional.mse_loss(model(inputs), targets)


def a_line():
    torch.manual_seed(0)
    return torch.nn.Linear(1, 1)


def run(model, **options):
    train, val = loaders()
    return fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=0.1), epochs=4,
               progress=False, device="cpu", **options)


# --- item 1: a NaN monitored metric in epoch 1 ----------------------------------------------

@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_monitored_metric_that_is_not_finite_stops_the_run(bad, tmp_path, monkeypatch):
    """Before the fix, epoch 1's NaN ``val_mae`` was the best (every comparison with NaN is
    False, so nothing later improved on it), the run stopped early and restored epoch 1."""
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    metrics = {"mae": lambda model, batch: torch.tensor(bad)}
    with pytest.raises(TrainingDiverged, match=r"monitored val_mae became (nan|inf) after "
                                               r"epoch 1"):
        run(a_line(), metrics=metrics, early_stopping=EarlyStopping(patience=1,
                                                                     monitor="val_mae"),
            checkpoint="nan_metric", use_cache=True)
    assert not list(tmp_path.rglob("*.pt")), "a diverged run must leave no checkpoint"


def test_a_finite_monitored_metric_still_selects_the_best_epoch():
    """The check refuses only values that are not finite: a real ``val_mae`` is monitored as
    before, and the best epoch is the one with the smallest value."""
    mae = {"mae": lambda model, batch: (model(batch[0]) - batch[1]).abs().mean()}
    history = run(a_line(), metrics=mae, early_stopping=EarlyStopping(patience=4,
                                                                       monitor="val_mae"))
    values = history["val_mae"]
    assert history.best_epoch == 1 + values.index(min(values))
    assert all(math.isfinite(v) for v in values)


# --- item 9: checkpoints that load but have another layout ----------------------------------

def finished_run(tmp_path, monkeypatch) -> tuple:
    """A finished cached run and its file: what ``fit`` wrote."""
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    run(a_line(), checkpoint="layout", use_cache=True)
    (path,) = tmp_path.rglob("layout-*.pt")
    return path, torch.load(path, weights_only=True)


def without(state: dict, key: str) -> dict:
    return {k: v for k, v in state.items() if k != key}


LAYOUTS = {
    "no finished": (lambda s: without(s, "finished"), "no entry 'finished'"),
    "no best_value": (lambda s: without(s, "best_value"), "no entry 'best_value'"),
    "history a list": (lambda s: {**s, "history": [1, 2, 3]}, "entry 'history' is a list, expected dict"),
    "history without best_epoch": (
        lambda s: {**s, "history": without(s["history"], "best_epoch")},
        "no entry history['best_epoch']"),
    "a column of strings": (
        lambda s: {**s, "history": {**s["history"], "columns": {"epoch": ["one"]}}},
        "history['columns']['epoch'] is not a list of numbers"),
    "stale a string": (lambda s: {**s, "stale": "3"}, "entry 'stale' is a str, expected int"),
    "finished an int": (lambda s: {**s, "finished": 1}, "entry 'finished' is a int, expected bool"),
}


@pytest.mark.parametrize("case", LAYOUTS)
def test_fit_refuses_a_cached_file_of_another_layout_naming_it(case, tmp_path, monkeypatch):
    """Before the fix these gave KeyError or TypeError from inside ``fit``."""
    path, state = finished_run(tmp_path, monkeypatch)
    change, expected = LAYOUTS[case]
    save_checkpoint(path, change(state))
    with pytest.raises(CheckpointError) as raised:
        run(a_line(), checkpoint="layout", use_cache=True)
    assert str(path) in str(raised.value) and expected in str(raised.value)
    assert "COURSE_RETRAIN=1" in str(raised.value)


def test_the_layout_check_accepts_what_fit_writes(tmp_path, monkeypatch):
    path, state = finished_run(tmp_path, monkeypatch)
    assert check_run_checkpoint(state, path) is state
    assert set(RUN_LAYOUT) == set(state), "RUN_LAYOUT must list exactly what RunCache.save writes"
    reloaded = run(a_line(), checkpoint="layout", use_cache=True)
    assert reloaded.from_cache


def test_the_layout_check_refuses_a_file_that_is_not_a_dict(tmp_path):
    with pytest.raises(CheckpointError, match="holds a list, not a dict"):
        check_run_checkpoint([1, 2], tmp_path / "x.pt")
