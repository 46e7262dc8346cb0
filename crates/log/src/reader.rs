//! Reading logs back: `m7 info`, `m7 replay`, tests, the Python bindings.

use crate::{LogError, M7_ENCODING, RUN_METADATA, SUMMARY_METADATA};
use msgs::{FrameHeader, Message, Topic};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// One channel of a log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSummary {
    /// Topic name.
    pub topic: String,
    /// Schema name (`m7_msgs/Imu`, `foxglove.SceneUpdate`).
    pub schema_name: String,
    /// Schema encoding (`m7-reprc`, `jsonschema`).
    pub schema_encoding: String,
    /// Message encoding (`m7-reprc`, `json`).
    pub message_encoding: String,
    /// Messages on the channel.
    pub messages: u64,
    /// Bytes of payload.
    pub bytes: u64,
    /// First and last log time `[ns]`.
    pub first_ns: u64,
    /// Last log time `[ns]`.
    pub last_ns: u64,
}

/// What a log contains.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogInfo {
    /// The file.
    pub path: PathBuf,
    /// File size `[B]`.
    pub file_bytes: u64,
    /// The `m7.run` metadata (profile, seed, instance, version, ...).
    pub metadata: BTreeMap<String, String>,
    /// The run's summary (`m7.summary`, JSON text), when the run ended properly.
    pub summary: Option<String>,
    /// Channels by topic, in channel-id order.
    pub channels: Vec<ChannelSummary>,
    /// Messages readable.
    pub messages: u64,
    /// First log time `[ns]`.
    pub start_ns: u64,
    /// Last log time `[ns]`.
    pub end_ns: u64,
    /// Chunks readable.
    pub chunks: u64,
    /// The file ended properly (data end, summary and footer present).
    pub complete: bool,
}

impl LogInfo {
    /// The log profile (`default` / `replay`), if recorded.
    pub fn profile(&self) -> Option<&str> {
        self.metadata.get("profile").map(String::as_str)
    }
    /// Duration between the first and last message `[s]`.
    pub fn duration_s(&self) -> f64 {
        (self.end_ns.saturating_sub(self.start_ns)) as f64 * 1e-9
    }
}

/// An opened log. A file cut short (SIGKILL, power loss) opens up to its last complete chunk;
/// [`LogInfo::complete`] is then false and a warning says how much was recovered.
#[derive(Debug)]
pub struct LogReader {
    data: Vec<u8>,
    info: LogInfo,
}

/// One message of a log.
#[derive(Debug, Clone)]
pub struct LoggedMessage<'a> {
    /// Topic (channel) name.
    pub topic: String,
    /// Schema name.
    pub schema_name: String,
    /// Schema encoding.
    pub schema_encoding: String,
    /// Schema text.
    pub schema: Cow<'a, [u8]>,
    /// Message encoding.
    pub message_encoding: String,
    /// Log time `[ns]` (the payload's stamp for m7 channels).
    pub log_time: u64,
    /// Sequence number (the payload's `seq` for m7 channels).
    pub sequence: u32,
    /// The bytes.
    pub data: Cow<'a, [u8]>,
}

impl LoggedMessage<'_> {
    /// Whether this is a raw m7 payload.
    pub fn is_m7(&self) -> bool {
        self.message_encoding == M7_ENCODING
    }

    /// Checks that the logged schema is `expected` (this build's layout of `type_name`).
    fn check_schema(&self, expected: &str, type_name: &str) -> Result<(), LogError> {
        if self.schema.as_ref() == expected.as_bytes() {
            return Ok(());
        }
        let first = |t: &str| t.lines().next().unwrap_or_default().to_string();
        let same_name = if self.schema_name == type_name {
            " (same name, different layout)"
        } else {
            ""
        };
        Err(LogError::SchemaMismatch {
            topic: self.topic.clone(),
            expected: first(expected),
            found: first(&String::from_utf8_lossy(&self.schema)) + same_name,
        })
    }

    /// Decodes the payload as `T`, checking that the log's schema is this build's schema.
    pub fn decode<T: Message>(&self) -> Result<T, LogError> {
        self.check_schema(&T::schema(), T::TYPE_NAME)?;
        T::from_bytes(&self.data).ok_or_else(|| LogError::Decode {
            topic: self.topic.clone(),
            reason: format!(
                "{} bytes, `{}` has {}",
                self.data.len(),
                T::TYPE_NAME,
                core::mem::size_of::<T>()
            ),
        })
    }

    /// Decodes the payload of `topic` (`None` if this message is on another topic).
    pub fn get<T: Message>(&self, topic: Topic<T>) -> Option<Result<T, LogError>> {
        (self.topic == topic.name() && self.is_m7()).then(|| self.decode::<T>())
    }

    /// Splits a raw camera frame into its header and pixels, checking the schema.
    pub fn image(&self) -> Result<(FrameHeader, &[u8]), LogError> {
        self.check_schema(&FrameHeader::schema(), "m7_msgs/Image")?;
        let n = core::mem::size_of::<FrameHeader>();
        let err = |reason: String| LogError::Decode {
            topic: self.topic.clone(),
            reason,
        };
        if self.data.len() < n {
            return Err(err(format!(
                "frame of {} bytes is shorter than its header ({n})",
                self.data.len()
            )));
        }
        let h: FrameHeader = bytemuck::pod_read_unaligned(&self.data[..n]);
        let px = &self.data[n..];
        if px.len() != h.buffer_len() {
            return Err(err(format!(
                "frame header says {} bytes of pixels, found {}",
                h.buffer_len(),
                px.len()
            )));
        }
        Ok((h, px))
    }
}

