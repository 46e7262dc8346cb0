//! MCAP: every payload type survives write → read; a truncated file opens up to its last
//! complete chunk; a non-MCAP file and a log with another layout give clear errors.

use bus::Received;
use log::{LogError, LogReader, McapRecorder, Profile, RecorderConfig};
use msgs::testing::pattern;
use msgs::{ImageTopic, Message, Topic, TopicVisitor};
use std::collections::BTreeMap;

/// Writes `n` pattern values of every message topic (replay profile records them all) and
/// one frame per camera; returns the file and the expected bytes per topic.
fn write_log(
    dir: &std::path::Path,
    n: u8,
    compression: log::Compression,
) -> (std::path::PathBuf, BTreeMap<String, Vec<Vec<u8>>>) {
    let path = dir.join("all.mcap");
    let mut cfg = RecorderConfig::new(&path, Profile::Replay);
    cfg.compression = compression;
    let mut rec = McapRecorder::create(cfg).unwrap();
    struct W<'a> {
        rec: &'a mut McapRecorder<std::io::BufWriter<std::fs::File>>,
        salt: u8,
        expected: BTreeMap<String, Vec<Vec<u8>>>,
    }
    impl TopicVisitor for W<'_> {
        fn message<T: Message>(&mut self, topic: Topic<T>) {
            let mut v = pattern::<T>(self.salt);
            v.header_mut().stamp_ns = self.salt as u64 * 1_000_000;
            self.rec.record_message(topic, &v).unwrap();
            self.expected
                .entry(topic.name().into())
                .or_default()
                .push(v.as_bytes().to_vec());
        }
        fn image(&mut self, _: ImageTopic) {}
    }
    let mut w = W {
        rec: &mut rec,
        salt: 0,
        expected: BTreeMap::new(),
    };
    for salt in 0..n {
        w.salt = salt;
        msgs::visit_topics(&mut w);
    }
    let expected = w.expected;
    rec.finish().unwrap();
    (path, expected)
}

fn read_back(reader: &LogReader) -> BTreeMap<String, Vec<Vec<u8>>> {
    struct R<'a>(
        &'a log::LoggedMessage<'a>,
        &'a mut BTreeMap<String, Vec<Vec<u8>>>,
    );
    impl TopicVisitor for R<'_> {
        fn message<T: Message>(&mut self, topic: Topic<T>) {
            if let Some(v) = self.0.get(topic) {
                let v: T = v.unwrap();
                self.1
                    .entry(topic.name().into())
                    .or_default()
                    .push(v.as_bytes().to_vec());
            }
        }
        fn image(&mut self, _: ImageTopic) {}
    }
    let mut got = BTreeMap::new();
    for m in reader.messages() {
        let m = m.unwrap();
        msgs::visit_topics(&mut R(&m, &mut got));
    }
    got
}

#[test]
fn every_payload_type_round_trips_compressed_and_not() {
    for compression in [
        log::Compression::Zstd,
        log::Compression::Lz4,
        log::Compression::None,
    ] {
        let dir = tempfile::tempdir().unwrap();
        let (path, expected) = write_log(dir.path(), 3, compression);
        let reader = LogReader::open(&path).unwrap();
        assert!(reader.info().complete);
        assert_eq!(reader.info().profile(), Some("replay"));
        let got = read_back(&reader);
        assert_eq!(
            got.len(),
            msgs::TOPICS
                .iter()
                .filter(|t| t.kind == msgs::TopicKind::Message)
                .count()
        );
        assert_eq!(got, expected);
    }
}

#[test]
fn camera_frames_round_trip_with_their_header() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("img.mcap");
    let mut rec = McapRecorder::create(RecorderConfig::new(&path, Profile::Replay)).unwrap();
    // Build a Received for a frame by going through the bus (images are only ever zero-copy).
    let inst = format!("mcap-img-{}", std::process::id());
    let bus = bus::Bus::new(&inst, "t").unwrap();
    let topic = msgs::topics::CAMERA_DOWN;
    let sub = bus.image_subscriber(topic).unwrap();
    let publ = bus.image_publisher(topic, 64 * 48).unwrap();
    let h = msgs::FrameHeader {
        header: msgs::Header {
            stamp_ns: 5_000,
            ..Default::default()
        },
        width: 64,
        height: 48,
        stride: 64,
        pixel_format: msgs::pixel_format::MONO8,
        fx: 30.0,
        ..Default::default()
    };
    let px: Vec<u8> = (0..64 * 48).map(|i| (i % 251) as u8).collect();
    publ.publish(&h, &px).unwrap();
    let r: Received = bus::ErasedSubscriber::receive_erased(&sub)
        .unwrap()
        .unwrap();
    rec.record(&r).unwrap();
    rec.finish().unwrap();
    let reader = LogReader::open(&path).unwrap();
    let frames: Vec<_> = reader
        .messages()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "camera/down")
        .collect();
    assert_eq!(frames.len(), 1);
    let (h2, px2) = frames[0].image().unwrap();
    assert_eq!(
        (h2.width, h2.height, h2.fx, h2.header.stamp_ns),
        (64, 48, 30.0, 5_000)
    );
    assert_eq!(px2, px.as_slice());
    // And the Foxglove thumbnail channel has it too.
    assert!(
        reader
            .info()
            .channels
            .iter()
            .any(|c| c.topic == "/viz/camera/down"
                && c.schema_name == "foxglove.CompressedImage"
                && c.messages == 1)
    );
}

