"""Reading an untrusted archive of checkpoints (:mod:`course_lib.experiments.archive`): every
member is checked before any is trusted, and nothing is read whole.

:func:`verified_contents` refuses, with :class:`ImportRefused` naming the member and the check:
a missing or oversized manifest, a member that is not a regular file
``checkpoints/<run>-<preset>-<key>.pt`` listed in it, a size or a notebook other than the
manifest states, members that add up to more than :data:`MAX_UNPACK_RATIO` times the archive (a
decompression bomb), a SHA-256 that differs (each member is hashed while it is copied in
chunks of :data:`CHUNK` bytes), a file that does not load with ``weights_only=True`` or was not
written by :func:`course_lib.train.fit`, and a truncated or damaged archive.
"""

from __future__ import annotations

import hashlib
import json
import lzma
import re
import tarfile
import zlib
from pathlib import Path

from course_lib.checkpoints import KEY_LENGTH, CheckpointError, load_checkpoint
from course_lib.experiments import NOTEBOOKS, experiment
from course_lib.train import check_run_checkpoint

__all__ = ["MANIFEST", "MAX_MANIFEST_BYTES", "MAX_ENTRY_BYTES", "MAX_UNPACK_RATIO", "CHUNK",
           "ENTRY_NAME", "DAMAGED", "ImportRefused", "notebook_of", "verified_contents"]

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
ENTRY_NAME = re.compile(r"^(?P<name>[A-Za-z0-9_.]+)-(?P<preset>tiny|class|full)-"
                        r"(?P<key>[0-9a-f]{%d})\.pt$" % KEY_LENGTH)
"""A checkpoint's file name, as :func:`course_lib.checkpoints.checkpoint_path` writes it."""


def notebook_of(run_name: str) -> str | None:
    """The number of the notebook whose configuration trains ``run_name``, if any."""
    for number in NOTEBOOKS:
        if run_name in experiment(number).RUNS:
            return number
    return None


class ImportRefused(ValueError):
    """An archive of checkpoints failed a check; nothing was imported."""


DAMAGED = (OSError, EOFError, tarfile.TarError, zlib.error, lzma.LZMAError)
"""What reading a truncated or corrupted tar (or its gzip, bzip2 or xz stream) raises."""


def verified_contents(tar: tarfile.TarFile, staged: Path, archive_bytes: int) -> list[dict]:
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
    except DAMAGED as problem:
        raise ImportRefused(f"the archive is truncated or damaged ({problem})") from None


def _read(source, size: int, name: str) -> bytes:
    """Up to ``size`` bytes of the member ``name``; ImportRefused if the archive is truncated."""
    try:
        return source.read(size)
    except DAMAGED as problem:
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
    match = ENTRY_NAME.match(file)
    if not member.isfile() or folder != "checkpoints" or "/" in file or \
            file not in entries or not match:
        raise ImportRefused(f"refused entry {member.name!r}: only regular files "
                            "checkpoints/<run>-<preset>-<key>.pt listed in the manifest")
    entry = entries[file]
    if (match["name"], match["preset"], match["key"]) != (entry.get("name"),
                                                          entry.get("preset"),
                                                          entry.get("key")):
        raise ImportRefused(f"{member.name}: its name disagrees with the manifest")
    notebook = notebook_of(match["name"])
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
