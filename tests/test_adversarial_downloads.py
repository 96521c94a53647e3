"""Hostile inputs to the checkpoint importer, the download script and a few loaders.

Every crafted archive or file is written by the test into ``tmp_path``; downloads come from the
local server of ``test_data_scripts`` on 127.0.0.1. The checkpoint archives hold a run of no
notebook (``myrun``), so no key is recomputed and nothing is trained.
"""

from __future__ import annotations

import hashlib
import io as bytes_io
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from course_lib import config, io
from course_lib.checkpoints import checkpoint_folder
from course_lib.experiments.archive import MANIFEST, ImportRefused, import_cache, main
from course_lib.models.resnet import load_weights, resnet18
from test_data_scripts import download, make_zip, server  # noqa: F401 (server: a fixture)

RUN_FILE = "myrun-tiny-0123456789ab.pt"


# ------------------------------------------------------------------ crafted checkpoint archives


def checkpoint_state(**changes) -> dict:
    """A checkpoint with the entries that course_lib.train writes; ``changes`` replace some."""
    history = {"columns": {"epoch": [1.0], "val_loss": [0.5]}, "best_epoch": 1,
               "weights_epoch": 1, "stop_reason": "", "seconds": 0.1}
    return {"model": {"weight": torch.ones(4)}, "optimizer": {"state": {}, "param_groups": []},
            "scheduler": None, "history": history, "best_value": 0.5, "best_model": None,
            "stale": 0, "rng": {"torch": torch.get_rng_state()}, "finished": True, **changes}


def checkpoint_bytes(state: dict | None = None) -> bytes:
    buffer = bytes_io.BytesIO()
    torch.save(checkpoint_state() if state is None else state, buffer)
    return buffer.getvalue()


