"""Download, verify and unpack the real datasets of the course into the data root.

    python data_scripts/download.py list                 # what can be fetched, and where it goes
    python data_scripts/download.py kitti2015            # one dataset
    python data_scripts/download.py nyu comma            # several
    python data_scripts/download.py all --root /big/disk # everything, somewhere else

Files go to ``course_lib.config.data_root()`` (``COURSE_DATA``, default ``~/course_data``)
unless ``--root`` says otherwise, in the folders the loaders of ``course_lib.datasets.real``
look in by default. Every download streams into ``NAME.part`` (never through a link planted
there) and resumes from there when the server honours HTTP ``Range`` requests (a 416 reply is
trusted only when the length it states equals the ``.part``'s). Before ``NAME.part`` is renamed
to ``NAME`` it is verified: the size and SHA-256 where they are published, the length the
server announced, and the format's own integrity (a zip's CRCs and members that Python can
unpack, the NYU file opening with its datasets, the split and label files parsing). A
``.part`` that fails is deleted. The SHA-256 of every installed file
(and the list of files unpacked from an archive) is recorded in a hidden ``.NAME.installed``
next to it, so a rerun re-verifies what is there and fetches again whatever changed or went
missing. Archives are unpacked by our own loop through a staging folder: absolute paths and
``..`` are refused, links and special files are skipped with a warning, every target path is
checked after resolving it, and the member count and the unpacked size are capped.

``--mirror URL`` (or ``COURSE_DATA_MIRROR``) fetches every file from ``URL/<file name>``
instead of the official address: a local copy, a faster mirror, or the tests' local server.
Any failure ends in one ``error:`` line that names the file, what happened and what to do.
"""

from __future__ import annotations

import argparse
import errno
import hashlib
import http.client
import importlib
import json
import os
import shutil
import stat
import sys
import tarfile
import tempfile
import urllib.error
import urllib.request
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from tqdm import tqdm

from course_lib import config, io
from course_lib.datasets import formats

CHUNK = 1 << 20
TIMEOUT_S = 60
"""Seconds without any byte from the server (connecting, headers or body) before giving up."""
MAX_MEMBERS = 250_000
"""Most members an archive may have (Flying Chairs, the largest, has 68,616 files)."""
MAX_UNPACK_RATIO = 20
"""Most an archive may grow when unpacked, as a multiple of its own size. The course's archives
hold PNG, PPM and .flo files, which zip compresses little (a few times at most); a zip bomb
grows a thousand times."""
AGAIN = "run the command again to resume"


def _zip_methods() -> frozenset[int]:
    """The zip compression methods this Python unpacks: stored and deflated, and bzip2 and
    LZMA where Python was built with their modules."""
    methods = {zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED}
    for method, module in ((zipfile.ZIP_BZIP2, "bz2"), (zipfile.ZIP_LZMA, "lzma")):
        try:
            importlib.import_module(module)
        except ImportError:
            continue
        methods.add(method)
    return frozenset(methods)


ZIP_METHODS = _zip_methods()


@dataclass(frozen=True)
class Remote:
    """One file to fetch: its official URL, where it goes (relative to the data root), its checks.

    ``kind`` names the format check: ``"zip"`` (CRCs; unpacked into the target's folder),
    ``"nyu_labeled"`` (HDF5 with NYU's datasets), ``"nyu_splits"``, ``"speed_labels"``,
    ``"chairs_split"`` (with ``lines`` labels), ``"mp4"`` (the ``ftyp`` box) or ``"file"``.
    """

    url: str
    target: str
    size: int | None = None
    sha256: str | None = None
    kind: str = "file"
    lines: int | None = None


@dataclass(frozen=True)
class Dataset:
    title: str
    files: tuple[Remote, ...]
    notes: str


