"""The checkpoint cache never reloads a stale run: every change that alters the result trains anew.

Each case trains a small run in the class preset (so it is cached), then asks for the same
run with one thing changed while the optimiser is booby-trapped: a cache hit does not step,
a new run does. The same configuration built again from fresh objects must hit the cache.
The last section edits course_lib's source as a checkout would and checks that the key moves
exactly when the code does (not for a docstring, a comment or a module the run cannot reach).
"""

import functools
import json

import numpy as np
import pytest
import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, Subset

from cache_helpers import in_function, new_comment, new_docstring, new_statement
from course_lib import fingerprint
from course_lib.datasets import StereoScenes
from course_lib.fingerprint import describe, describe_data, key_of
from course_lib.losses.flow import multiscale_epe
from course_lib.metrics.flow import epe
from course_lib.models import FlowNetC
from course_lib.train import EarlyStopping, fit, run_description


class Scale:
    """A transform object: multiplies ``x`` by ``factor`` (a callable with state)."""

    def __init__(self, factor):
        self.factor = factor

    def __call__(self, sample, rng):
        return {**sample, "x": sample["x"] * self.factor}


def jitter(sample, rng):
    return {**sample, "x": sample["x"] + 0.01 * torch.from_numpy(rng.normal(size=2)).float()}


class LinearPairs(Dataset):
    """``y = 3 x0 - 2 x1 + noise``; sample ``i`` drawn from ``default_rng([seed, i])``."""

    def __init__(self, num_samples, seed=0, *, noise=0.0, transform=None):
        self.num_samples, self.seed = num_samples, seed
        self.noise, self.transform = noise, transform

    def __len__(self):
        return self.num_samples

    def __getitem__(self, index):
        rng = np.random.default_rng([self.seed, index])
        x = torch.from_numpy(rng.normal(size=2)).float()
        y = (3 * x[0] - 2 * x[1] + self.noise * rng.normal())[None].float()
        sample = {"x": x, "y": y}
        return sample if self.transform is None else self.transform(sample, rng)

    def describe(self):
        return {"class": "LinearPairs", "num_samples": self.num_samples, "seed": self.seed,
                "options": {"noise": self.noise}, "transform": self.transform}


class NoDescribe(Dataset):
    """A dataset without ``describe()``: the key falls back to class, length and content."""

    def __init__(self, offset=0.0):
        self.offset = offset

    def __len__(self):
        return 16

    def __getitem__(self, index):
        x = torch.tensor([index / 16.0, 1.0])
        return {"x": x + self.offset, "y": x[:1] * 2}


def mse(model, batch):
    return torch.nn.functional.mse_loss(model(batch["x"]), batch["y"])


def mae(model, batch):
    return (model(batch["x"]) - batch["y"]).abs().mean()


def scaled_mse(model, batch, weight=1.0):
    return weight * mse(model, batch)


def loss_from_source(text):
    """A function named ``loss`` compiled from ``text`` (same qualified name, other source)."""
    namespace = {"torch": torch}
    exec(text, namespace)
    return namespace["loss"]


LOSS_A = "def loss(model, batch):\n    return ((model(batch['x']) - batch['y']) ** 2).mean()\n"
LOSS_B = "def loss(model, batch):\n    return ((model(batch['x']) - batch['y']).abs()).mean()\n"
warmup = 4  # read by the scheduler's lambda below: changing it must change the key


def warm_up(step):
    return min(1.0, (step + 1) / warmup)


