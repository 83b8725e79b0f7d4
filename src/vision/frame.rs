//! A captured video frame.

use opencv::core::{Mat, CV_8UC1};
use opencv::prelude::*;

/// One grey-scale frame with its capture time.
///
/// `image` is an 8-bit single-channel, continuous `Mat` (row-major, one byte per pixel).
/// Image coordinates used everywhere in groundcam: origin at the top-left corner, u to the
/// right, v down, pixel column `i` covering `[i, i+1)` so its centre is at `i + 0.5`.
#[derive(Debug)]
pub struct Frame {
    /// Capture time, microseconds: the file position for files, the capture clock
    /// ([`crate::clock::Clock`]) for live sources.
    pub t_us: i64,
    /// Frame number from the start of the source (0-based, counts skipped corrupt frames).
    pub index: u64,
    /// Grey image, CV_8UC1.
    pub image: Mat,
}

impl Frame {
    /// Wrap a grey image. Fails with a message when `image` is not a non-empty CV_8UC1 Mat.
    pub fn new(t_us: i64, index: u64, image: Mat) -> Result<Frame, String> {
        if image.empty() || image.typ() != CV_8UC1 {
            return Err(format!(
                "frame {index}: expected a non-empty 8-bit grey image, got type {} size {}x{}",
                image.typ(),
                image.cols(),
                image.rows()
            ));
        }
        let image = if image.is_continuous() {
            image
        } else {
            image.try_clone().map_err(|e| e.to_string())?
        };
        Ok(Frame { t_us, index, image })
    }

    /// Image width, pixels.
    pub fn width(&self) -> u32 {
        self.image.cols() as u32
    }

    /// Image height, pixels.
    pub fn height(&self) -> u32 {
        self.image.rows() as u32
    }

    /// The pixels, row-major.
    pub fn pixels(&self) -> &[u8] {
        self.image.data_bytes().unwrap_or(&[])
    }
}
