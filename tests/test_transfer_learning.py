"""Transfer learning (notebook 04, section 8): a frozen encoder stays frozen, a pretrained
encoder survives its file, an ImageNet file in torchvision's layout drives the same UNet, and
the study's runs are the ones it names."""

import dataclasses

import pytest
import torch

from course_lib.experiments import depth, pretraining
from course_lib.models import FrozenEncoder, UNetDepth, build, frozen_parts, resnet18
from course_lib.models.resnet import load_weights

from test_resnet import expected_resnet_shapes


def training_steps(model, steps=3, size=(32, 48)):
    """A few Adam steps of ``model`` on random images towards random depths."""
    generator = torch.Generator().manual_seed(0)
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    model.train()
    for _ in range(steps):
        image = torch.randn(4, 3, *size, generator=generator)
        target = torch.rand(4, 1, *size, generator=generator) * 5 + 1
        optimizer.zero_grad()
        (model(image) - target).abs().mean().backward()
        optimizer.step()


def snapshot(module):
    return {name: tensor.clone() for name, tensor in module.state_dict().items()}


def test_a_frozen_encoder_keeps_its_weights_and_its_batch_norm_statistics():
    encoder = resnet18(width=8)
    before = snapshot(encoder)
    model = UNetDepth(encoder=FrozenEncoder(encoder))
    decoder_before = snapshot(model.decoder)
    assert frozen_parts(model)["encoder"] == 0.0 and frozen_parts(model)["decoder"] == 1.0
    training_steps(model)
    after = encoder.state_dict()
    assert all(torch.equal(before[name], after[name]) for name in before)  # running stats too
    assert not all(torch.equal(decoder_before[n], t) for n, t in model.decoder.state_dict().items())
    assert not encoder.training and model.decoder.training


def test_freezing_only_the_gradients_lets_batch_norm_drift():
    """The mistake FrozenEncoder prevents: requires_grad off, the model in training mode."""
    encoder = resnet18(width=8).requires_grad_(False)
    before = encoder.bn1.running_mean.clone()
    training_steps(UNetDepth(encoder=encoder), steps=1)
    assert not torch.equal(before, encoder.bn1.running_mean)


def test_a_saved_encoder_loads_back_exactly_and_is_named_by_its_weights(course_data):
    encoder = resnet18(width=8)
    path = pretraining.save_encoder(encoder, "rooms")
    assert path.parent == pretraining.pretrained_folder() == course_data / "pretrained"
    loaded = build("ResNet-18", width=8, weights=path)
    assert all(torch.equal(a, b) for a, b in zip(encoder.state_dict().values(),
                                                 loaded.state_dict().values()))
    assert list(path.parent.iterdir()) == [path]  # written whole: no temporary file left
    stamp = path.stat().st_mtime_ns
    assert pretraining.save_encoder(loaded, "rooms") == path and path.stat().st_mtime_ns == stamp
    with torch.no_grad():
        loaded.conv1.weight.add_(1.0)
    assert pretraining.save_encoder(loaded, "rooms") != path


def test_an_imagenet_file_in_torchvisions_layout_gives_a_frozen_unet(tmp_path):
    """What a student with torchvision's file does: the same call as for the course's own."""
    generator = torch.Generator().manual_seed(1)
    state = {key: (torch.randn(shape, generator=generator) if shape else torch.tensor(0))
             for key, shape in expected_resnet_shapes((2, 2, 2, 2), False).items()}
    state.update({key: torch.rand(value.shape, generator=generator) + 0.5
                  for key, value in state.items() if key.endswith("running_var")})
    path = tmp_path / "resnet18-f37072fd.pth"
    torch.save(state, path)
    model = UNetDepth(encoder=FrozenEncoder(build("ResNet-18", weights=path)),
                      decoder_channels=[16, 8, 8, 8])
    training_steps(model, steps=1, size=(32, 32))
    kept = model.encoder.encoder.state_dict()
    assert all(torch.equal(kept[key], state[key]) for key in state)
    with pytest.raises(ValueError, match="resnet18-f37072fd.pth"):  # the width must be 64
        load_weights(resnet18(width=16), path)