def configure(change=None):
    """Fresh objects for one run; ``change`` names the one thing that differs from the base."""
    settings = {"seed": 0, "noise": 0.0, "transform": None, "batch": 8,
                "loss": loss_from_source(LOSS_A), "metrics": {"mae": mae}, "scheduler": None,
                "clip": None,
                "stop": None, "lr": 0.1, "epochs": 2, "max_steps": None, "init": 0,
                "optimizer": torch.optim.SGD, "run_config": None}
    changes = {
        "dataset seed": {"seed": 1}, "dataset option": {"noise": 0.1},
        "transform object": {"transform": Scale(2.0)}, "transform function": {"transform": jitter},
        "loss function": {"loss": mae}, "loss source": {"loss": loss_from_source(LOSS_B)},
        "loss keyword": {"loss": functools.partial(scaled_mse, weight=2.0)},
        "metrics": {"metrics": {"mae": mae, "mse": mse}},
        "scheduler": {"scheduler": "step"}, "scheduler setting": {"scheduler": "step-0.5"},
        "clipping": {"clip": 1.0}, "early stopping": {"stop": EarlyStopping(patience=1)},
        "learning rate": {"lr": 0.05}, "epochs": {"epochs": 3}, "max_steps": {"max_steps": 3},
        "initial weights": {"init": 1}, "optimizer": {"optimizer": torch.optim.Adam},
        "global batch": {"batch": 4}, "run_config": {"run_config": {"a": 1}},
    }
    settings.update(changes.get(change, {}))
    data = LinearPairs(32, settings["seed"], noise=settings["noise"],
                       transform=settings["transform"])
    torch.manual_seed(settings["init"])
    model = torch.nn.Linear(2, 1)
    optimizer = settings["optimizer"](model.parameters(), lr=settings["lr"])
    scheduler = None
    if settings["scheduler"] == "step":
        scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=1, gamma=0.9)
    elif settings["scheduler"] == "step-0.5":
        scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=1, gamma=0.5)
    elif settings["scheduler"] == "warmup":
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, warm_up)
    train = DataLoader(data, batch_size=settings["batch"], shuffle=True,
                       generator=torch.Generator().manual_seed(0))
    val = DataLoader(LinearPairs(16, 9), batch_size=16)
    return dict(model=model, train_loader=train, val_loader=val, loss_fn=settings["loss"],
                optimizer=optimizer, epochs=settings["epochs"], metrics=settings["metrics"],
                scheduler=scheduler, scheduler_step="epoch" if scheduler else None,
                clip_grad_norm=settings["clip"], early_stopping=settings["stop"],
                max_steps=settings["max_steps"], run_config=settings["run_config"])


CHANGES = ["dataset seed", "dataset option", "transform object", "transform function",
           "loss function", "loss source", "loss keyword", "metrics", "scheduler",
           "scheduler setting", "clipping", "early stopping", "learning rate", "epochs",
           "max_steps", "initial weights", "optimizer", "global batch", "run_config"]


def run(arguments):
    return fit(checkpoint="key_test", progress=False, device="cpu", **arguments)


@pytest.fixture
def class_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    monkeypatch.setenv("COURSE_PRESET", "class")
    return tmp_path


def trap_optimizers(monkeypatch):
    def must_not_train(self, closure=None):
        raise AssertionError("trained")

    for optimizer in (torch.optim.SGD, torch.optim.Adam):
        monkeypatch.setattr(optimizer, "step", must_not_train)


@pytest.mark.parametrize("change", CHANGES)
def test_each_change_that_alters_the_result_trains_anew(change, class_cache, monkeypatch):
    base = "scheduler" if change == "scheduler setting" else None
    run(configure(base))
    trap_optimizers(monkeypatch)
    assert run(configure(base)).from_cache, "the same configuration from fresh objects must hit"
    with pytest.raises(AssertionError, match="trained"):
        run(configure(change))


@pytest.mark.parametrize("base, changed", [("subset-even", "subset odd"),
                                           ("concat-2", "concat 3"), ("list", "list changed"),
                                           ("plain", "plain offset")])
def test_dataset_wrappers_and_sample_lists_key_by_content(base, changed):
    def key(data_name):
        arguments = configure()
        arguments["train_loader"] = DataLoader(
            _dataset(data_name), batch_size=8, shuffle=True,
            generator=torch.Generator().manual_seed(0))
        return key_of(run_description("k", **{k: arguments[k] for k in (
            "model", "optimizer", "epochs", "train_loader", "val_loader", "loss_fn")}))

    assert key(base) == key(base)
    assert key(base) != key(changed.replace(" ", "-"))


