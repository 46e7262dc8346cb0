//! The MCAP recorder and its stage.

use crate::{LogError, M7_ENCODING, Profile, RUN_METADATA, SUMMARY_METADATA, foxglove};
use bus::{Inbox, Outbox, Received, Stage, StageError};
use msgs::{Message, TopicInfo, TopicKind};
use serde_json::Value;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// How to record.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// Output file.
    pub path: PathBuf,
    /// What to record.
    pub profile: Profile,
    /// Chunk compression.
    pub compression: crate::Compression,
    /// Written as the `m7.run` metadata record (seed, instance, config, ...).
    pub metadata: BTreeMap<String, String>,
    /// Minimum spacing of camera thumbnails per camera `[ns]`.
    pub thumbnail_period_ns: u64,
    /// Downscale factor of thumbnails `[-]`.
    pub thumbnail_factor: u32,
    /// Minimum spacing of the robots' and the tracks' scene updates (`/viz/truth/robots`,
    /// `/viz/tracks`) `[ns]`.
    pub scene_period_ns: u64,
    /// Side of the square arena `[m]`.
    pub arena_size: f32,
}

impl RecorderConfig {
    /// Defaults for `path` and `profile`: zstd, thumbnails 2 Hz at 1/4 size, scenes 10 Hz.
    pub fn new(path: impl Into<PathBuf>, profile: Profile) -> Self {
        RecorderConfig {
            path: path.into(),
            profile,
            compression: crate::Compression::Zstd,
            metadata: BTreeMap::new(),
            thumbnail_period_ns: THUMBNAIL_PERIOD_NS,
            thumbnail_factor: 4,
            scene_period_ns: 100_000_000,
            arena_size: 20.0,
        }
    }
}

/// Default spacing of a camera's thumbnails `[ns]` (2 Hz).
pub const THUMBNAIL_PERIOD_NS: u64 = 500_000_000;

/// What a recording contained when it was finished.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordingSummary {
    /// The file.
    pub path: PathBuf,
    /// Messages written, Foxglove channels included.
    pub messages: u64,
    /// Messages per channel topic.
    pub per_channel: BTreeMap<String, u64>,
    /// Bytes of message payload written.
    pub payload_bytes: u64,
}

struct Viz {
    tf: u16,
    drone_truth: u16,
    odometry: u16,
    grid_fix: u16,
    robots: u16,
    tracks: u16,
    trajectory: u16,
    arena: u16,
    log: u16,
    cameras: BTreeMap<&'static str, u16>,
}

/// Writes m7 messages into an MCAP file.
pub struct McapRecorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    path: PathBuf,
    cfg: RecorderConfig,
    raw: BTreeMap<&'static str, u16>,
    viz: Viz,
    last_thumbnail: BTreeMap<&'static str, u64>,
    last_scene: Option<u64>,
    last_tracks_scene: Option<u64>,
    arena_written: bool,
    summary: RecordingSummary,
    frame_buf: Vec<u8>,
}

