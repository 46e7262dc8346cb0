#!/usr/bin/env python3
"""Lossless codecs for rendered camera frames, measured on the frames of an m7 log.

    m7 sim --duration 2 --set mission.log_profile=replay --log frames.mcap
    python3 python/bench_frame_codecs.py frames.mcap

For every raw `camera/*` frame of the log (the m7 frame header is stripped: only pixels are
compressed) it compresses with each codec on one core and prints the compression ratio and the
compression throughput [MiB/s of raw pixels]. The rig at its configured rates produces 330
frames/s = 170 MiB/s of pixels (150 `down` mono 640x480, 4 x 30 rgb 640x480, 2 x 30 mono
752x480), so a codec that keeps up on one core must compress at >= 170 MiB/s.

Reference libraries from PyPI, none of them a dependency of m7: lz4, zstandard, Pillow (PNG),
qoi (QOI takes 3 or 4 channels: mono frames are measured expanded to RGB, which is what a QOI
log would have to store).
"""

import io
import sys
import time

import lz4.block
import lz4.frame
import numpy as np
import qoi
import zstandard
from mcap.reader import make_reader
from PIL import Image

SIZES = {  # topic: (width, height, channels)
    "camera/down": (640, 480, 1),
    "camera/front": (640, 480, 3),
    "camera/left": (640, 480, 3),
    "camera/right": (640, 480, 3),
    "camera/back": (640, 480, 3),
    "camera/stereo_left": (752, 480, 1),
    "camera/stereo_right": (752, 480, 1),
}


def frames(path):
    out = []
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            size = SIZES.get(channel.topic)
            if size is None:
                continue
            w, h, c = size
            px = message.data[-w * h * c :]
            out.append((channel.topic, np.frombuffer(px, np.uint8).reshape(h, w, c)))
    return out


def png(level):
    def f(a):
        b = io.BytesIO()
        Image.fromarray(a[:, :, 0] if a.shape[2] == 1 else a).save(b, "PNG", compress_level=level)
        return b.getvalue()

    return f


def qoi_rgb(a):
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    return qoi.encode(np.ascontiguousarray(a))


CODECS = {
    "lz4 (frame, default)": lambda a: lz4.frame.compress(a.tobytes()),
    "lz4 (block)": lambda a: lz4.block.compress(a.tobytes(), store_size=False),
    "zstd level 1": zstandard.ZstdCompressor(level=1).compress,
    "zstd level 3": zstandard.ZstdCompressor(level=3).compress,
    "png level 1": png(1),
    "png level 6": png(6),
    "qoi": qoi_rgb,
}


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    fs = frames(sys.argv[1])
    if not fs:
        sys.exit(f"{sys.argv[1]}: no raw camera frames (record with mission.log_profile=replay)")
    raw = sum(a.nbytes for _, a in fs)
    print(f"{len(fs)} frames, {raw / 2**20:.1f} MiB of pixels; needed: 170 MiB/s on one core")
    print(f"{'codec':24} {'ratio':>6} {'MiB/s':>8}")
    for name, codec in CODECS.items():
        n = 0
        t0 = time.perf_counter()
        for _, a in fs:
            src = a if name.startswith(("png", "qoi")) else np.ascontiguousarray(a)
            n += len(codec(src))
        dt = time.perf_counter() - t0
        print(f"{name:24} {raw / n:6.2f} {raw / 2**20 / dt:8.0f}")


if __name__ == "__main__":
    main()
