"""Notebook 03's runs from the command line, and sharing them with a class (issue 17).

The notebook's configuration is shrunk (``settings`` patched to a few samples and one
epoch) so that the five flow runs train in seconds; everything else is the notebook's.
"""

import dataclasses
import io
import tarfile

import pytest

from course_lib.experiments.archive import ImportRefused, export_cache, import_cache, main
from course_lib.experiments import NOTEBOOKS, experiment
from course_lib.experiments import __main__ as command_line
from course_lib.experiments import flow
from course_lib.train import dry_run

from cache_helpers import (as_rank_0_of, in_function, new_comment, new_docstring, new_statement,
                           trap_training)


def small_settings(**changes):
    base = flow.FlowSettings(size=(64, 64), n_train=16, n_val=8, n_test=8, width=0.125,
                             displacement=2, epochs=1, stage_epochs=1, warmup=2)
    return dataclasses.replace(base, **changes)


def use_root(monkeypatch, root):
    monkeypatch.setenv("COURSE_DATA", str(root))
    return root


@pytest.fixture(scope="module")
def instructor(tmp_path_factory):
    """Notebook 03's runs trained once in an instructor's data root and exported to a tar."""
    folder = tmp_path_factory.mktemp("instructor")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(flow, "settings", small_settings)
        patch.setenv("COURSE_PRESET", "tiny")
        use_root(patch, folder / "data")
        flow.train_all(use_cache=True, progress=False)
        archive = folder / "notebook03.tar"
        entries = export_cache(archive, notebook="03")
    assert sorted(e["name"] for e in entries) == sorted(flow.RUNS)
    return folder


@pytest.fixture
def trained_archive(instructor, monkeypatch):
    monkeypatch.setattr(flow, "settings", small_settings)
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    use_root(monkeypatch, instructor / "data")
    return instructor / "notebook03.tar"


def listed_runs(output: str) -> dict[str, list[str]]:
    """The rows of ``--list``: run name -> [cached, steps, this machine, one GPU, checkpoint]."""
    rows = {}
    for line in output.splitlines():
        cells = line.split()
        if cells and cells[0] in flow.RUNS:
            rows[cells[0]] = [cells[1], cells[2], " ".join(cells[3:5]), " ".join(cells[5:7]),
                              cells[7]]
    return rows


def test_list_shows_each_run_and_whether_it_is_cached(trained_archive, capsys):
    assert command_line.main(["03", "--list"]) == 0
    rows = listed_runs(capsys.readouterr().out)
    assert sorted(rows) == sorted(flow.RUNS)
    assert all(row[0] == "yes" for row in rows.values())


def test_list_counts_the_optimizer_steps_of_every_run(monkeypatch, tmp_path, capsys):
    """16 pairs in batches of 8 are 2 steps an epoch; FlowNetS, FlowNetC and PWCNet train 3
    epochs, each stage of FlowNet2-CSS 2."""
    monkeypatch.setattr(flow, "settings",
                        lambda: small_settings(epochs=3, stage_epochs=2))
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    use_root(monkeypatch, tmp_path)
    assert command_line.main(["03", "--list"]) == 0
    output = capsys.readouterr().out
    rows = listed_runs(output)
    expected = {"flownets": 6, "flownetc": 6, "flownet2css_stage2": 4, "flownet2css_stage3": 4,
                "pwcnet": 6}
    assert {name: int(row[1]) for name, row in rows.items()} == expected
    assert all(row[0] == "no" and row[2].endswith(" s") for row in rows.values())
    assert "all runs" in output and " 26 " in output.split("all runs")[1]


def test_an_imported_cache_makes_the_notebook_load_instead_of_training(trained_archive, tmp_path,
                                                                       monkeypatch):
    student = use_root(monkeypatch, tmp_path / "student")
    imported = import_cache(trained_archive)
    assert len(imported) == len(flow.RUNS) and all((student / "checkpoints" / f).is_file() for f in imported)
    trap_training(monkeypatch)
    models = flow.train_all(use_cache=True, progress=False)
    assert set(models) == {"FlowNetS", "FlowNetC", "FlowNet2-CSS", "PWCNet"}


def rewrite(archive, target, change):
    """Copy the tar ``archive`` to ``target``, passing each (info, bytes) through ``change``."""
    with tarfile.open(archive) as source, tarfile.open(target, "w") as copy:
        for member in source.getmembers():
            info, data = change(member, source.extractfile(member).read())
            info.size = len(data)
            copy.addfile(info, io.BytesIO(data))
    return target


def test_a_tampered_file_is_refused_and_nothing_is_imported(trained_archive, tmp_path,
                                                            monkeypatch):
    def flip_a_byte(member, data):
        if member.name.startswith("checkpoints/flownetc"):
            data = data[:-100] + bytes([data[-100] ^ 1]) + data[-99:]
        return member, data

    tampered = rewrite(trained_archive, tmp_path / "tampered.tar", flip_a_byte)
    student = use_root(monkeypatch, tmp_path / "student")
    with pytest.raises(ImportRefused, match="flownetc.*SHA-256.*nothing was imported"):
        import_cache(tampered)
    assert not list(student.rglob("*.pt"))


