//! Features CSV (DESIGN.md §4): one row per frame with a tracked blob, optionally labelled.
//!
//! Columns are matched by name; unknown columns are ignored; a missing required column, an
//! empty or non-finite cell, or a value outside its physical range ([`LIMITS`]: a pixel a
//! million pixels off the image, a label farther than 10 000 km, an angle beyond a turn) is
//! an error naming the file, the line and the column — such a value would only overflow the
//! arithmetic downstream.
//! `t` (s), `frame`, `u`, `v` (px, origin top-left, u right, v down), `area` (px²), optional
//! `w`, `h` (bounding box, px), `track`, and labels `n`, `e`, `d` (m, site NED).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use crate::error::{Error, Result};
use crate::regress::{Attitude, Observation};

/// One features-CSV row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureRow {
    /// Capture time, seconds (session clock or UNIX time).
    pub t: f64,
    /// Frame index in the source.
    pub frame: u64,
    /// The blob's measurements.
    pub obs: Observation,
    /// Track id, when the row came from the tracker.
    pub track: Option<u64>,
    /// Label: true position in site NED, metres.
    pub ned: Option<Vector3<f64>>,
}

/// A whole features file.
#[derive(Debug, Clone, Default)]
pub struct FeatureTable {
    /// Rows in file order.
    pub rows: Vec<FeatureRow>,
    /// Every row has `w` and `h`.
    pub has_bbox: bool,
    /// Every row has `n`, `e`, `d`.
    pub labelled: bool,
}

impl FeatureRow {
    /// The row of a tracked observation (t in seconds of the observation's capture time).
    pub fn from_track(o: &crate::tracking::TrackObservation) -> FeatureRow {
        FeatureRow {
            t: o.t_us as f64 * 1e-6,
            frame: o.frame,
            obs: Observation {
                u: o.u,
                v: o.v,
                area: o.area,
                w: Some(o.w as f64),
                h: Some(o.h as f64),
                att: None,
            },
            track: Some(o.track),
            ned: None,
        }
    }
}

impl FeatureTable {
    /// Observations of every row.
    pub fn observations(&self) -> Vec<Observation> {
        self.rows.iter().map(|r| r.obs).collect()
    }

    /// Labels of every row (panics if the table is not labelled; check `labelled`).
    pub fn labels(&self) -> Vec<Vector3<f64>> {
        self.rows
            .iter()
            .map(|r| r.ned.expect("labelled table"))
            .collect()
    }

    /// Capture times of every row, seconds.
    pub fn times(&self) -> Vec<f64> {
        self.rows.iter().map(|r| r.t).collect()
    }

    /// The rows at `idx`, in that order.
    pub fn select(&self, idx: &[usize]) -> FeatureTable {
        FeatureTable {
            rows: idx.iter().map(|&i| self.rows[i]).collect(),
            has_bbox: self.has_bbox,
            labelled: self.labelled,
        }
    }
}

const REQUIRED: [&str; 5] = ["t", "frame", "u", "v", "area"];

/// Accepted range of each numeric column (inclusive; `area` must also be positive):
/// `t` ±1e10 s (UNIX seconds up to the year 2286), `u`, `v`, `w`, `h` ±1e6 px (w, h not
/// negative), `area` up to 1e12 px², labels `n`, `e`, `d` ±1e7 m, attitude ±2π rad.
pub const LIMITS: [(&str, f64, f64); 12] = [
    ("t", -1e10, 1e10),
    ("u", -1e6, 1e6),
    ("v", -1e6, 1e6),
    ("area", 0.0, 1e12),
    ("w", 0.0, 1e6),
    ("h", 0.0, 1e6),
    ("n", -1e7, 1e7),
    ("e", -1e7, 1e7),
    ("d", -1e7, 1e7),
    ("roll", -std::f64::consts::TAU, std::f64::consts::TAU),
    ("pitch", -std::f64::consts::TAU, std::f64::consts::TAU),
    ("yaw", -std::f64::consts::TAU, std::f64::consts::TAU),
];

fn limits(name: &str) -> Option<(f64, f64)> {
    LIMITS
        .iter()
        .find(|(n, _, _)| *n == name)
        .map(|&(_, lo, hi)| (lo, hi))
}

