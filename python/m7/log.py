"""MCAP logs of m7 runs as NumPy arrays.

    log = m7.Log("runs/run.mcap")
    log.topics                     # ['clock', 'imu', ..., 'truth', ...]
    truth = log["truth"]           # structured array, one record per message
    truth["drone"]["position"]     # (N, 3) float32, world ENU [m]
    truth["header"]["stamp_ns"]    # (N,) uint64 [ns]
    for stamp, img in log.frames("camera/down"): ...   # replay-profile logs

The file is read and decompressed by the Rust log reader (``m7 info``'s, ``m7 replay``'s) in
one pass per call of :meth:`Log.read` (with the GIL released); each m7 topic's payloads come
back back to back and are viewed, not copied, through the dtype its logged layout describes
(:mod:`m7.schema`). A log cut short (a killed run) is read up to its last complete chunk
(:attr:`Log.complete` is then False).
"""

from __future__ import annotations

import json
import os
from typing import Iterator

import numpy as np

from . import _m7
from .schema import dtype as _dtype

__all__ = ["Log"]

M7_ENCODING = "m7-reprc"
_FRAME_SCHEMA = "m7_msgs/FrameHeader"


class Log:
    """An MCAP log written by m7 (``m7 sim``, ``m7 fly``, ``m7 replay``)."""

    def __init__(self, path: str | os.PathLike):
        self.path = os.fspath(path)
        self._file = _m7.LogFile(self.path)
        info = json.loads(self._file.info_json())
        self._info = info
        #: The channels: dicts of topic, schema_name, schema_encoding, message_encoding,
        #: messages, bytes, first_ns, last_ns.
        self.channels: list[dict] = info["channels"]
        #: The run's description (the ``m7.run`` metadata: command, seed, profile, config, ...).
        self.metadata: dict[str, str] = info["metadata"]
        #: The run's end summary (what ``--summary-json`` writes); None for a cut-short log.
        self.summary: dict | None = json.loads(info["summary"]) if info["summary"] else None
        #: Whether the file ended properly (summary and footer written).
        self.complete: bool = info["complete"]
        #: Messages readable, first and last log time [ns].
        self.messages: int = info["messages"]
        self.start_ns: int = info["start_ns"]
        self.end_ns: int = info["end_ns"]
        self._cache: dict[str, dict] = {}

    @property
    def topics(self) -> list[str]:
        """Every channel's topic, in channel order."""
        return [c["topic"] for c in self.channels]

    def __contains__(self, topic: str) -> bool:
        return any(c["topic"] == topic for c in self.channels)

    def __repr__(self) -> str:
        return (
            f"Log({self.path!r}: {len(self.channels)} topics, {self.messages} messages, "
            f"{(self.end_ns - self.start_ns) * 1e-9:.1f} s"
            f"{'' if self.complete else ', incomplete'})"
        )

    def read(self, topics: list[str] | None = None) -> None:
        """Reads `topics` (all when None) in one pass over the file into the cache."""
        want = None if topics is None else [t for t in topics if t not in self._cache]
        if want == []:
            return
        self._cache.update(self._file.read(want))

    def _raw(self, topic: str) -> dict:
        if topic not in self._cache:
            self.read([topic])
        return self._cache[topic]

    def __getitem__(self, topic: str) -> np.ndarray:
        """Every message of an m7 topic as a structured array (its logged layout)."""
        r = self._raw(topic)
        if r["message_encoding"] != M7_ENCODING:
            raise TypeError(
                f"{topic} is a {r['message_encoding']} channel ({r['schema_name']}): "
                f"use log.json({topic!r})"
            )
        if r["schema_name"] == _FRAME_SCHEMA or topic.startswith("camera/"):
            raise TypeError(f"{topic} carries camera frames: use log.frames({topic!r})")
        if not r["schema"]:
            return np.zeros(0, dtype=np.uint8)
        dt = _dtype(r["schema"])
        data = r["data"]
        if len(data) % dt.itemsize:
            raise ValueError(
                f"{topic}: {len(data)} bytes of payload is not a whole number of "
                f"{r['schema_name']} records ({dt.itemsize} bytes)"
            )
        return np.frombuffer(data, dtype=dt)

    def log_times(self, topic: str) -> np.ndarray:
        """Each message's log time [ns] (uint64)."""
        return np.frombuffer(self._raw(topic)["log_times"], dtype="<u8")

    def json(self, topic: str) -> list:
        """Every message of a JSON channel (``/viz/...``, ``/tf``: Foxglove's schemas), decoded."""
        r = self._raw(topic)
        if r["message_encoding"] != "json":
            raise TypeError(f"{topic} is not a JSON channel ({r['message_encoding']})")
        off = np.frombuffer(r["offsets"], dtype="<u8")
        data = r["data"]
        return [json.loads(data[off[i] : off[i + 1]]) for i in range(len(off) - 1)]

    def frames(self, topic: str) -> list[tuple[int, np.ndarray]]:
        """A raw camera channel's frames as ``(stamp_ns, image)``: ``(H, W)`` uint8 for mono,
        ``(H, W, 3)`` for RGB, each a view into one buffer holding the topic's frames (no
        copy per frame). Only replay-profile logs carry raw frames; the default profile's
        thumbnails are JPEG on ``/viz/camera/...``."""
        return list(self.iter_frames(topic))

    def iter_frames(self, topic: str) -> Iterator[tuple[int, np.ndarray]]:
        r = self._raw(topic)
        if r["message_encoding"] != M7_ENCODING:
            raise TypeError(f"{topic} is not a raw m7 channel ({r['message_encoding']})")
        if not r["schema"]:
            return
        hdt = _dtype(r["schema"])
        if "width" not in hdt.names:
            raise TypeError(f"{topic} is not a camera channel ({r['schema_name']})")
        off = np.frombuffer(r["offsets"], dtype="<u8")
        buf = memoryview(r["data"])
        n = hdt.itemsize
        for i in range(len(off) - 1):
            a, b = int(off[i]), int(off[i + 1])
            h = np.frombuffer(buf[a : a + n], dtype=hdt)[0]
            w, hgt, stride = int(h["width"]), int(h["height"]), int(h["stride"])
            bpp = stride // w if w else 1
            px = np.frombuffer(buf[a + n : b], dtype=np.uint8)
            if px.size != stride * hgt:
                raise ValueError(
                    f"{topic}: frame {i} has {px.size} bytes of pixels, its header says "
                    f"{stride} x {hgt}"
                )
            img = px.reshape(hgt, stride)[:, : w * bpp]
            if bpp == 3:
                img = img.reshape(hgt, w, 3)
            yield int(h["header"]["stamp_ns"]), img
