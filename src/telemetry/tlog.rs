//! tlog files: timestamped raw MAVLink frames, as MAVProxy, QGroundControl and pymavlink write
//! them (DESIGN.md §4).
//!
//! A record is an 8-byte big-endian UNIX time in microseconds followed by one MAVLink frame:
//! v1 (`0xFE`, 8 + len bytes) or v2 (`0xFD`, 12 + len bytes, + 13 when `incompat_flags & 1`
//! marks it signed). Frames are CRC-checked and decoded with the `mavlink` crate's ardupilotmega
//! dialect (with extension fields). The `mavlink` crate's own `file:` connection drops the
//! timestamps, hence this module.
//!
//! Reading never fails on content: bytes that do not form a valid record (bad CRC, a message id
//! the dialect does not know, unsupported incompatibility flags, a payload that does not decode,
//! a torn record) are skipped, and the reader resynchronises on the next position where a valid
//! record starts. Each skipped range is counted and reported with its file offset in the
//! [`TlogReport`]; a record cut short by the end of the file is reported as the truncated tail.
//! While resynchronising, a candidate whose timestamp is more than three days from the last good
//! record is rejected too (pymavlink's rule) unless the record after it confirms its time: with
//! the CRC that makes a false resync in garbage practically impossible, and one corrupt timestamp
//! cannot condemn the rest of a file. Frames that are valid MAVLink but hold an enum value the
//! `mavlink` crate's dialect lacks (ArduPlane 3.10 acknowledges SET_MODE with
//! COMMAND_ACK.command = 11, no MAV_CMD) are kept when the message is one groundcam reads,
//! with a stand-in for the value ([`crate::link::lenient`]; the record's frame bytes keep the
//! true one) and counted in the report; other such frames are reported as undecodable.
//! pymavlink, which does not check enums, shows them all. Signatures of signed frames are kept
//! (see [`TlogRecord::frame_range`]) but not verified (no key).
//!
//! Two readers share one decoder: [`TlogSlice`] iterates over bytes in memory (a whole file read
//! with [`read_file`]), [`TlogReader`] streams from any `Read` with a fixed buffer. The
//! [`writer`](super::tlog_writer) is in its own module.

use std::fs::File;
use std::io::Read;
use std::path::Path;

use mavlink::{calculate_crc, MavHeader, MavlinkVersion, Message};

use crate::error::{Error, Result};

/// The MAVLink dialect groundcam decodes (ardupilotmega, a superset of common).
pub type MavMessage = mavlink::dialects::ardupilotmega::MavMessage;

/// Largest record: timestamp + v2 header (10) + 255 payload + CRC (2) + signature (13).
pub const MAX_RECORD_LEN: usize = 8 + 10 + 255 + 2 + 13;

/// Maximal distance of a resynchronisation candidate's timestamp from the last good record, µs.
const RESYNC_TIME_WINDOW_US: u64 = 3 * 24 * 3600 * 1_000_000;

/// At most this many skipped ranges are kept in detail in a report (all are counted).
pub const MAX_REPORTED_RANGES: usize = 100;

/// One decoded tlog record.
#[derive(Debug, Clone, PartialEq)]
pub struct TlogRecord {
    /// The record's timestamp: UNIX time in microseconds (the logger's receive clock).
    pub t_us: u64,
    /// Byte offset of the record (its timestamp) in the file.
    pub offset: u64,
    /// Record length in bytes, timestamp included.
    pub len: u16,
    /// MAVLink version of the frame.
    pub version: MavlinkVersion,
    /// Whether the (v2) frame carried a signature (not verified).
    pub signed: bool,
    /// Sender system/component and sequence number.
    pub header: MavHeader,
    /// The decoded message.
    pub message: MavMessage,
}

impl TlogRecord {
    /// Where the raw MAVLink frame (without the timestamp) lies in the file, as byte offsets:
    /// `&data[rec.frame_range()]` with the bytes a [`TlogSlice`] read, e.g. to resend or copy
    /// the frame unchanged (signature included).
    pub fn frame_range(&self) -> std::ops::Range<usize> {
        let start = self.offset as usize + 8;
        start..self.offset as usize + self.len as usize
    }
}

