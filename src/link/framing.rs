//! MAVLink framing over a byte stream: find frames, check them, count what is not a frame.
//!
//! The `mavlink` crate's readers skip garbage silently; groundcam must count garbage bytes and
//! checksum failures (issue 4), so it scans the stream itself and leaves only the checksum
//! arithmetic, the CRC_EXTRA table, payload decoding and signature hashing to the crate.
//!
//! Frame layouts (<https://mavlink.io/en/guide/serialization.html>):
//! - MAVLink 1: `0xFE len seq sys comp msgid(1) payload crc(2)` = 8 + len bytes;
//! - MAVLink 2: `0xFD len incompat compat seq sys comp msgid(3) payload crc(2) [signature(13)]`
//!   = 12 + len (+ 13 when `incompat & 1`).
//!
//! A candidate that fails (unknown message id, unknown incompatibility flag, bad checksum) is
//! retried from its second byte, so a real frame hidden inside a false candidate is not lost.

use std::sync::OnceLock;

use mavlink::{calculate_crc, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

use super::apm::MavMessage;

/// MAVLink 1 start marker.
pub const STX_V1: u8 = 0xFE;
/// MAVLink 2 start marker.
pub const STX_V2: u8 = 0xFD;
/// Largest frame: MAVLink 2, 255-byte payload, signed.
pub const MAX_FRAME_LEN: usize = 10 + 255 + 2 + 13;
/// MAVLink 2 incompatibility flag: the frame carries a signature.
pub const IFLAG_SIGNED: u8 = 0x01;

/// Counters of what a [`FrameScanner`] has seen. All counts since the scanner was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ScanCounters {
    /// Bytes fed in.
    pub bytes: u64,
    /// Frames with a valid checksum and a known message id.
    pub frames: u64,
    /// Bytes that belonged to no valid frame (skipped while resynchronising).
    pub garbage_bytes: u64,
    /// Complete candidate frames of a known message id whose checksum failed. Line noise and
    /// random bytes that happen to contain a start marker both count here.
    pub crc_errors: u64,
}

/// One complete, checksum-valid MAVLink frame, copied out of the stream (no heap allocation).
#[derive(Clone, Copy)]
pub struct RawFrame {
    // The crate's buffer size (room for its 32-bit system id extension), so conversions to
    // its raw type are plain copies.
    bytes: [u8; mavlink::consts::MAX_FRAME_SIZE],
    len: u16,
}

impl std::fmt::Debug for RawFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawFrame")
            .field("version", &self.version())
            .field("msg_id", &self.message_id())
            .field("len", &self.len)
            .finish()
    }
}

impl RawFrame {
    /// Wrap `bytes` (one whole frame, as produced by the scanner or the encoder).
    fn from_slice(bytes: &[u8]) -> RawFrame {
        let mut f = RawFrame {
            bytes: [0; mavlink::consts::MAX_FRAME_SIZE],
            len: bytes.len() as u16,
        };
        f.bytes[..bytes.len()].copy_from_slice(bytes);
        f
    }

    /// The frame's bytes, start marker to checksum (and signature), as on the wire.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len as usize]
    }

    /// MAVLink version of the frame.
    pub fn version(&self) -> MavlinkVersion {
        if self.bytes[0] == STX_V1 {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        }
    }

    /// Message id.
    pub fn message_id(&self) -> u32 {
        match self.version() {
            MavlinkVersion::V1 => self.bytes[5] as u32,
            MavlinkVersion::V2 => {
                u32::from_le_bytes([self.bytes[7], self.bytes[8], self.bytes[9], 0])
            }
        }
    }

    /// Sender system id, component id and sequence number.
    pub fn header(&self) -> MavHeader {
        let (seq, sys, comp) = match self.version() {
            MavlinkVersion::V1 => (self.bytes[2], self.bytes[3], self.bytes[4]),
            MavlinkVersion::V2 => (self.bytes[4], self.bytes[5], self.bytes[6]),
        };
        MavHeader {
            system_id: sys as u32,
            component_id: comp,
            sequence: seq,
        }
    }

    /// True for a MAVLink 2 frame carrying a signature.
    pub fn is_signed(&self) -> bool {
        self.version() == MavlinkVersion::V2 && self.bytes[2] & IFLAG_SIGNED != 0
    }

    /// The payload bytes (MAVLink 2 payloads may be truncated of trailing zeros).
    pub fn payload(&self) -> &[u8] {
        let start = match self.version() {
            MavlinkVersion::V1 => 6,
            MavlinkVersion::V2 => 10,
        };
        &self.bytes[start..start + self.bytes[1] as usize]
    }

    /// Decode the payload into a dialect message; an enum value the dialect lacks in a field
    /// groundcam reads is replaced by its stand-in ([`super::lenient`]).
    pub fn decode(&self) -> Result<MavMessage, mavlink::error::ParserError> {
        self.decode_lenient().map(|(m, _)| m)
    }

    /// [`RawFrame::decode`], also saying which unknown enum value was replaced, if one was.
    pub fn decode_lenient(
        &self,
    ) -> Result<(MavMessage, Option<super::lenient::Substitution>), mavlink::error::ParserError>
    {
        super::lenient::parse(self.version(), self.message_id(), self.payload())
    }

    /// The frame as the crate's raw MAVLink 2 type (for signature checks).
    pub(crate) fn to_v2_raw(self) -> MAVLinkV2MessageRaw {
        MAVLinkV2MessageRaw::from_bytes_unparsed(self.bytes)
    }

    /// Wrap a frame the crate serialised.
    pub(crate) fn from_v2_raw(raw: &MAVLinkV2MessageRaw) -> RawFrame {
        RawFrame::from_slice(raw.raw_bytes())
    }
}

