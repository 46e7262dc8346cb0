//! MAVLink 2 framing on byte buffers, with rust-mavlink's reader and writer.
//!
//! [`Decoder`] takes bytes in any chunking (UDP datagrams, serial reads, bus frames) and
//! yields CRC-checked, parsed messages; garbage, bad CRCs and unknown message ids are skipped
//! and counted, never a panic (a cargo-fuzz target drives it with arbitrary bytes).

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MavHeader, MavlinkReader};
use std::collections::VecDeque;
use std::io::Read;

/// Bytes waiting for the reader; reading an empty queue reports end of input (`Ok(0)`), which
/// the reader turns into "no complete frame yet" while keeping its partial frame.
#[derive(Default)]
struct Pending(VecDeque<u8>);

impl Read for Pending {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = buf.len().min(self.0.len());
        for (dst, src) in buf.iter_mut().zip(self.0.drain(..n)) {
            *dst = src;
        }
        Ok(n)
    }
}

/// Counters of what the decoder dropped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Messages decoded.
    pub messages: u64,
    /// Frames with a valid CRC whose payload could not be parsed (unknown id, bad enum).
    pub parse_errors: u64,
}

/// Incremental MAVLink (1 and 2) decoder of the common dialect.
pub struct Decoder {
    reader: MavlinkReader<Pending>,
    stats: DecodeStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder::new()
    }
}

impl Decoder {
    /// An empty decoder.
    pub fn new() -> Decoder {
        Decoder {
            reader: MavlinkReader::new(Pending::default()),
            stats: DecodeStats::default(),
        }
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        self.reader.get_mut().0.extend(bytes);
    }

    /// The next complete message, or `None` when the buffered bytes hold no more.
    pub fn next_message(&mut self) -> Option<(MavHeader, MavMessage)> {
        loop {
            match self.reader.read_any_message::<MavMessage>() {
                Ok(m) => {
                    self.stats.messages += 1;
                    return Some(m);
                }
                Err(MessageReadError::Parse(_)) => {
                    self.stats.parse_errors += 1;
                    continue;
                }
                Err(_) => return None,
            }
        }
    }

    /// What was decoded and dropped so far.
    pub fn stats(&self) -> DecodeStats {
        self.stats
    }
}

/// Serializes `msg` as one MAVLink 2 frame into `out` (appended); returns its length `[B]`.
pub fn encode(header: MavHeader, msg: &MavMessage, out: &mut Vec<u8>) -> usize {
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message(header, msg);
    let bytes = raw.raw_bytes();
    out.extend_from_slice(bytes);
    bytes.len()
}

/// Sequence numbering for one sender (MAVLink's per-link `seq`).
#[derive(Debug, Clone, Copy)]
pub struct Sender {
    /// System id.
    pub system_id: u8,
    /// Component id.
    pub component_id: u8,
    seq: u8,
}

impl Sender {
    /// A sender with these ids, starting at sequence 0.
    pub fn new(system_id: u8, component_id: u8) -> Sender {
        Sender {
            system_id,
            component_id,
            seq: 0,
        }
    }

    /// The header of the next message (and advances the sequence).
    pub fn next_header(&mut self) -> MavHeader {
        let h = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 6 << 16,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    #[test]
    fn frames_survive_any_chunking_and_garbage() {
        let mut s = Sender::new(1, 1);
        let mut bytes = vec![0xFD, 0x00, 0x42]; // a truncated frame start: garbage
        for _ in 0..5 {
            encode(s.next_header(), &heartbeat(), &mut bytes);
            bytes.extend_from_slice(&[0x55, 0xAA]);
        }
        // Flip one payload byte of the third frame: its CRC fails, it is dropped.
        let frame_len = 12 + 9;
        bytes[3 + 2 * (frame_len + 2) + 12] ^= 0xFF;
        for chunk in [1, 3, 7, 64] {
            let mut d = Decoder::new();
            let mut got = Vec::new();
            for c in bytes.chunks(chunk) {
                d.push(c);
                while let Some((h, m)) = d.next_message() {
                    assert_eq!(m, heartbeat());
                    got.push(h.sequence);
                }
            }
            assert_eq!(got, vec![0, 1, 3, 4], "chunk {chunk}");
        }
    }

    #[test]
    fn mavlink2_frame_layout_is_the_spec() {
        let mut out = Vec::new();
        let n = encode(
            MavHeader {
                system_id: 1,
                component_id: 191,
                sequence: 7,
            },
            &heartbeat(),
            &mut out,
        );
        // STX, len, incompat, compat, seq, sysid, compid, msgid (3 B), payload, CRC (2 B).
        assert_eq!(n, out.len());
        assert_eq!(out[0], 0xFD);
        assert_eq!(out[4], 7);
        assert_eq!((out[5], out[6]), (1, 191));
        assert_eq!(&out[7..10], &[0, 0, 0]);
        let len = out[1] as usize;
        assert_eq!(n, 10 + len + 2);
        // CRC-16/MCRF4XX over bytes 1.. plus HEARTBEAT's CRC_EXTRA (50), computed here by hand.
        let mut crc: u16 = 0xFFFF;
        for &b in out[1..10 + len].iter().chain(std::iter::once(&50u8)) {
            let mut tmp = b ^ (crc as u8);
            tmp ^= tmp << 4;
            crc =
                (crc >> 8) ^ (u16::from(tmp) << 8) ^ (u16::from(tmp) << 3) ^ (u16::from(tmp) >> 4);
        }
        assert_eq!(u16::from_le_bytes([out[n - 2], out[n - 1]]), crc);
    }
}