def test_a_path_traversal_entry_is_refused_and_nothing_is_imported(trained_archive, tmp_path,
                                                                   monkeypatch):
    def escape(member, data):
        if member.name.startswith("checkpoints/flownets-"):
            member.name = "checkpoints/../../" + member.name.split("/")[-1]
        return member, data

    escaping = rewrite(trained_archive, tmp_path / "escaping.tar", escape)
    student = use_root(monkeypatch, tmp_path / "student")
    with pytest.raises(ImportRefused, match=r"refused entry '.*\.\./.*nothing was imported"):
        import_cache(escaping)
    assert not list(tmp_path.glob("*.pt")) and not list(student.rglob("*.pt"))


def test_runs_of_another_configuration_are_refused(trained_archive, tmp_path, monkeypatch):
    student = use_root(monkeypatch, tmp_path / "student")
    # the student's installed configuration differs from the instructor's (two epochs)
    monkeypatch.setattr(flow, "settings", lambda: small_settings(epochs=2))
    with pytest.raises(ImportRefused, match="another configuration.*notebook 03"):
        import_cache(trained_archive)
    assert not list(student.rglob("*.pt"))


def test_the_command_line_reports_a_refusal_in_one_line(tmp_path, monkeypatch, capsys):
    use_root(monkeypatch, tmp_path)
    (tmp_path / "junk.tar").write_bytes(b"not a tar")
    assert main(["import", str(tmp_path / "junk.tar")]) == 1
    error = capsys.readouterr().err
    assert error.startswith("error: ") and error.count("\n") == 1 and "junk.tar" in error


def planned_paths(module, processes: int, monkeypatch) -> list:
    """The cache files ``module.train_all`` would write, as rank 0 of ``processes`` processes."""
    with monkeypatch.context() as patch:
        as_rank_0_of(processes, patch)
        with dry_run() as plan:
            module.train_all(progress=False)
    return [run["path"] for run in plan]


@pytest.mark.parametrize("notebook", sorted(NOTEBOOKS))
def test_each_notebook_lists_its_runs_and_two_processes_keep_their_cache_entries(
        notebook, course_data, monkeypatch):
    """Under torchrun ``fit`` gets the notebook's loader, whose global batch each of N processes
    loads a share of, so every cache key is the notebook's: the same files as with one process."""
    module = experiment(notebook)
    one = planned_paths(module, 1, monkeypatch)
    assert [path.name.split("-tiny-")[0] for path in one] == list(module.RUNS)
    assert planned_paths(module, 2, monkeypatch) == one


# ----------------------------------------------------------------- the full preset (issue 23)

TRAINING_SIZE = {"01": "n_train", "03": "n_train", "04": "n_train", "05": "n_train",
                 "06": "num_frames", "07": "n_train", "09": "n_train", "10": "n_train"}
"""The field of each notebook's settings that counts its training data."""


@pytest.mark.parametrize("number", sorted(TRAINING_SIZE))
def test_the_full_preset_trains_on_more_data_than_class(number, monkeypatch):
    field, settings = TRAINING_SIZE[number], experiment(number).settings
    monkeypatch.setenv("COURSE_PRESET", "class")
    in_class = settings()
    monkeypatch.setenv("COURSE_PRESET", "full")
    in_full = settings()
    assert getattr(in_full, field) > getattr(in_class, field)


def test_full_renders_its_training_sets_on_the_fly_with_workers(monkeypatch):
    from course_lib import config
    monkeypatch.setenv("COURSE_PRESET", "class")
    assert config.keeps_rendered_data() and config.loader_workers() == 0
    monkeypatch.setenv("COURSE_PRESET", "full")
    assert not config.keeps_rendered_data() and 1 <= config.loader_workers() <= 8


def test_a_repeated_speed_log_drives_the_same_speeds_one_period_later():
    import numpy as np

    from course_lib.experiments.speed import KNOTS
    from course_lib.synthetic.scenes import repeated_log, smooth_speed_log
    knots = repeated_log(KNOTS, 3, pause=5.0)
    period, fps = KNOTS[-1][0] + 5.0, 20
    times = [time for time, _ in knots]
    assert len(knots) == 3 * len(KNOTS) and all(b > a for a, b in zip(times, times[1:]))
    log = smooth_speed_log(knots, int(3 * period * fps), fps)
    once = smooth_speed_log(KNOTS, int(KNOTS[-1][0] * fps), fps)
    np.testing.assert_allclose(log[: len(once)], once)
    np.testing.assert_allclose(log[int(period * fps): int(period * fps) + len(once)], once, atol=1e-9)


def test_an_archive_imports_into_a_checkout_that_differs_only_in_docs(trained_archive, tmp_path,
                                                                       monkeypatch, checkout):
    """The instructor's archive was keyed by this checkout's code; the student's checkout has
    reworded docstrings and comments in the flow runs' code: the keys, and the import, hold.
    A change of what the code computes is refused."""
    checkout("course_lib.metrics.flow", in_function("epe", new_docstring))
    checkout("course_lib.experiments.flow", in_function("flow_loss", new_docstring))
    checkout("course_lib.models.correlation", new_comment)
    use_root(monkeypatch, tmp_path / "student")
    assert len(import_cache(trained_archive)) == len(flow.RUNS)
    use_root(monkeypatch, tmp_path / "other student")
    checkout("course_lib.metrics.flow", in_function("epe", new_statement))
    with pytest.raises(ImportRefused, match="another configuration.*notebook 03"):
        import_cache(trained_archive)