/// Read a features CSV. With `require_labels`, missing `n`/`e`/`d` columns are an error.
pub fn read_features(path: &Path, require_labels: bool) -> Result<FeatureTable> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, "open", e))?;
    parse_features(&data, path, require_labels)
}

/// 1-based line numbers of byte offsets in `data`, whatever its line ends (the csv crate's
/// own count is one short after a `\r\n`: it sees the `\n` as the start of the next record).
struct Lines<'a> {
    data: &'a [u8],
    newlines: Vec<u64>,
}

impl<'a> Lines<'a> {
    fn new(data: &'a [u8]) -> Self {
        let newlines = data
            .iter()
            .enumerate()
            .filter(|(_, &b)| b == b'\n')
            .map(|(i, _)| i as u64)
            .collect();
        Lines { data, newlines }
    }

    /// The line a record starting at `byte` is on (a leading `\r`/`\n` belongs to the
    /// previous line's end).
    fn of(&self, mut byte: u64) -> u64 {
        while matches!(self.data.get(byte as usize), Some(b'\r' | b'\n')) {
            byte += 1;
        }
        1 + self.newlines.partition_point(|&n| n < byte) as u64
    }
}

/// A features file whose last line was cut off mid-write: the line's number and its bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TornLine {
    /// 1-based line number in the file.
    pub line: u64,
    /// Bytes of the partial line.
    pub bytes: usize,
}

/// Read a features CSV written by [`FeatureWriter`] (a `collect` session): the writer ends
/// every row with a newline, so a last line without one was cut off when the process died
/// (by design: rows are flushed as they come). That line is left out and returned, whether
/// or not what remains of it happens to parse; everything else is read as
/// [`read_features`] reads it.
pub fn read_session_features(path: &Path) -> Result<(FeatureTable, Option<TornLine>)> {
    let mut data = std::fs::read(path).map_err(|e| Error::io(path, "read", e))?;
    let mut torn = None;
    if data.last().is_some_and(|&b| b != b'\n') {
        let keep = data.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        let line = 1 + data[..keep].iter().filter(|&&b| b == b'\n').count() as u64;
        // A header cut short is no session file at all: leave it to the parser to say so.
        if keep > 0 {
            torn = Some(TornLine {
                line,
                bytes: data.len() - keep,
            });
            data.truncate(keep);
        }
    }
    let table = parse_features(&data, path, false)?;
    Ok((table, torn))
}

fn parse_features(data: &[u8], path: &Path, require_labels: bool) -> Result<FeatureTable> {
    let lines = Lines::new(data);
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(false)
        .from_reader(data);
    let headers = rdr
        .headers()
        .map_err(|e| Error::bad_input(path, format!("header: {e}")))?
        .clone();
    let cols = Columns::of(&headers, path, require_labels)?;
    let mut rows = Vec::new();
    let mut record = csv::StringRecord::new();
    let mut line = 1u64;
    loop {
        match rdr.read_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                let at = e.position().map(|p| lines.of(p.byte())).unwrap_or(line + 1);
                return Err(Error::bad_input(path, format!("line {at}: {e}")));
            }
        }
        line = record
            .position()
            .map(|p| lines.of(p.byte()))
            .unwrap_or(line + 1);
        rows.push(cols.row(&record, path, line)?);
    }
    if rows.is_empty() {
        return Err(Error::bad_input(path, "no data rows"));
    }
    let has_bbox = rows.iter().all(|r| r.obs.w.is_some() && r.obs.h.is_some());
    Ok(FeatureTable {
        rows,
        has_bbox,
        labelled: cols.labelled(),
    })
}

/// Where each column of a features CSV is: the required ones, and those that may be absent.
struct Columns {
    /// [`REQUIRED`], in its order.
    required: Vec<usize>,
    /// n, e, d (all or none, see [`Columns::labelled`]).
    labels: [Option<usize>; 3],
    w: Option<usize>,
    h: Option<usize>,
    track: Option<usize>,
    /// roll, pitch, yaw (all or none).
    attitude: [Option<usize>; 3],
}