pub use super::tlog_report::{SkipReason, SkippedRange, TlogReport};

/// Outcome of decoding at one position.
#[allow(clippy::large_enum_variant)] // moved once per record; boxing would allocate each time
enum Decoded {
    Record(TlogRecord, Option<crate::link::lenient::Substitution>),
    Invalid(SkipReason),
    /// More bytes are needed to decide.
    Incomplete,
}

/// Decode the record starting at `buf[0]` (offset `offset` in the file).
#[inline(always)]
fn decode_at(buf: &[u8], offset: u64) -> Decoded {
    if buf.len() < 10 {
        return Decoded::Incomplete;
    }
    let t_us = u64::from_be_bytes(buf[..8].try_into().expect("8 bytes"));
    let frame = &buf[8..];
    let payload_len = frame[1] as usize;
    let (version, header_len, signed, msgid, header) = match frame[0] {
        mavlink::MAV_STX => {
            if frame.len() < 6 {
                return Decoded::Incomplete;
            }
            let header = MavHeader {
                sequence: frame[2],
                system_id: frame[3] as u32,
                component_id: frame[4],
            };
            (MavlinkVersion::V1, 6, false, frame[5] as u32, header)
        }
        mavlink::MAV_STX_V2 => {
            if frame.len() < 10 {
                return Decoded::Incomplete;
            }
            let flags = frame[2];
            if flags & !0x01 != 0 {
                return Decoded::Invalid(SkipReason::UnsupportedFlags(flags));
            }
            let header = MavHeader {
                sequence: frame[4],
                system_id: frame[5] as u32,
                component_id: frame[6],
            };
            let msgid = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
            (MavlinkVersion::V2, 10, flags & 1 != 0, msgid, header)
        }
        _ => return Decoded::Invalid(SkipReason::NoMarker),
    };
    let crc_at = header_len + payload_len;
    let frame_len = crc_at + 2 + if signed { 13 } else { 0 };
    if frame.len() < frame_len {
        return Decoded::Incomplete;
    }
    let expected = u16::from_le_bytes([frame[crc_at], frame[crc_at + 1]]);
    if calculate_crc(&frame[1..crc_at], MavMessage::extra_crc(msgid)) != expected {
        // Unknown ids get extra_crc 0, so an unknown message lands here: name it right.
        let reason = if MavMessage::default_message_from_id(msgid).is_none() {
            SkipReason::UnknownMessage(msgid)
        } else {
            SkipReason::BadCrc(msgid)
        };
        return Decoded::Invalid(reason);
    }
    let payload = &frame[header_len..crc_at];
    match crate::link::lenient::parse(version, msgid, payload) {
        Ok((message, sub)) => Decoded::Record(
            TlogRecord {
                t_us,
                offset,
                len: (8 + frame_len) as u16,
                version,
                signed,
                header,
                message,
            },
            sub,
        ),
        Err(mavlink::error::ParserError::UnknownMessage { .. }) => {
            Decoded::Invalid(SkipReason::UnknownMessage(msgid))
        }
        Err(_) => Decoded::Invalid(SkipReason::Undecodable(msgid)),
    }
}

/// What [`Scanner::next`] produced from a buffer.
#[allow(clippy::large_enum_variant)]
enum Scan {
    /// A record; `consumed` bytes of the buffer are done with.
    Record(TlogRecord, usize),
    /// Nothing decidable in the buffer yet; `consumed` bytes (skipped) are done with.
    NeedMore(usize),
    /// End of data (only with `at_eof`).
    End,
}

/// Decoder state shared by both readers: resynchronisation and the report.
#[derive(Debug, Default)]
struct Scanner {
    report: TlogReport,
    /// The skipped range being extended: (start offset, reason).
    pending: Option<(u64, SkipReason)>,
    last_t_us: Option<u64>,
}

