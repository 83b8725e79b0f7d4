use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::camera::PinholeCamera;

type Path = dyn Fn(f64) -> Vector3<f64>;

fn paper_camera() -> PinholeCamera {
    crate::synth::framing_camera(
        crate::synth::paper_camera_position(),
        crate::synth::paper_bounds(),
    )
}

/// A smooth, non-repeating flight with climbs.
fn wander(t: f64) -> Vector3<f64> {
    Vector3::new(
        50.0 + 40.0 * (0.05 * t).sin(),
        50.0 + 40.0 * (0.031 * t).cos(),
        -20.0 - 8.0 * (0.07 * t).sin(),
    )
}

/// The collection pattern the README gives crews: a lawnmower survey over the same box at
/// three heights, legs 40 m long at 8 m/s — the trajectory repeats itself every leg pair.
fn survey(t: f64) -> Vector3<f64> {
    let leg_s = 5.0;
    let legs_per_height = 8;
    let k = (t / leg_s).floor().max(0.0) as usize;
    let f = (t / leg_s - k as f64).clamp(0.0, 1.0);
    let height = [5.0, 12.0, 19.0][(k / legs_per_height) % 3];
    let leg = k % legs_per_height;
    let along = if leg % 2 == 0 { f } else { 1.0 - f };
    Vector3::new(
        30.0 + 5.0 * leg as f64 + 5.0 * f * (leg % 2) as f64,
        30.0 + 40.0 * along,
        -height,
    )
}

/// Track (video clock, 12.5 fps — half a 25 fps camera's frames, which keeps the debug-build
/// tests quick —, `secs` long) and 10 Hz labels (log clock, `true_offset`
/// ahead) of `path` seen by `cam`, with tracker noise and a slowly wandering label bias of
/// `bias_m` (GNSS errors are correlated over seconds).
fn record(
    cam: &PinholeCamera,
    path: &Path,
    true_offset: f64,
    secs: f64,
    bias_m: f64,
    seed: u64,
) -> (Vec<TrackPoint>, Vec<(f64, Vector3<f64>)>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 0.5).unwrap();
    let track = (0..(12.5 * secs) as usize)
        .filter_map(|i| {
            let t = i as f64 / 12.5;
            let p = cam.project(&path(t + true_offset))?;
            Some(TrackPoint {
                t_s: t,
                uv: Vector2::new(p.u + noise.sample(&mut rng), p.v + noise.sample(&mut rng)),
            })
        })
        .collect();
    // Bias: a first-order Gauss–Markov process, time constant 2 s (an RTK-fixed receiver's
    // centimetres wander over seconds).
    let mut b = Vector3::zeros();
    let a = (-0.1f64 / 2.0).exp();
    let drive = Normal::new(0.0, bias_m * (1.0 - a * a).sqrt()).unwrap();
    let end = true_offset + secs + 60.0;
    let labels = (0..(10.0 * (end + 60.0)) as usize)
        .map(|i| {
            let t = i as f64 / 10.0 - 60.0;
            b = b * a
                + Vector3::new(
                    drive.sample(&mut rng),
                    drive.sample(&mut rng),
                    drive.sample(&mut rng),
                );
            (t, path(t) + b)
        })
        .collect();
    (track, labels)
}

fn lookup(labels: &[(f64, Vector3<f64>)]) -> impl Fn(f64) -> Option<Vector3<f64>> + '_ {
    move |t| {
        let i = labels.partition_point(|(lt, _)| *lt <= t);
        if i == 0 || i >= labels.len() {
            return None;
        }
        let (t0, p0) = labels[i - 1];
        let (t1, p1) = labels[i];
        Some(p0 + (p1 - p0) * ((t - t0) / (t1 - t0)))
    }
}

fn params(search: (f64, f64)) -> AlignParams {
    AlignParams {
        search,
        coarse_step_s: 0.25,
        image: Some((1440, 1080)),
        label_sigma_m: 0.3,
    }
}

/// A camera 1.5 m up, 60 m from the survey box, 1400 px focal length.
fn field_camera() -> PinholeCamera {
    PinholeCamera::look_at(
        Vector3::new(-10.0, 50.0, -1.5),
        Vector3::new(50.0, 50.0, -12.0),
        1400.0,
        1440,
        1080,
    )
}

#[test]
fn recovers_a_known_offset_within_a_frame_with_an_honest_sigma() {
    let (track, labels) = record(&field_camera(), &survey, 23.456, 100.0, 0.1, 4);
    let f = lookup(&labels);
    let a = estimate_offset(&track, &f, params((0.0, 50.0))).unwrap();
    let err = a.offset_s - 23.456;
    assert!(err.abs() < 0.01, "{a:?}");
    assert!(a.sigma_s > 0.0 && a.sigma_s < 0.02, "{a:?}");
    assert!(err.abs() < 3.0 * a.sigma_s, "error {err} vs {a:?}");
    assert!(a.inlier_share > 0.9, "{a:?}");
    assert!((a.track_noise_px - 0.5).abs() < 0.15, "{a:?}");
}