/// Is `id` a message of the ardupilotmega dialect? (Its ids are all below 65536.)
pub fn is_known_message(id: u32) -> bool {
    static KNOWN: OnceLock<Vec<u64>> = OnceLock::new();
    let bits = KNOWN.get_or_init(|| {
        let mut bits = vec![0u64; 1024];
        for i in 0..65536u32 {
            if MavMessage::default_message_from_id(i).is_some() {
                bits[(i / 64) as usize] |= 1 << (i % 64);
            }
        }
        bits
    });
    id < 65536 && bits[(id / 64) as usize] & (1 << (id % 64)) != 0
}

/// Incremental frame finder over a byte stream (or a sequence of datagrams).
///
/// Feed bytes with [`push`](Self::push), then call [`next_frame`](Self::next_frame) until it
/// returns `None`. A partial frame at the end stays buffered for the next push; a datagram
/// transport calls [`discard_partial`](Self::discard_partial) after each datagram since
/// MAVLink frames do not span datagrams.
#[derive(Debug)]
pub struct FrameScanner {
    buf: Vec<u8>,
    start: usize,
    counters: ScanCounters,
}

impl Default for FrameScanner {
    fn default() -> Self {
        FrameScanner::new()
    }
}

enum Candidate {
    /// Not enough bytes yet to judge.
    Incomplete,
    /// Not a frame: skip one byte.
    Reject { crc_error: bool },
    /// A valid frame of this length.
    Frame(usize),
}

impl FrameScanner {
    /// An empty scanner.
    pub fn new() -> FrameScanner {
        FrameScanner {
            buf: Vec::with_capacity(16 * 1024),
            start: 0,
            counters: ScanCounters::default(),
        }
    }

    /// What the scanner has counted so far.
    pub fn counters(&self) -> ScanCounters {
        self.counters
    }

