//! What reading a tlog found ([`TlogReport`]): record counts, the byte ranges skipped and
//! why, a truncated tail, timestamp jumps, and records kept with a stand-in enum value. Split
//! from [`super::tlog`], whose readers fill it.

use std::fmt;

use super::tlog::MAX_REPORTED_RANGES;

/// Why a range of bytes was skipped (the reason at the range's first byte).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkipReason {
    /// The byte after the timestamp is no MAVLink start marker (0xFE/0xFD).
    NoMarker,
    /// A v2 frame with incompatibility flags other than "signed".
    UnsupportedFlags(u8),
    /// A message id the ardupilotmega dialect does not define.
    UnknownMessage(u32),
    /// The CRC does not match (corrupt or torn record).
    BadCrc(u32),
    /// CRC valid but the payload does not decode (e.g. an invalid enum value).
    Undecodable(u32),
    /// The record's length runs into the next valid record or past the end of the data.
    Overrun,
}

impl fmt::Display for SkipReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SkipReason::NoMarker => write!(f, "no MAVLink start marker after the timestamp"),
            SkipReason::UnsupportedFlags(x) => {
                write!(f, "unsupported MAVLink 2 incompat_flags 0x{x:02x}")
            }
            SkipReason::UnknownMessage(id) => write!(f, "unknown message id {id}"),
            SkipReason::BadCrc(id) => write!(f, "CRC mismatch (message id {id}; corrupt or torn)"),
            SkipReason::Undecodable(id) => write!(f, "message id {id} does not decode"),
            SkipReason::Overrun => write!(f, "torn record (its length runs past the data)"),
        }
    }
}

/// A range of bytes the reader skipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SkippedRange {
    /// File offset of the first skipped byte.
    pub offset: u64,
    /// Number of bytes skipped.
    pub len: u64,
    /// Why the record at `offset` was rejected.
    pub reason: SkipReason,
}

/// What a read found: record counts, skipped ranges, a truncated tail.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TlogReport {
    /// Bytes examined.
    pub bytes: u64,
    /// Valid records decoded.
    pub records: u64,
    /// Number of skipped ranges.
    pub skipped_ranges: u64,
    /// Total bytes in skipped ranges.
    pub skipped_bytes: u64,
    /// The first [`MAX_REPORTED_RANGES`] skipped ranges.
    pub skipped: Vec<SkippedRange>,
    /// A last record cut short by the end of the data: (offset, bytes present).
    pub truncated_tail: Option<(u64, u64)>,
    /// Valid records whose timestamp is more than three days from the previous record's
    /// (a corrupt timestamp, or a logger clock reset).
    pub time_jumps: u64,
    /// Records kept with an unknown enum value replaced by its stand-in.
    pub substituted: u64,
    /// The first of them: its offset and what was replaced.
    pub first_substitution: Option<(u64, crate::link::lenient::Substitution)>,
}

impl TlogReport {
    /// Whether every byte belonged to a valid record.
    pub fn is_clean(&self) -> bool {
        self.skipped_ranges == 0 && self.truncated_tail.is_none()
    }

    pub(super) fn skip(&mut self, range: SkippedRange) {
        self.skipped_ranges += 1;
        self.skipped_bytes += range.len;
        if self.skipped.len() < MAX_REPORTED_RANGES {
            self.skipped.push(range);
        }
    }
}

impl fmt::Display for TlogReport {
    /// One line: "N records in B bytes; S bytes skipped in K ranges (first at offset O: why);
    /// truncated last record at offset T (L bytes)".
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} records in {} bytes", self.records, self.bytes)?;
        if let Some(first) = self.skipped.first() {
            write!(
                f,
                "; {} bytes skipped in {} ranges (first at offset {}: {})",
                self.skipped_bytes, self.skipped_ranges, first.offset, first.reason
            )?;
        }
        if self.time_jumps > 0 {
            write!(
                f,
                "; {} timestamp jumps of more than 3 days",
                self.time_jumps
            )?;
        }
        if let Some((offset, sub)) = &self.first_substitution {
            write!(
                f,
                "; {} records with an enum value this dialect lacks, kept (first at offset {offset}: {sub})",
                self.substituted
            )?;
        }
        if let Some((offset, len)) = self.truncated_tail {
            write!(
                f,
                "; truncated last record at offset {offset} ({len} bytes)"
            )?;
        }
        Ok(())
    }
}