#[test]
fn truncated_file_opens_up_to_its_last_complete_chunk() {
    let dir = tempfile::tempdir().unwrap();
    // Enough data for several chunks.
    let (path, expected) = write_log(dir.path(), 200, log::Compression::Zstd);
    let full = std::fs::read(&path).unwrap();
    let total: usize = expected.values().map(|v| v.len()).sum();
    let reader = LogReader::open(&path).unwrap();
    assert!(
        reader.info().chunks >= 3,
        "need several chunks, got {}",
        reader.info().chunks
    );
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &full[..full.len() * 6 / 10]).unwrap();
    let reader = LogReader::open(&cut).unwrap();
    let info = reader.info();
    assert!(!info.complete);
    // Whatever was recovered is intact and in order (the raw channels; the `/viz` views
    // written beside them are not counted in `total`).
    let got = read_back(&reader);
    let recovered: usize = got.values().map(|v| v.len()).sum();
    assert!(
        info.messages > 0 && recovered > 0 && recovered < total,
        "recovered {recovered} of {total}"
    );
    for (topic, values) in &got {
        assert_eq!(values[..], expected[topic][..values.len()], "{topic}");
    }
    // Cut inside the header: still an MCAP (magic present), nothing recovered, no panic.
    let tiny = dir.path().join("tiny.mcap");
    std::fs::write(&tiny, &full[..12]).unwrap();
    let r = LogReader::open(&tiny).unwrap();
    assert_eq!(r.info().messages, 0);
    assert!(!r.info().complete);
}

#[test]
fn non_mcap_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("notes.txt");
    std::fs::write(&p, "hello, not a log").unwrap();
    let e = LogReader::open(&p).unwrap_err();
    assert!(matches!(e, LogError::NotMcap { .. }));
    let msg = e.to_string();
    assert!(
        msg.contains("is not an MCAP file") && msg.contains("68 65 6C 6C"),
        "{msg}"
    );
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    assert!(matches!(
        LogReader::open(&empty).unwrap_err(),
        LogError::NotMcap { .. }
    ));
    let missing = LogReader::open(dir.path().join("nope.mcap"))
        .unwrap_err()
        .to_string();
    assert!(missing.contains("nope.mcap"), "{missing}");
}

#[test]
fn log_with_another_layout_is_detected_not_misread() {
    // Write an `imu` channel whose schema says a different layout, as an older m7 would.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("old.mcap");
    {
        let f = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = mcap::Writer::new(f).unwrap();
        let old_schema = "m7_msgs/Imu v0\nstruct m7_msgs/Imu size=40 align=8 { header: m7_msgs/Header @0; accel: [f32; 3] @16; }";
        let sid = w
            .add_schema("m7_msgs/Imu", log::M7_ENCODING, old_schema.as_bytes())
            .unwrap();
        let cid = w
            .add_channel(sid, "imu", log::M7_ENCODING, &BTreeMap::new())
            .unwrap();
        let data = vec![0u8; core::mem::size_of::<msgs::Imu>()];
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: cid,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            &data,
        )
        .unwrap();
        w.finish().unwrap();
    }
    let reader = LogReader::open(&path).unwrap();
    let m = reader.messages().next().unwrap().unwrap();
    let e = m.decode::<msgs::Imu>().unwrap_err().to_string();
    assert!(
        e.contains("m7_msgs/Imu v0")
            && e.contains("m7_msgs/Imu v1")
            && e.contains("another version"),
        "{e}"
    );
    assert!(reader.read_topic(msgs::topics::IMU).is_err());
}