impl Columns {
    /// The columns of `headers`, checked: every required column, labels when
    /// `require_labels`, and the attitude columns together.
    fn of(headers: &csv::StringRecord, path: &Path, require_labels: bool) -> Result<Columns> {
        let col = |name: &str| headers.iter().position(|h| h == name);
        let mut required = Vec::new();
        for name in REQUIRED {
            match col(name) {
                Some(c) => required.push(c),
                None => {
                    return Err(Error::bad_input(
                        path,
                        format!("missing required column `{name}`"),
                    ))
                }
            }
        }
        let labels = [col("n"), col("e"), col("d")];
        if require_labels && !labels.iter().all(Option::is_some) {
            let missing: Vec<&str> = ["n", "e", "d"]
                .iter()
                .zip(&labels)
                .filter(|(_, c)| c.is_none())
                .map(|(n, _)| *n)
                .collect();
            return Err(Error::bad_input(
                path,
                format!(
                    "missing label column{} `{}` (train and eval need n, e, d in metres)",
                    if missing.len() > 1 { "s" } else { "" },
                    missing.join("`, `")
                ),
            ));
        }
        let attitude = [col("roll"), col("pitch"), col("yaw")];
        if attitude.iter().any(Option::is_some) && !attitude.iter().all(Option::is_some) {
            return Err(Error::bad_input(
                path,
                "attitude columns must come together: roll, pitch, yaw (radians)",
            ));
        }
        Ok(Columns {
            required,
            labels,
            w: col("w"),
            h: col("h"),
            track: col("track"),
            attitude,
        })
    }

    /// Whether the file has the label columns n, e, d.
    fn labelled(&self) -> bool {
        self.labels.iter().all(Option::is_some)
    }

    /// The row `record`, at `line` of `path`.
    fn row(&self, record: &csv::StringRecord, path: &Path, line: u64) -> Result<FeatureRow> {
        let idx = &self.required;
        let cell =
            |c: usize, name: &str| -> Result<f64> { parse_cell(path, line, name, record, c) };
        let opt = |c: Option<usize>, name: &str| -> Result<Option<f64>> {
            match c {
                Some(c) if !record.get(c).unwrap_or("").is_empty() => Ok(Some(cell(c, name)?)),
                _ => Ok(None),
            }
        };
        let t = cell(idx[0], "t")?;
        let frame = cell(idx[1], "frame")?;
        if frame < 0.0 || frame.fract() != 0.0 || frame > 9.0e15 {
            return Err(Error::bad_input(
                path,
                format!("line {line}, column `frame`: not a frame index: {frame}"),
            ));
        }
        let area = cell(idx[4], "area")?;
        if area <= 0.0 {
            return Err(Error::bad_input(
                path,
                format!("line {line}, column `area`: must be positive, found {area}"),
            ));
        }
        let ned = match self.labels {
            [Some(n), Some(e), Some(d)] => {
                Some(Vector3::new(cell(n, "n")?, cell(e, "e")?, cell(d, "d")?))
            }
            _ => None,
        };
        // Cells are read in the order the errors of a row with several bad cells name them.
        let (u, v) = (cell(idx[2], "u")?, cell(idx[3], "v")?);
        let (w, h) = (opt(self.w, "w")?, opt(self.h, "h")?);
        let att = match [
            opt(self.attitude[0], "roll")?,
            opt(self.attitude[1], "pitch")?,
            opt(self.attitude[2], "yaw")?,
        ] {
            [Some(roll), Some(pitch), Some(yaw)] => Some(Attitude { roll, pitch, yaw }),
            [None, None, None] => None,
            _ => {
                return Err(Error::bad_input(
                    path,
                    format!("line {line}: roll, pitch and yaw must be all set or all empty"),
                ))
            }
        };
        let track = match opt(self.track, "track")? {
            Some(x) if x < 0.0 || x.fract() != 0.0 || x > 9.0e15 => {
                return Err(Error::bad_input(
                    path,
                    format!("line {line}, column `track`: not a track id: {x}"),
                ))
            }
            x => x.map(|x| x as u64),
        };
        Ok(FeatureRow {
            t,
            frame: frame as u64,
            obs: Observation {
                u,
                v,
                area,
                w,
                h,
                att,
            },
            track,
            ned,
        })
    }
}

