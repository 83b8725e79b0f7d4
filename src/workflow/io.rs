//! The bridge's I/O edges as the commands open them: the frame source (a camera, or a video
//! paced at its frame rate and restamped on the capture clock, µs) and the MAVLink link with
//! its vehicle session.

use std::path::{Path, PathBuf};

use crate::bridge::SourceFactory;
use crate::clock::SharedClock;
use crate::config::Settings;
use crate::error::Error;
use crate::link::{GeoPoint, LinkOptions, LinkUrl, MavLink, Session, SessionConfig};
use crate::vision::capture::{open_source, FileOptions, FileSource};
use crate::vision::live::LiveOptions;
use crate::vision::{FrameSource, Paced, SourceSpec};

/// The source factory for `--video` (paced at its frame rate × `speed`, restamped with the
/// capture clock as a live camera would be) or a camera.
pub fn source_factory(
    video: Option<PathBuf>,
    camera: Option<String>,
    speed: f64,
    clock: SharedClock,
) -> crate::Result<SourceFactory> {
    Ok(match (video, camera) {
        (Some(v), _) => Box::new(move || {
            let file = FileSource::open(&v, FileOptions::default()).map_err(Error::from)?;
            Ok(Box::new(Paced::new(file, clock, speed, true)) as Box<dyn FrameSource>)
        }),
        (None, Some(c)) => {
            let spec = SourceSpec::parse_camera(&c).map_err(Error::Usage)?;
            Box::new(move || open_source(&spec, clock, LiveOptions::default()).map_err(Error::from))
        }
        (None, None) => {
            return Err(Error::Usage(
                "no camera: give --camera SRC or --video FILE (or set bridge.camera in the config)"
                    .into(),
            ))
        }
    })
}

/// Open the MAVLink link at `url` and start the vehicle session on it (inside a runtime).
pub fn connect(
    url: LinkUrl,
    settings: &Settings,
    clock: SharedClock,
    site: Option<GeoPoint>,
) -> crate::Result<(MavLink, Session)> {
    let link = MavLink::open(
        LinkOptions::from_settings(url, &settings.link)?,
        clock.clone(),
    );
    let session = Session::spawn(
        link.clone(),
        clock,
        SessionConfig::from_settings(settings, site),
    );
    Ok((link, session))
}

/// Open and close a video file once: an unreadable one is bad input (exit 2), said before
/// anything else starts.
pub fn check_video(path: &Path) -> crate::Result<()> {
    drop(FileSource::open(path, FileOptions::default()).map_err(Error::from)?);
    Ok(())
}