    /// Append received bytes.
    pub fn push(&mut self, data: &[u8]) {
        self.counters.bytes += data.len() as u64;
        if self.start > 0 && (self.start == self.buf.len() || self.start > 8 * 1024) {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(data);
    }

    /// Drop a buffered partial frame, counting its bytes as garbage (end of a datagram).
    pub fn discard_partial(&mut self) {
        self.counters.garbage_bytes += (self.buf.len() - self.start) as u64;
        self.buf.clear();
        self.start = 0;
    }

    /// The next valid frame in the buffered bytes, if a whole one is there.
    pub fn next_frame(&mut self) -> Option<RawFrame> {
        loop {
            let pending = &self.buf[self.start..];
            let Some(pos) = pending.iter().position(|&b| b == STX_V1 || b == STX_V2) else {
                self.counters.garbage_bytes += pending.len() as u64;
                self.buf.clear();
                self.start = 0;
                return None;
            };
            self.counters.garbage_bytes += pos as u64;
            self.start += pos;
            match judge(&self.buf[self.start..]) {
                Candidate::Incomplete => return None,
                Candidate::Reject { crc_error } => {
                    if crc_error {
                        self.counters.crc_errors += 1;
                    }
                    self.counters.garbage_bytes += 1;
                    self.start += 1;
                }
                Candidate::Frame(len) => {
                    let frame = RawFrame::from_slice(&self.buf[self.start..self.start + len]);
                    self.start += len;
                    self.counters.frames += 1;
                    return Some(frame);
                }
            }
        }
    }
}

fn judge(c: &[u8]) -> Candidate {
    let v2 = c[0] == STX_V2;
    let need_header = if v2 { 10 } else { 6 };
    if c.len() < need_header {
        return Candidate::Incomplete;
    }
    let payload_len = c[1] as usize;
    let (header_len, sig_len, msg_id) = if v2 {
        let incompat = c[2];
        if incompat & !IFLAG_SIGNED != 0 {
            // Unknown incompatibility flags: the spec says drop the frame.
            return Candidate::Reject { crc_error: false };
        }
        let sig = if incompat & IFLAG_SIGNED != 0 { 13 } else { 0 };
        (10, sig, u32::from_le_bytes([c[7], c[8], c[9], 0]))
    } else {
        (6, 0, c[5] as u32)
    };
    if !is_known_message(msg_id) {
        return Candidate::Reject { crc_error: false };
    }
    let crc_at = header_len + payload_len;
    let total = crc_at + 2 + sig_len;
    if c.len() < total {
        return Candidate::Incomplete;
    }
    let expected = u16::from_le_bytes([c[crc_at], c[crc_at + 1]]);
    if calculate_crc(&c[1..crc_at], MavMessage::extra_crc(msg_id)) != expected {
        return Candidate::Reject { crc_error: true };
    }
    Candidate::Frame(total)
}

/// Serialises outgoing messages as MAVLink 2 frames with a running sequence number.
#[derive(Debug, Default)]
pub struct FrameEncoder {
    seq: u8,
}

impl FrameEncoder {
    /// A fresh encoder (sequence starts at 0).
    pub fn new() -> FrameEncoder {
        FrameEncoder { seq: 0 }
    }

    /// Serialise `msg` from (`system_id`, `component_id`); marks the frame for signing when
    /// `for_signing` (the signature itself is added by [`super::signing::Signer::sign`]).
    /// Returns the crate's raw frame, ready for [`MAVLinkV2MessageRaw::raw_bytes`].
    pub fn encode(
        &mut self,
        system_id: u8,
        component_id: u8,
        msg: &MavMessage,
        for_signing: bool,
    ) -> MAVLinkV2MessageRaw {
        let header = MavHeader {
            system_id: system_id as u32,
            component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        if for_signing {
            raw.serialize_message_for_signing(header, msg);
        } else {
            raw.serialize_message(header, msg);
        }
        raw
    }
}

#[cfg(test)]
mod tests {
    use super::super::apm;
    use super::*;
    use rand::{Rng, SeedableRng};

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
            custom_mode: 4,
            mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
            autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: apm::MavModeFlag::empty(),
            system_status: apm::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn attitude(t: u32) -> MavMessage {
        MavMessage::ATTITUDE(apm::ATTITUDE_DATA {
            time_boot_ms: t,
            roll: 0.1,
            pitch: -0.2,
            yaw: 1.5,
            ..Default::default()
        })
    }

    fn v2(msg: &MavMessage, seq: u8) -> Vec<u8> {
        let mut e = FrameEncoder { seq };
        e.encode(1, 1, msg, false).raw_bytes().to_vec()
    }

    fn v1(msg: &MavMessage) -> Vec<u8> {
        let mut out = Vec::new();
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 7,
        };
        mavlink::write_v1_msg(&mut out, h, msg).unwrap();
        out
    }

    fn scan_all(s: &mut FrameScanner) -> Vec<MavMessage> {
        std::iter::from_fn(|| s.next_frame())
            .map(|f| f.decode().unwrap())
            .collect()
    }

    #[test]
    fn finds_v1_and_v2_frames_in_any_chunking() {
        let mut input = vec![0x00, 0x13, 0x37];
        input.extend(v2(&heartbeat(), 3));
        input.extend([0xAA; 5]);
        input.extend(v1(&attitude(1000)));
        input.extend(v2(&attitude(2000), 4));
        for chunk in [1, 2, 7, 50, input.len()] {
            let mut s = FrameScanner::new();
            let mut got = Vec::new();
            for part in input.chunks(chunk) {
                s.push(part);
                got.extend(scan_all(&mut s));
            }
            assert_eq!(
                got,
                vec![heartbeat(), attitude(1000), attitude(2000)],
                "chunk {chunk}"
            );
            let c = s.counters();
            assert_eq!(c.frames, 3);
            assert_eq!(c.garbage_bytes, 8);
            assert_eq!(c.crc_errors, 0);
            assert_eq!(c.bytes, input.len() as u64);
        }
    }