def manifest_entry(data: bytes, file: str = RUN_FILE, **changes) -> dict:
    """The manifest entry that export_cache writes for ``data`` saved as ``file``."""
    name, preset, key = file.removesuffix(".pt").rsplit("-", 2)
    return {"file": file, "name": name, "preset": preset, "key": key, "notebook": None,
            "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(), **changes}


TRUTHFUL = object()
"""write_archive's default manifest: the one export_cache writes for the files."""


def write_archive(path: Path, files: dict[str, bytes], manifest=TRUTHFUL,
                  mode: str = "w") -> Path:
    """A tar (``mode="w:gz"``: a .tar.gz) of ``manifest`` (any JSON value) and
    ``checkpoints/<file>`` for each of ``files``."""
    if manifest is TRUTHFUL:
        manifest = {"course_lib": "test", "entries": [manifest_entry(data, file)
                                                      for file, data in files.items()]}
    members = {MANIFEST: json.dumps(manifest).encode(),
               **{f"checkpoints/{file}": data for file, data in files.items()}}
    with tarfile.open(path, mode) as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, bytes_io.BytesIO(data))
    return path


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty checkpoint cache (tiny preset) under ``tmp_path``; its folder."""
    monkeypatch.setenv("COURSE_PRESET", "tiny")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path / "data"))
    checkpoint_folder().mkdir(parents=True)
    return checkpoint_folder()


def refused(archive: Path, cache: Path, match: str) -> None:
    """``import_cache(archive)`` is refused with ``match`` and leaves ``cache`` empty."""
    with pytest.raises(ImportRefused, match=match):
        import_cache(archive)
    assert not list(cache.iterdir())


def test_a_crafted_valid_archive_imports(tmp_path, cache):
    """The baseline of this section: a well-formed archive of a run of no notebook installs."""
    data = checkpoint_bytes()
    for mode, name in (("w", "ok.tar"), ("w:gz", "ok.tar.gz")):
        assert import_cache(write_archive(tmp_path / name, {RUN_FILE: data}, mode=mode)) == \
            [RUN_FILE]
        assert (cache / RUN_FILE).read_bytes() == data


# ------------------------------------------------------------------ item 1: members are streamed

MEMBER_BYTES = 256 << 20
HEADROOM_BYTES = 128 << 20  # address space the child may add after a warm-up import
IMPORT_UNDER_A_MEMORY_CAP = """
import resource, sys
from course_lib.experiments.archive import main
assert main(["import", sys.argv[1]]) == 0  # warm-up: every module and buffer of an import
status = open("/proc/self/status").read()
used = int(status.split("VmSize:")[1].split()[0]) * 1024
resource.setrlimit(resource.RLIMIT_AS, (used + int(sys.argv[3]), resource.RLIM_INFINITY))
sys.exit(main(["import", sys.argv[2]]))
"""


def sparse_tar(path: Path, manifest: dict, name: str, size: int) -> Path:
    """A plain tar of ``manifest`` and a member ``name`` of ``size`` zero bytes, the zeros (and
    the end-of-archive blocks) left as a hole in the file: nothing is written for them."""
    data = json.dumps(manifest).encode()
    head = tarfile.TarInfo(MANIFEST)
    head.size = len(data)
    member = tarfile.TarInfo(name)
    member.size = size
    with open(path, "wb") as file:
        file.write(head.tobuf() + data + tarfile.NUL * (-len(data) % tarfile.BLOCKSIZE))
        file.write(member.tobuf())
        file.truncate(file.tell() + size + 2 * tarfile.BLOCKSIZE)
    return path


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads /proc (Linux)")
def test_a_large_member_is_hashed_in_chunks_under_a_memory_cap(tmp_path, cache):
    """A 256 MiB member is imported with 128 MiB of address space to spare: read whole it
    raises MemoryError; streamed, it is refused for its (wrong) SHA-256 with one line."""
    small = write_archive(tmp_path / "small.tar", {RUN_FILE: checkpoint_bytes()})
    entry = manifest_entry(b"", "bigrun-tiny-0123456789ab.pt", bytes=MEMBER_BYTES,
                           sha256="0" * 64)
    big = sparse_tar(tmp_path / "big.tar", {"entries": [entry]},
                     f"checkpoints/{entry['file']}", MEMBER_BYTES)
    child = subprocess.run([sys.executable, "-c", IMPORT_UNDER_A_MEMORY_CAP, str(small),
                            str(big), str(HEADROOM_BYTES)], capture_output=True, text=True,
                           env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=120)
    assert child.returncode == 1, child.stderr
    assert "Traceback" not in child.stderr and "MemoryError" not in child.stderr
    assert "bigrun" in child.stderr and "SHA-256" in child.stderr
    assert sorted(path.name for path in cache.iterdir()) == [RUN_FILE]


def test_a_gzip_bomb_is_refused_before_its_member_is_read(tmp_path, cache):
    """64 MiB of zeros in a .tar.gz of some 70 kB, declared truthfully in the manifest."""
    zeros = bytes(64 << 20)
    bomb = write_archive(tmp_path / "bomb.tar.gz", {RUN_FILE: zeros}, mode="w:gz")
    refused(bomb, cache, r"bomb.tar.gz: its members add up to \d+ bytes, more than 20 times")


def test_a_member_larger_than_the_manifest_states_is_refused(tmp_path, cache):
    data = checkpoint_bytes()
    manifest = {"entries": [manifest_entry(data, bytes=len(data) - 1)]}
    archive = write_archive(tmp_path / "grown.tar", {RUN_FILE: data}, manifest)
    refused(archive, cache, rf"{RUN_FILE} is {len(data)} bytes, the manifest states "
                            rf"{len(data) - 1}")


# ------------------------------------------------------------------ item 2: manifest and integrity


@pytest.mark.parametrize("notebook", [3, {"number": "03"}, "zz", [1]])
def test_a_notebook_field_of_another_type_is_refused(tmp_path, cache, notebook):
    data = checkpoint_bytes()
    manifest = {"entries": [manifest_entry(data, notebook=notebook)]}
    archive = write_archive(tmp_path / "field.tar", {RUN_FILE: data}, manifest)
    refused(archive, cache, rf"{RUN_FILE}: the manifest gives its notebook as .*expected None")


def test_a_null_notebook_does_not_skip_the_key_check(tmp_path, cache):
    """``flownets`` is notebook 03's run: a stale key under ``notebook: null`` is refused."""
    data, stale = checkpoint_bytes(), "flownets-tiny-000000000000.pt"
    archive = write_archive(tmp_path / "stale.tar", {stale: data})
    refused(archive, cache, rf"{stale}: the manifest gives its notebook as None, expected '03'")


