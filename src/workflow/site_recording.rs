//! Recording the site background during a collection flight (`collect`, `fly-sitl`): a tap
//! on the camera thread samples one frame per
//! [`crate::vision::site_background::SAMPLE_INTERVAL_US`], and a writer thread keeps their
//! median in the session's `background.png` ([`crate::vision::site_background`]).

use std::path::PathBuf;
use std::sync::mpsc::Sender;
use std::thread::JoinHandle;

use crate::bridge::vision_thread::FrameTapFactory;
use crate::error::Result;
use crate::vision::site_background::{BackgroundRecorder, Sampler};

/// A sampled frame for the site background: (width, height, grey pixels).
pub type BackgroundSample = (usize, usize, Vec<u8>);

/// The tap of a session's camera thread: the video (when recorded) and one frame per
/// [`crate::vision::site_background::SAMPLE_INTERVAL_US`] to the site background's writer.
pub fn session_tap(
    video: Option<FrameTapFactory>,
    background: Sender<BackgroundSample>,
) -> FrameTapFactory {
    Box::new(move |info| {
        let mut video = video.map(|v| v(info)).transpose()?;
        let mut sampler = Sampler::default();
        Ok(Box::new(move |frame: &crate::vision::Frame| {
            if let Some(v) = video.as_mut() {
                v(frame)?;
            }
            if sampler.take(frame.t_us) {
                // The writer outlives the camera thread; a send fails only if it stopped on
                // a write error, which it reports itself.
                let _ = background.send((
                    frame.width() as usize,
                    frame.height() as usize,
                    frame.pixels().to_vec(),
                ));
            }
            Ok(())
        }))
    })
}

/// Samples between rewrites of `background.png` (a killed session keeps the last one).
pub const BACKGROUND_REWRITE_EVERY: usize = 8;

/// The site background's writer, off the camera thread (a median of 32 full frames takes
/// longer than a frame period): it takes the median of the samples and rewrites `path`
/// every [`BACKGROUND_REWRITE_EVERY`] samples and when the samples stop. Returns how many
/// samples the last file holds (0: the flight was too short for one).
pub fn background_writer(path: PathBuf) -> (Sender<BackgroundSample>, JoinHandle<Result<usize>>) {
    let (tx, rx) = std::sync::mpsc::channel::<BackgroundSample>();
    let handle = std::thread::spawn(move || {
        let mut rec = BackgroundRecorder::new();
        let (mut written, mut fresh) = (0, 0);
        let write = |rec: &BackgroundRecorder| -> Result<usize> {
            match rec.median() {
                Some(bg) => bg.save(&path).map(|()| rec.samples()),
                None => Ok(0),
            }
        };
        for (w, h, px) in rx {
            rec.push(w, h, &px);
            fresh += 1;
            if fresh >= BACKGROUND_REWRITE_EVERY {
                written = write(&rec)?.max(written);
                fresh = 0;
            }
        }
        if fresh > 0 {
            written = write(&rec)?.max(written);
        }
        Ok(written)
    });
    (tx, handle)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::site_background::{SiteBackground, MIN_SAMPLES};

    #[test]
    fn the_background_is_on_disk_while_the_flight_goes_on_and_final_at_its_end() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("background.png");
        let (tx, handle) = background_writer(path.clone());
        let frame = |k: usize| -> BackgroundSample {
            let mut px = vec![100u8; 8 * 6];
            let n = px.len();
            px[k % n] = 0; // the drone, elsewhere each time
            (8, 6, px)
        };
        // A rewrite is due at the 8th sample (too few for a median) and at the 16th.
        for k in 0..2 * BACKGROUND_REWRITE_EVERY.max(MIN_SAMPLES) {
            tx.send(frame(k)).unwrap();
        }
        // A killed session keeps what the last rewrite wrote: the file appears while the
        // flight goes on (the sender is still open). Polled, with a generous bound, because
        // the writer runs on its own thread.
        let t0 = std::time::Instant::now();
        while !path.exists() {
            assert!(t0.elapsed().as_secs() < 60, "never written");
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        drop(tx);
        let n = handle.join().unwrap().unwrap();
        assert!(n >= MIN_SAMPLES);
        assert_eq!(
            SiteBackground::load(&path).unwrap(),
            SiteBackground::new(8, 6, vec![100; 48]).unwrap()
        );
    }

    #[test]
    fn a_short_flight_writes_no_background() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("background.png");
        let (tx, handle) = background_writer(path.clone());
        for _ in 0..MIN_SAMPLES - 1 {
            tx.send((4, 4, vec![7; 16])).unwrap();
        }
        drop(tx);
        assert_eq!(handle.join().unwrap().unwrap(), 0);
        assert!(!path.exists());
    }
}