impl Scanner {
    /// Scan `buf`, whose first byte is at file offset `base`. `at_eof`: no bytes follow.
    // Inlined so the 312-byte record is built in the caller's slot, not copied per layer.
    #[inline(always)]
    fn next(&mut self, buf: &[u8], base: u64, at_eof: bool) -> Scan {
        let mut pos = 0;
        loop {
            let offset = base + pos as u64;
            match decode_at(&buf[pos..], offset) {
                Decoded::Record(rec, sub) => {
                    let plausible = match self.plausible(&rec, &buf[pos + rec.len as usize..]) {
                        Some(p) => p,
                        None if at_eof => false,
                        None => return Scan::NeedMore(pos),
                    };
                    if plausible {
                        self.close_pending(offset);
                        if self
                            .last_t_us
                            .is_some_and(|last| rec.t_us.abs_diff(last) > RESYNC_TIME_WINDOW_US)
                        {
                            self.report.time_jumps += 1;
                        }
                        self.last_t_us = Some(rec.t_us);
                        self.report.records += 1;
                        if let Some(sub) = sub {
                            self.report.substituted += 1;
                            self.report.first_substitution.get_or_insert((offset, sub));
                        }
                        let len = rec.len as usize;
                        return Scan::Record(rec, pos + len);
                    }
                    // Implausible only while a skipped range is open: keep scanning.
                    pos = next_candidate(buf, pos + 1);
                }
                Decoded::Invalid(reason) => {
                    if self.pending.is_none() {
                        self.pending = Some((offset, reason));
                    }
                    pos = next_candidate(buf, pos + 1);
                }
                Decoded::Incomplete if !at_eof => return Scan::NeedMore(pos),
                Decoded::Incomplete if pos < buf.len() => {
                    // Runs past the end of the data: the truncated tail if nothing valid
                    // follows, a torn record if something does. Keep looking.
                    if self.pending.is_none() {
                        self.pending = Some((offset, SkipReason::Overrun));
                    }
                    pos = next_candidate(buf, pos + 1);
                }
                Decoded::Incomplete => {
                    let end = base + buf.len() as u64;
                    match self.pending.take() {
                        Some((start, SkipReason::Overrun)) => {
                            self.report.truncated_tail = Some((start, end - start));
                        }
                        other => {
                            self.pending = other;
                            self.close_pending(end);
                        }
                    }
                    return Scan::End;
                }
            }
        }
    }

    /// While resynchronising, a record must also have a believable timestamp: within three
    /// days of the last good record, or confirmed by a next record within three days of it (so
    /// one corrupt timestamp cannot make the rest of a file look implausible). `None`: the
    /// confirming record is not in `rest` yet.
    fn plausible(&self, rec: &TlogRecord, rest: &[u8]) -> Option<bool> {
        let (Some(_), Some(last)) = (self.pending, self.last_t_us) else {
            return Some(true);
        };
        if rec.t_us.abs_diff(last) <= RESYNC_TIME_WINDOW_US {
            return Some(true);
        }
        match decode_at(rest, 0) {
            Decoded::Record(next, _) => Some(next.t_us.abs_diff(rec.t_us) <= RESYNC_TIME_WINDOW_US),
            Decoded::Invalid(_) => Some(false),
            Decoded::Incomplete => None,
        }
    }

    fn close_pending(&mut self, end: u64) {
        if let Some((offset, reason)) = self.pending.take() {
            self.report.skip(SkippedRange {
                offset,
                len: end - offset,
                reason,
            });
        }
    }
}

/// The next position ≥ `from` whose byte 8 is a start marker, or the first position from which
/// too few bytes remain to tell.
fn next_candidate(buf: &[u8], from: usize) -> usize {
    if from + 8 >= buf.len() {
        return from;
    }
    match buf[from + 8..]
        .iter()
        .position(|&b| b == mavlink::MAV_STX || b == mavlink::MAV_STX_V2)
    {
        Some(i) => from + i,
        None => buf.len() - 8,
    }
}

/// Read a whole file into memory (for [`TlogSlice`]).
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, "read", e))
}

/// Iterator over the records of a tlog held in memory.
///
/// ```no_run
/// # use groundcam::telemetry::tlog::{read_file, TlogSlice};
/// let data = read_file("flight.tlog".as_ref())?;
/// let mut records = TlogSlice::new(&data);
/// for rec in records.by_ref() { /* rec.t_us, rec.message */ }
/// eprintln!("{}", records.report());
/// # Ok::<(), groundcam::Error>(())
/// ```
#[derive(Debug)]
pub struct TlogSlice<'a> {
    data: &'a [u8],
    pos: usize,
    done: bool,
    scanner: Scanner,
}