def _dataset(name):
    base = LinearPairs(32)
    return {"subset-even": Subset(base, range(0, 32, 2)),
            "subset-odd": Subset(base, range(1, 32, 2)),
            "concat-2": ConcatDataset([base, LinearPairs(8, 2)]),
            "concat-3": ConcatDataset([base, LinearPairs(8, 3)]),
            "list": [base[i] for i in range(32)],
            "list-changed": [base[i] for i in range(31)] + [{"x": base[31]["x"] + 1e-3,
                                                            "y": base[31]["y"]}],
            "plain": NoDescribe(), "plain-offset": NoDescribe(0.5)}[name]


def test_a_global_read_by_the_scheduler_lambda_keys_the_run(monkeypatch):
    def key():
        arguments = configure("scheduler")
        arguments["scheduler"] = torch.optim.lr_scheduler.LambdaLR(arguments["optimizer"],
                                                                   warm_up)
        return key_of(run_description(
            "k", arguments["model"], arguments["optimizer"], 2, arguments["train_loader"],
            None, mse, scheduler=arguments["scheduler"]))

    before = key()
    assert key() == before
    monkeypatch.setitem(warm_up.__globals__, "warmup", 8)
    assert key() != before


def test_descriptions_hold_no_memory_address_and_equal_objects_describe_alike():
    class Opaque:  # no __dict__ entries, default repr "<... object at 0x...>"
        __slots__ = ()

    first = json.dumps(describe({"transform": Scale(2.0), "thing": Opaque(), "fn": jitter}))
    second = json.dumps(describe({"transform": Scale(2.0), "thing": Opaque(), "fn": jitter}))
    assert "0x" not in first and first == second
    assert describe(Scale(2.0)) != describe(Scale(3.0))


def test_describe_data_uses_the_datasets_own_describe():
    class Noisy(LinearPairs):
        """Same describe() as LinearPairs, whatever junk it carries."""

    a, b = LinearPairs(8, seed=5), LinearPairs(8, seed=5)
    b.cache = {"junk": object()}
    assert describe_data(a) == describe_data(b)
    assert describe_data(a) != describe_data(LinearPairs(8, seed=6))


def test_the_scheduler_step_counters_do_not_key_the_run():
    arguments = configure("scheduler")
    optimizer, model = arguments["optimizer"], arguments["model"]
    plateau = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, patience=5)

    def key():
        return key_of(run_description("k", model, optimizer, 2, arguments["train_loader"],
                                      None, mse, scheduler=plateau, scheduler_step="epoch"))

    before = key()
    plateau.step(1.0)  # moves best, last_epoch and the bad-epoch counter, not the settings
    assert key() == before
    plateau.patience = 6
    assert key() != before


def test_an_in_place_change_of_a_kept_sample_changes_its_description():
    samples = [{"x": torch.zeros(64), "y": torch.ones(1)} for _ in range(4)]
    before = describe_data(samples)
    assert describe_data(samples) == before  # remembered digests give the same answer
    samples[2]["x"][5] = 1.0  # in place: the tensor's version counter moves
    assert describe_data(samples) != before
    samples[2]["x"] = torch.zeros(64)  # a new tensor with the old content
    assert describe_data(samples) == before


# ----------------------------------------------------------------------------- code in the key
#
# The key holds course_lib's code as the normalised syntax tree of each module a run can
# import. These tests edit a module's source as the checkout would (the reader of
# ``fingerprint`` is given the edited text) and ask whether the key moves.

def notebook_flow_loss(model, batch):
    """A loss as a notebook cell writes it: it calls two course_lib functions."""
    scales = model(batch["image1"], batch["image2"])
    return {"loss": multiscale_epe(scales, batch["flow"], batch["valid"]),
            "epe": epe(scales[0], batch["flow"], batch["valid"])}


