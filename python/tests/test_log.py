"""m7.Log against the pure-Python `mcap` reader's decoding of the same messages."""

from __future__ import annotations

import json
import shutil
import struct

import numpy as np
import pytest
from mcap.reader import make_reader

import m7


def reference(path):
    """Per topic: (schema text, message encoding, [(log_time, bytes)]) by the mcap reader."""
    out = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            e = out.setdefault(channel.topic, (schema.data if schema else b"", channel.message_encoding, []))
            e[2].append((message.log_time, bytes(message.data)))
    return out


def test_every_topic_matches_the_mcap_reader(game_log):
    log = m7.Log(game_log)
    ref = reference(game_log)
    assert log.complete
    assert sorted(log.topics) == sorted(ref)
    assert log.messages == sum(len(v[2]) for v in ref.values())
    log.read()
    for topic, (schema, enc, msgs) in ref.items():
        times = np.array([t for t, _ in msgs], dtype=np.uint64)
        assert np.array_equal(log.log_times(topic), times), topic
        if enc == "json":
            assert log.json(topic) == [json.loads(b) for _, b in msgs], topic
            continue
        arr = log[topic]
        assert len(arr) == len(msgs), topic
        # The records are the logged bytes, field for field.
        assert arr.tobytes() == b"".join(b for _, b in msgs), topic
        # The header's stamp at its Rust offset (u64 @0), read by struct, not by the dtype.
        stamps = [struct.unpack_from("<Q", b, 0)[0] for _, b in msgs]
        assert arr["header"]["stamp_ns"].tolist() == stamps, topic


def test_fields_decode_at_their_rust_offsets(game_log):
    log = m7.Log(game_log)
    ref = reference(game_log)
    truth = log["truth"]
    # DroneTruth.position: [f32; 3] @24 (Header 16, game_time f32 @16, robot_count u32 @20).
    want = np.array([struct.unpack_from("<3f", b, 24) for _, b in ref["truth"][2]], dtype=np.float32)
    assert np.array_equal(truth["drone"]["position"], want)
    assert truth["robots"].shape == (len(truth), 14)
    assert (truth["robot_count"] == 14).all()
    # Odometry-free truth-only game: the autopilot's estimate, VehicleLocalPosition.position @16.
    vlp = log["vehicle_local_position"]
    want = np.array([struct.unpack_from("<3f", b, 16) for _, b in ref["vehicle_local_position"][2]], dtype=np.float32)
    assert np.array_equal(vlp["position"], want)
    # The drone took off in this game: its height reached the cruise band.
    assert truth["drone"]["position"][:, 2].max() > 1.0


def test_metadata_and_summary(game_log):
    log = m7.Log(game_log)
    assert log.metadata["seed"] == "4"
    assert log.metadata["command"] == "sim"
    assert "[arena]" in log.metadata["config"]
    cli = json.loads(game_log.with_suffix(".json").read_text())
    assert log.summary["targets_over_green"] == cli["targets_over_green"]
    assert log.summary["ticks"] == cli["ticks"]
    assert "truth" in log and "nonsense" not in log
    with pytest.raises(KeyError, match="no topic `nonsense`"):
        log["nonsense"]
    with pytest.raises(TypeError, match="json channel"):
        log["/tf"]


def test_a_log_cut_short_reads_up_to_its_last_complete_chunk(game_log, tmp_path):
    full = m7.Log(game_log)
    cut = tmp_path / "cut.mcap"
    data = game_log.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    log = m7.Log(cut)
    assert not log.complete
    assert log.summary is None
    assert 0 < log.messages < full.messages
    t = log["truth"]
    assert 0 < len(t) < len(full["truth"])
    assert t.tobytes() == full["truth"][: len(t)].tobytes()


def test_bad_files_are_errors_not_crashes(tmp_path):
    with pytest.raises(FileNotFoundError):
        m7.Log(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(m7.M7Error, match="not an MCAP file"):
        m7.Log(junk)


def test_camera_frames(frames_log):
    log = m7.Log(frames_log)
    ref = reference(frames_log)
    for topic, channels in (("camera/down", 1), ("camera/front", 3)):
        frames = log.frames(topic)
        msgs = ref[topic][2]
        assert len(frames) == len(msgs) > 0
        for (stamp, img), (_, raw) in zip(frames, msgs):
            w, h, stride = struct.unpack_from("<III", raw, 20)
            assert img.shape == ((h, w) if channels == 1 else (h, w, 3))
            assert stamp == struct.unpack_from("<Q", raw, 0)[0]
            px = np.frombuffer(raw[len(raw) - stride * h :], dtype=np.uint8).reshape(h, stride)
            assert np.array_equal(img.reshape(h, -1), px[:, : w * channels])
        # The frame is a view into the topic's buffer, not a copy.
        assert frames[0][1].base is not None
    with pytest.raises(TypeError, match="frames"):
        log["camera/down"]