/// A slow, smooth flight far from the camera: a time shift of a second looks like a small
/// move of the camera. The offset is loose (the paper's camera, 0.1 m of wandering label
/// error: the minimum sits 0.25 s off the truth), and the aligner must say so rather than
/// report it.
#[test]
fn a_slow_far_flight_is_refused_rather_than_placed_loosely() {
    let (track, labels) = record(&paper_camera(), &wander, 123.456, 100.0, 0.1, 4);
    let f = lookup(&labels);
    match estimate_offset(&track, &f, params((100.0, 150.0))) {
        Err(AlignError::Unobservable(sd)) => assert!(sd > 0.05, "{sd}"),
        other => panic!("{other:?}"),
    }
}

/// Guesses up to 30 s off on a survey that repeats itself every leg pair: the true offset
/// or a refusal, never a wrong offset.
#[test]
fn a_self_similar_survey_aligns_from_guesses_up_to_30_s_off_or_refuses() {
    let cam = field_camera();
    let truth = 40.0;
    let (track, labels) = record(&cam, &survey, truth, 110.0, 0.15, 9);
    let f = lookup(&labels);
    let mut found = 0;
    for guess_off in [0.0, 2.3, -7.5, 15.0, -22.0, 29.0] {
        let guess = truth + guess_off;
        match estimate_offset(&track, &f, params((guess - 30.0, guess + 30.0))) {
            Ok(a) => {
                assert!(
                    (a.offset_s - truth).abs() < 0.04,
                    "guess {guess_off} s off: wrong offset {a:?}"
                );
                found += 1;
            }
            Err(e) => eprintln!("guess {guess_off} s off: refused: {e}"),
        }
    }
    assert!(found >= 5, "only {found} of 6 guesses aligned");
}

#[test]
fn a_track_that_is_on_foliage_a_third_of_the_time_still_aligns() {
    let (mut track, labels) = record(&field_camera(), &survey, 20.0, 150.0, 0.1, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let n = track.len();
    for p in &mut track[n / 3..2 * n / 3] {
        p.uv = Vector2::new(
            300.0 + rng.gen_range(-3.0..3.0),
            700.0 + rng.gen_range(-3.0..3.0),
        );
    }
    let f = lookup(&labels);
    let a = estimate_offset(&track, &f, params((0.0, 45.0))).unwrap();
    assert!((a.offset_s - 20.0).abs() < 0.02, "{a:?}");
    // The still blob's frames are left out, the drone's fit within the noise.
    assert!(a.frames < 3 * n / 4 && a.frames > n / 2, "{a:?}");
    assert!(a.inlier_share > 0.9, "{a:?}");
}

/// The video of another flight: no offset may be reported.
#[test]
fn a_video_of_another_flight_is_refused() {
    let cam = field_camera();
    let (track, _) = record(&cam, &survey, 0.0, 100.0, 0.1, 7);
    let other = |t: f64| wander(1.7 * t + 300.0) + Vector3::new(5.0, -8.0, 2.0);
    let (_, labels) = record(&cam, &other, 0.0, 100.0, 0.1, 8);
    let f = lookup(&labels);
    let e = estimate_offset(&track, &f, params((-30.0, 30.0))).unwrap_err();
    assert!(
        matches!(e, AlignError::PoorFit { .. } | AlignError::Ambiguous { .. }),
        "{e}"
    );
}

#[test]
fn a_hovering_drone_is_unobservable_and_no_overlap_is_an_error() {
    let cam = paper_camera();
    // Hover with a slow drift along a line: the offset only shifts along it.
    let pos = |t: f64| Vector3::new(50.0, 50.0, -20.0) + Vector3::new(1.0, 1.0, 0.2) * (t * 1e-4);
    let (track, labels) = record(&cam, &pos, 0.0, 20.0, 0.0, 1);
    let f = lookup(&labels);
    assert!(estimate_offset(&track, &f, params((0.0, 30.0))).is_err());
    let (track, labels) = record(&cam, &wander, 0.0, 40.0, 0.0, 2);
    let f = lookup(&labels);
    assert_eq!(
        estimate_offset(&track, &f, params((1000.0, 2000.0))).unwrap_err(),
        AlignError::NoOverlap(1000.0, 2000.0)
    );
    assert_eq!(
        estimate_offset(&track[..10], &f, params((0.0, 1.0))).unwrap_err(),
        AlignError::TooFewFrames(10)
    );
}
