//! Every payload type crosses the bus intact: between two threads and between two processes.

use bus::{Bus, ErasedSubscriber};
use msgs::testing::pattern;
use msgs::{FrameHeader, ImageTopic, Message, Topic, TopicVisitor, pixel_format};
use std::collections::BTreeMap;
use std::io::Read;
use std::time::{Duration, Instant};

const SALT: u8 = 0x5a;

fn frame_header() -> FrameHeader {
    FrameHeader {
        header: msgs::Header {
            stamp_ns: 123_456_789,
            ..Default::default()
        },
        width: 640,
        height: 480,
        stride: 640 * 3,
        pixel_format: pixel_format::RGB8,
        exposure_ns: 2_000_000,
        fx: 320.0,
        fy: 320.0,
        cx: 319.5,
        cy: 239.5,
        distortion: [0.01, -0.002, 0.0001, 0.0002, 0.0],
        ..Default::default()
    }
}

fn pixels() -> Vec<u8> {
    (0..640 * 480 * 3)
        .map(|i: usize| (i.wrapping_mul(7) ^ (i >> 9)) as u8)
        .collect()
}

/// Publishes one pattern value on every message topic and one frame on `camera/front`;
/// returns the publishers, which must outlive the reception (iceoryx2 drops the samples of a
/// publisher that is gone).
fn publish_all(bus: &Bus) -> Vec<Box<dyn std::any::Any>> {
    struct P<'a>(&'a Bus, Vec<Box<dyn std::any::Any>>);
    impl TopicVisitor for P<'_> {
        fn message<T: Message>(&mut self, topic: Topic<T>) {
            let p = self.0.publisher(topic).unwrap();
            assert_eq!(
                p.publish(&pattern::<T>(SALT)).unwrap(),
                1,
                "{}: one subscriber",
                topic.name()
            );
            self.1.push(Box::new(p));
        }
        fn image(&mut self, topic: ImageTopic) {
            if topic.info.name == "camera/front" {
                let p = self.0.image_publisher(topic, 640 * 480 * 3).unwrap();
                assert_eq!(p.publish(&frame_header(), &pixels()).unwrap(), 1);
                self.1.push(Box::new(p));
            }
        }
    }
    let mut p = P(bus, Vec::new());
    msgs::visit_topics(&mut p);
    p.1
}

/// Subscribes to every topic; returns them by name.
fn subscribe_all(bus: &Bus) -> BTreeMap<&'static str, Box<dyn ErasedSubscriber>> {
    msgs::TOPICS
        .iter()
        .map(|t| (t.name, bus.erased_subscriber(t.name).unwrap()))
        .collect()
}

/// Receives until every message topic and `camera/front` delivered once; checks the bytes.
fn check_all(subs: &BTreeMap<&'static str, Box<dyn ErasedSubscriber>>) {
    struct Expect(BTreeMap<&'static str, Vec<u8>>);
    impl TopicVisitor for Expect {
        fn message<T: Message>(&mut self, topic: Topic<T>) {
            let mut v = pattern::<T>(SALT);
            v.header_mut().seq = 0; // the publisher numbers from 0
            self.0.insert(topic.name(), v.as_bytes().to_vec());
        }
        fn image(&mut self, _: ImageTopic) {}
    }
    let mut e = Expect(BTreeMap::new());
    msgs::visit_topics(&mut e);
    let mut expected = e.0;
    let mut image_seen = false;
    let deadline = Instant::now() + Duration::from_secs(20);
    while (!expected.is_empty() || !image_seen) && Instant::now() < deadline {
        for (name, s) in subs {
            while let Some(r) = s.receive_erased().unwrap() {
                if let Some((h, px)) = r.image() {
                    assert_eq!(*name, "camera/front");
                    let mut want = frame_header();
                    want.camera_id = msgs::camera_id::FRONT;
                    assert_eq!(*h, want);
                    assert!(px == pixels().as_slice(), "pixels differ");
                    image_seen = true;
                } else {
                    let want = expected
                        .remove(name)
                        .unwrap_or_else(|| panic!("unexpected second message on {name}"));
                    assert_eq!(
                        r.bytes(),
                        want.as_slice(),
                        "payload of {name} changed in transit"
                    );
                }
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        expected.is_empty(),
        "never received: {:?}",
        expected.keys().collect::<Vec<_>>()
    );
    assert!(image_seen, "never received the camera frame");
}

fn instance(tag: &str) -> String {
    format!("rt-{tag}-{}", std::process::id())
}

#[test]
fn every_payload_between_two_threads() {
    let inst = instance("thr");
    let bus = Bus::new(&inst, "sub").unwrap();
    let subs = subscribe_all(&bus);
    let i2 = inst.clone();
    let (published_tx, published_rx) = std::sync::mpsc::channel();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let publisher = std::thread::spawn(move || {
        let bus = Bus::new(&i2, "pub").unwrap();
        let ports = publish_all(&bus);
        published_tx.send(()).unwrap();
        let _ = done_rx.recv();
        drop(ports);
    });
    published_rx.recv().unwrap();
    check_all(&subs);
    done_tx.send(()).unwrap();
    publisher.join().unwrap();
}

#[test]
fn every_payload_between_two_processes() {
    let inst = instance("proc");
    let bus = Bus::new(&inst, "sub").unwrap();
    let subs = subscribe_all(&bus);
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_publisher",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("M7_CHILD_INSTANCE", &inst)
        .stdin(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    check_all(&subs);
    drop(child.stdin.take()); // EOF: the child may exit now
    assert!(child.wait().unwrap().success(), "child publisher failed");
}

/// Runs in the child process of `every_payload_between_two_processes`.
#[test]
#[ignore = "run by every_payload_between_two_processes as its child process"]
fn child_publisher() {
    let Ok(inst) = std::env::var("M7_CHILD_INSTANCE") else {
        return;
    };
    let bus = Bus::new(&inst, "child").unwrap();
    let _ports = publish_all(&bus);
    // Stay alive (ports open) until the parent closes our stdin.
    let mut buf = Vec::new();
    let _ = std::io::stdin().read_to_end(&mut buf);
}

#[test]
fn instances_do_not_cross_talk() {
    let a = Bus::new(&instance("iso-a"), "x").unwrap();
    let b = Bus::new(&instance("iso-b"), "x").unwrap();
    let sub_a = a.subscriber(msgs::topics::IMU).unwrap();
    let sub_b = b.subscriber(msgs::topics::IMU).unwrap();
    let pub_a = a.publisher(msgs::topics::IMU).unwrap();
    let v = pattern::<msgs::Imu>(3);
    assert_eq!(pub_a.publish(&v).unwrap(), 1);
    assert!(sub_a.receive().unwrap().is_some(), "same instance receives");
    assert!(
        sub_b.receive().unwrap().is_none(),
        "other instance must not receive"
    );
    assert_eq!(
        a.service_name("imu"),
        format!("m7/{}/imu", instance("iso-a"))
    );
}

#[test]
fn invalid_instance_is_a_clear_error() {
    let e = Bus::new("has/slash", "x").unwrap_err().to_string();
    assert!(e.contains("invalid instance id `has/slash`"), "{e}");
}
