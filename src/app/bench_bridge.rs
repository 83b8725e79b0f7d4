//! `groundcam bench bridge`: the bridge's frame capture → VISION_POSITION_ESTIMATE written
//! latency at 1440×1080, 25 fps, on one core (the whole process pinned to CPU 0: camera,
//! vision, estimator, MAVLink and the simulated vehicle share it), measured on a simulated
//! landing (`groundcam sim`'s workflow; the collection and training run first, unmeasured).
//! This is the figure VISO_DELAY_MS / EKF2_EV_DELAY are set from, plus the camera's own
//! exposure-to-delivery delay.

use crate::app::sim::{load_scenario, simulate, LandingClock};
use crate::cli::BenchBridgeArgs;
use crate::config::Settings;
use crate::error::Error;

/// Run the benchmark.
pub fn run(args: &BenchBridgeArgs, settings: &Settings) -> anyhow::Result<()> {
    crate::vision::capture::quiet_opencv_logging();
    opencv::core::set_num_threads(1).map_err(|e| Error::Runtime(e.to_string()))?;
    let pinned = if args.all_cores {
        false
    } else {
        let cores = core_affinity::get_core_ids().unwrap_or_default();
        match cores.first() {
            // Threads spawned from now on inherit the mask.
            Some(c) => core_affinity::set_for_current(*c),
            None => false,
        }
    };
    let scenario = load_scenario(Some(&args.scenario))?;
    let out = std::env::temp_dir().join(format!("groundcam-bench-bridge-{}", std::process::id()));
    let report = simulate(
        &scenario,
        settings,
        &out,
        LandingClock::RealTime,
        &mut std::io::sink(),
    );
    let _ = std::fs::remove_dir_all(&out);
    let report = report?;
    let b = &report.bridge_latency_ms;
    let s = &report.score;
    println!(
        "bridge on {} ({}x{} at {} fps, scenario {}): {} estimates",
        if pinned {
            "one core (CPU 0)"
        } else {
            "all cores"
        },
        scenario.camera.width,
        scenario.camera.height,
        scenario.camera.fps,
        scenario.name,
        s.received
    );
    println!(
        "  capture → written     p50 {:.2} ms, p99 {:.2} ms (targets ≤ 5 ms, ≤ 20 ms)",
        b.p50, b.p99
    );
    println!(
        "  capture → on the vehicle's socket p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        s.latency_ms.p50, s.latency_ms.p99, s.latency_ms.max
    );
    println!(
        "  detection + tracking per frame p50 {:.2} ms (the floor of the latency)",
        report.processing_p50_ms
    );
    Ok(())
}