# Pins: sizes and SHA-256 only where they are published. The comma.ai videos: the Git LFS
# pointers in github.com/commaai/speedchallenge/data; its train.txt: the file at commit
# 8815bb8d0a1d00adb8dd4419724afb4b1652feff of that repository; splits.mat: the official file,
# also published in the VainF/nyuv2-python-toolkit repository. KITTI, Sintel, Flying Chairs and
# the NYU labeled .mat publish no checksum: their formats' own checks apply, and the SHA-256
# computed at install time is recorded. Flying Chairs has 22,872 pairs (Dosovitskiy et al.,
# ICCV 2015: 22,232 train + 640 val), so its split file has 22,872 lines.
DATASETS = {
    "kitti2015": Dataset(
        "KITTI 2015 stereo / flow / scene flow (course_lib: KittiFlow2015, KittiStereo2015, "
        "KittiSceneFlow2015)",
        (Remote("https://s3.eu-central-1.amazonaws.com/avg-kitti/data_scene_flow.zip",
                "kitti2015/data_scene_flow.zip", kind="zip"),),
        "https://www.cvlibs.net/datasets/kitti/eval_scene_flow.php (CC BY-NC-SA 3.0)"),
    "flyingchairs": Dataset(
        "Flying Chairs (course_lib: FlyingChairs)",
        (Remote("https://lmb.informatik.uni-freiburg.de/data/FlyingChairs/FlyingChairs.zip",
                "FlyingChairs.zip", kind="zip"),
         Remote("https://lmb.informatik.uni-freiburg.de/resources/datasets/FlyingChairs/"
                "FlyingChairs_train_val.txt", "FlyingChairs_release/FlyingChairs_train_val.txt",
                kind="chairs_split", lines=22872)),
        "https://lmb.informatik.uni-freiburg.de/resources/datasets/FlyingChairs.en.html "
        "(research use only); a very large download"),
    "sintel": Dataset(
        "MPI Sintel (course_lib: Sintel)",
        (Remote("http://files.is.tue.mpg.de/sintel/MPI-Sintel-complete.zip",
                "sintel/MPI-Sintel-complete.zip", kind="zip"),),
        "http://sintel.is.tue.mpg.de/ ; US mirror: --mirror http://sintel.cs.washington.edu"),
    "nyu": Dataset(
        "NYU Depth v2, labeled subset and official split (course_lib: NYUDepthV2)",
        (Remote("http://horatio.cs.nyu.edu/mit/silberman/nyu_depth_v2/nyu_depth_v2_labeled.mat",
                "nyu_depth_v2/nyu_depth_v2_labeled.mat", kind="nyu_labeled"),
         Remote("http://horatio.cs.nyu.edu/mit/silberman/indoor_seg_sup/splits.mat",
                "nyu_depth_v2/splits.mat", size=2626, sha256=formats.NYU_SPLITS_SHA256,
                kind="nyu_splits")),
        "https://cs.nyu.edu/~silberman/datasets/nyu_depth_v2.html"),
    "comma": Dataset(
        "comma.ai speed challenge (course_lib: CommaSpeed)",
        (Remote("https://github.com/commaai/speedchallenge/raw/master/data/train.mp4",
                "comma_speed/train.mp4", size=130034541, kind="mp4",
                sha256="a9f16228de735cbe65946093287bc32e317bea52d0738b81340bcd28f72ae06f"),
         Remote("https://raw.githubusercontent.com/commaai/speedchallenge/master/data/train.txt",
                "comma_speed/train.txt", size=194353, kind="speed_labels",
                sha256="ee3f74f2f8231fb1174efbd038ac647130ab981699aec41e81befa6b83b7160c"),
         Remote("https://github.com/commaai/speedchallenge/raw/master/data/test.mp4",
                "comma_speed/test.mp4", size=66954539, kind="mp4",
                sha256="b55808a796608cd08857e199206f03f337e6b4087baa39626ba110746b690974")),
        "https://github.com/commaai/speedchallenge (the label unit is not stated; course_lib "
        "reads it as m/s)"),
}


class DownloadError(RuntimeError):
    """A download or its verification failed; the message says which file, why, and what to do."""


def say(message: str, file=None) -> None:
    """Print ``message`` to ``file`` (stdout by default), escaping what its encoding cannot show.

    A ``--root`` that is not valid UTF-8 reaches Python with surrogates in it (``\\udcff`` for
    the byte 0xff), which a strict UTF-8 terminal refuses to print; they appear as backslash
    escapes instead.
    """
    stream = file or sys.stdout
    encoding = getattr(stream, "encoding", None) or "utf-8"
    print(message.encode(encoding, "backslashreplace").decode(encoding), file=stream)