def test_the_notebooks_imagenet_call_trains_a_unet_on_torchvisions_file(course_data):
    """Section 8's last cell: ``train_transfer`` with torchvision's file at width 64."""
    generator = torch.Generator().manual_seed(2)
    state = {key: (torch.randn(shape, generator=generator) * 0.05 if shape else torch.tensor(0))
             for key, shape in expected_resnet_shapes((2, 2, 2, 2), False).items()}
    state.update({key: torch.ones(value.shape) for key, value in state.items()
                  if key.endswith("running_var")})
    path = course_data / "resnet18-f37072fd.pth"
    path.parent.mkdir(parents=True)
    torch.save(state, path)
    settings = depth.DepthSettings(size=(32, 32), n_train=8, n_val=2, n_test=2, n_small=4,
                                   small_epochs=1, width=64, batch_size=4, data_key="small")
    data = depth.depth_data(settings)
    for way in depth.TRANSFER_WAYS:
        model, history = depth.train_transfer(data, settings, "imagenet", way, path)
        encoder = model.encoder.encoder if way == "frozen" else model.encoder
        unchanged = all(torch.equal(encoder.state_dict()[key], state[key]) for key in state)
        assert history.epochs_run == 1 and unchanged == (way == "frozen"), way


def test_a_pretrained_encoder_goes_only_to_models_that_take_one():
    settings = dataclasses.replace(depth.settings(), width=4)
    encoder = resnet18(width=4)
    assert depth.build_model("UNet", settings, encoder).encoder is encoder
    with pytest.raises(ValueError, match="ResNet-FC builds its own encoder"):
        depth.build_model("ResNet-FC", settings, encoder)


def test_pretraining_rooms_are_none_of_the_depth_tasks_rooms():
    task = pretraining.pretrain_settings("rooms", (32, 32), 4)
    train, val = pretraining.pretraining_sets(task)
    assert set(pretraining.ROOM_SEEDS).isdisjoint({0, 1})  # depth_sets: seeds 0 and 1
    assert task.size == (16, 16) and len(train) == task.n_train and len(val) == task.n_val
    with pytest.raises(ValueError, match="unknown pretraining source 'imagenet'"):
        pretraining.pretrain_settings("imagenet", (32, 32), 4)


def test_the_full_presets_pretraining_rooms_are_rendered_again_not_kept(monkeypatch):
    """40,000 rooms at 120 x 160 would need about 15 GB kept in memory."""
    monkeypatch.setenv("COURSE_PRESET", "full")
    task = pretraining.pretrain_settings("rooms", (240, 320), 64)
    train, val = pretraining.pretraining_sets(task)
    assert (task.n_train, task.size) == (40000, (120, 160))
    assert not train.keep and val.keep


def test_the_shape_task_is_learnt_and_its_loss_is_cross_entropy():
    generator = torch.Generator().manual_seed(0)
    logits = torch.randn(6, 1000, generator=generator)
    labels = torch.tensor([0, 1, 2, 3, 0, 1])
    model = lambda image: logits  # noqa: E731
    batch = {"image": None, "label": labels}
    expected = -torch.log_softmax(logits, 1)[torch.arange(6), labels].mean()
    assert torch.allclose(pretraining.classification_loss(model, batch), expected)
    logits[torch.arange(6), labels] = 100.0
    assert pretraining.classification_accuracy(model, batch) == 1.0


def test_the_study_names_every_run_once_and_refuses_an_unknown_way():
    names = [depth.transfer_run_name(*key) for key in depth.transfer_keys()]
    assert len(names) == len(set(names)) == 2 * (1 + 2 * 3)
    assert names[0] == depth.run_name("UNet", "L1", "small_subset")  # the overfitting run
    assert set(names) - {names[0]} <= set(depth.RUNS)
    with pytest.raises(ValueError, match="unknown way 'thawed'"):
        depth.train_transfer(None, depth.settings(), "rooms", "thawed", None)
