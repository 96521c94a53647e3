"""Sharing the checkpoint cache: one archive of a notebook's trained runs, checked on import.

An instructor trains once and exports (``python -m course_lib.experiments.archive export
notebook03.tar --notebook 03``); each student imports (``... import notebook03.tar``). Nothing
in an archive is trusted: every check passes before any file is installed, and a run is only
accepted under the key that this checkout computes for its notebook (the notebook's
``train_all`` is run as a dry run, :func:`course_lib.train.dry_run`).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import io
import json
import lzma
import os
import re
import shutil
import sys
import tarfile
import tempfile
import zlib
from pathlib import Path

from course_lib.checkpoints import (KEY_LENGTH, CheckpointError, check_writable,
                                    checkpoint_folder, load_checkpoint)
from course_lib.experiments import NOTEBOOKS, experiment
from course_lib.io import atomic_write
from course_lib.train import check_run_checkpoint, dry_run

__all__ = ["ImportRefused", "export_cache", "import_cache", "main"]


MANIFEST = "manifest.json"
MAX_MANIFEST_BYTES = 1 << 20
MAX_ENTRY_BYTES = 4 << 30
"""Largest checkpoint accepted from an archive (the full preset's biggest run is far smaller)."""
MAX_UNPACK_RATIO = 20
"""Most the members of an archive may add up to, as a multiple of the archive's size. Trained
weights barely compress (a plain tar, as :func:`export_cache` writes, is about 1); a member of
zeros compressed by gzip grows a thousand times."""
CHUNK = 1 << 20
"""Bytes read at a time when a member is copied and hashed."""
_ENTRY_NAME = re.compile(r"^(?P<name>[A-Za-z0-9_.]+)-(?P<preset>tiny|class|full)-"
                         r"(?P<key>[0-9a-f]{%d})\.pt$" % KEY_LENGTH)


def _course_lib_version() -> str:
    try:
        return importlib.metadata.version("course_lib")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _notebook_of(run_name: str) -> str | None:
    """The number of the notebook whose configuration trains ``run_name``, if any."""
    for number in NOTEBOOKS:
        if run_name in experiment(number).RUNS:
            return number
    return None


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for block in iter(lambda: file.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def export_cache(archive: str | Path, notebook: str | None = None,
                 preset: str | None = None) -> list[dict]:
    """Write the finished cache entries (of ``notebook`` and ``preset``, if given) to a tar.

    The tar holds ``manifest.json`` (course_lib version; per entry its file, run name, preset,
    configuration hash, notebook, size and SHA-256) and the files under ``checkpoints/``.
    Returns the manifest's entries.
    """
    entries = []
    for path in sorted(checkpoint_folder().glob("*.pt")):
        match = _ENTRY_NAME.match(path.name)
        if match is None or (preset and match["preset"] != preset):
            continue
        owner = _notebook_of(match["name"])
        if notebook and owner != notebook.split("_")[0].zfill(2):
            continue
        if not load_checkpoint(path)["finished"]:
            continue  # an interrupted run is not worth sharing
        entries.append({"file": path.name, "name": match["name"], "preset": match["preset"],
                        "key": match["key"], "notebook": owner, "bytes": path.stat().st_size,
                        "sha256": _sha256_file(path)})
    if not entries:
        raise FileNotFoundError(f"no finished cache entries under {checkpoint_folder()}"
                                + (f" for notebook {notebook}" if notebook else "")
                                + (f" in the {preset} preset" if preset else ""))
    manifest = json.dumps({"course_lib": _course_lib_version(), "entries": entries},
                          indent=1).encode()
    with atomic_write(Path(archive)) as file, tarfile.open(fileobj=file, mode="w") as tar:
        info = tarfile.TarInfo(MANIFEST)
        info.size = len(manifest)
        tar.addfile(info, io.BytesIO(manifest))
        for entry in entries:
            tar.add(checkpoint_folder() / entry["file"], arcname=f"checkpoints/{entry['file']}")
    return entries


class ImportRefused(ValueError):
    """An archive of checkpoints failed a check; nothing was imported."""


_DAMAGED = (OSError, EOFError, tarfile.TarError, zlib.error, lzma.LZMAError)
"""What reading a truncated or corrupted tar (or its gzip, bzip2 or xz stream) raises."""


def _expected_keys(notebook: str, preset: str, staged: Path) -> set[str]:
    """The file names that the installed course_lib computes for ``notebook`` in ``preset``,
    with the staged checkpoints as the cache (a stacked run's key depends on the weights of the
    run below it)."""
    saved = {name: os.environ.get(name) for name in ("COURSE_DATA", "COURSE_PRESET")}
    os.environ["COURSE_DATA"], os.environ["COURSE_PRESET"] = str(staged), preset
    try:
        with dry_run() as plan:
            experiment(notebook).train_all(progress=False)
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    return {run["path"].name for run in plan}


def import_cache(archive: str | Path) -> list[str]:
    """Install the entries of an archive made by :func:`export_cache`; their file names.

    Every check passes before anything is installed: a manifest, only regular files named
    ``checkpoints/<run>-<preset>-<key>.pt`` and listed in it (no ``..``, no links), each of the
    size and with the notebook the manifest states, together at most ``MAX_UNPACK_RATIO`` times
    the archive's size, each with its SHA-256 (computed while the file is copied in chunks, so
    a member is never held whole in memory), each a ``weights_only`` checkpoint with the
    entries that :mod:`course_lib.train` reads, and, for runs of a notebook, a key equal to the
    one the installed course_lib computes for that notebook and preset. Then each file is
    written atomically into the cache.

    Raises:
        ImportRefused: naming the archive, the entry and the failed check (a truncated or
            damaged archive included).
    """
    archive = Path(archive)
    try:
        tar = tarfile.open(archive, mode="r:*")
    except _DAMAGED:
        raise ImportRefused(f"{archive} is not a readable tar archive; nothing was "
                            "imported") from None
    with tar, tempfile.TemporaryDirectory(prefix=".import-", dir=_staging_parent()) as staging:
        staged = Path(staging)
        try:
            contents = _verified_contents(tar, staged, archive.stat().st_size)
        except ImportRefused as problem:
            raise ImportRefused(f"{archive}: {problem}; nothing was imported") from None
        for notebook, preset in sorted({(e["notebook"], e["preset"]) for e in contents
                                        if e["notebook"]}):
            expected = _expected_keys(notebook, preset, staged)
            for entry in contents:
                if (entry["notebook"], entry["preset"]) == (notebook, preset) and \
                        entry["file"] not in expected:
                    raise ImportRefused(
                        f"{archive}: {entry['file']} was trained with another configuration than "
                        f"the installed course_lib's for notebook {notebook} in the {preset} "
                        "preset (its key differs); nothing was imported")
        for entry in contents:
            with open(staged / "checkpoints" / entry["file"], "rb") as source, \
                    atomic_write(checkpoint_folder() / entry["file"]) as file:
                shutil.copyfileobj(source, file, CHUNK)
    return [entry["file"] for entry in contents]


def _staging_parent() -> Path:
    folder = checkpoint_folder()
    check_writable(folder)
    return folder


def _verified_contents(tar: tarfile.TarFile, staged: Path, archive_bytes: int) -> list[dict]:
    """The manifest entries of the checkpoints of ``tar``, each verified and copied to
    ``staged / "checkpoints"``; ImportRefused at the first failed check.

    The checks that need no member's data (names, types, sizes, manifest fields) pass for every
    member before any checkpoint is read.
    """
    members = _members(tar)
    entries = _manifest_entries(tar, members)
    checkpoints = [(member, _listed_entry(member, entries)) for member in members
                   if member.name != MANIFEST]
    _check_expansion(members, archive_bytes)
    (staged / "checkpoints").mkdir()
    for member, entry in checkpoints:
        target = staged / "checkpoints" / entry["file"]
        if _stage(tar, member, target) != entry.get("sha256"):
            raise ImportRefused(f"{member.name} does not match its SHA-256 in the manifest "
                                "(damaged or tampered with)")
        try:
            check_run_checkpoint(load_checkpoint(target), member.name)
        except CheckpointError as problem:
            raise ImportRefused(str(problem)) from None
    files = {entry["file"] for _, entry in checkpoints}
    missing = sorted(set(entries) - files)
    if missing:
        raise ImportRefused(f"the manifest lists files that the archive lacks: {missing}")
    return [entries[file] for file in sorted(files)]


def _members(tar: tarfile.TarFile) -> list[tarfile.TarInfo]:
    """Every member of ``tar`` (reading them reads the whole archive, which may be cut short)."""
    try:
        return tar.getmembers()
    except _DAMAGED as problem:
        raise ImportRefused(f"the archive is truncated or damaged ({problem})") from None


def _read(source, size: int, name: str) -> bytes:
    """Up to ``size`` bytes of the member ``name``; ImportRefused if the archive is truncated."""
    try:
        return source.read(size)
    except _DAMAGED as problem:
        raise ImportRefused(f"{name} cannot be read: the archive is truncated or damaged "
                            f"({problem})") from None


def _manifest_entries(tar: tarfile.TarFile, members: list[tarfile.TarInfo]) -> dict[str, dict]:
    """The manifest's entries by file name, once it parses as a course_lib manifest."""
    manifests = [m for m in members if m.name == MANIFEST and m.isfile()]
    if not manifests:
        raise ImportRefused(f"no {MANIFEST}")
    if manifests[0].size > MAX_MANIFEST_BYTES:
        raise ImportRefused(f"{MANIFEST} is {manifests[0].size} bytes, more than "
                            f"{MAX_MANIFEST_BYTES}")
    text = _read(tar.extractfile(manifests[0]), MAX_MANIFEST_BYTES, MANIFEST)
    try:
        return {entry["file"]: entry for entry in json.loads(text)["entries"]}
    except (ValueError, KeyError, TypeError, RecursionError) as problem:
        raise ImportRefused(f"{MANIFEST} is not a course_lib manifest ({problem!r})") from None


def _listed_entry(member: tarfile.TarInfo, entries: dict[str, dict]) -> dict:
    """The manifest entry of the checkpoint ``member``, once its name, type and size and the
    entry's fields agree (the notebook is the one whose configuration trains the run)."""
    folder, _, file = member.name.partition("/")
    match = _ENTRY_NAME.match(file)
    if not member.isfile() or folder != "checkpoints" or "/" in file or \
            file not in entries or not match:
        raise ImportRefused(f"refused entry {member.name!r}: only regular files "
                            "checkpoints/<run>-<preset>-<key>.pt listed in the manifest")
    entry = entries[file]
    if (match["name"], match["preset"], match["key"]) != (entry.get("name"),
                                                          entry.get("preset"),
                                                          entry.get("key")):
        raise ImportRefused(f"{member.name}: its name disagrees with the manifest")
    notebook = _notebook_of(match["name"])
    if entry.get("notebook") != notebook:
        raise ImportRefused(f"{member.name}: the manifest gives its notebook as "
                            f"{entry.get('notebook')!r}, expected {notebook!r} (the notebook "
                            f"whose configuration trains {match['name']!r})")
    if member.size > MAX_ENTRY_BYTES:
        raise ImportRefused(f"{member.name} is {member.size} bytes, more than {MAX_ENTRY_BYTES}")
    if member.size != entry.get("bytes"):
        raise ImportRefused(f"{member.name} is {member.size} bytes, the manifest states "
                            f"{entry.get('bytes')!r}")
    return entry


def _check_expansion(members: list[tarfile.TarInfo], archive_bytes: int) -> None:
    """ImportRefused when the members add up to more than MAX_UNPACK_RATIO times the archive."""
    total = sum(member.size for member in members)
    if total > MAX_UNPACK_RATIO * max(archive_bytes, 1):
        raise ImportRefused(f"its members add up to {total} bytes, more than {MAX_UNPACK_RATIO} "
                            f"times the archive's {archive_bytes} (MAX_UNPACK_RATIO; a "
                            "decompression bomb?)")


def _stage(tar: tarfile.TarFile, member: tarfile.TarInfo, target: Path) -> str:
    """Copy ``member`` to ``target`` in chunks of CHUNK bytes; return its SHA-256."""
    digest = hashlib.sha256()
    with tar.extractfile(member) as source, open(target, "wb") as sink:
        while block := _read(source, CHUNK, member.name):
            digest.update(block)
            sink.write(block)
    return digest.hexdigest()


def main(argv=None) -> int:
    """``python -m course_lib.experiments.archive export FILE.tar [--notebook NN] [--preset P]`` or
    ``import FILE.tar``."""
    parser = argparse.ArgumentParser(prog="python -m course_lib.experiments.archive",
                                     description="share trained runs of the checkpoint cache")
    commands = parser.add_subparsers(dest="command", required=True)
    export = commands.add_parser("export", help="write finished cache entries to a tar")
    export.add_argument("archive")
    export.add_argument("--notebook", help="only this notebook's runs, e.g. 03")
    export.add_argument("--preset", choices=("tiny", "class", "full"))
    load = commands.add_parser("import", help="verify and install the entries of a tar")
    load.add_argument("archive")
    args = parser.parse_args(argv)
    try:
        if args.command == "export":
            entries = export_cache(args.archive, args.notebook, args.preset)
            print(f"wrote {len(entries)} runs to {args.archive}: "
                  + ", ".join(e["file"] for e in entries))
        else:
            files = import_cache(args.archive)
            print(f"imported {len(files)} runs into {checkpoint_folder()}: " + ", ".join(files))
    except (ImportRefused, FileNotFoundError, PermissionError) as problem:
        print(f"error: {problem}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
