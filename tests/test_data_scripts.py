"""data_scripts/download.py against a local HTTP server on 127.0.0.1 (no other address is contacted)."""

from __future__ import annotations

import hashlib
import http.server
import importlib.util
import io as bytes_io
import json
import socket
import struct
import subprocess
import sys
import tarfile
import threading
import zipfile
from dataclasses import replace
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import scipy.io

from course_lib import io
from course_lib.datasets import formats, real

SCRIPT = Path(__file__).resolve().parents[1] / "data_scripts" / "download.py"
spec = importlib.util.spec_from_file_location("download", SCRIPT)
download = importlib.util.module_from_spec(spec)
sys.modules["download"] = download  # dataclasses look their module up there
spec.loader.exec_module(download)


class Server:
    """Serves ``folder`` over HTTP on 127.0.0.1, with Range support and injected faults.

    ``faults`` is a queue: each request takes the next fault from it (none once it is empty):

    * ``"cut"``: announce the full Content-Length but send only ``cut_at`` bytes, then close
    * ``"close-early"``: no Content-Length, half the body, then close
    * ``"416"``: answer 416 (no Content-Range) to any Range request
    * ``"reset"``: reset the connection (TCP RST) instead of answering
    * ``"bad-status"``: a status line that is not HTTP
    * ``"stall-headers"`` / ``"stall-body"``: stop before the headers / halfway through the body
    * ``"chunked-cut"``: a chunked reply that ends without its last chunk
    * ``"bad-length"``: ``Content-Length: abc``
    * ``"html"``: an HTML error page with status 200
    """

    def __init__(self, folder: Path):
        self.folder, self.ranges, self.requests = folder, True, []
        self.faults: list[str] = []
        self.cut_at = None
        self.released = threading.Event()  # ends every stall when the test closes the server
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                header = self.headers.get("Range")
                outer.requests.append((self.path, header))
                fault = outer.faults.pop(0) if outer.faults else None
                path = outer.folder / self.path.lstrip("/")
                if not path.is_file():
                    self.send_error(404)
                    return
                data = path.read_bytes()
                if fault in RAW_FAULTS:
                    self.close_connection = True
                    RAW_FAULTS[fault](self, data, outer)
                    return
                if fault == "html":
                    data = b"<html><body>502 Bad Gateway</body></html>"
                start = 0
                if outer.ranges and header:
                    start = int(header.removeprefix("bytes=").rstrip("-"))
                    if start >= len(data) or fault == "416":
                        self.send_response(416)
                        if fault != "416":
                            self.send_header("Content-Range", f"bytes */{len(data)}")
                        self.send_header("Content-Length", "0")
                        self.end_headers()
                        return
                    self.send_response(206)
                    self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
                else:
                    self.send_response(200)
                body = data[start:]
                if fault == "close-early":
                    self.close_connection = True
                    self.end_headers()
                    self.wfile.write(body[:len(body) // 2])
                    return
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                if fault == "cut":
                    body = body[:outer.cut_at]
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, args=(0.05,), daemon=True)
        self.thread.start()

    def close(self):
        self.released.set()
        self.httpd.shutdown()
        self.httpd.server_close()


def _reset(handler, data, server):
    handler.connection.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))


def _bad_status(handler, data, server):
    handler.wfile.write(b"HELLO THERE\r\n\r\n")


def _stall_headers(handler, data, server):
    server.released.wait(STALL_S)


