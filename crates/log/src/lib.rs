//! # m7 logs: MCAP
//!
//! [`RecorderStage`] subscribes to topics and writes a chunked, indexed, lz4-compressed MCAP
//! file with a summary section. Each m7 topic is written as its raw `#[repr(C)]` bytes on a
//! channel of the same name (schema encoding `m7-reprc`: the self-describing layout text of
//! [`msgs::Message::schema`]), so [`LogReader`] decodes it back into the exact payload and
//! detects a log written with another layout. Beside them, `/viz/...` and `/tf` channels carry
//! Foxglove's well-known schemas (JSON) so the file opens in Foxglove as a 3D scene.
//!
//! Profiles follow PX4's logger: [`Profile::Default`] (estimates, decisions, truth, events,
//! thumbnails) and [`Profile::Replay`] (every input at full rate, enough for `m7 replay`).
#![warn(missing_docs)]

pub mod foxglove;
mod reader;
mod recorder;

pub use reader::{ChannelSummary, LogInfo, LogReader, LoggedMessage};
pub use recorder::{
    McapRecorder, RecorderConfig, RecorderStage, RecordingSummary, SummaryHandle,
    THUMBNAIL_PERIOD_NS,
};

use std::path::PathBuf;

/// Schema and message encoding of raw m7 payloads.
pub const M7_ENCODING: &str = "m7-reprc";
/// Metadata record name holding the run's description (profile, seed, ...).
pub const RUN_METADATA: &str = "m7.run";
/// Metadata record name holding the run's summary (key `json`: every stage's report and the
/// source's outcome), written when the run ends.
pub const SUMMARY_METADATA: &str = "m7.summary";

/// How a log's chunks are compressed (readers handle all three).
///
/// Rendered camera frames barely compress with lz4 (their read noise breaks its matches: 1.02
/// on the frames of a rendered game) and compress 1.40× with zstd at level 1, which still
/// writes 567 MiB/s on one core of the development machine, 3.3× what the rig's 330 frames/s
/// need (`python/bench_frame_codecs.py`), so zstd is the default.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// zstd at level 1.
    Zstd,
    /// lz4.
    Lz4,
    /// Uncompressed chunks.
    None,
}

impl Compression {
    /// `zstd`, `lz4` or `none`.
    pub fn name(self) -> &'static str {
        match self {
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
            Compression::None => "none",
        }
    }
    /// Parses `zstd` / `lz4` / `none`.
    pub fn parse(s: &str) -> Option<Compression> {
        match s {
            "zstd" => Some(Compression::Zstd),
            "lz4" => Some(Compression::Lz4),
            "none" => Some(Compression::None),
            _ => None,
        }
    }
}

/// What a log records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// Estimates, decisions, truth, events and low-rate camera thumbnails.
    Default,
    /// Everything in `Default` plus every input topic at full rate, camera frames included.
    Replay,
}

impl Profile {
    /// `default` or `replay`.
    pub fn name(self) -> &'static str {
        match self {
            Profile::Default => "default",
            Profile::Replay => "replay",
        }
    }
    /// Parses `default` / `replay`.
    pub fn parse(s: &str) -> Option<Profile> {
        match s {
            "default" => Some(Profile::Default),
            "replay" => Some(Profile::Replay),
            _ => None,
        }
    }
    /// Whether the raw m7 channel of `topic` is recorded.
    pub fn records(self, topic: &msgs::TopicInfo) -> bool {
        match self {
            Profile::Default => topic.in_default_log && topic.kind == msgs::TopicKind::Message,
            Profile::Replay => topic.in_default_log || topic.replay_input,
        }
    }
    /// The topics a recorder of this profile subscribes to (raw channels and viewing sources).
    pub fn subscriptions(self) -> Vec<&'static msgs::TopicInfo> {
        msgs::TOPICS
            .iter()
            .filter(|t| self.records(t) || (t.kind == msgs::TopicKind::Image && t.in_default_log))
            .collect()
    }
}

/// Errors of the recorder and the reader.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// Reading or writing the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file does not start with the MCAP magic.
    #[error(
        "{path} is not an MCAP file (expected the magic bytes 89 4D 43 41 50 30 0D 0A, found {found})"
    )]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// The first bytes, hex.
        found: String,
    },
    /// The MCAP library rejected the data.
    #[error("{path}: MCAP error: {reason}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What the library said.
        reason: String,
    },
    /// A logged payload's schema differs from the one this build uses.
    #[error(
        "topic `{topic}` was logged with schema `{found}`, this build expects `{expected}`: the log was written by another version of m7 (compare the layouts with `m7 info --schemas`)"
    )]
    SchemaMismatch {
        /// Topic.
        topic: String,
        /// First line of this build's schema.
        expected: String,
        /// First line of the logged schema.
        found: String,
    },
    /// A message cannot be decoded as the requested type.
    #[error("topic `{topic}`: {reason}")]
    Decode {
        /// Topic.
        topic: String,
        /// Why.
        reason: String,
    },
}
