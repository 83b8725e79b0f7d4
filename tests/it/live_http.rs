//! A live network source against a real peer on loopback: an MJPEG-over-HTTP camera
//! (multipart/x-mixed-replace, what IP cameras serve) that drops the connection twice.
//! OpenCV/FFmpeg read the stream; the reconnect logic runs on a virtual clock, so the test
//! waits for nothing.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::sync::Arc;

use groundcam::clock::{Clock, ManualClock};
use groundcam::sim::{TestFlight, TestFlightSpec};
use groundcam::vision::live::{LiveOptions, LiveSource, OpenCvDevice};
use groundcam::vision::{FrameSource, SourceError, SourceSpec};
use opencv::core::{Mat, Vector};
use opencv::imgcodecs;

fn jpeg_frames(n: u64) -> Vec<Vec<u8>> {
    let fl = TestFlight::generate(&TestFlightSpec {
        width: 320,
        height: 240,
        focal_px: 700.0,
        duration_s: 2.0,
        bird: false,
        ..Default::default()
    });
    let mut r = fl.renderer();
    let mut buf = vec![0u8; 320 * 240];
    (0..n)
        .map(|k| {
            fl.render_frame(&mut r, k, &mut buf);
            let m = Mat::new_rows_cols_with_data(240, 320, &buf).unwrap();
            let mut out = Vector::<u8>::new();
            imgcodecs::imencode(".jpg", &m, &mut out, &Vector::new()).unwrap();
            out.as_slice().to_vec()
        })
        .collect()
}

/// Serve `connections` clients, `per_connection` frames each, then close; then stop.
fn serve(listener: TcpListener, frames: Vec<Vec<u8>>, connections: usize, per_connection: usize) {
    for (c, stream) in listener.incoming().take(connections).enumerate() {
        let mut stream = stream.unwrap();
        let mut reader = BufReader::new(stream.try_clone().unwrap());
        let mut line = String::new();
        while reader.read_line(&mut line).unwrap() > 0 && line != "\r\n" {
            line.clear();
        }
        let _ = stream.write_all(
            b"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace;boundary=frame\r\n\r\n",
        );
        for f in frames.iter().skip(c * per_connection).take(per_connection) {
            let head = format!(
                "--frame\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
                f.len()
            );
            if stream
                .write_all(head.as_bytes())
                .and_then(|_| stream.write_all(f))
                .and_then(|_| stream.write_all(b"\r\n"))
                .is_err()
            {
                break;
            }
        }
        // Dropping the stream is the camera going away.
    }
}

#[test]
fn http_camera_that_drops_is_reconnected_then_given_up() {
    groundcam::vision::capture::quiet_opencv_logging();
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let frames = jpeg_frames(40);
    let server = std::thread::spawn(move || serve(listener, frames, 2, 20));

    let clock = ManualClock::starting_at(1_000_000);
    let opts = LiveOptions {
        stall_us: 500_000,
        give_up_us: Some(5_000_000),
        ..Default::default()
    };
    let spec = SourceSpec::Url(format!("http://127.0.0.1:{port}/stream.mjpg"));
    let dev = OpenCvDevice::new(spec, 3000);
    let mut src = LiveSource::open(dev, Arc::new(clock.clone()), opts).unwrap();
    assert_eq!((src.info().width, src.info().height), (320, 240));
    assert!(src.info().live);
    let mut got = Vec::new();
    let err = loop {
        match src.next_frame() {
            Ok(Some(f)) => got.push(f),
            Ok(None) => panic!("a live source does not end"),
            Err(e) => break e,
        }
    };
    server.join().unwrap();
    // Both connections delivered (FFmpeg may keep a frame or two of each for probing).
    assert!(got.len() >= 30, "{} frames", got.len());
    assert_eq!(src.stats().reconnects, 1);
    // Stamped on the capture clock: monotonic, and the outage shows as a gap of at least
    // the stall time.
    assert!(got
        .windows(2)
        .all(|w| w[1].t_us >= w[0].t_us && w[1].index == w[0].index + 1));
    let gap = got.windows(2).map(|w| w[1].t_us - w[0].t_us).max().unwrap();
    assert!(gap >= opts.stall_us, "{gap}");
    assert!(matches!(err, SourceError::Stalled { .. }), "{err}");
    assert!(
        err.to_string().starts_with(&format!(
            "http://127.0.0.1:{port}/stream.mjpg: no frame for "
        )),
        "{err}"
    );
    assert!(clock.now_us() >= 1_000_000 + opts.give_up_us.unwrap());
}
