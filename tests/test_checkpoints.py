"""Reliability of training and its checkpoints (issue 14 items 2, 4 and 9).

A NaN epoch is never crowned, a checkpoint cannot run code, an unusable data root fails before
training, a checkpoint that does not fit says which file and how to retrain, and Ctrl-C during
a save is a clean KeyboardInterrupt that leaves a whole file.
"""

import os
import pickle
import signal

import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset

from course_lib import checkpoints
from course_lib.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from course_lib.train import TrainingDiverged, fit


def loaders():
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(32, 2, generator=generator)
    y = 3 * x[:, :1] - 2 * x[:, 1:]
    return (DataLoader(TensorDataset(x[:24], y[:24]), batch_size=8),
            DataLoader(TensorDataset(x[24:], y[24:]), batch_size=8))


def mse(model, batch):
    return torch.nn.functional.mse_loss(model(batch[0]), batch[1])


def new_model():
    torch.manual_seed(0)
    return torch.nn.Linear(2, 1)


@pytest.fixture
def data_root(tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    monkeypatch.setenv("COURSE_PRESET", "class")
    return tmp_path


def test_a_nan_validation_loss_raises_naming_the_epoch_and_saves_nothing(data_root):
    train, val = loaders()
    model = new_model()

    def nan_in_validation_of_epoch_2(model, batch):
        loss = mse(model, batch)
        if not model.training:
            nan_in_validation_of_epoch_2.evaluations += 1
            if nan_in_validation_of_epoch_2.evaluations > 1:  # epoch 2's validation batches
                return loss * float("nan")
        return loss

    nan_in_validation_of_epoch_2.evaluations = 0
    with pytest.raises(TrainingDiverged, match="validation loss became nan after epoch 2"):
        fit(model, train, val, nan_in_validation_of_epoch_2,
            torch.optim.SGD(model.parameters(), lr=0.01), epochs=4, checkpoint="nan_val",
            progress=False, device="cpu")
    assert not list(data_root.rglob("*.pt")), "the epoch-1 checkpoint of a diverged run is removed"


class Normalised(torch.nn.Module):
    """A BatchNorm whose running variance we can break while the parameters stay finite."""

    def __init__(self):
        super().__init__()
        self.norm = torch.nn.BatchNorm1d(2)
        self.linear = torch.nn.Linear(2, 1)

    def forward(self, x):
        return self.linear(self.norm(x))


def test_an_infinite_buffer_is_caught_although_the_parameters_are_finite():
    train, val = loaders()
    torch.manual_seed(0)
    model = Normalised()

    def breaks_the_running_variance(model, batch):
        if model.training:  # as a huge batch variance would, through the running average
            model.norm.running_var.fill_(float("inf"))
        return mse(model, batch)

    with pytest.raises(TrainingDiverged, match=r"'norm.running_var' .* after epoch 1"):
        fit(model, train, val, breaks_the_running_variance,
            torch.optim.SGD(model.parameters(), lr=0.01), epochs=2, progress=False, device="cpu")
    assert all(torch.isfinite(p).all() for p in model.parameters())


class Payload:
    """Unpickling this runs ``os.system``: what a malicious checkpoint would do."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_pickle_payload_in_a_checkpoint_does_not_run(tmp_path):
    marker = tmp_path / "payload_ran"
    path = tmp_path / "evil.pt"
    torch.save({"model": {}, "history": Payload(marker)}, path)
    with pytest.raises(CheckpointError, match="evil.pt"):
        load_checkpoint(path)
    assert not marker.exists()
    pickle.loads(pickle.dumps(Payload(marker)))
    assert marker.exists(), "control: the payload does run when unpickled without restriction"


def test_a_saved_run_loads_with_weights_only(data_root):
    train, val = loaders()
    model = new_model()
    fit(model, train, val, mse, torch.optim.Adam(model.parameters(), lr=0.01), epochs=2,
        scheduler=None, checkpoint="plain", progress=False, device="cpu")
    path = next(data_root.rglob("plain-*.pt"))
    state = torch.load(path, weights_only=True)  # raises if anything but plain data is inside
    assert state["finished"] and len(state["history"]["columns"]["val_loss"]) == 2


def test_an_unwritable_checkpoint_folder_fails_before_training(tmp_path, monkeypatch):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the data root should be")
    monkeypatch.setenv("COURSE_DATA", str(blocker / "data"))
    monkeypatch.setenv("COURSE_PRESET", "class")
    train, val = loaders()
    model = new_model()

    def must_not_train(model, batch):
        raise AssertionError("trained before checking the folder")

    with pytest.raises(PermissionError, match="cannot write checkpoints to .*not_a_folder"):
        fit(model, train, val, must_not_train, torch.optim.SGD(model.parameters(), lr=0.1),
            epochs=1, checkpoint="nowhere", progress=False, device="cpu")


def test_a_checkpoint_that_does_not_fit_names_the_file_and_how_to_retrain(data_root):
    train, val = loaders()
    model = new_model()
    fit(model, train, val, mse, torch.optim.SGD(model.parameters(), lr=0.1), epochs=1,
        checkpoint="fits", progress=False, device="cpu")
    path = next(data_root.rglob("fits-*.pt"))
    state = load_checkpoint(path)
    state["best_model"] = {"weight": torch.zeros(3, 3)}  # wrong shape, missing bias
    save_checkpoint(path, state)
    fresh = new_model()
    with pytest.raises(CheckpointError, match=rf"{path.name}.*COURSE_RETRAIN=1"):
        fit(fresh, train, val, mse, torch.optim.SGD(fresh.parameters(), lr=0.1),
            epochs=1, checkpoint="fits", progress=False, device="cpu")


def test_ctrl_c_during_a_save_is_a_clean_interrupt_after_a_whole_file(tmp_path, monkeypatch):
    path = tmp_path / "run.pt"
    real_save = torch.save
    handler_before = signal.getsignal(signal.SIGINT)  # SIG_IGN where CI starts pytest in the background

    def interrupted_save(state, file):
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C arrives while the file is being written
        real_save(state, file)

    monkeypatch.setattr(checkpoints.torch, "save", interrupted_save)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, {"model": {"w": torch.ones(3)}, "history": {}})
    monkeypatch.undo()
    assert torch.equal(load_checkpoint(path)["model"]["w"], torch.ones(3))
    assert [p.name for p in tmp_path.iterdir()] == ["run.pt"], "temp file left behind"
    assert signal.getsignal(signal.SIGINT) is handler_before  # the caller's handler is back