impl<'a> TlogSlice<'a> {
    /// Iterate over `data` (a whole tlog, offsets counted from its start).
    pub fn new(data: &'a [u8]) -> Self {
        let mut scanner = Scanner::default();
        scanner.report.bytes = data.len() as u64;
        TlogSlice {
            data,
            pos: 0,
            done: false,
            scanner,
        }
    }

    /// What was found so far; complete once the iterator has returned `None`.
    pub fn report(&self) -> &TlogReport {
        &self.scanner.report
    }
}

impl Iterator for TlogSlice<'_> {
    type Item = TlogRecord;

    #[inline]
    fn next(&mut self) -> Option<TlogRecord> {
        if self.done {
            return None;
        }
        match self
            .scanner
            .next(&self.data[self.pos..], self.pos as u64, true)
        {
            Scan::Record(rec, consumed) => {
                self.pos += consumed;
                Some(rec)
            }
            Scan::NeedMore(_) => unreachable!("at_eof never asks for more"),
            Scan::End => {
                self.done = true;
                self.pos = self.data.len();
                None
            }
        }
    }
}

/// Streaming tlog reader over any `Read` (a file, a pipe, a socket), with a fixed buffer.
#[derive(Debug)]
pub struct TlogReader<R> {
    src: R,
    place: String,
    buf: Box<[u8]>,
    start: usize,
    end: usize,
    /// File offset of `buf[start]`.
    offset: u64,
    eof: bool,
    done: bool,
    scanner: Scanner,
}

impl TlogReader<File> {
    /// Open a tlog file for streaming.
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(|e| Error::io(path, "open", e))?;
        Ok(TlogReader::new(file, path.display().to_string()))
    }
}

impl<R: Read> TlogReader<R> {
    /// A reader over `src`; `place` names it in I/O errors (usually the path).
    pub fn new(src: R, place: impl Into<String>) -> Self {
        Self::with_capacity(src, place, 256 * 1024)
    }

    /// A reader with a buffer of `capacity` bytes (at least two maximal records).
    pub fn with_capacity(src: R, place: impl Into<String>, capacity: usize) -> Self {
        TlogReader {
            src,
            place: place.into(),
            buf: vec![0; capacity.max(2 * MAX_RECORD_LEN)].into_boxed_slice(),
            start: 0,
            end: 0,
            offset: 0,
            eof: false,
            done: false,
            scanner: Scanner::default(),
        }
    }

    /// The next valid record, `None` at the end. Errors are I/O errors only.
    #[inline]
    pub fn next_record(&mut self) -> Result<Option<TlogRecord>> {
        loop {
            if self.done {
                return Ok(None);
            }
            let window = &self.buf[self.start..self.end];
            match self.scanner.next(window, self.offset, self.eof) {
                Scan::Record(rec, consumed) => {
                    self.consume(consumed);
                    return Ok(Some(rec));
                }
                Scan::NeedMore(consumed) => {
                    self.consume(consumed);
                    self.fill()?;
                }
                Scan::End => {
                    self.consume(self.end - self.start);
                    self.done = true;
                }
            }
        }
    }

    /// What was found so far; complete once [`TlogReader::next_record`] returned `None`.
    pub fn report(&self) -> &TlogReport {
        &self.scanner.report
    }

    fn consume(&mut self, n: usize) {
        self.start += n;
        self.offset += n as u64;
    }

    fn fill(&mut self) -> Result<()> {
        if self.start > 0 {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        loop {
            match self.src.read(&mut self.buf[self.end..]) {
                Ok(0) => {
                    self.eof = true;
                    break;
                }
                Ok(n) => {
                    self.end += n;
                    self.scanner.report.bytes += n as u64;
                    break;
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(Error::io(&self.place, "read", e)),
            }
        }
        Ok(())
    }
}

impl<R: Read> Iterator for TlogReader<R> {
    type Item = Result<TlogRecord>;

    fn next(&mut self) -> Option<Result<TlogRecord>> {
        self.next_record().transpose()
    }
}

#[cfg(test)]
#[path = "tlog_tests.rs"]
mod tests;