# ---------------------------------------------------------------- downloading


def source_url(remote: Remote, mirror: str | None) -> str:
    """The official URL, or ``mirror/<file name>`` when a mirror is given."""
    if not mirror:
        return remote.url
    return f"{mirror.rstrip('/')}/{PurePosixPath(remote.url).name}"


def part_path(destination: Path) -> Path:
    """Where ``destination`` is downloaded to before it is verified: ``NAME.part``."""
    return destination.with_name(destination.name + ".part")


def _reason(error: BaseException, timeout_s: float) -> str:
    """What went wrong on the network, in words (urllib wraps the cause in URLError.reason)."""
    cause = getattr(error, "reason", error)
    if isinstance(cause, TimeoutError):
        return f"no data from the server for {timeout_s:g} s (timed out)"
    if isinstance(cause, http.client.RemoteDisconnected):
        return "the server closed the connection without answering"
    if isinstance(cause, ConnectionResetError):
        return "the connection was reset"
    if isinstance(cause, http.client.BadStatusLine):
        return f"the server's reply is not HTTP ({str(cause)[:60]!r})"
    if isinstance(cause, http.client.IncompleteRead):
        return "the transfer ended before its last part"
    return str(cause) or type(cause).__name__


def _range_total(content_range: str | None) -> int | None:
    """The full length in a 416's ``Content-Range: bytes */LENGTH``, or None."""
    if content_range and content_range.startswith("bytes */") and content_range[8:].isdigit():
        return int(content_range[8:])
    return None


def fetch(url: str, destination: Path, size: int | None = None,
          timeout_s: float = TIMEOUT_S) -> bool:
    """Stream ``url`` into ``destination.part``, resuming where a previous try stopped.

    Returns whether it resumed an existing ``.part`` (the caller then verifies it and, if that
    fails, fetches once more from byte 0). A 416 ("range not satisfiable") means "the .part is
    complete" only when the server's stated length equals the ``.part``'s; otherwise the
    ``.part`` is stale or foreign and the download starts over. The ``.part`` is opened before
    the request and never through a link (:func:`open_part`). Raises DownloadError when the
    connection fails or fewer bytes arrive than announced; the ``.part`` stays for the next try.
    """
    part = part_path(destination)
    try:
        file = open_part(part)
    except OSError as error:
        raise _unwritable(part, error) from None
    with file:
        offset = os.fstat(file.fileno()).st_size
        request = urllib.request.Request(url, headers={"Range": f"bytes={offset}-"} if offset
                                         else {})
        try:
            response = urllib.request.urlopen(request, timeout=timeout_s)
        except urllib.error.HTTPError as error:
            if error.code == 416 and offset:
                if _range_total(error.headers.get("Content-Range")) == offset:
                    return True
                say(f"  {part.name}: the server cannot resume it (HTTP 416 for byte {offset}); "
                    f"starting again from byte 0")
                part.unlink()
                return fetch(url, destination, size, timeout_s)
            raise DownloadError(f"{url}: HTTP {error.code} {error.reason}; check the address, or "
                                f"try again later or with --mirror") from None
        except (OSError, http.client.HTTPException) as error:  # URLError is an OSError
            raise DownloadError(f"{url}: {_reason(error, timeout_s)}; {AGAIN}") from None
        with response:
            resumed = offset > 0 and response.status == 206
            if resumed and not response.headers.get("Content-Range", "").startswith(
                    f"bytes {offset}-"):
                raise DownloadError(f"{url}: asked for bytes {offset}- but the server sent "
                                    f"{response.headers.get('Content-Range')!r}; delete {part} "
                                    f"and run the command again")
            if offset and not resumed:  # a server without Range support sends everything
                file.truncate(0)
                offset = 0
            length = response.headers.get("Content-Length")
            if length is not None and not length.strip().isdigit():
                raise DownloadError(f"{url}: the server sent an invalid Content-Length "
                                    f"{length!r}; try again later or with --mirror")
            total = offset + int(length) if length is not None else size
            try:
                with tqdm(total=total, initial=offset, unit="B", unit_scale=True,
                          desc=destination.name, leave=False, disable=None) as bar:
                    while chunk := _read(response, url, timeout_s):
                        file.write(chunk)
                        bar.update(len(chunk))
                file.flush()
            except OSError as error:  # disk full, no permission, ...
                raise _unwritable(part, error) from None
    received = part.stat().st_size
    if total is not None and received != total:
        raise DownloadError(f"{url}: got {received} of {total} bytes; {AGAIN}")
    return resumed