impl McapRecorder<BufWriter<File>> {
    /// Creates the file (and its parent folders) and registers every channel of the profile.
    pub fn create(cfg: RecorderConfig) -> Result<Self, LogError> {
        let path = cfg.path.clone();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| LogError::Io {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        let file = File::create(&path).map_err(|source| LogError::Io {
            path: path.clone(),
            source,
        })?;
        McapRecorder::new(BufWriter::with_capacity(1 << 20, file), cfg)
    }
}

fn mcap_err(path: &Path) -> impl Fn(mcap::McapError) -> LogError + '_ {
    move |e| LogError::Mcap {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

impl<W: Write + Seek> McapRecorder<W> {
    /// Starts an MCAP stream on `w`.
    pub fn new(w: W, cfg: RecorderConfig) -> Result<Self, LogError> {
        let path = cfg.path.clone();
        let e = mcap_err(&path);
        let mut writer = mcap::WriteOptions::new()
            .compression(match cfg.compression {
                crate::Compression::Zstd => Some(mcap::Compression::Zstd),
                crate::Compression::Lz4 => Some(mcap::Compression::Lz4),
                crate::Compression::None => None,
            })
            // zstd at level 1 (the default, 3, writes rendered frames at a fifth of the speed),
            // on the recorder's own thread (the renderer needs the other cores).
            .compression_level(match cfg.compression {
                crate::Compression::Zstd => 1,
                _ => 0,
            })
            .compression_threads(0)
            .profile("")
            .library(concat!("m7 ", env!("CARGO_PKG_VERSION")))
            .create(w)
            .map_err(&e)?;
        let mut metadata = cfg.metadata.clone();
        metadata.insert("profile".into(), cfg.profile.name().into());
        metadata.insert("m7_version".into(), env!("CARGO_PKG_VERSION").into());
        writer
            .write_metadata(&mcap::records::Metadata {
                name: RUN_METADATA.into(),
                metadata,
            })
            .map_err(&e)?;

        let mut raw = BTreeMap::new();
        for t in msgs::TOPICS.iter().filter(|t| cfg.profile.records(t)) {
            let schema = schema_of(t);
            let sid = writer
                .add_schema(t.type_name, M7_ENCODING, schema.as_bytes())
                .map_err(&e)?;
            let mut md = BTreeMap::new();
            md.insert("rate".into(), t.rate.into());
            md.insert("producer".into(), t.producer.into());
            let cid = writer
                .add_channel(sid, t.name, M7_ENCODING, &md)
                .map_err(&e)?;
            raw.insert(t.name, cid);
        }

        let json_channel = |w: &mut mcap::Writer<W>,
                            topic: &str,
                            name: &str,
                            schema: Value|
         -> Result<u16, LogError> {
            let sid = w
                .add_schema(name, "jsonschema", schema.to_string().as_bytes())
                .map_err(&e)?;
            w.add_channel(sid, topic, "json", &BTreeMap::new())
                .map_err(&e)
        };
        let viz = Viz {
            tf: json_channel(
                &mut writer,
                "/tf",
                "foxglove.FrameTransform",
                foxglove::frame_transform_schema(),
            )?,
            drone_truth: json_channel(
                &mut writer,
                "/viz/truth/drone",
                "foxglove.PoseInFrame",
                foxglove::pose_in_frame_schema(),
            )?,
            odometry: json_channel(
                &mut writer,
                "/viz/odometry",
                "foxglove.PoseInFrame",
                foxglove::pose_in_frame_schema(),
            )?,
            grid_fix: json_channel(
                &mut writer,
                "/viz/grid_fix",
                "foxglove.PoseInFrame",
                foxglove::pose_in_frame_schema(),
            )?,
            robots: json_channel(
                &mut writer,
                "/viz/truth/robots",
                "foxglove.SceneUpdate",
                foxglove::scene_update_schema(),
            )?,
            tracks: json_channel(
                &mut writer,
                "/viz/tracks",
                "foxglove.SceneUpdate",
                foxglove::scene_update_schema(),
            )?,
            trajectory: json_channel(
                &mut writer,
                "/viz/trajectory",
                "foxglove.SceneUpdate",
                foxglove::scene_update_schema(),
            )?,
            arena: json_channel(
                &mut writer,
                "/viz/arena",
                "foxglove.SceneUpdate",
                foxglove::scene_update_schema(),
            )?,
            log: json_channel(&mut writer, "/log", "foxglove.Log", foxglove::log_schema())?,
            cameras: {
                let mut m = BTreeMap::new();
                for c in msgs::topics::CAMERAS {
                    let topic = format!("/viz/{}", c.info.name);
                    m.insert(
                        c.info.name,
                        json_channel(
                            &mut writer,
                            &topic,
                            "foxglove.CompressedImage",
                            foxglove::compressed_image_schema(),
                        )?,
                    );
                }
                m
            },
        };
        let cfg_path = path.clone();
        Ok(McapRecorder {
            writer,
            path: cfg_path.clone(),
            cfg,
            raw,
            viz,
            last_thumbnail: BTreeMap::new(),
            last_scene: None,
            last_tracks_scene: None,
            arena_written: false,
            frame_buf: Vec::new(),
            summary: RecordingSummary {
                path: cfg_path,
                ..Default::default()
            },
        })
    }

    fn write(
        &mut self,
        channel_id: u16,
        topic: &str,
        seq: u32,
        ns: u64,
        data: &[u8],
    ) -> Result<(), LogError> {
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: seq,
            log_time: ns,
            publish_time: ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(mcap_err(&self.path))?;
        self.summary.messages += 1;
        self.summary.payload_bytes += data.len() as u64;
        match self.summary.per_channel.get_mut(topic) {
            Some(n) => *n += 1,
            None => {
                self.summary.per_channel.insert(topic.to_string(), 1);
            }
        }
        Ok(())
    }

    fn write_json(
        &mut self,
        channel_id: u16,
        topic: &str,
        ns: u64,
        v: &Value,
    ) -> Result<(), LogError> {
        self.write(channel_id, topic, 0, ns, v.to_string().as_bytes())
    }

    fn write_json_text(
        &mut self,
        channel_id: u16,
        topic: &str,
        ns: u64,
        text: &str,
    ) -> Result<(), LogError> {
        self.write(channel_id, topic, 0, ns, text.as_bytes())
    }

    /// Records one received message or frame: its raw channel (if the profile has it) and its
    /// Foxglove views.
    pub fn record(&mut self, r: &Received) -> Result<(), LogError> {
        let ns = r.stamp_ns;
        if !self.arena_written {
            self.arena_written = true;
            let arena = foxglove::arena_scene(ns, self.cfg.arena_size);
            self.write_json(self.viz.arena, "/viz/arena", ns, &arena)?;
        }
        if let Some((h, px)) = r.image() {
            return self.record_frame(r.topic, h, px);
        }
        if let Some(&cid) = self.raw.get(r.topic.name) {
            self.write(cid, r.topic.name, r.seq, ns, r.bytes())?;
        }
        self.record_views(r)
    }

    /// Records one camera frame: the raw channel (replay profile) and the thumbnail view.
    pub fn record_frame(
        &mut self,
        topic: &'static TopicInfo,
        h: &msgs::FrameHeader,
        px: &[u8],
    ) -> Result<(), LogError> {
        let ns = h.header.stamp_ns;
        if let Some(&cid) = self.raw.get(topic.name) {
            let mut buf = std::mem::take(&mut self.frame_buf);
            buf.clear();
            buf.extend_from_slice(bytemuck::bytes_of(h));
            buf.extend_from_slice(px);
            let written = self.write(cid, topic.name, h.header.seq, ns, &buf);
            self.frame_buf = buf;
            written?;
        }
        let due = self
            .last_thumbnail
            .get(topic.name)
            .is_none_or(|&last| ns >= last + self.cfg.thumbnail_period_ns);
        if due && let Some(&cid) = self.viz.cameras.get(topic.name) {
            self.last_thumbnail.insert(topic.name, ns);
            let frame = topic.name.trim_start_matches("camera/");
            if let Some(v) = foxglove::thumbnail(h, px, self.cfg.thumbnail_factor, frame) {
                let viz_topic = format!("/viz/{}", topic.name);
                self.write_json(cid, &viz_topic, ns, &v)?;
            }
        }
        Ok(())
    }

    fn record_views(&mut self, r: &Received) -> Result<(), LogError> {
        let ns = r.stamp_ns;
        if let Some(t) = r.get(msgs::topics::TRUTH) {
            let d = &t.drone;
            let tf = foxglove::frame_transform(
                ns,
                "world",
                "base_link_truth",
                d.position,
                d.orientation,
            );
            self.write_json_text(self.viz.tf, "/tf", ns, &tf)?;
            let pose = foxglove::pose_in_frame(ns, "world", d.position, d.orientation);
            self.write_json_text(self.viz.drone_truth, "/viz/truth/drone", ns, &pose)?;
            if self
                .last_scene
                .is_none_or(|last| ns >= last + self.cfg.scene_period_ns)
            {
                self.last_scene = Some(ns);
                self.write_json_text(
                    self.viz.robots,
                    "/viz/truth/robots",
                    ns,
                    &foxglove::truth_scene(&t),
                )?;
            }
        } else if let Some(t) = r.get(msgs::topics::LOG_TEXT) {
            self.write_json(self.viz.log, "/log", ns, &foxglove::log_message(&t))?;
        } else if let Some(o) = r.get(msgs::topics::ODOMETRY) {
            let tf = foxglove::frame_transform(ns, "world", "base_link", o.position, o.orientation);
            self.write_json_text(self.viz.tf, "/tf", ns, &tf)?;
            let pose = foxglove::pose_in_frame(ns, "world", o.position, o.orientation);
            self.write_json_text(self.viz.odometry, "/viz/odometry", ns, &pose)?;
        } else if let Some(g) = r.get(msgs::topics::GRID_FIX)
            && g.valid == 1
        {
            // The fix's pose (its yaw about z; grid_loc gives no roll or pitch).
            let (s, c) = (0.5 * g.yaw).sin_cos();
            let pose = foxglove::pose_in_frame(ns, "world", g.position, [0.0, 0.0, s, c]);
            self.write_json_text(self.viz.grid_fix, "/viz/grid_fix", ns, &pose)?;
        } else if let Some(t) = r.get(msgs::topics::TRACKS)
            && self
                .last_tracks_scene
                .is_none_or(|last| ns >= last + self.cfg.scene_period_ns)
        {
            self.last_tracks_scene = Some(ns);
            self.write_json_text(
                self.viz.tracks,
                "/viz/tracks",
                ns,
                &foxglove::tracks_scene(&t),
            )?;
        } else if let Some(t) = r.get(msgs::topics::TRAJECTORY) {
            self.write_json(
                self.viz.trajectory,
                "/viz/trajectory",
                ns,
                &foxglove::trajectory_scene(&t),
            )?;
        }
        Ok(())
    }

    /// Writes a raw payload on a raw channel (used by tests and tools that bypass the bus).
    pub fn record_message<T: Message>(
        &mut self,
        topic: msgs::Topic<T>,
        value: &T,
    ) -> Result<(), LogError> {
        let r = Received::from_message_bytes(topic.info, value.as_bytes().to_vec()).ok_or_else(
            || LogError::Decode {
                topic: topic.name().into(),
                reason: "not a known topic".into(),
            },
        )?;
        self.record(&r)
    }

    /// Writes the run's summary as the `m7.summary` metadata record (key `json`).
    pub fn write_summary(&mut self, summary: &Value) -> Result<(), LogError> {
        let mut metadata = BTreeMap::new();
        metadata.insert("json".to_string(), summary.to_string());
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: SUMMARY_METADATA.into(),
                metadata,
            })
            .map_err(mcap_err(&self.path))
    }

