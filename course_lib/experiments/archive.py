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
import os
import re
import sys
import tarfile
import tempfile
from pathlib import Path

from course_lib.checkpoints import (KEY_LENGTH, CheckpointError, check_writable,
                                    checkpoint_folder, load_checkpoint)
from course_lib.experiments import NOTEBOOKS, experiment
from course_lib.io import atomic_write
from course_lib.train import dry_run

__all__ = ["ImportRefused", "export_cache", "import_cache", "main"]


MANIFEST = "manifest.json"
MAX_MANIFEST_BYTES = 1 << 20
MAX_ENTRY_BYTES = 4 << 30
"""Largest checkpoint accepted from an archive (the full preset's biggest run is far smaller)."""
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


def _read_member(tar: tarfile.TarFile, member: tarfile.TarInfo, limit: int) -> bytes:
    if member.size > limit:
        raise ImportRefused(f"{member.name} is {member.size} bytes, more than {limit}")
    return tar.extractfile(member).read()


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
    ``checkpoints/<run>-<preset>-<key>.pt`` and listed in it (no ``..``, no links), each with
    its SHA-256, each a ``weights_only`` checkpoint, and, for runs of a notebook, a key equal to
    the one the installed course_lib computes for that notebook and preset. Then each file is
    written atomically into the cache.

    Raises:
        ImportRefused: naming the archive, the entry and the failed check.
    """
    archive = Path(archive)
    try:
        tar = tarfile.open(archive, mode="r:*")
    except (OSError, tarfile.TarError):
        raise ImportRefused(f"{archive} is not a readable tar archive; nothing was "
                            "imported") from None
    with tar, tempfile.TemporaryDirectory(prefix=".import-", dir=_staging_parent()) as staging:
        staged = Path(staging)
        try:
            contents = _verified_contents(tar, staged)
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
            with atomic_write(checkpoint_folder() / entry["file"]) as file:
                file.write((staged / "checkpoints" / entry["file"]).read_bytes())
    return [entry["file"] for entry in contents]


def _staging_parent() -> Path:
    folder = checkpoint_folder()
    check_writable(folder)
    return folder


def _verified_contents(tar: tarfile.TarFile, staged: Path) -> list[dict]:
    members = tar.getmembers()
    manifests = [m for m in members if m.name == MANIFEST and m.isfile()]
    if not manifests:
        raise ImportRefused(f"no {MANIFEST}")
    try:
        manifest = json.loads(_read_member(tar, manifests[0], MAX_MANIFEST_BYTES))
        entries = {entry["file"]: entry for entry in manifest["entries"]}
    except (ValueError, KeyError, TypeError) as problem:
        raise ImportRefused(f"{MANIFEST} is not a course_lib manifest ({problem})") from None
    seen = set()
    (staged / "checkpoints").mkdir()
    for member in members:
        if member.name == MANIFEST:
            continue
        folder, _, file = member.name.partition("/")
        if not member.isfile() or folder != "checkpoints" or "/" in file or \
                file not in entries or not _ENTRY_NAME.match(file):
            raise ImportRefused(f"refused entry {member.name!r}: only regular files "
                                "checkpoints/<run>-<preset>-<key>.pt listed in the manifest")
        entry = entries[file]
        data = _read_member(tar, member, MAX_ENTRY_BYTES)
        if hashlib.sha256(data).hexdigest() != entry.get("sha256"):
            raise ImportRefused(f"{member.name} does not match its SHA-256 in the manifest "
                                "(damaged or tampered with)")
        match = _ENTRY_NAME.match(file)
        if (match["name"], match["preset"], match["key"]) != (entry.get("name"),
                                                              entry.get("preset"),
                                                              entry.get("key")):
            raise ImportRefused(f"{member.name}: its name disagrees with the manifest")
        (staged / "checkpoints" / file).write_bytes(data)
        try:
            load_checkpoint(staged / "checkpoints" / file)
        except CheckpointError as problem:
            raise ImportRefused(str(problem)) from None
        seen.add(file)
    missing = sorted(set(entries) - seen)
    if missing:
        raise ImportRefused(f"the manifest lists files that the archive lacks: {missing}")
    return [entries[file] for file in sorted(seen)]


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
