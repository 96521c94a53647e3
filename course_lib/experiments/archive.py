"""Sharing the checkpoint cache: one archive of a notebook's trained runs, checked on import.

An instructor trains once and exports (``python -m course_lib.experiments.archive export
notebook03.tar --notebook 03``); each student imports (``... import notebook03.tar``). Nothing
in an archive is trusted: every check passes before any file is installed, and a run is only
accepted under the key that this checkout computes for its notebook (the notebook's
``train_all`` is run as a dry run, :func:`course_lib.train.dry_run`). The checks of the
archive's members are in :mod:`course_lib.experiments.archive_members`.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import io
import json
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

from course_lib.checkpoints import check_writable, checkpoint_folder, load_checkpoint
from course_lib.environment import environment_set
from course_lib.experiments import experiment
from course_lib.experiments.archive_members import (CHUNK, DAMAGED, ENTRY_NAME, MANIFEST,
                                                    ImportRefused, notebook_of,
                                                    verified_contents)
from course_lib.io import atomic_write
from course_lib.train import dry_run

__all__ = ["ImportRefused", "export_cache", "import_cache", "main"]


def _course_lib_version() -> str:
    try:
        return importlib.metadata.version("course_lib")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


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
        match = ENTRY_NAME.match(path.name)
        if match is None or (preset and match["preset"] != preset):
            continue
        owner = notebook_of(match["name"])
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


def _expected_keys(notebook: str, preset: str, staged: Path) -> set[str]:
    """The file names that the installed course_lib computes for ``notebook`` in ``preset``,
    with the staged checkpoints as the cache (a stacked run's key depends on the weights of the
    run below it)."""
    with environment_set(COURSE_DATA=str(staged), COURSE_PRESET=preset), dry_run() as plan:
        experiment(notebook).train_all(progress=False)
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
    except DAMAGED:
        raise ImportRefused(f"{archive} is not a readable tar archive; nothing was "
                            "imported") from None
    with tar, tempfile.TemporaryDirectory(prefix=".import-", dir=_staging_parent()) as staging:
        staged = Path(staging)
        try:
            contents = verified_contents(tar, staged, archive.stat().st_size)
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