fn hex(b: &[u8]) -> String {
    b.iter()
        .map(|x| format!("{x:02X}"))
        .collect::<Vec<_>>()
        .join(" ")
}

impl LogReader {
    /// Opens and scans `path`.
    pub fn open(path: impl AsRef<Path>) -> Result<LogReader, LogError> {
        let path = path.as_ref().to_path_buf();
        let data = std::fs::read(&path).map_err(|source| LogError::Io {
            path: path.clone(),
            source,
        })?;
        Self::from_bytes(path, data)
    }

    /// Opens and scans `path`, handing every readable message to `each` during the scan (the
    /// Python bindings gather the data topics in this one pass).
    pub fn open_with(
        path: impl AsRef<Path>,
        each: impl FnMut(&mcap::Channel<'_>, u64, &[u8]),
    ) -> Result<LogReader, LogError> {
        let path = path.as_ref().to_path_buf();
        let data = std::fs::read(&path).map_err(|source| LogError::Io {
            path: path.clone(),
            source,
        })?;
        Self::from_bytes_with(path, data, each)
    }

    /// Scans an in-memory log (`path` is used in messages only).
    pub fn from_bytes(path: PathBuf, data: Vec<u8>) -> Result<LogReader, LogError> {
        Self::from_bytes_with(path, data, |_, _, _| {})
    }

    fn from_bytes_with(
        path: PathBuf,
        data: Vec<u8>,
        mut each: impl FnMut(&mcap::Channel<'_>, u64, &[u8]),
    ) -> Result<LogReader, LogError> {
        if data.len() < MAGIC.len() || &data[..MAGIC.len()] != MAGIC {
            return Err(LogError::NotMcap {
                path,
                found: hex(&data[..data.len().min(8)]),
            });
        }
        let mut info = LogInfo {
            path: path.clone(),
            file_bytes: data.len() as u64,
            metadata: BTreeMap::new(),
            summary: None,
            channels: Vec::new(),
            messages: 0,
            start_ns: 0,
            end_ns: 0,
            chunks: 0,
            complete: false,
        };
        // Top level: metadata, chunk count, whether the file ended properly.
        let reader = mcap::read::LinearReader::new_with_options(
            &data,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .map_err(|e| LogError::Mcap {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        let mut truncated = false;
        let mut saw_footer = false;
        for rec in reader {
            match rec {
                Ok(mcap::records::Record::Metadata(m)) if m.name == RUN_METADATA => {
                    info.metadata = m.metadata
                }
                Ok(mcap::records::Record::Metadata(mut m)) if m.name == SUMMARY_METADATA => {
                    info.summary = m.metadata.remove("json")
                }
                Ok(mcap::records::Record::Chunk { .. }) => info.chunks += 1,
                Ok(mcap::records::Record::Footer(_)) => saw_footer = true,
                Ok(_) => {}
                Err(_) => {
                    truncated = true;
                    break;
                }
            }
        }
        info.complete = saw_footer && !truncated && data.ends_with(MAGIC);
        let mut reader = LogReader { data, info };
        // Messages: per-channel counts and time bounds (one pass, nothing copied per message;
        // channels of the same topic are counted together).
        let mut list: Vec<ChannelSummary> = Vec::new();
        let mut by_id: std::collections::HashMap<u16, usize> = std::collections::HashMap::new();
        let mut first = true;
        let mut count = 0u64;
        let (mut start, mut end) = (0u64, 0u64);
        reader.for_each_raw(|ch, t, data| {
            count += 1;
            if first {
                start = t;
                end = t;
                first = false;
            }
            start = start.min(t);
            end = end.max(t);
            let i = *by_id.entry(ch.id).or_insert_with(|| {
                if let Some(i) = list.iter().position(|c| c.topic == ch.topic) {
                    return i;
                }
                let (schema_name, schema_encoding) = ch
                    .schema
                    .as_ref()
                    .map_or((String::new(), String::new()), |s| {
                        (s.name.clone(), s.encoding.clone())
                    });
                list.push(ChannelSummary {
                    topic: ch.topic.clone(),
                    schema_name,
                    schema_encoding,
                    message_encoding: ch.message_encoding.clone(),
                    messages: 0,
                    bytes: 0,
                    first_ns: t,
                    last_ns: t,
                });
                list.len() - 1
            });
            let c = &mut list[i];
            c.messages += 1;
            c.bytes += data.len() as u64;
            c.first_ns = c.first_ns.min(t);
            c.last_ns = c.last_ns.max(t);
            each(ch, t, data);
        })?;
        reader.info.messages = count;
        reader.info.start_ns = start;
        reader.info.end_ns = end;
        reader.info.channels = list;
        if !reader.info.complete {
            tracing::warn!(
                path = %path.display(),
                messages = count,
                chunks = reader.info.chunks,
                bytes = reader.info.file_bytes,
                "log is incomplete (cut short: no summary/footer); recovered {count} messages in {} complete chunks",
                reader.info.chunks
            );
        }
        Ok(reader)
    }

    /// What the log contains.
    pub fn info(&self) -> &LogInfo {
        &self.info
    }

    fn messages_inner(
        &self,
    ) -> Box<dyn Iterator<Item = Result<LoggedMessage<'static>, LogError>> + '_> {
        let path = self.info.path.clone();
        let stream = mcap::MessageStream::new_with_options(
            &self.data,
            mcap::read::Options::IgnoreEndMagic.into(),
        );
        let mut stream = match stream {
            Ok(s) => Some(s),
            Err(e) => {
                return either::<std::iter::Empty<_>>(Err(LogError::Mcap {
                    path,
                    reason: e.to_string(),
                }));
            }
        };
        let mut failed = false;
        either(Ok(std::iter::from_fn(move || {
            if failed {
                return None;
            }
            match stream.as_mut()?.next()? {
                Ok(m) => {
                    let (schema_name, schema_encoding, schema) = match &m.channel.schema {
                        Some(s) => (
                            s.name.clone(),
                            s.encoding.clone(),
                            Cow::Owned(s.data.to_vec()),
                        ),
                        None => (String::new(), String::new(), Cow::Owned(Vec::new())),
                    };
                    Some(Ok(LoggedMessage {
                        topic: m.channel.topic.clone(),
                        schema_name,
                        schema_encoding,
                        schema,
                        message_encoding: m.channel.message_encoding.clone(),
                        log_time: m.log_time,
                        sequence: m.sequence,
                        data: Cow::Owned(m.data.into_owned()),
                    }))
                }
                Err(e) => {
                    failed = true;
                    Some(Err(LogError::Mcap {
                        path: path.clone(),
                        reason: e.to_string(),
                    }))
                }
            }
        })))
    }

    /// Every readable message in file order. For an incomplete file the iteration ends at the
    /// last complete chunk; for a complete file a damaged record is an error.
    pub fn messages(&self) -> impl Iterator<Item = Result<LoggedMessage<'static>, LogError>> + '_ {
        let complete = self.info.complete;
        self.messages_inner().scan(false, move |stop, m| {
            if *stop {
                return None;
            }
            match m {
                Ok(m) => Some(Ok(m)),
                Err(e) => {
                    *stop = true;
                    if complete { Some(Err(e)) } else { None }
                }
            }
        })
    }

    /// Every readable message, in file order, as its channel, log time `[ns]` and bytes, with
    /// nothing copied per message (the Python bindings' bulk decoding). The same end rule as
    /// [`Self::messages`]: an incomplete file stops at its last complete chunk; a damaged
    /// record of a complete file is an error.
    pub fn for_each_raw(
        &self,
        mut f: impl FnMut(&mcap::Channel<'_>, u64, &[u8]),
    ) -> Result<(), LogError> {
        let err = |e: mcap::McapError| LogError::Mcap {
            path: self.info.path.clone(),
            reason: e.to_string(),
        };
        let stream = mcap::MessageStream::new_with_options(
            &self.data,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .map_err(err)?;
        for m in stream {
            match m {
                Ok(m) => f(&m.channel, m.log_time, &m.data),
                Err(e) if self.info.complete => return Err(err(e)),
                Err(_) => break,
            }
        }
        Ok(())
    }

    /// Every message of `topic`, decoded (schema checked).
    pub fn read_topic<T: Message>(&self, topic: Topic<T>) -> Result<Vec<T>, LogError> {
        let mut out = Vec::new();
        for m in self.messages() {
            let m = m?;
            if let Some(v) = m.get(topic) {
                out.push(v?);
            }
        }
        Ok(out)
    }
}

/// A single-item error iterator or the real one, as one type.
fn either<'a, I>(
    r: Result<I, LogError>,
) -> Box<dyn Iterator<Item = Result<LoggedMessage<'static>, LogError>> + 'a>
where
    I: Iterator<Item = Result<LoggedMessage<'static>, LogError>> + 'a,
{
    match r {
        Ok(i) => Box::new(i),
        Err(e) => Box::new(std::iter::once(Err(e))),
    }
}