    /// Writes the summary section and the footer; returns what was written.
    pub fn finish(mut self) -> Result<RecordingSummary, LogError> {
        self.writer.finish().map_err(mcap_err(&self.path))?;
        let mut inner = self.writer.into_inner();
        inner.flush().map_err(|source| LogError::Io {
            path: self.path.clone(),
            source,
        })?;
        Ok(self.summary)
    }

    /// Flushes completed chunks to the file (a crash after this loses only the open chunk).
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.writer.flush().map_err(mcap_err(&self.path))
    }
}

/// The schema text stored for a topic's raw channel.
pub fn schema_of(t: &TopicInfo) -> String {
    struct Find<'a> {
        name: &'a str,
        out: Option<String>,
    }
    impl msgs::TopicVisitor for Find<'_> {
        fn message<T: Message>(&mut self, topic: msgs::Topic<T>) {
            if topic.name() == self.name {
                self.out = Some(T::schema());
            }
        }
        fn image(&mut self, topic: msgs::ImageTopic) {
            if topic.info.name == self.name {
                self.out = Some(msgs::FrameHeader::schema());
            }
        }
    }
    if t.kind == TopicKind::Image {
        return msgs::FrameHeader::schema();
    }
    let mut f = Find {
        name: t.name,
        out: None,
    };
    msgs::visit_topics(&mut f);
    f.out.unwrap_or_default()
}