fn parse_cell(
    path: &Path,
    line: u64,
    name: &str,
    rec: &csv::StringRecord,
    c: usize,
) -> Result<f64> {
    let raw = rec.get(c).unwrap_or("");
    if raw.is_empty() {
        return Err(Error::bad_input(
            path,
            format!("line {line}, column `{name}`: empty cell"),
        ));
    }
    match raw.parse::<f64>() {
        Ok(x) if x.is_finite() => match limits(name) {
            Some((lo, hi)) if !(lo..=hi).contains(&x) => Err(Error::bad_input(
                path,
                format!("line {line}, column `{name}`: {raw} is outside [{lo:e}, {hi:e}]"),
            )),
            _ => Ok(x),
        },
        Ok(_) => Err(Error::bad_input(
            path,
            format!("line {line}, column `{name}`: not a finite number: {raw:?}"),
        )),
        Err(_) => Err(Error::bad_input(
            path,
            format!("line {line}, column `{name}`: not a number: {raw:?}"),
        )),
    }
}

/// Streaming features-CSV writer. Rows are flushed every `flush_every` rows and on drop, so a
/// killed process keeps what it wrote up to the last flush.
pub struct FeatureWriter {
    path: PathBuf,
    out: BufWriter<File>,
    with_bbox: bool,
    with_labels: bool,
    with_attitude: bool,
    pending: usize,
    flush_every: usize,
    rows: u64,
}

impl FeatureWriter {
    /// Create (truncate) `path` and write the header.
    pub fn create(path: &Path, with_bbox: bool, with_labels: bool) -> Result<FeatureWriter> {
        Self::create_with(path, with_bbox, with_labels, false)
    }

    /// As [`FeatureWriter::create`], with `roll,pitch,yaw` columns (radians; empty where a
    /// row has no attitude) when `with_attitude`.
    pub fn create_with(
        path: &Path,
        with_bbox: bool,
        with_labels: bool,
        with_attitude: bool,
    ) -> Result<FeatureWriter> {
        let file = File::create(path).map_err(|e| Error::io(path, "create", e))?;
        let mut w = FeatureWriter {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
            with_bbox,
            with_labels,
            with_attitude,
            pending: 0,
            flush_every: 256,
            rows: 0,
        };
        let mut header = String::from("t,frame,u,v,area");
        if with_bbox {
            header.push_str(",w,h");
        }
        header.push_str(",track");
        if with_labels {
            header.push_str(",n,e,d");
        }
        if with_attitude {
            header.push_str(",roll,pitch,yaw");
        }
        header.push('\n');
        w.out
            .write_all(header.as_bytes())
            .map_err(|e| Error::io(path, "write", e))?;
        Ok(w)
    }

    /// Append one row. Values are written with enough digits to round-trip.
    pub fn write(&mut self, row: &FeatureRow) -> Result<()> {
        let o = &row.obs;
        let mut s = format!("{},{},{},{},{}", row.t, row.frame, o.u, o.v, o.area);
        if self.with_bbox {
            s.push_str(&format!(
                ",{},{}",
                o.w.map(|x| x.to_string()).unwrap_or_default(),
                o.h.map(|x| x.to_string()).unwrap_or_default()
            ));
        }
        s.push_str(&format!(
            ",{}",
            row.track.map(|x| x.to_string()).unwrap_or_default()
        ));
        if self.with_labels {
            let p = row.ned.unwrap_or_else(|| Vector3::repeat(f64::NAN));
            s.push_str(&format!(",{},{},{}", p.x, p.y, p.z));
        }
        if self.with_attitude {
            match o.att {
                Some(a) => s.push_str(&format!(",{},{},{}", a.roll, a.pitch, a.yaw)),
                None => s.push_str(",,,"),
            }
        }
        s.push('\n');
        self.out
            .write_all(s.as_bytes())
            .map_err(|e| Error::io(&self.path, "write", e))?;
        self.pending += 1;
        self.rows += 1;
        if self.pending >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Flush after every `n` rows (≥ 1).
    pub fn set_flush_every(&mut self, n: usize) {
        self.flush_every = n.max(1);
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Push buffered rows to the operating system.
    pub fn flush(&mut self) -> Result<()> {
        self.pending = 0;
        self.out
            .flush()
            .map_err(|e| Error::io(&self.path, "write", e))
    }
}

impl Drop for FeatureWriter {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

/// Write a whole table.
pub fn write_features(path: &Path, table: &FeatureTable) -> Result<()> {
    let with_attitude = table.rows.iter().any(|r| r.obs.att.is_some());
    let mut w = FeatureWriter::create_with(path, table.has_bbox, table.labelled, with_attitude)?;
    for r in &table.rows {
        w.write(r)?;
    }
    w.flush()
}

#[cfg(test)]
#[path = "features_tests.rs"]
mod tests;