def open_part(part: Path):
    """``part`` opened for appending, created if missing, never through a symbolic link.

    A link planted in the ``.part``'s place (say to a file outside the data root) would have
    the download appended to the file it points at: ``O_NOFOLLOW`` refuses to open it (ELOOP),
    and the link is replaced by a new, empty ``.part``.
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_NOFOLLOW
    try:
        handle = os.open(part, flags, 0o644)
    except OSError as error:
        if error.errno != errno.ELOOP:
            raise
        say(f"  {part.name}: is a link, not a download; replacing it with a new file")
        part.unlink()
        handle = os.open(part, flags, 0o644)
    return os.fdopen(handle, "ab")


def _unwritable(part: Path, error: OSError) -> DownloadError:
    """The error of a ``.part`` that cannot be opened or written (a full disk, no permission)."""
    return DownloadError(f"{part}: cannot write it ({error.strerror or error}); free some "
                         f"disk space or choose another --root, then {AGAIN}")


def _read(response, url: str, timeout_s: float) -> bytes:
    try:
        return response.read(CHUNK)
    except (OSError, http.client.HTTPException, ValueError) as error:  # ValueError: bad chunk size
        raise DownloadError(f"{url}: {_reason(error, timeout_s)}; {AGAIN}") from None


# ---------------------------------------------------------------- verification


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        while chunk := file.read(CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _check_zip(path: Path, remote: Remote) -> None:
    try:
        with zipfile.ZipFile(path) as archive:
            _check_zip_members(archive, path)
            broken = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as error:
        raise DownloadError(f"{path}: not a complete zip archive ({error})") from None
    if broken is not None:
        raise DownloadError(f"{path}: member {broken!r} fails its CRC check")


def _check_zip_members(archive: zipfile.ZipFile, path: Path) -> None:
    """DownloadError naming the first member that is encrypted (flag bit 0) or compressed with
    a method other than ZIP_METHODS: Python's zipfile could not unpack it."""
    for info in archive.infolist():
        if info.flag_bits & 0x1:
            raise DownloadError(f"{path}: member {info.filename!r} is encrypted; the official "
                                f"archive is not, so this is not the right file")
        if info.compress_type not in ZIP_METHODS:
            raise DownloadError(f"{path}: member {info.filename!r} uses compression method "
                                f"{info.compress_type}, which this script cannot unpack (it "
                                f"unpacks {sorted(ZIP_METHODS)}); this is not the right file")


def _check_mp4(path: Path, remote: Remote) -> None:
    with open(path, "rb") as file:
        if file.read(8)[4:] != b"ftyp":
            raise DownloadError(f"{path}: expected an MP4 file (an 'ftyp' box at byte 4)")


def _check_chairs_split(path: Path, remote: Remote) -> None:
    count = len(formats.read_chairs_split(path))
    if remote.lines is not None and count != remote.lines:
        raise DownloadError(f"{path}: {count} labels, expected {remote.lines} (one per pair)")


FORMAT_CHECKS = {
    "zip": _check_zip,
    "mp4": _check_mp4,
    "nyu_labeled": lambda path, remote: formats.count_nyu_samples(path),
    "nyu_splits": lambda path, remote: formats.read_nyu_splits(path, sha256=remote.sha256),
    "speed_labels": lambda path, remote: formats.read_speed_labels(path),
    "chairs_split": _check_chairs_split,
    "file": lambda path, remote: None,
}


