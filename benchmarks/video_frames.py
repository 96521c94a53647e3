"""Exactness and cost of reading video frames by seeking versus in order (``VideoFrames``).

    python benchmarks/video_frames.py [--frames 300] [--codec mp4v]

Writes a synthetic 640 x 480 video (the comma.ai size) whose frame ``i`` carries its own index
as a bar code, then reads every frame two ways: seeking with ``CAP_PROP_POS_FRAMES`` (what
``CommaSpeed`` did before) and :class:`course_lib.datasets.formats.VideoFrames` (decoding in
order). It prints how many frames each way returned the wrong index (a shifted label) and the
time per sample pair ``(i, i + 1)`` in order and in random order. Seeking is exact on some
builds and codecs and not on others; the in-order reader is exact by construction, and this
table shows its price.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from course_lib.datasets import formats

BITS = 12  # frame indices up to 4095
COMMA_FRAMES = 20400  # train.mp4 of the comma.ai speed challenge
HEIGHT, WIDTH = 480, 640


def frame_with_index(index: int) -> np.ndarray:
    """A grey frame whose top band holds ``index`` in binary (wide black/white cells)."""
    frame = np.full((HEIGHT, WIDTH, 3), 128, np.uint8)
    cell = WIDTH // BITS
    for bit in range(BITS):
        frame[:80, bit * cell:(bit + 1) * cell] = 255 if index >> bit & 1 else 0
    return frame


def index_of(frame: np.ndarray) -> int:
    cell = WIDTH // BITS
    bits = [frame[10:70, bit * cell + 5:(bit + 1) * cell - 5].mean() > 128 for bit in range(BITS)]
    return sum(1 << bit for bit, on in enumerate(bits) if on)


def write_video(path: Path, frames: int, codec: str) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), 20.0, (WIDTH, HEIGHT))
    for index in range(frames):
        writer.write(frame_with_index(index))
    writer.release()


def read_by_seeking(path: Path, start: int) -> np.ndarray:
    capture = cv2.VideoCapture(str(path))
    capture.set(cv2.CAP_PROP_POS_FRAMES, start)
    ok, bgr = capture.read()
    capture.release()
    return bgr


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--codec", default="mp4v", help="fourcc, e.g. mp4v, MJPG, avc1")
    parser.add_argument("--random-pairs", type=int, default=20)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "video.mp4"
        write_video(path, args.frames, args.codec)
        indices = range(args.frames - 1)

        started = time.perf_counter()
        seek_wrong = sum(index_of(read_by_seeking(path, i)) != i for i in indices)
        seek_s = (time.perf_counter() - started) / len(indices)

        video = formats.VideoFrames(path)
        started = time.perf_counter()
        order_wrong = sum(index_of(video.read(i, 2)[0]) != i for i in indices)
        order_s = (time.perf_counter() - started) / len(indices)

        rng = np.random.default_rng(0)
        picks = rng.integers(0, args.frames - 1, args.random_pairs)
        started = time.perf_counter()
        random_wrong = sum(index_of(video.read(int(i), 2)[0]) != i for i in picks)
        random_s = (time.perf_counter() - started) / len(picks)
        video.close()

    print(f"{args.frames} frames, {WIDTH} x {HEIGHT}, codec {args.codec}, OpenCV {cv2.__version__}")
    print(f"{'reader':34s} {'wrong frames':>14s} {'ms per pair':>12s}")
    print(f"{'seek (CAP_PROP_POS_FRAMES)':34s} {seek_wrong:>8d} / {len(indices):<4d} "
          f"{1000 * seek_s:>12.1f}")
    print(f"{'VideoFrames, in order':34s} {order_wrong:>8d} / {len(indices):<4d} "
          f"{1000 * order_s:>12.1f}")
    print(f"{'VideoFrames, random order':34s} {random_wrong:>8d} / {len(picks):<4d} "
          f"{1000 * random_s:>12.1f}")
    # A random pair decodes (grabs) every frame from 0 up to it: scale by the mean position.
    per_frame = random_s / (picks.mean() + 2)
    print(f"random order on the {COMMA_FRAMES}-frame comma.ai video: about "
          f"{per_frame * COMMA_FRAMES / 2:.1f} s per pair ({1000 * per_frame:.2f} ms per frame "
          f"skipped, half the video on average); visit CommaSpeed in order")


if __name__ == "__main__":
    main()