def test_normalised_code_ignores_docstrings_comments_and_layout_but_not_code():
    base = 'def f(x):\n    """Double."""\n    return 2 * x\n'
    assert fingerprint.normalised_code(base) == fingerprint.normalised_code(
        "def f(x):  # doubles\n\n    return (2 *\n            x)\n")
    assert fingerprint.normalised_code(base) != fingerprint.normalised_code(
        'def f(x):\n    """Double."""\n    return 3 * x\n')


@pytest.mark.parametrize("module, change", [
    ("course_lib.metrics.flow", in_function("epe", new_statement)),
    ("course_lib.metrics.flow", in_function("endpoint_error", new_statement)),  # epe's callee
    ("course_lib.losses.flow", in_function("multiscale_epe", new_statement)),
    ("course_lib.conventions", lambda source: source.replace("DIV_FLOW = 20", "DIV_FLOW = 10")),
])
def test_editing_code_that_a_notebook_loss_can_reach_changes_its_description(checkout, module,
                                                                             change):
    before = describe(notebook_flow_loss)
    checkout(module, change)
    assert describe(notebook_flow_loss) != before


@pytest.mark.parametrize("module, change", [
    ("course_lib.metrics.flow", in_function("epe", new_docstring)),
    ("course_lib.metrics.flow", new_comment),
    ("course_lib.planning.search", in_function("astar", new_statement)),  # not reachable
    ("course_lib.models.detection", new_comment),
])
def test_docs_comments_layout_and_unreachable_modules_leave_it_alone(checkout, module, change):
    before = describe(notebook_flow_loss)
    checkout(module, change)
    assert describe(notebook_flow_loss) == before


def test_editing_the_correlation_function_changes_a_flownetc_description(checkout):
    torch.manual_seed(0)
    model = FlowNetC(width=0.125)
    before = describe(model)
    checkout("course_lib.models.correlation", in_function("correlation", new_docstring))
    assert describe(model) == before
    checkout("course_lib.models.correlation", in_function("correlation", new_statement))
    assert describe(model) != before


def test_editing_the_renderer_changes_a_procedural_datasets_description(checkout):
    scenes = StereoScenes(4, size=(32, 48), seed=0)
    before = describe_data(scenes)
    checkout("course_lib.synthetic.world", in_function("render", new_statement))
    assert describe_data(scenes) != before


def test_editing_fit_retrains_and_editing_its_docstring_reloads(checkout, class_cache,
                                                                monkeypatch):
    run(configure())
    checkout("course_lib.train", in_function("fit", new_docstring))
    trap_optimizers(monkeypatch)
    assert run(configure()).from_cache
    checkout("course_lib.train", in_function("fit", new_statement))
    with pytest.raises(AssertionError, match="trained"):
        run(configure())


def test_the_closure_of_a_flow_run_holds_its_layers_and_nothing_unrelated():
    closure = fingerprint.import_closure("course_lib.experiments.flow")
    assert {"course_lib.train", "course_lib.models.correlation", "course_lib.metrics.flow",
            "course_lib.synthetic.flying_shapes"} <= set(closure)
    assert not [name for name in closure
                if name.split(".")[1] in ("planning", "detection", "viz")]


def test_a_constant_read_through_a_package_face_keys_its_own_module_only(checkout):
    # experiments.depth reads CODE_BETA as ``from course_lib.losses import CODE_BETA``: the
    # key follows losses/depth.py, which assigns it, not every module of course_lib.losses.
    before = fingerprint.code_digest("course_lib.experiments.depth")
    checkout("course_lib.losses.disparity", in_function("scheduled_weights", new_statement))
    assert fingerprint.code_digest("course_lib.experiments.depth") == before
    checkout("course_lib.losses.depth",
             lambda source: source.replace("CODE_BETA = 1.0", "CODE_BETA = 0.5"))
    assert fingerprint.code_digest("course_lib.experiments.depth") != before
