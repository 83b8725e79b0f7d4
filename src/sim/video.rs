//! Writing rendered flights to disk: MJPG .avi through OpenCV's VideoWriter (FFmpeg) and the
//! per-frame truth as CSV.

use std::io::Write;
use std::path::Path;

use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::videoio::{VideoWriter, CAP_FFMPEG};

use super::render::RenderTruth;
use super::scene::TestFlight;
use crate::error::{Error, Result};

/// Render every frame of `flight` into an MJPG .avi at `path`; returns the truth per frame.
/// `frames` limits the number of frames (default: the whole flight).
pub fn write_mjpg(
    flight: &TestFlight,
    path: &Path,
    frames: Option<u64>,
) -> Result<Vec<RenderTruth>> {
    let (w, h) = (flight.spec.width, flight.spec.height);
    let mut writer = mjpg_writer(path, flight.plan.fps, w, h)?;
    let mut renderer = flight.renderer();
    let mut buf = vec![0u8; w as usize * h as usize];
    let n = frames
        .unwrap_or(flight.plan.frames())
        .min(flight.plan.frames());
    let mut truths = Vec::with_capacity(n as usize);
    for k in 0..n {
        truths.push(flight.render_frame(&mut renderer, k, &mut buf));
        let m = Mat::new_rows_cols_with_data(h as i32, w as i32, &buf)
            .map_err(|e| Error::Runtime(e.to_string()))?;
        writer
            .write(&m)
            .map_err(|e| Error::bad_input(path, format!("writing frame {k}: {e}")))?;
    }
    writer
        .release()
        .map_err(|e| Error::bad_input(path, format!("closing: {e}")))?;
    Ok(truths)
}

/// Header of the truth CSV.
pub const TRUTH_HEADER: &str =
    "frame,t,visible,u,v,area,full_area,x,y,w,h,n,e,d,yaw,distance,bird_u,bird_v,bird_area,gain";

/// Write per-frame truth as CSV (`TRUTH_HEADER`; t in seconds, pixels, metres site NED).
pub fn write_truth_csv(path: &Path, fps: f64, truths: &[RenderTruth]) -> Result<()> {
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, "create", e))?;
    let mut out = std::io::BufWriter::new(file);
    let io = |e| Error::io(path, "write", e);
    writeln!(out, "{TRUTH_HEADER}").map_err(io)?;
    for (k, t) in truths.iter().enumerate() {
        let mut row = format!("{k},{:.6}", k as f64 / fps);
        match &t.drone {
            Some(d) => {
                let p = d.pose.position;
                row += &format!(
                    ",{},{:.4},{:.4},{:.3},{:.3},{},{},{},{},{:.4},{:.4},{:.4},{:.5},{:.3}",
                    d.visible() as u8,
                    d.u,
                    d.v,
                    d.area,
                    d.full_area,
                    d.bbox.0,
                    d.bbox.1,
                    d.bbox.2,
                    d.bbox.3,
                    p.x,
                    p.y,
                    p.z,
                    d.pose.yaw,
                    d.distance_m
                );
            }
            None => row += ",0,,,,,,,,,,,,,",
        }
        match t.birds.first() {
            Some(b) => row += &format!(",{:.3},{:.3},{:.2}", b.u, b.v, b.area),
            None => row += ",,,",
        }
        row += &format!(",{:.5}", t.gain);
        writeln!(out, "{row}").map_err(io)?;
    }
    out.flush().map_err(io)
}

/// A grey MJPG writer at `path` (`w`×`h` px, `fps`) through OpenCV's FFmpeg backend.
pub fn mjpg_writer(path: &Path, fps: f64, w: u32, h: u32) -> Result<VideoWriter> {
    let fourcc =
        VideoWriter::fourcc('M', 'J', 'P', 'G').map_err(|e| Error::Runtime(e.to_string()))?;
    let writer = VideoWriter::new_with_backend(
        path.to_string_lossy().as_ref(),
        CAP_FFMPEG,
        fourcc,
        fps,
        Size::new(w as i32, h as i32),
        false,
    )
    .map_err(|e| Error::bad_input(path, format!("cannot create MJPG video: {e}")))?;
    if !writer.is_opened().unwrap_or(false) {
        return Err(Error::bad_input(
            path,
            "cannot create MJPG video (OpenCV/FFmpeg refused)",
        ));
    }
    Ok(writer)
}

/// Write every frame of `source` into an MJPG .avi at `path` at `fps`; returns the number of
/// frames written. Grey frames of the source's size.
pub fn write_source_mjpg(
    source: &mut dyn crate::vision::FrameSource,
    path: &Path,
    fps: f64,
) -> Result<u64> {
    let (w, h) = (source.info().width, source.info().height);
    let mut writer = mjpg_writer(path, fps, w, h)?;
    let mut n = 0u64;
    while let Some(frame) = source.next_frame().map_err(Error::from)? {
        writer
            .write(&frame.image)
            .map_err(|e| Error::bad_input(path, format!("writing frame {n}: {e}")))?;
        n += 1;
    }
    writer
        .release()
        .map_err(|e| Error::bad_input(path, format!("closing: {e}")))?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::TestFlightSpec;

    #[test]
    fn mjpg_and_truth_csv_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let fl = TestFlight::generate(&TestFlightSpec {
            width: 320,
            height: 240,
            focal_px: 700.0,
            duration_s: 0.4,
            ..Default::default()
        });
        let avi = dir.path().join("f.avi");
        let truths = write_mjpg(&fl, &avi, None).unwrap();
        assert_eq!(truths.len(), 10);
        let csv_path = dir.path().join("truth.csv");
        write_truth_csv(&csv_path, 25.0, &truths).unwrap();
        let mut rdr = csv::Reader::from_path(&csv_path).unwrap();
        assert_eq!(
            rdr.headers().unwrap().iter().collect::<Vec<_>>().join(","),
            TRUTH_HEADER
        );
        let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
        assert_eq!(rows.len(), 10);
        let d = truths[3].drone.as_ref().unwrap();
        assert_eq!(&rows[3][0], "3");
        assert!((rows[3][3].parse::<f64>().unwrap() - d.u).abs() < 1e-3);
        assert!((rows[3][5].parse::<f64>().unwrap() - d.area).abs() < 1e-2);
        let mut cap = opencv::videoio::VideoCapture::from_file(
            avi.to_str().unwrap(),
            opencv::videoio::CAP_FFMPEG,
        )
        .unwrap();
        assert_eq!(
            cap.get(opencv::videoio::CAP_PROP_FRAME_COUNT).unwrap() as u64,
            10
        );
        let mut m = Mat::default();
        assert!(cap.read(&mut m).unwrap());
        assert_eq!((m.cols(), m.rows()), (320, 240));
    }
}