def verify(path: Path, remote: Remote) -> str:
    """Check ``path`` against ``remote``'s size, SHA-256 and format; return its SHA-256.

    Raises DownloadError naming the file and what differs (an HTML error page fails them all).
    """
    actual = path.stat().st_size
    if remote.size is not None and actual != remote.size:
        raise DownloadError(f"{path}: {actual} bytes, the publisher lists {remote.size}")
    digest = sha256_of(path)
    if remote.sha256 is not None and digest != remote.sha256:
        raise DownloadError(f"{path}: SHA-256 {digest} differs from the published {remote.sha256}")
    try:
        FORMAT_CHECKS[remote.kind](path, remote)
    except io.FormatError as error:
        raise DownloadError(str(error)) from None
    return digest


def record_path(destination: Path) -> Path:
    """The hidden JSON record of an installed file: ``.NAME.installed`` next to it."""
    return destination.with_name(f".{destination.name}.installed")


def _write_record(destination: Path, remote: Remote, sha256: str, size: int,
                  members: dict[str, int] | None) -> None:
    record = {"url": remote.url, "size": size, "sha256": sha256}
    if members is not None:
        record["members"] = members
    with io.atomic_write(record_path(destination)) as file:
        file.write(json.dumps(record, indent=1).encode())


def _read_record(destination: Path) -> dict | None:
    try:
        record = json.loads(record_path(destination).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and "sha256" in record else None


def installed_problem(destination: Path, remote: Remote) -> str | None:
    """None if ``remote`` is installed intact at ``destination``, else what is wrong, in words.

    A plain file is verified again (size, SHA-256, format) and compared with the recorded hash;
    an unpacked archive is checked file by file against the sizes recorded when it was unpacked.
    """
    record = _read_record(destination)
    if remote.kind == "zip":
        members = record.get("members", {}) if record else {}
        if not members:
            return "not installed"
        folder = destination.parent
        damaged = [name for name, size in members.items()
                   if not (folder / name).is_file() or (folder / name).stat().st_size != size]
        if damaged:
            return (f"{len(damaged)} of the {len(members)} unpacked files are missing or damaged "
                    f"(e.g. {damaged[0]})")
        return None
    if not destination.exists():
        return "not installed"
    try:
        digest = verify(destination, remote)
    except (DownloadError, OSError) as error:
        return f"the installed file fails verification ({error})"
    if record is not None and record["sha256"] != digest:
        return (f"the file changed since it was installed (SHA-256 {digest}, recorded "
                f"{record['sha256']})")
    if record is None:  # placed by hand or by an older version of this script: verified now
        _write_record(destination, remote, digest, destination.stat().st_size, None)
    return None


# ---------------------------------------------------------------- safe extraction


def _member_target(staging: Path, name: str, archive: Path) -> Path:
    """Where member ``name`` goes under ``staging``; DownloadError if it would land outside."""
    clean = name.replace("\\", "/")
    parts = [part for part in PurePosixPath(clean).parts if part not in ("", ".")]
    if clean.startswith("/") or ":" in clean or ".." in parts or not parts:
        raise DownloadError(f"{archive}: refusing the unsafe member {name!r} (an absolute path, "
                            f"'..' or a drive); the archive is not the official one")
    target = staging.joinpath(*parts)
    if not target.resolve().is_relative_to(staging.resolve()):  # checked, not trusted
        raise DownloadError(f"{archive}: refusing the unsafe member {name!r}, which resolves to "
                            f"{target.resolve()}")
    return target


def _skip(archive: Path, name: str, what: str) -> None:
    say(f"  warning: {archive.name}: skipping {what} {name!r} (links and special files are "
          f"never unpacked)", file=sys.stderr)


def _check_limits(archive: Path, count: int, unpacked: int, max_members: int,
                  max_ratio: float) -> None:
    if count > max_members:
        raise DownloadError(f"{archive}: {count} members, more than the limit of {max_members} "
                            f"(MAX_MEMBERS); refusing to unpack it: is it the right file?")
    limit = max_ratio * max(archive.stat().st_size, 1)
    if unpacked > limit:
        raise DownloadError(f"{archive}: would unpack to {unpacked} bytes, more than "
                            f"{max_ratio:g} times its size (MAX_UNPACK_RATIO); refusing to unpack "
                            f"it (a zip bomb?)")


def _zip_plan(zipped: zipfile.ZipFile, archive: Path, staging: Path):
    """``(member, target or None for a folder)`` of each regular file and folder of a zip."""
    plan = []
    for info in zipped.infolist():
        kind = stat.S_IFMT(info.external_attr >> 16)
        if info.is_dir():
            plan.append((info, _member_target(staging, info.filename, archive), True))
        elif kind in (0, stat.S_IFREG):  # 0: written by a tool that stores no Unix mode
            plan.append((info, _member_target(staging, info.filename, archive), False))
        else:
            _skip(archive, info.filename,
                  "the link" if kind == stat.S_IFLNK else "the special file")
    return plan


def _tar_plan(tarred: tarfile.TarFile, archive: Path, staging: Path):
    plan = []
    for member in tarred.getmembers():
        if member.isdir() or member.isfile():
            plan.append((member, _member_target(staging, member.name, archive), member.isdir()))
        else:
            _skip(archive, member.name, "the link" if member.issym() or member.islnk()
                  else "the special file")
    return plan


def extract(archive: Path, folder: Path, max_members: int = MAX_MEMBERS,
            max_ratio: float = MAX_UNPACK_RATIO) -> dict[str, int]:
    """Unpack a zip or tar ``archive`` into ``folder``; return ``{path in folder: size}``.

    Only regular files and folders are unpacked, by our own loop (not ``extractall``), into a
    staging folder ``.<archive>.tmp-<pid>-*`` inside ``folder`` that is then merged into place.
    Every target is checked after resolving it; the member count and the total size are capped
    before anything is written.
    """
    staging = Path(tempfile.mkdtemp(prefix=io.temporary_prefix(archive.name), dir=folder))
    try:
        if zipfile.is_zipfile(archive):
            opened, kind = zipfile.ZipFile(archive), "zip"
        elif tarfile.is_tarfile(archive):
            opened, kind = tarfile.open(archive), "tar"
        else:
            raise DownloadError(f"{archive}: neither a zip nor a tar archive")
        with opened:
            if kind == "zip":
                plan, count = _zip_plan(opened, archive, staging), len(opened.infolist())
                size, open_member = (lambda info: info.file_size), opened.open
            else:
                plan, count = _tar_plan(opened, archive, staging), len(opened.getmembers())
                size, open_member = (lambda member: member.size), opened.extractfile
            _check_limits(archive, count, sum(size(m) for m, _, is_dir in plan if not is_dir),
                          max_members, max_ratio)
            members = {}
            for member, target, is_dir in plan:
                if is_dir:
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                with open_member(member) as source, open(target, "wb") as sink:
                    shutil.copyfileobj(source, sink, CHUNK)
                members[target.relative_to(staging).as_posix()] = size(member)
        for entry in staging.iterdir():
            _merge(entry, folder / entry.name)
    except (OSError, EOFError, zipfile.BadZipFile, tarfile.TarError, zlib.error) as error:
        raise DownloadError(f"{archive}: unpacking failed ({error}); free some disk space if it "
                            f"is full and run the command again") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return members


def _merge(source: Path, destination: Path) -> None:
    """Move ``source`` onto ``destination``, merging folders and replacing files."""
    if destination.is_dir() and source.is_dir():
        for child in source.iterdir():
            _merge(child, destination / child.name)
    else:
        os.replace(source, destination)


# ---------------------------------------------------------------- one file, one dataset


def _download(remote: Remote, destination: Path, mirror: str | None, timeout_s: float) -> str:
    """Fetch and verify ``remote`` into ``destination``; return its SHA-256.

    A resumed ``.part`` that fails verification is deleted and fetched once more from byte 0;
    a fresh one that fails is deleted and the error raised (the next run starts over).
    """
    url = source_url(remote, mirror)
    say(f"  {remote.target} <- {url}")
    part = part_path(destination)
    while True:
        resumed = fetch(url, destination, remote.size, timeout_s)
        try:
            digest = verify(part, remote)
            break
        except DownloadError as error:
            part.unlink(missing_ok=True)
            if not resumed:
                raise DownloadError(f"{error}; the download was deleted, run the command again "
                                    f"(or use --mirror)") from None
            say(f"  {part.name}: the resumed file fails verification ({error}); fetching it "
                  f"again from byte 0")
    os.replace(part, destination)
    return digest


def install(remote: Remote, root: Path, mirror: str | None = None, keep_archive: bool = False,
            timeout_s: float = TIMEOUT_S) -> None:
    """Fetch, verify and (for archives) unpack one file under ``root``; skip what is intact."""
    destination = root / remote.target
    destination.parent.mkdir(parents=True, exist_ok=True)
    io.remove_stale_temporaries(destination.parent)  # what a killed run left
    problem = installed_problem(destination, remote)
    if problem is None:
        say(f"  {remote.target}: already there (verified)")
        return
    if problem != "not installed":
        say(f"  {remote.target}: {problem}; fetching it again")
    record_path(destination).unlink(missing_ok=True)
    digest = None
    if remote.kind == "zip" and destination.exists():  # an archive kept by --keep-archives
        try:
            digest = verify(destination, remote)
        except DownloadError:
            destination.unlink()
    else:
        destination.unlink(missing_ok=True)
    if digest is None:
        digest = _download(remote, destination, mirror, timeout_s)
    size, members = destination.stat().st_size, None
    if remote.kind == "zip":
        say(f"  unpacking {remote.target} ...")
        members = extract(destination, destination.parent)
    _write_record(destination, remote, digest, size, members)
    if remote.kind == "zip" and not keep_archive:
        destination.unlink()


def install_dataset(name: str, root: Path, mirror: str | None = None,
                    keep_archive: bool = False, timeout_s: float = TIMEOUT_S) -> None:
    dataset = DATASETS[name]
    say(f"{name}: {dataset.title}")
    for remote in dataset.files:
        install(remote, root, mirror, keep_archive, timeout_s)
    say(f"{name}: ready under {root}   (source and license: {dataset.notes})")


def _check_root(root: Path) -> None:
    """DownloadError unless ``root`` is (or can be made) a folder we can write to."""
    try:
        root.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=root):
            pass
    except OSError as error:
        raise DownloadError(f"the data root {root} is not usable ({error.strerror or error}); set "
                            f"COURSE_DATA (or --root) to a folder you can write to") from None


