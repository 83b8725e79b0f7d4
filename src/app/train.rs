//! `groundcam train --features F.csv`: fit a model, report held-out validation on both the
//! random and the time-blocked split, save the model fitted on every row.

use crate::cli::TrainArgs;
use crate::config::Settings;
use crate::features::read_features;
use crate::geo::GeoOrigin;
use crate::workflow::training::{
    check_writable, image_size, session_input, train_and_save, TrainInput,
};
use crate::workflow::video_training::{video_input, VideoArgs};

fn load_input(args: &TrainArgs, settings: &Settings) -> crate::Result<TrainInput> {
    if let Some(dir) = &args.session {
        return session_input(dir, args.system, args.image, settings);
    }
    if let Some(video) = &args.video {
        let tlog = args.tlog.as_ref().expect("clap: --tlog requires --video");
        let video = VideoArgs {
            video,
            tlog,
            system: args.system,
            video_start: args.video_start,
            time_offset: args.time_offset,
            align: args.align.is_some(),
            align_window: args.align_window,
        };
        return video_input(&video, settings);
    }
    let path = args.features.as_ref().expect("clap requires one input");
    let table = read_features(path, true)?;
    Ok(TrainInput {
        describe: format!(
            "{} ({} labelled rows{})",
            path.display(),
            table.rows.len(),
            if table.has_bbox {
                ", with bounding boxes"
            } else {
                ""
            }
        ),
        table,
        origin: args
            .origin
            .map(|[lat, lon, alt]| GeoOrigin::new(lat, lon, alt)),
        image: image_size(args.image, settings),
        labelled_here: false,
        background: None,
    })
}

/// Run `train`.
pub fn run(args: &TrainArgs, settings: &Settings) -> anyhow::Result<()> {
    // Fail on an unwritable output before spending minutes labelling and fitting.
    check_writable(&args.out)?;
    let input = load_input(args, settings)?;
    let primary = args.split.unwrap_or(settings.training.split);
    train_and_save(
        &input,
        args.regressor,
        primary,
        settings,
        &args.out,
        &mut std::io::stdout(),
    )?;
    Ok(())
}
