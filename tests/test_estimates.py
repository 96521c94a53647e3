"""course_lib.estimates: the steps and the time of a run, from one step timed on a copy."""

import torch
from torch.utils.data import DataLoader, TensorDataset

from course_lib import estimates


def linear_run(batch_size=8, samples=32):
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(10, 4), torch.nn.Dropout(0.5))
    data = TensorDataset(torch.randn(samples, 10), torch.randn(samples, 4))
    loader = DataLoader(data, batch_size=batch_size, shuffle=True,
                        generator=torch.Generator().manual_seed(3))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss = lambda net, batch: torch.nn.functional.mse_loss(net(batch[0]), batch[1])
    return model, optimizer, loss, loader


def test_steps_are_epochs_times_batches_capped_by_max_steps():
    model, optimizer, loss, loader = linear_run()
    assert estimates.estimate_run(model, optimizer, loss, loader, 5, None, "cpu")["steps"] == 20
    assert estimates.estimate_run(model, optimizer, loss, loader, 5, 7, "cpu")["steps"] == 7


def test_flops_of_a_linear_layer_are_two_matrix_products_of_the_whole_batch():
    """Forward x W^T and backward dL/dW (the input needs no gradient): 2 x 2 B N K operations
    for B x N inputs and K outputs, although only TIMED_SAMPLES of the batch were run."""
    model, optimizer, loss, loader = linear_run(batch_size=8)
    result = estimates.estimate_run(model, optimizer, loss, loader, 1, None, "cpu")
    assert result["flops"] == 2 * 2 * 8 * 10 * 4
    assert result["step_seconds"] > 0 and result["gpu_seconds"] > 0


def test_the_model_its_optimizer_and_every_random_generator_are_left_as_they_were():
    model, optimizer, loss, loader = linear_run()
    weights = {k: v.clone() for k, v in model.state_dict().items()}
    torch_state, loader_state = torch.get_rng_state(), loader.generator.get_state()
    estimates.estimate_run(model, optimizer, loss, loader, 2, None, "cpu")
    assert all(torch.equal(weights[k], v) for k, v in model.state_dict().items())
    assert not optimizer.state  # the copy's optimizer took the step
    assert torch.equal(torch.get_rng_state(), torch_state)
    assert torch.equal(loader.generator.get_state(), loader_state)


def test_durations_read_in_the_unit_that_fits():
    assert [estimates.format_duration(s) for s in (42, 720, 3.4 * 3600, 2.1 * 86400)] == \
        ["42 s", "12 min", "3.4 h", "2.1 d"]