def _stall_body(handler, data, server):
    handler.wfile.write(b"HTTP/1.0 200 OK\r\nContent-Length: %d\r\n\r\n" % len(data))
    handler.wfile.write(data[:len(data) // 2])
    handler.wfile.flush()
    server.released.wait(STALL_S)


def _chunked_cut(handler, data, server):
    half = data[:len(data) // 2]
    handler.wfile.write(b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n")
    handler.wfile.write(b"%x\r\n%s\r\n" % (len(half), half))  # no terminating 0-chunk


def _bad_length(handler, data, server):
    handler.wfile.write(b"HTTP/1.0 200 OK\r\nContent-Length: abc\r\n\r\n" + data)


RAW_FAULTS = {"reset": _reset, "bad-status": _bad_status, "stall-headers": _stall_headers,
              "stall-body": _stall_body, "chunked-cut": _chunked_cut, "bad-length": _bad_length}
STALL_S = 3.0  # how long a stalled reply hangs
STALL_TIMEOUT_S = 0.3  # the client's time-out where a test waits for a stall
TIMEOUT_S = 10.0  # elsewhere: generous, so that a busy machine does not turn a reply into a stall


@pytest.fixture
def server(tmp_path):
    folder = tmp_path / "served"
    folder.mkdir()
    serving = Server(folder)
    yield serving
    serving.close()


def make_zip(path: Path, members: dict[str, bytes]) -> None:
    with zipfile.ZipFile(path, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)


def test_mirror_replaces_the_official_host_and_keeps_the_file_name():
    remote = download.DATASETS["kitti2015"].files[0]
    assert download.source_url(remote, None) == remote.url
    assert download.source_url(remote, "http://127.0.0.1:9/x/") == \
        "http://127.0.0.1:9/x/data_scene_flow.zip"


def encoded(image, suffix=".png") -> bytes:
    return cv2.imencode(suffix, image)[1].tobytes()


def pin_test_files(monkeypatch, served: Path) -> None:
    """Point the pins of the NYU split and the Flying Chairs split file at the tests' own copies."""
    splits_sha = hashlib.sha256((served / "splits.mat").read_bytes()).hexdigest()
    monkeypatch.setattr(formats, "NYU_SPLITS_SHA256", splits_sha)
    lines = len((served / "FlyingChairs_train_val.txt").read_text().split())
    for name in ("nyu", "flyingchairs"):
        files = tuple(replace(remote, sha256=splits_sha, size=(served / "splits.mat").stat().st_size)
                      if remote.kind == "nyu_splits" else
                      replace(remote, lines=lines) if remote.kind == "chairs_split" else remote
                      for remote in download.DATASETS[name].files)
        monkeypatch.setitem(download.DATASETS, name, replace(download.DATASETS[name], files=files))


def write_nyu(path: Path, count: int = 3) -> None:
    with h5py.File(path, "w") as mat:
        mat["images"] = np.zeros((count, 3, 5, 4), np.uint8)
        mat["depths"] = np.ones((count, 5, 4), np.float32)


def test_downloaded_datasets_land_where_the_loaders_look_by_default(server, tmp_path, monkeypatch):
    rng = np.random.default_rng(0)

    def image():
        return rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)

    disparity = (rng.uniform(1, 9, (4, 5)) * 256).astype(np.uint16)
    make_zip(server.folder / "data_scene_flow.zip", {
        "training/image_2/000000_10.png": encoded(image()),
        "training/image_3/000000_10.png": encoded(image()),
        "training/disp_occ_0/000000_10.png": encoded(disparity)})
    make_zip(server.folder / "FlyingChairs.zip", {
        "FlyingChairs_release/data/00001_img1.ppm": encoded(image(), ".ppm"),
        "FlyingChairs_release/data/00001_img2.ppm": encoded(image(), ".ppm")})
    (server.folder / "FlyingChairs_train_val.txt").write_text("1\n")
    write_nyu(server.folder / "nyu_depth_v2_labeled.mat")
    scipy.io.savemat(server.folder / "splits.mat", {"trainNdxs": [[1], [3]], "testNdxs": [[2]]})
    pin_test_files(monkeypatch, server.folder)
    root = tmp_path / "root"
    monkeypatch.setenv("COURSE_DATA", str(root))
    assert download.main(["kitti2015", "flyingchairs", "nyu", "--mirror", server.url]) == 0
    assert len(real.KittiStereo2015()) == 1
    np.testing.assert_array_equal(real.KittiStereo2015()[0]["disparity"].numpy(), disparity / 256.0)
    assert len(real.FlyingChairs(split="train")) == 1
    assert len(real.NYUDepthV2(split="train")) == 2 and len(real.NYUDepthV2(split="test")) == 1


def test_kitti_zip_is_downloaded_verified_and_unpacked(server, tmp_path, capsys):
    members = {"training/image_2/000000_10.png": b"left", "training/flow_occ/000000_10.png": b"flow"}
    make_zip(server.folder / "data_scene_flow.zip", members)
    root = tmp_path / "root"
    assert download.main(["kitti2015", "--root", str(root), "--mirror", server.url]) == 0
    for name, data in members.items():
        assert (root / "kitti2015" / name).read_bytes() == data
    assert not (root / "kitti2015" / "data_scene_flow.zip").exists()  # archive removed
    assert not list((root / "kitti2015").glob(".extract-*"))  # staging folder cleaned up
    assert f"data goes to: {root}" in capsys.readouterr().out


def test_a_finished_dataset_is_not_downloaded_again(server, tmp_path):
    make_zip(server.folder / "data_scene_flow.zip", {"training/a.txt": b"a"})
    arguments = ["kitti2015", "--root", str(tmp_path / "root"), "--mirror", server.url]
    assert download.main(arguments) == 0
    assert download.main(arguments) == 0
    assert len(server.requests) == 1


def test_interrupted_download_resumes_with_a_range_request(server, tmp_path):
    data = bytes(range(256)) * 400
    (server.folder / "train.txt").write_bytes(data)
    remote = download.Remote("https://example.invalid/train.txt", "comma_speed/train.txt")
    server.faults, server.cut_at = ["cut"], 30000
    with pytest.raises(download.DownloadError, match="resume"):
        download.install(remote, tmp_path, mirror=server.url)
    part = tmp_path / "comma_speed" / "train.txt.part"
    assert part.stat().st_size == 30000 and not (tmp_path / "comma_speed" / "train.txt").exists()
    download.install(remote, tmp_path, mirror=server.url)
    assert (tmp_path / "comma_speed" / "train.txt").read_bytes() == data
    assert server.requests[-1] == ("/train.txt", "bytes=30000-")
    assert not part.exists()


def test_server_without_range_support_restarts_from_zero(server, tmp_path):
    data = b"0123456789" * 1000
    (server.folder / "f.bin").write_bytes(data)
    (tmp_path / "f.bin.part").write_bytes(b"garbage")
    server.ranges = False
    download.install(download.Remote("https://example.invalid/f.bin", "f.bin"), tmp_path,
                     mirror=server.url)
    assert (tmp_path / "f.bin").read_bytes() == data


def test_published_sha256_and_size_are_enforced(server, tmp_path):
    data = b"\x00\x00\x00\x18ftypmp42" + bytes(100)
    (server.folder / "train.mp4").write_bytes(data)
    good = download.Remote("https://example.invalid/train.mp4", "v/train.mp4", size=len(data),
                           sha256=hashlib.sha256(data).hexdigest(), kind="mp4")
    download.install(good, tmp_path, mirror=server.url)
    assert (tmp_path / "v" / "train.mp4").read_bytes() == data
    wrong = replace(good, target="w/train.mp4", sha256="0" * 64)
    with pytest.raises(download.DownloadError, match="SHA-256"):
        download.install(wrong, tmp_path, mirror=server.url)
    assert not list((tmp_path / "w").iterdir())  # neither the file nor a .part remains
    with pytest.raises(download.DownloadError, match="bytes"):
        download.install(replace(good, target="s/train.mp4", sha256=None, size=5), tmp_path,
                         mirror=server.url)


def test_an_html_error_page_is_not_accepted_as_a_mat_file(server, tmp_path):
    (server.folder / "splits.mat").write_bytes(b"<html>please log in</html>")
    remote = download.DATASETS["nyu"].files[1]
    with pytest.raises(download.DownloadError, match="splits.mat.*2626"):
        download.install(remote, tmp_path, mirror=server.url)
    (server.folder / "nyu_depth_v2_labeled.mat").write_bytes(b"<html>please log in</html>")
    with pytest.raises(download.DownloadError, match="HDF5"):
        download.install(download.DATASETS["nyu"].files[0], tmp_path, mirror=server.url)
    assert not list((tmp_path / "nyu_depth_v2").glob("*.mat*"))  # nothing installed, no .part


def test_missing_file_on_the_server_is_a_clear_error(server, tmp_path):
    remote = download.Remote("https://example.invalid/nothing.zip", "nothing.zip", kind="zip")
    with pytest.raises(download.DownloadError, match="404"):
        download.install(remote, tmp_path, mirror=server.url)


def test_corrupt_zip_fails_its_crc_check(server, tmp_path):
    make_zip(server.folder / "c.zip", {"a.txt": b"hello world" * 10})
    data = bytearray((server.folder / "c.zip").read_bytes())
    data[data.index(b"hello")] ^= 0xFF  # flip a byte of the stored member
    (server.folder / "c.zip").write_bytes(bytes(data))
    with pytest.raises(download.DownloadError, match="CRC"):
        download.install(download.Remote("https://example.invalid/c.zip", "c.zip", kind="zip"),
                         tmp_path, mirror=server.url)


@pytest.mark.parametrize("member", ["../evil.txt", "/tmp/evil.txt", "a/../../evil.txt"])
def test_zip_members_outside_the_target_are_refused(tmp_path, member):
    archive = tmp_path / "bad.zip"
    make_zip(archive, {"fine.txt": b"ok", member: b"evil"})
    target = tmp_path / "target"
    target.mkdir()
    with pytest.raises(download.DownloadError, match="unsafe"):
        download.extract(archive, target)
    assert not (tmp_path / "evil.txt").exists() and not list(target.iterdir())


def test_tar_with_parent_path_is_refused_and_a_clean_tar_is_unpacked(tmp_path):
    def tar(path, names):
        with tarfile.open(path, "w:gz") as archive:
            for name in names:
                info = tarfile.TarInfo(name)
                info.size = 2
                archive.addfile(info, bytes_io.BytesIO(b"hi"))

    target = tmp_path / "target"
    target.mkdir()
    tar(tmp_path / "bad.tar.gz", ["ok.txt", "../evil.txt"])
    with pytest.raises(download.DownloadError, match="unsafe"):
        download.extract(tmp_path / "bad.tar.gz", target)
    assert not (tmp_path / "evil.txt").exists()
    tar(tmp_path / "good.tar.gz", ["d/one.txt", "two.txt"])
    download.extract(tmp_path / "good.tar.gz", target)
    assert (target / "d" / "one.txt").read_bytes() == b"hi" and (target / "two.txt").exists()


def test_unpacking_merges_into_existing_folders(tmp_path):
    target = tmp_path / "t"
    (target / "training").mkdir(parents=True)
    (target / "training" / "kept.txt").write_text("kept")
    make_zip(tmp_path / "a.zip", {"training/new.txt": b"new"})
    download.extract(tmp_path / "a.zip", target)
    assert (target / "training" / "kept.txt").read_text() == "kept"
    assert (target / "training" / "new.txt").read_bytes() == b"new"


def test_list_prints_the_data_root_from_course_config(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("COURSE_DATA", str(tmp_path / "here"))
    assert download.main(["list"]) == 0
    out = capsys.readouterr().out
    assert f"data goes to: {tmp_path / 'here'}" in out
    assert str(tmp_path / "here" / "nyu_depth_v2" / "splits.mat") in out


def test_command_line_failure_returns_1_and_names_the_file(server, tmp_path, capsys):
    assert download.main(["nyu", "--root", str(tmp_path), "--mirror", server.url]) == 1
    assert "nyu_depth_v2_labeled.mat: HTTP 404" in capsys.readouterr().err


# ------------------------------------------------------------------ issue 14: wrong data or lost work


def chairs_split_remote(lines: int) -> "download.Remote":
    return replace(download.DATASETS["flyingchairs"].files[1], lines=lines)


def test_published_pins_of_the_comma_labels_and_the_nyu_split():
    labels = download.DATASETS["comma"].files[1]
    assert (labels.size, labels.sha256) == (
        194353, "ee3f74f2f8231fb1174efbd038ac647130ab981699aec41e81befa6b83b7160c")
    splits = download.DATASETS["nyu"].files[1]
    assert (splits.size, splits.sha256) == (2626, formats.NYU_SPLITS_SHA256)
    assert formats.NYU_SPLITS_SHA256 == \
        "6e081404491a8bfba2f066beaa9713ef6046f9007aa5f799f2a350506a580cee"
    assert download.DATASETS["flyingchairs"].files[1].lines == 22872  # 22,232 train + 640 val


def test_an_early_close_without_content_length_is_not_installed_and_a_rerun_repairs_it(
        server, tmp_path):
    write_nyu(server.folder / "nyu_depth_v2_labeled.mat", count=40)
    remote = download.DATASETS["nyu"].files[0]
    server.faults = ["close-early"]
    with pytest.raises(download.DownloadError, match="nyu_depth_v2_labeled.mat"):
        download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    target = tmp_path / remote.target
    assert not target.exists() and not target.with_name(target.name + ".part").exists()
    download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    assert target.read_bytes() == (server.folder / "nyu_depth_v2_labeled.mat").read_bytes()


def test_a_416_for_every_range_never_installs_a_stale_part(server, tmp_path):
    (server.folder / "FlyingChairs_train_val.txt").write_bytes(b"1\n2\n1\n1\n")
    remote = chairs_split_remote(lines=4)
    part = tmp_path / "FlyingChairs_release" / "FlyingChairs_train_val.txt.part"
    part.parent.mkdir(parents=True)
    part.write_bytes(b"2\n2\n")  # a foreign .part, shorter than the remote file
    server.faults = ["416"]
    download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    assert (tmp_path / remote.target).read_bytes() == b"1\n2\n1\n1\n"
    assert server.requests[-1][1] is None  # the second request starts from byte 0


def test_a_correct_416_with_the_remote_length_still_verifies_the_part(server, tmp_path):
    (server.folder / "FlyingChairs_train_val.txt").write_bytes(b"1\n2\n")
    remote = chairs_split_remote(lines=2)
    part = tmp_path / "FlyingChairs_release" / "FlyingChairs_train_val.txt.part"
    part.parent.mkdir(parents=True)
    part.write_bytes(b"1\n2\n")
    download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    assert (tmp_path / remote.target).read_bytes() == b"1\n2\n"
    part.write_bytes(b"<ht>")  # same length as the remote, wrong content
    (tmp_path / remote.target).unlink()
    download.record_path(tmp_path / remote.target).unlink()
    download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    assert (tmp_path / remote.target).read_bytes() == b"1\n2\n"


def test_an_html_page_as_the_chairs_split_is_refused_and_a_rerun_repairs_an_installed_one(
        server, tmp_path, capsys):
    (server.folder / "FlyingChairs_train_val.txt").write_bytes(b"1\n2\n1\n")
    remote = chairs_split_remote(lines=3)
    server.faults = ["html"]
    with pytest.raises(download.DownloadError, match="FlyingChairs_train_val.txt"):
        download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    target = tmp_path / remote.target
    assert not target.exists()
    target.write_bytes(b"<html>login</html>")  # what an older version of the script installed
    capsys.readouterr()
    download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    assert "already there" not in capsys.readouterr().out
    assert target.read_bytes() == b"1\n2\n1\n"


def test_the_computed_sha256_is_recorded_and_a_changed_file_is_fetched_again(
        server, tmp_path, capsys):
    (server.folder / "FlyingChairs_train_val.txt").write_bytes(b"1\n2\n1\n")
    remote = chairs_split_remote(lines=3)
    download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    target = tmp_path / remote.target
    record = json.loads(download.record_path(target).read_text())
    assert record["sha256"] == hashlib.sha256(b"1\n2\n1\n").hexdigest() and record["size"] == 6
    target.write_bytes(b"1\n1\n1\n")  # same size, still a valid split file, but not the one fetched
    capsys.readouterr()
    download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    assert "changed" in capsys.readouterr().out and target.read_bytes() == b"1\n2\n1\n"
    requests = len(server.requests)
    download.install(remote, tmp_path, mirror=server.url, timeout_s=TIMEOUT_S)
    assert len(server.requests) == requests  # verified, so not fetched again


def test_a_damaged_dataset_folder_is_named_by_the_loader_and_repaired_by_the_command(
        server, tmp_path, monkeypatch):
    rng = np.random.default_rng(1)
    members = {f"training/{folder}/000000_{time}.png": encoded(rng.integers(0, 256, (4, 5, 3),
                                                                           dtype=np.uint8))
               for folder in ("image_2", "image_3") for time in (10, 11)}
    members["training/flow_occ/000000_10.png"] = encoded(np.full((4, 5, 3), 2**15, np.uint16))
    make_zip(server.folder / "data_scene_flow.zip", members)
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    arguments = ["kitti2015", "--mirror", server.url, "--timeout", str(TIMEOUT_S)]
    assert download.main(arguments) == 0
    (tmp_path / "kitti2015" / "training" / "image_2" / "000000_11.png").unlink()
    dataset = real.KittiFlow2015()
    with pytest.raises(real.DatasetNotFoundError, match="download.py kitti2015"):
        dataset[0]
    assert download.main(arguments) == 0
    assert dataset[0]["image2"].shape == (3, 4, 5)


# ------------------------------------------------------------------ issue 14: safe extraction


def tar_with(path: Path, members: list[tarfile.TarInfo]) -> None:
    with tarfile.open(path, "w") as archive:
        for info in members:
            archive.addfile(info, bytes_io.BytesIO(b"x" * info.size) if info.isfile() else None)


def tar_member(name: str, kind=tarfile.REGTYPE, link: str = "", size: int = 0) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type, info.linkname, info.size = kind, link, size
    return info


def test_tar_links_and_special_members_are_skipped_with_a_warning(tmp_path, capsys):
    # The CVE-2025-4517 shape: a chain of symlinks that ends outside the target, then a file
    # written through it. None of the links may be created, the plain file still arrives.
    chain = [tar_member("a", tarfile.SYMTYPE, "."), tar_member("a/b", tarfile.SYMTYPE, ".."),
             tar_member("escape", tarfile.SYMTYPE, "a/b/a/b/" + "../" * 8 + "tmp"),
             tar_member("hard", tarfile.LNKTYPE, "ok.txt"), tar_member("fifo", tarfile.FIFOTYPE),
             tar_member("dev", tarfile.CHRTYPE), tar_member("ok.txt", size=3)]
    tar_with(tmp_path / "links.tar", chain)
    target = tmp_path / "target"
    target.mkdir()
    download.extract(tmp_path / "links.tar", target)
    assert sorted(path.name for path in target.iterdir()) == ["ok.txt"]
    assert (target / "ok.txt").read_bytes() == b"xxx"
    warnings = capsys.readouterr().err
    assert all(f"'{name}'" in warnings for name in ("a", "a/b", "escape", "hard", "fifo", "dev"))


def test_zip_symlink_members_are_skipped_with_a_warning(tmp_path, capsys):
    with zipfile.ZipFile(tmp_path / "l.zip", "w") as archive:
        link = zipfile.ZipInfo("link")
        link.external_attr = (0o120777 << 16)
        archive.writestr(link, "/etc/passwd")
        archive.writestr("kept.txt", b"kept")
    target = tmp_path / "target"
    target.mkdir()
    download.extract(tmp_path / "l.zip", target)
    assert [path.name for path in target.iterdir()] == ["kept.txt"]
    assert "'link'" in capsys.readouterr().err


def test_a_zip_bomb_is_refused_before_anything_is_written(tmp_path):
    with zipfile.ZipFile(tmp_path / "bomb.zip", "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("zeros.bin", bytes(20 << 20))  # 20 MiB of zeros in about 20 kB
    target = tmp_path / "target"
    target.mkdir()
    with pytest.raises(download.DownloadError, match="bomb.zip.*unpack"):
        download.extract(tmp_path / "bomb.zip", target)
    assert not list(target.iterdir())


def test_an_archive_with_too_many_members_is_refused(tmp_path):
    make_zip(tmp_path / "many.zip", {f"{index}.txt": b"" for index in range(30)})
    target = tmp_path / "target"
    target.mkdir()
    with pytest.raises(download.DownloadError, match="30 members"):
        download.extract(tmp_path / "many.zip", target, max_members=20)
    assert not list(target.iterdir())


def test_a_killed_extraction_leaves_a_staging_folder_that_the_next_run_removes(server, tmp_path):
    make_zip(server.folder / "data_scene_flow.zip", {"training/a.txt": b"a"})
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    stale = tmp_path / "kitti2015" / f".data_scene_flow.zip{io.TEMPORARY_MARK}{dead}-abc"
    (stale / "training").mkdir(parents=True)
    (stale / "training" / "half.png").write_bytes(b"half")
    assert download.main(["kitti2015", "--root", str(tmp_path), "--mirror", server.url]) == 0
    assert not stale.exists() and (tmp_path / "kitti2015" / "training" / "a.txt").exists()


# ------------------------------------------------------------------ issue 14: one clear error line


@pytest.mark.parametrize("fault", ["reset", "bad-status", "stall-headers", "stall-body",
                                   "chunked-cut", "bad-length"])
def test_network_faults_end_in_one_error_line_naming_the_file(server, tmp_path, capsys, fault):
    write_nyu(server.folder / "nyu_depth_v2_labeled.mat", count=40)
    server.faults = [fault]
    timeout = STALL_TIMEOUT_S if fault.startswith("stall") else TIMEOUT_S
    code = download.main(["nyu", "--root", str(tmp_path), "--mirror", server.url,
                          "--timeout", str(timeout)])
    errors = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(errors) == 1, errors
    assert errors[0].startswith("error: ") and "nyu_depth_v2_labeled.mat" in errors[0]
    assert "again" in errors[0]  # what to do


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_disk_ends_in_one_error_line(server, tmp_path, capsys, monkeypatch):
    write_nyu(server.folder / "nyu_depth_v2_labeled.mat")
    # a .part link is replaced, never written through: the .part itself is the full disk
    monkeypatch.setattr(download, "open_part", lambda part: open("/dev/full", "ab"))
    assert download.main(["nyu", "--root", str(tmp_path), "--mirror", server.url]) == 1
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 1 and errors[0].startswith("error: ") and "space" in errors[0]


def test_an_unusable_course_data_ends_in_one_error_line(tmp_path, capsys, monkeypatch):
    (tmp_path / "a_file").write_text("not a folder")
    monkeypatch.setenv("COURSE_DATA", str(tmp_path / "a_file"))
    assert download.main(["nyu", "--mirror", "http://127.0.0.1:9"]) == 1
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == 1 and errors[0].startswith("error: ") and "COURSE_DATA" in errors[0]


def test_a_failure_while_unpacking_is_one_download_error(tmp_path, monkeypatch):
    make_zip(tmp_path / "a.zip", {"a.txt": b"a" * 100})
    target = tmp_path / "target"
    target.mkdir()

    def full_disk(source, sink, length=0):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(download.shutil, "copyfileobj", full_disk)
    with pytest.raises(download.DownloadError, match="a.zip.*No space left.*again"):
        download.extract(tmp_path / "a.zip", target)
    assert not list(target.iterdir())