def truncations(tmp_path: Path):
    """``(archive, cut)``: a .tar and a .tar.gz cut inside the checkpoint and inside the
    manifest, the cut files written next to them."""
    data = checkpoint_bytes(checkpoint_state(model={"weight": torch.rand(4096)}))
    for mode, suffix in (("w", ".tar"), ("w:gz", ".tar.gz")):
        whole = write_archive(tmp_path / f"whole{suffix}", {RUN_FILE: data}, mode=mode)
        raw = whole.read_bytes()
        for cut in (len(raw) // 2, 600):
            cut_file = tmp_path / f"cut{cut}{suffix}"
            cut_file.write_bytes(raw[:cut])
            yield cut_file


def test_truncated_archives_are_refused_and_nothing_is_installed(tmp_path, cache):
    for archive in truncations(tmp_path):
        refused(archive, cache, rf"{archive.name}(: .*)? (is not a readable tar|truncated)")


def test_the_command_line_prints_a_refusal_without_a_traceback(tmp_path, cache):
    data = checkpoint_bytes()
    archive = write_archive(tmp_path / "field.tar", {RUN_FILE: data},
                            {"entries": [manifest_entry(data, notebook={"n": 1})]})
    command = subprocess.run([sys.executable, "-m", "course_lib.experiments.archive", "import",
                              str(archive)], capture_output=True, text=True, timeout=120,
                             env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert command.returncode == 1 and command.stdout == ""
    assert command.stderr.startswith("error: ") and len(command.stderr.splitlines()) == 1
    assert "field.tar" in command.stderr and "nothing was imported" in command.stderr


def test_the_command_line_refuses_truncated_archives_in_one_line(tmp_path, cache, capsys):
    for archive in truncations(tmp_path):
        assert main(["import", str(archive)]) == 1
        errors = capsys.readouterr().err.splitlines()
        assert len(errors) == 1 and errors[0].startswith(f"error: {archive}")
    assert not list(cache.iterdir())


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=3),
    max_leaves=8)
ENTRY_FIELDS = ("file", "name", "preset", "key", "notebook", "bytes", "sha256")


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(ENTRY_FIELDS + ("entries", "manifest")), value=JSON_VALUES)
def test_any_json_in_the_manifest_is_imported_only_when_it_is_the_true_value(
        tmp_path, cache, field, value):
    """A manifest entry's field, its ``entries`` or the whole manifest replaced by any JSON
    value: the import is refused (and the cache unchanged) unless the value equals the true
    one."""
    data = checkpoint_bytes()
    entry = manifest_entry(data)
    manifest = {"entries": [entry]}
    if field == "manifest":
        true_value, manifest = manifest, value
    elif field == "entries":
        true_value, manifest["entries"] = manifest["entries"], value
    else:
        true_value, entry[field] = entry[field], value
    archive = write_archive(tmp_path / "fuzzed.tar", {RUN_FILE: data}, manifest)
    try:
        assert import_cache(archive) == [RUN_FILE] and value == true_value
        (cache / RUN_FILE).unlink()
    except ImportRefused:
        assert not list(cache.iterdir())


# ------------------------------------------------------------------ item 3: checkpoint layout


def without_best_epoch() -> dict:
    state = checkpoint_state()
    del state["history"]["best_epoch"]
    return state


def without_finished() -> dict:
    state = checkpoint_state()
    del state["finished"]
    return state


@pytest.mark.parametrize("state, problem", [
    (without_best_epoch(), r"no entry history\['best_epoch'\]"),
    (without_finished(), r"no entry 'finished'"),
    (checkpoint_state(history=[1.0, 2.0]), r"entry 'history' is a list, expected dict"),
    (checkpoint_state(finished="yes"), r"entry 'finished' is a str, expected bool"),
], ids=["no best_epoch", "no finished", "history a list", "finished a str"])
def test_a_checkpoint_of_another_layout_is_refused(tmp_path, cache, state, problem):
    archive = write_archive(tmp_path / "layout.tar", {RUN_FILE: checkpoint_bytes(state)})
    refused(archive, cache, rf"checkpoints/{RUN_FILE} is not a checkpoint of a "
                            rf"course_lib.train.fit run: {problem}.*nothing was imported")


# ------------------------------------------------------------------ item 4: a planted .part link


def test_a_planted_part_link_is_replaced_not_written_through(server, tmp_path):
    data = b"1\n2\n" * 1000
    (server.folder / "train.txt").write_bytes(data)
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"the user's own file\n")
    root = tmp_path / "root"
    (root / "comma_speed").mkdir(parents=True)
    (root / "comma_speed" / "train.txt.part").symlink_to(victim)
    remote = download.Remote("https://example.invalid/train.txt", "comma_speed/train.txt")
    download.install(remote, root, mirror=server.url)
    assert victim.read_bytes() == b"the user's own file\n"
    assert (root / "comma_speed" / "train.txt").read_bytes() == data
    assert not (root / "comma_speed" / "train.txt.part").exists()
    assert server.requests == [("/train.txt", None)]  # from byte 0, not from the victim's size