    #[test]
    fn header_fields_and_versions() {
        let mut s = FrameScanner::new();
        s.push(&v1(&heartbeat()));
        let f = s.next_frame().unwrap();
        assert_eq!(f.version(), MavlinkVersion::V1);
        assert_eq!(f.header().sequence, 7);
        assert_eq!(f.message_id(), 0);
        s.push(&v2(&attitude(5), 9));
        let f = s.next_frame().unwrap();
        assert_eq!(f.version(), MavlinkVersion::V2);
        assert_eq!(f.header().system_id, 1);
        assert_eq!(f.header().sequence, 9);
        assert_eq!(f.message_id(), 30);
        assert!(!f.is_signed());
    }

    #[test]
    fn corrupted_frame_counts_one_crc_error_and_resyncs() {
        let mut bad = v2(&attitude(1), 0);
        bad[12] ^= 0x40;
        let good = v2(&heartbeat(), 1);
        let mut s = FrameScanner::new();
        s.push(&bad);
        s.push(&good);
        assert_eq!(scan_all(&mut s), vec![heartbeat()]);
        let c = s.counters();
        assert_eq!(c.crc_errors, 1);
        assert_eq!(c.garbage_bytes, bad.len() as u64);
    }

    #[test]
    fn frame_hidden_inside_a_false_candidate_is_found() {
        // A start marker claiming a long payload, followed by a real frame.
        let good = v2(&heartbeat(), 1);
        let mut input = vec![STX_V1, 200, 0, 1, 1, 30];
        input.extend(&good);
        input.extend(vec![0u8; 220]);
        let mut s = FrameScanner::new();
        s.push(&input);
        assert_eq!(scan_all(&mut s), vec![heartbeat()]);
        assert_eq!(s.counters().crc_errors, 1);
    }

    #[test]
    fn one_megabyte_of_random_bytes_then_frames_still_decode() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let mut noise = vec![0u8; 1 << 20];
        rng.fill(&mut noise[..]);
        let mut s = FrameScanner::new();
        for part in noise.chunks(4096) {
            s.push(part);
            while s.next_frame().is_some() {}
        }
        let before = s.counters();
        // Frames after the noise: the first may be swallowed by a pending false candidate at
        // most until enough bytes arrive, never lost.
        let mut got = Vec::new();
        for i in 0..20 {
            s.push(&v2(&attitude(i), i as u8));
            got.extend(scan_all(&mut s));
        }
        assert!(got.len() >= 19, "{}", got.len());
        assert_eq!(got.last(), Some(&attitude(19)));
        assert!(before.garbage_bytes > 1_000_000, "{before:?}");
        assert!(before.crc_errors > 0);
    }

    #[test]
    fn datagram_tail_is_discarded_as_garbage() {
        let good = v2(&heartbeat(), 1);
        let mut s = FrameScanner::new();
        s.push(&good[..good.len() - 3]);
        assert!(s.next_frame().is_none());
        s.discard_partial();
        assert_eq!(s.counters().garbage_bytes, good.len() as u64 - 3);
        s.push(&good);
        assert_eq!(scan_all(&mut s), vec![heartbeat()]);
    }

    #[test]
    fn unknown_incompat_flags_are_rejected() {
        let mut f = v2(&heartbeat(), 1);
        f[2] = 0x04;
        let mut s = FrameScanner::new();
        s.push(&f);
        assert!(s.next_frame().is_none());
        assert_eq!(s.counters().frames, 0);
    }

    #[test]
    fn known_message_table() {
        assert!(is_known_message(0));
        assert!(is_known_message(102));
        assert!(is_known_message(11000)); // DEVICE_OP_READ
        assert!(!is_known_message(60000));
        assert!(!is_known_message(1 << 20));
    }

    #[test]
    fn encoder_counts_sequence_and_wraps() {
        let mut e = FrameEncoder { seq: 254 };
        let seqs: Vec<u8> = (0..3)
            .map(|_| e.encode(1, 197, &heartbeat(), false).sequence())
            .collect();
        assert_eq!(seqs, vec![254, 255, 0]);
    }
}
