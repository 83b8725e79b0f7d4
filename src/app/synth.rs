//! `groundcam synth`: the paper's synthetic dataset.

use nalgebra::Vector3;

use crate::cli::SynthArgs;
use crate::features::write_features;
use crate::synth::{paper_camera_position, synthesise, SynthSpec};

/// Run `synth`.
pub fn run(args: &SynthArgs) -> anyhow::Result<()> {
    // The command line bounds --n (cli::parse_sample_count); a caller building the
    // arguments itself gets the same check.
    crate::cli::parse_sample_count(&args.n.to_string())
        .map_err(|e| crate::Error::Usage(format!("--n {e}")))?;
    let spec = SynthSpec {
        shape: args.shape,
        camera_at: args
            .camera_at
            .map(Vector3::from)
            .unwrap_or_else(paper_camera_position),
        bbox: args.bbox,
        ..SynthSpec::paper(args.n, args.seed, args.noise)
    };
    let (table, cam) = synthesise(&spec);
    write_features(&args.out, &table)?;
    let min_dist = table
        .rows
        .iter()
        .filter_map(|r| r.ned)
        .map(|p| (p - cam.centre).norm())
        .fold(f64::INFINITY, f64::min);
    println!(
        "wrote {} rows to {} (noise {:?}, shape {:?}; camera at n {:.1} e {:.1} d {:.1} m, f {:.1} px, {}x{}; closest drone {:.1} m)",
        table.rows.len(),
        args.out.display(),
        args.noise,
        args.shape,
        cam.centre.x,
        cam.centre.y,
        cam.centre.z,
        cam.fx(),
        cam.width,
        cam.height,
        min_dist
    );
    Ok(())
}