def list_datasets(root: Path) -> None:
    for name, dataset in DATASETS.items():
        targets = ", ".join(f"{(root / remote.target).parent}/ (unpacked from {Path(remote.target).name})"
                            if remote.kind == "zip" else str(root / remote.target)
                            for remote in dataset.files)
        say(f"{name:13s} {dataset.title}\n{'':13s} -> {targets}\n{'':13s} {dataset.notes}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("datasets", nargs="+", choices=[*DATASETS, "all", "list"],
                        help="which datasets to fetch; 'list' shows them, 'all' fetches every one")
    parser.add_argument("--root", type=Path, default=None,
                        help="data root (default: course_lib.config.data_root(), i.e. COURSE_DATA "
                             "or ~/course_data)")
    parser.add_argument("--mirror", default=os.environ.get("COURSE_DATA_MIRROR") or None,
                        help="fetch URL/<file name> instead of the official addresses "
                             "(default: COURSE_DATA_MIRROR)")
    parser.add_argument("--keep-archives", action="store_true",
                        help="keep the zip files after unpacking them")
    parser.add_argument("--timeout", type=float, default=TIMEOUT_S, metavar="SECONDS",
                        help=f"give up when the server sends nothing for this long "
                             f"(default {TIMEOUT_S})")
    args = parser.parse_args(argv)
    root = (args.root or config.data_root()).expanduser()
    say(f"data goes to: {root}")
    if root.resolve() != config.data_root().expanduser().resolve():
        say(f"  (course_lib looks in {config.data_root()}; set COURSE_DATA={root} to use this one)")
    if "list" in args.datasets:
        list_datasets(root)
        return 0
    names = list(DATASETS) if "all" in args.datasets else list(dict.fromkeys(args.datasets))
    try:
        _check_root(root)
        for name in names:
            install_dataset(name, root, args.mirror, args.keep_archives, args.timeout)
    except (DownloadError, OSError) as error:  # OSError: anything the checks above did not name
        say(f"error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        say(f"error: interrupted; {AGAIN}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