# ------------------------------------------------------------------ item 5: zips zipfile refuses


def zip_with(path: Path, field: str, value: int) -> None:
    """A stored zip of one member whose ``field`` (``"flags"`` or ``"method"``) is rewritten to
    ``value`` in its local and its central header (zipfile writes neither encryption nor
    method 6)."""
    local, central = {"flags": (6, 8), "method": (8, 10)}[field]
    make_zip(path, {"training/a.txt": b"abc"})
    raw = bytearray(path.read_bytes())
    for signature, offset in ((b"PK\x03\x04", local), (b"PK\x01\x02", central)):
        at = raw.index(signature) + offset
        raw[at:at + 2] = value.to_bytes(2, "little")
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("field, value, problem", [("flags", 0x1, "is encrypted"),
                                                   ("method", 6, "uses compression method 6")],
                         ids=["encrypted", "method 6"])
def test_a_zip_that_zipfile_cannot_unpack_is_refused_and_fetched_again(server, tmp_path, field,
                                                                       value, problem):
    remote = download.DATASETS["kitti2015"].files[0]
    zip_with(server.folder / "data_scene_flow.zip", field, value)
    with pytest.raises(download.DownloadError,
                       match=rf"data_scene_flow.zip.*'training/a.txt' {problem}"):
        download.install(remote, tmp_path, mirror=server.url)
    assert not list((tmp_path / "kitti2015").iterdir())  # neither the zip nor its .part
    make_zip(server.folder / "data_scene_flow.zip", {"training/a.txt": b"abc"})
    download.install(remote, tmp_path, mirror=server.url)
    assert (tmp_path / "kitti2015" / "training" / "a.txt").read_bytes() == b"abc"
    assert [header for _, header in server.requests] == [None, None]


# ------------------------------------------------------------------ item 6: smaller hardenings


def test_only_the_atomic_writers_temporaries_are_removed(tmp_path):
    finished = subprocess.Popen(["true"])
    finished.wait()
    notes = tmp_path / f".notes{io.TEMPORARY_MARK}backup"
    dated = tmp_path / f".notes{io.TEMPORARY_MARK}{finished.pid}-2024-05-01"
    stale = tmp_path / f".model.pt{io.TEMPORARY_MARK}{finished.pid}-abc_12xy"
    for path in (notes, dated, stale):
        path.write_text("x")
    assert io.remove_stale_temporaries(tmp_path) == [stale]
    assert notes.exists() and dated.exists() and not stale.exists()


def strict_utf8_stream() -> bytes_io.TextIOWrapper:
    return bytes_io.TextIOWrapper(bytes_io.BytesIO(), encoding="utf-8", errors="strict")


def test_a_root_that_is_not_utf8_is_printed_escaped(server, tmp_path, monkeypatch):
    """``--root`` with the byte 0xff, on a terminal that only takes UTF-8."""
    root = str(tmp_path / os.fsdecode(b"caf\xff"))
    out, err = strict_utf8_stream(), strict_utf8_stream()
    monkeypatch.setattr(sys, "stdout", out)
    monkeypatch.setattr(sys, "stderr", err)
    assert download.main(["list", "--root", root]) == 0
    assert download.main(["sintel", "--root", root, "--mirror", server.url]) == 1  # a 404
    out.flush()
    err.flush()
    assert "caf\\udcff" in out.buffer.getvalue().decode()
    assert err.buffer.getvalue().decode().startswith("error: ")


class Payload:
    """Any class: a pickle holding it is code that ``weights_only`` refuses to run."""


def test_unsafe_or_damaged_weights_are_a_value_error_naming_the_file(tmp_path):
    torch.save({"conv1.weight": Payload()}, tmp_path / "pickled.pth")
    torch.save(resnet18(width=8).state_dict(), tmp_path / "whole.pth")
    raw = (tmp_path / "whole.pth").read_bytes()
    (tmp_path / "cut.pth").write_bytes(raw[:len(raw) // 2])
    for name in ("pickled.pth", "cut.pth"):
        with pytest.raises(ValueError, match=rf"{name} is not a readable file of weights"):
            load_weights(resnet18(width=8), tmp_path / name)


@pytest.mark.parametrize("value", ["cuda:01", "cuda:99999999999", "cuda:1000"])
def test_a_device_index_with_a_leading_zero_or_four_digits_is_refused(monkeypatch, value):
    monkeypatch.setenv("COURSE_DEVICE", value)
    with pytest.raises(ValueError, match="COURSE_DEVICE"):
        config.device()
