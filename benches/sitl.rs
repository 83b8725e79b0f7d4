//! Cost of the simulated world's pure parts, against the budgets they live in (release build).
//!
//! `cargo bench --bench sitl [-- ROUNDS]` prints, median and best of ROUNDS (default 7):
//! - planning the default scenario's trajectory (done once per `sim` run);
//! - sampling it (the renderer samples once per frame, the autopilot once per message), as a
//!   share of one 25 fps frame period (40 ms);
//! - generating the default flight's whole telemetry with the simulated autopilot offline
//!   (what `sim` writes as the collection tlog), as a multiple of real time.

use std::hint::black_box;
use std::time::Instant;

use groundcam::sitl::autopilot::SimAutopilot;
use groundcam::sitl::scenario::Scenario;
use groundcam::sitl::vehicle::run_offline;

fn rounds<T>(n: usize, mut f: impl FnMut() -> T) -> (f64, f64) {
    let mut secs: Vec<f64> = (0..n)
        .map(|_| {
            let t0 = Instant::now();
            black_box(f());
            t0.elapsed().as_secs_f64()
        })
        .collect();
    secs.sort_by(f64::total_cmp);
    (secs[n / 2], secs[0])
}

fn main() {
    let n: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(7);
    let s = Scenario::embedded("default").expect("embedded");
    let traj = s.trajectory();
    let flight_s = traj.duration_s();

    let (med, best) = rounds(n, || s.trajectory());
    println!(
        "plan default trajectory ({flight_s:.1} s of flight): median {:.2} ms, best {:.2} ms",
        med * 1e3,
        best * 1e3
    );

    let frames = (flight_s * 25.0) as usize;
    let (med, best) = rounds(n, || {
        let mut acc = 0.0;
        for i in 0..frames {
            acc += traj.sample(i as f64 / 25.0).position_ned_m.x;
        }
        acc
    });
    let per = med / frames as f64;
    println!(
        "sample trajectory: median {:.2} µs per sample (best {:.2}), {:.4} % of a 40 ms frame",
        per * 1e6,
        best / frames as f64 * 1e6,
        per / 0.040 * 100.0
    );

    let mut count = 0;
    let (med, best) = rounds(n, || {
        let mut ap = SimAutopilot::from_scenario(&s).expect("valid");
        count = run_offline(&mut ap, u64::MAX).len();
    });
    println!(
        "autopilot offline, whole default flight: {count} messages, median {:.1} ms (best {:.1}), {:.0}x real time",
        med * 1e3,
        best * 1e3,
        (flight_s + s.autopilot.linger_s) / med
    );
}