/// Where a [`RecorderStage`] leaves its summary when the graph shuts down.
pub type SummaryHandle = Arc<Mutex<Option<RecordingSummary>>>;

/// The recorder as a stage of the graph: subscribes to its profile's topics and writes them in
/// the canonical order it receives them.
pub struct RecorderStage {
    recorder: Option<McapRecorder<BufWriter<File>>>,
    profile: Profile,
    result: SummaryHandle,
    last_flush_ns: u64,
}

impl RecorderStage {
    /// Creates the file. The returned handle holds the summary once the graph has shut down.
    pub fn create(cfg: RecorderConfig) -> Result<(Self, SummaryHandle), LogError> {
        let profile = cfg.profile;
        let recorder = McapRecorder::create(cfg)?;
        let result = Arc::new(Mutex::new(None));
        Ok((
            RecorderStage {
                recorder: Some(recorder),
                profile,
                result: result.clone(),
                last_flush_ns: 0,
            },
            result,
        ))
    }
}

impl Stage for RecorderStage {
    fn name(&self) -> String {
        "log".into()
    }
    fn inputs(&self) -> Vec<&'static TopicInfo> {
        self.profile.subscriptions()
    }
    fn outputs(&self) -> Vec<&'static TopicInfo> {
        Vec::new()
    }
    fn step(&mut self, inbox: &Inbox, _out: &mut Outbox) -> Result<(), StageError> {
        let rec = self
            .recorder
            .as_mut()
            .ok_or_else(|| StageError::Failed("recorder already finished".into()))?;
        for r in inbox {
            rec.record(r)
                .map_err(|e| StageError::Failed(e.to_string()))?;
        }
        // Close a chunk every second of log time, so a killed run loses at most about a second.
        if let Some(last) = inbox.iter().map(|r| r.stamp_ns).max()
            && last >= self.last_flush_ns + 1_000_000_000
        {
            self.last_flush_ns = last;
            rec.flush().map_err(|e| StageError::Failed(e.to_string()))?;
        }
        Ok(())
    }
    fn is_sink(&self) -> bool {
        true
    }
    fn on_summary(&mut self, summary: &Value) -> Result<(), StageError> {
        if let Some(rec) = self.recorder.as_mut()
            && !summary.is_null()
        {
            rec.write_summary(summary)
                .map_err(|e| StageError::Failed(e.to_string()))?;
        }
        Ok(())
    }
    fn finish(&mut self, _out: &mut Outbox) -> Result<(), StageError> {
        if let Some(rec) = self.recorder.take() {
            let summary = rec
                .finish()
                .map_err(|e| StageError::Failed(e.to_string()))?;
            *self.result.lock().unwrap_or_else(|p| p.into_inner()) = Some(summary);
        }
        Ok(())
    }
}
