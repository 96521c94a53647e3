"""``fit`` under ``torchrun --standalone --nproc_per_node=2`` on the CPU (gloo).

Two processes with batch 4 each must take the same steps as one process with batch 8 (the
gradients are averaged, the data sharded): equal weights, the same (all-reduced) training
loss on every rank, one checkpoint file, a run interrupted mid-epoch resumes to the same
weights, and a NaN on one rank stops both. The worker script is ``tests/distributed_worker.py``.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
import distributed_worker as worker  # noqa: E402

TORCHRUN = Path(sys.executable).with_name("torchrun")


@pytest.fixture(scope="module")
def two_process_run(tmp_path_factory):
    out, data = tmp_path_factory.mktemp("ddp_out"), tmp_path_factory.mktemp("ddp_data")
    environment = {**os.environ, "COURSE_DATA": str(data), "COURSE_PRESET": "class",
                   "OMP_NUM_THREADS": "1",
                   "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]),
                                                  os.environ.get("PYTHONPATH", "")])}
    finished = subprocess.run(
        [str(TORCHRUN), "--standalone", "--nproc_per_node=2",
         str(Path(__file__).with_name("distributed_worker.py")), str(out)],
        env=environment, capture_output=True, text=True, timeout=120)
    assert finished.returncode == 0, finished.stdout[-3000:] + finished.stderr[-3000:]
    # issue 27, item 14: a rank that exits with gloo's threads running is aborted by the C++
    # runtime; course_lib.distributed leaves the process group at exit
    assert "terminate called" not in finished.stderr, finished.stderr[-3000:]
    return out, data


def load(out, name, rank):
    return torch.load(out / f"{name}-rank{rank}.pt", weights_only=True)


def test_two_processes_with_batch_4_equal_one_process_with_batch_8(two_process_run, tmp_path,
                                                                    monkeypatch):
    out, _ = two_process_run
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    single, history = worker.train(worker.GLOBAL_BATCH)
    for rank in (0, 1):
        result = load(out, "ddp", rank)
        for name, value in single.state_dict().items():
            torch.testing.assert_close(result["weights"][name], value, rtol=1e-5, atol=1e-6)
        # the training loss is the mean over both processes' samples, on every rank
        assert result["history"]["columns"]["train_loss"] == pytest.approx(
            history["train_loss"], rel=1e-5)


def test_only_rank_0_writes_one_checkpoint_per_run(two_process_run):
    _, data = two_process_run
    files = sorted(p.name for p in (data / "checkpoints").iterdir())
    assert len(files) == 2 and files[0].startswith("ddp-class-") and \
        files[1].startswith("resumed-class-"), files


def test_the_interrupted_distributed_run_resumes_to_the_same_weights(two_process_run):
    out, _ = two_process_run
    straight, resumed = load(out, "ddp", 0), load(out, "resumed", 0)
    for name, value in straight["weights"].items():
        torch.testing.assert_close(resumed["weights"][name], value, rtol=0, atol=0)
    assert resumed["history"]["columns"]["train_loss"] == straight["history"]["columns"][
        "train_loss"]


def test_one_rank_diverging_stops_every_rank_with_the_message(two_process_run):
    out, _ = two_process_run
    for rank in (0, 1):
        message = (out / f"diverged-rank{rank}.txt").read_text()
        assert "training loss became NaN or infinite at epoch 2, step 1" in message


def test_the_cache_key_records_the_global_batch(two_process_run, monkeypatch):
    _, data = two_process_run
    monkeypatch.setenv("COURSE_DATA", str(data))
    monkeypatch.setenv("COURSE_PRESET", "class")
    # one process with the same global batch finds the two-process run in the cache ...
    _, history = worker.train(worker.GLOBAL_BATCH, checkpoint="ddp", use_cache=True)
    assert history.from_cache
    # ... and with another global batch it does not
    _, history = worker.train(worker.GLOBAL_BATCH // 2, checkpoint="ddp", use_cache=True)
    assert not history.from_cache


@pytest.mark.parametrize("drop_last", [False, True])
def test_steps_per_epoch_counts_the_steps_of_every_process(drop_last):
    """A schedule sized with ``steps_per_epoch(N, B)`` fits the loader each of P processes
    iterates under torchrun: its DistributedSampler shard in batches of B / P."""
    from torch.utils.data import DataLoader, DistributedSampler

    from course_lib.train import steps_per_epoch

    for num_samples in range(1, 40):
        for processes, per_process in ((1, 8), (2, 4), (4, 2), (2, 3)):
            data = list(range(num_samples))
            for rank in range(processes):
                shard = DistributedSampler(data, num_replicas=processes, rank=rank,
                                           shuffle=False, drop_last=drop_last)
                loader = DataLoader(data, batch_size=per_process, sampler=shard,
                                    drop_last=drop_last)
                assert len(loader) == steps_per_epoch(num_samples, processes * per_process,
                                                      drop_last)


def test_a_global_batch_that_does_not_split_over_the_processes_is_refused():
    from torch.utils.data import DataLoader

    from course_lib import distributed

    loader = DataLoader(list(range(12)), batch_size=6)
    distributed.check_training_loader(loader, distributed.Context(3, 0, 0))  # 2 samples each
    with pytest.raises(ValueError, match="global batch 6 does not split evenly over 4 processes"):
        distributed.check_training_loader(loader, distributed.Context(4, 0, 0))
    with pytest.raises(TypeError, match="must be a torch DataLoader"):
        distributed.check_training_loader([torch.zeros(6)], distributed.Context(2, 0, 0))
