//! Features CSV (DESIGN.md §4): one row per frame with a tracked blob, optionally labelled.
//!
//! Columns are matched by name; unknown columns are ignored; a missing required column, an
//! empty or non-finite cell is an error naming the file, the line and the column.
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

/// Read a features CSV. With `require_labels`, missing `n`/`e`/`d` columns are an error.
pub fn read_features(path: &Path, require_labels: bool) -> Result<FeatureTable> {
    let file = File::open(path).map_err(|e| Error::io(path, "open", e))?;
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(false)
        .from_reader(std::io::BufReader::new(file));
    let headers = rdr
        .headers()
        .map_err(|e| Error::bad_input(path, format!("header: {e}")))?
        .clone();
    let col = |name: &str| headers.iter().position(|h| h == name);
    for name in REQUIRED {
        if col(name).is_none() {
            return Err(Error::bad_input(
                path,
                format!("missing required column `{name}`"),
            ));
        }
    }
    let label_cols = [col("n"), col("e"), col("d")];
    let labelled = label_cols.iter().all(Option::is_some);
    if require_labels && !labelled {
        let missing: Vec<&str> = ["n", "e", "d"]
            .iter()
            .zip(&label_cols)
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
    let (cw, ch, ctrack) = (col("w"), col("h"), col("track"));
    let att_cols = [col("roll"), col("pitch"), col("yaw")];
    if att_cols.iter().any(Option::is_some) && !att_cols.iter().all(Option::is_some) {
        return Err(Error::bad_input(
            path,
            "attitude columns must come together: roll, pitch, yaw (radians)",
        ));
    }
    let idx: Vec<usize> = REQUIRED.iter().map(|n| col(n).unwrap()).collect();

    let mut rows = Vec::new();
    let mut record = csv::StringRecord::new();
    let mut line = 1u64;
    loop {
        match rdr.read_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                let at = e.position().map(|p| p.line()).unwrap_or(line + 1);
                return Err(Error::bad_input(path, format!("line {at}: {e}")));
            }
        }
        line = record.position().map(|p| p.line()).unwrap_or(line + 1);
        let cell =
            |c: usize, name: &str| -> Result<f64> { parse_cell(path, line, name, &record, c) };
        let opt = |c: Option<usize>, name: &str| -> Result<Option<f64>> {
            match c {
                Some(c) if !record.get(c).unwrap_or("").is_empty() => Ok(Some(cell(c, name)?)),
                _ => Ok(None),
            }
        };
        let t = cell(idx[0], "t")?;
        let frame = cell(idx[1], "frame")?;
        if frame < 0.0 || frame.fract() != 0.0 {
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
        let ned = if labelled {
            Some(Vector3::new(
                cell(label_cols[0].unwrap(), "n")?,
                cell(label_cols[1].unwrap(), "e")?,
                cell(label_cols[2].unwrap(), "d")?,
            ))
        } else {
            None
        };
        rows.push(FeatureRow {
            t,
            frame: frame as u64,
            obs: Observation {
                u: cell(idx[2], "u")?,
                v: cell(idx[3], "v")?,
                area,
                w: opt(cw, "w")?,
                h: opt(ch, "h")?,
                att: match [
                    opt(att_cols[0], "roll")?,
                    opt(att_cols[1], "pitch")?,
                    opt(att_cols[2], "yaw")?,
                ] {
                    [Some(roll), Some(pitch), Some(yaw)] => Some(Attitude { roll, pitch, yaw }),
                    [None, None, None] => None,
                    _ => {
                        return Err(Error::bad_input(
                            path,
                            format!(
                                "line {line}: roll, pitch and yaw must be all set or all empty"
                            ),
                        ))
                    }
                },
            },
            track: opt(ctrack, "track")?.map(|x| x as u64),
            ned,
        });
    }
    if rows.is_empty() {
        return Err(Error::bad_input(path, "no data rows"));
    }
    let has_bbox = rows.iter().all(|r| r.obs.w.is_some() && r.obs.h.is_some());
    Ok(FeatureTable {
        rows,
        has_bbox,
        labelled,
    })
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
        Ok(x) if x.is_finite() => Ok(x),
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
mod tests {
    use super::*;

    fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.csv");
        std::fs::write(&p, text).unwrap();
        (dir, p)
    }

    #[test]
    fn round_trip_keeps_every_value() {
        let table = FeatureTable {
            rows: vec![FeatureRow {
                t: 0.04,
                frame: 1,
                obs: Observation {
                    u: 100.125,
                    v: 200.0 / 3.0,
                    area: 51.7,
                    w: Some(8.0),
                    h: Some(7.0),
                    att: None,
                },
                track: Some(3),
                ned: Some(Vector3::new(1.0 / 3.0, -2.5, -12.0)),
            }],
            has_bbox: true,
            labelled: true,
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.csv");
        write_features(&p, &table).unwrap();
        let back = read_features(&p, true).unwrap();
        assert_eq!(back.rows, table.rows);
        assert!(back.has_bbox && back.labelled);
    }

    #[test]
    fn attitude_columns_round_trip_and_rows_without_one_stay_without() {
        let row = |t: f64, att: Option<Attitude>| FeatureRow {
            t,
            frame: (t * 25.0) as u64,
            obs: Observation {
                u: 10.0,
                v: 20.0,
                area: 30.0,
                w: Some(5.0),
                h: Some(4.0),
                att,
            },
            track: Some(1),
            ned: Some(Vector3::new(1.0, 2.0, -3.0)),
        };
        let att = Attitude {
            roll: 0.01,
            pitch: -0.2 / 3.0,
            yaw: -3.1,
        };
        let table = FeatureTable {
            rows: vec![row(0.0, Some(att)), row(0.04, None)],
            has_bbox: true,
            labelled: true,
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.csv");
        write_features(&p, &table).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with("t,frame,u,v,area,w,h,track,n,e,d,roll,pitch,yaw\n"));
        assert_eq!(read_features(&p, true).unwrap().rows, table.rows);

        let (_d, p) = write("t,frame,u,v,area,roll,yaw\n0,0,1,2,3,0,0\n");
        let e = read_features(&p, false).unwrap_err().to_string();
        assert!(e.contains("roll, pitch, yaw"), "{e}");

        let (_d, p) = write("t,frame,u,v,area,roll,pitch,yaw\n0,0,1,2,3,0,,0\n");
        let e = read_features(&p, false).unwrap_err().to_string();
        assert!(
            e.contains("f.csv") && e.contains("line 2: roll, pitch and yaw"),
            "{e}"
        );
    }

    #[test]
    fn columns_by_name_unknown_ignored() {
        let (_d, p) = write("area,extra,v,u,frame,t,d,e,n\n10,zz,2,3,4,0.5,-1,2,3\n");
        let t = read_features(&p, true).unwrap();
        let r = t.rows[0];
        assert_eq!((r.obs.u, r.obs.v, r.obs.area, r.frame), (3.0, 2.0, 10.0, 4));
        assert_eq!(r.ned.unwrap(), Vector3::new(3.0, 2.0, -1.0));
        assert!(!t.has_bbox);
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let (_d, p) = write("t,frame,u,v\n0,0,1,2\n");
        let e = read_features(&p, false).unwrap_err().to_string();
        assert!(
            e.contains("f.csv") && e.contains("missing required column `area`"),
            "{e}"
        );

        let (_d, p) = write("t,frame,u,v,area,n,e,d\n0,0,1,2,3,0,0,0\n0.04,1,1,x,3,0,0,0\n");
        let e = read_features(&p, true).unwrap_err().to_string();
        assert!(e.contains("line 3, column `v`: not a number"), "{e}");

        let (_d, p) = write("t,frame,u,v,area,n,e,d\n0,0,1,2,NaN,0,0,0\n");
        let e = read_features(&p, true).unwrap_err().to_string();
        assert!(
            e.contains("line 2, column `area`: not a finite number"),
            "{e}"
        );

        let (_d, p) = write("t,frame,u,v,area\n0,0,1,2,3\n");
        let e = read_features(&p, true).unwrap_err().to_string();
        assert!(e.contains("missing label columns `n`, `e`, `d`"), "{e}");

        let (_d, p) = write("t,frame,u,v,area,n,e,d\n");
        let e = read_features(&p, true).unwrap_err().to_string();
        assert!(e.ends_with("no data rows"), "{e}");

        let (_d, p) = write("t,frame,u,v,area\n0,0,1,2\n");
        let e = read_features(&p, false).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(!e.to_string().contains('\n'));
    }
}
