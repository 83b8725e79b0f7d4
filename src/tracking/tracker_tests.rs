//! Tests of the tracker (phases and primary rules).

use super::*;
use crate::tracking::prior::ImagePrior;

fn blob(u: f64, v: f64, area: f64) -> Blob {
    let side = area.sqrt().ceil() as i32;
    Blob {
        u,
        v,
        area,
        pixels: area as u32,
        x: (u - side as f64 / 2.0) as i32,
        y: (v - side as f64 / 2.0) as i32,
        w: side,
        h: side,
        contrast: 100.0,
        polarity: -1,
        silhouette: area,
        unseen_share: 0.0,
    }
}

const DT: i64 = 40_000;

/// Drone moving right at 100 px/s from (200, 300), area 400.
fn drone_at(k: i64) -> Blob {
    blob(200.0 + 4.0 * k as f64, 300.0, 400.0)
}

#[test]
fn confirms_then_becomes_primary_after_enough_hits() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    let mut first_obs = None;
    for k in 0..30 {
        let obs = tr.update(k * DT, k as u64, &[drone_at(k)]);
        if obs.is_some() && first_obs.is_none() {
            first_obs = Some(k);
        }
    }
    assert_eq!(first_obs, Some(s.primary_min_hits as i64 - 1));
    assert_eq!(tr.stats().started, 1);
    assert_eq!(tr.stats().confirmed, 1);
    let p = tr.primary().unwrap();
    assert!((p.kf.velocity().x - 100.0).abs() < 5.0);
}

#[test]
fn a_ghost_that_took_the_primary_gives_way_to_the_drone() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    // A flickering patch of foliage: wobbles by a few pixels, steady area.
    let ghost = |k: i64| blob(1000.0 + 6.0 * ((k as f64) * 0.7).sin(), 500.0, 64.0);
    for k in 0..40 {
        tr.update(k * DT, k as u64, &[ghost(k)]);
    }
    let ghost_id = tr.primary().expect("the ghost became primary").id;
    // The drone takes off at k = 40 and crosses the image at 100 px/s.
    let mut last = None;
    for k in 40..200 {
        last = tr.update(k * DT, k as u64, &[ghost(k), drone_at(k - 40)]);
    }
    let p = tr.primary().unwrap();
    assert_ne!(p.id, ghost_id, "the ghost kept the primary");
    let obs = last.expect("the drone is reported");
    assert!((obs.v - 300.0).abs() < 1.0, "{obs:?}");
    assert_eq!(tr.stats().primaries, 2);
}

#[test]
fn the_drones_ghost_neither_continues_its_track_nor_becomes_primary() {
    // A dark drone flies right, stops at k = 30, and the background takes it in there: a
    // bright ghost appears at its place while the drone itself, on dark trees, goes
    // unseen. Then a trail of ghosts "moves" right along where the drone went.
    let s = TrackingSettings::default();
    let run = |ghost_polarity: i8| {
        let mut tr = Tracker::new(&s);
        for k in 0..30 {
            tr.update(k * DT, k as u64, &[drone_at(k)]);
        }
        let drone_id = tr.primary().expect("drone is primary").id;
        let mut ghost_rows = 0;
        for k in 30..120 {
            let mut g = drone_at(30 + (k - 30) / 3);
            g.polarity = ghost_polarity;
            if let Some(o) = tr.update(k * DT, k as u64, &[g]) {
                assert!(o.track == drone_id || ghost_polarity < 0);
                ghost_rows += 1;
            }
        }
        ghost_rows
    };
    assert_eq!(run(1), 0, "a bright ghost of a dark drone was reported");
    // The same trail with the drone's own polarity is followed: the rule is what bites.
    assert!(run(-1) > 60);
}

#[test]
fn a_drone_whose_area_drops_fast_but_keeps_its_box_is_kept() {
    // Sinking through the camera's height: the rotor discs turn edge-on and the area
    // falls by 45 % in six frames while the blob stays as wide and tall.
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    let with = |k: i64, area: f64| Blob {
        area,
        pixels: area as u32,
        ..drone_at(k)
    };
    for k in 0..40 {
        tr.update(k * DT, k as u64, &[with(k, 400.0)]);
    }
    let id = tr.primary().unwrap().id;
    for k in 40..60 {
        let area = 400.0 * (1.0 - 0.075 * (k - 39).min(6) as f64);
        let o = tr.update(k * DT, k as u64, &[with(k, area)]);
        assert_eq!(o.map(|o| o.track), Some(id), "frame {k}, area {area}");
    }
}

#[test]
fn gate_rejects_a_jump_and_area_rule_rejects_a_misfit() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    for k in 0..20 {
        tr.update(k * DT, k as u64, &[drone_at(k)]);
    }
    let id = tr.primary().unwrap().id;
    // 40 px off the prediction: outside the gate, a new track starts instead.
    let obs = tr.update(20 * DT, 20, &[blob(200.0 + 80.0 + 40.0, 300.0, 400.0)]);
    assert!(obs.is_none());
    assert_eq!(tr.primary().unwrap().id, id);
    assert_eq!(tr.primary().unwrap().misses, 1);
    // At the prediction but three times the area: not this track.
    let obs = tr.update(21 * DT, 21, &[blob(284.0, 300.0, 1200.0)]);
    assert!(obs.is_none());
    // Back to normal: the primary resumes.
    let obs = tr.update(22 * DT, 22, &[drone_at(22)]).unwrap();
    assert_eq!(obs.track, id);
}

#[test]
fn nearest_blob_to_the_prediction_wins() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    for k in 0..20 {
        tr.update(k * DT, k as u64, &[drone_at(k)]);
    }
    let d = drone_at(20);
    let decoy = blob(d.u + 2.5, d.v - 1.5, 380.0);
    let obs = tr.update(20 * DT, 20, &[decoy, d]).unwrap();
    assert_eq!((obs.u, obs.v), (d.u, d.v));
}

#[test]
fn crossing_bird_does_not_take_over() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    for k in 0..30 {
        tr.update(k * DT, k as u64, &[drone_at(k)]);
    }
    let id = tr.primary().unwrap().id;
    // A bird flies down through the drone's path at 600 px/s with beating wings; at
    // frames 40–42 it is on top of the drone and the detector sees one merged blob.
    for k in 30..60 {
        let d = drone_at(k);
        let bu = d.u;
        let bv = 300.0 - 24.0 * (41 - k) as f64;
        let wing = 150.0 * (1.0 + 0.8 * (k as f64 * 1.3).sin());
        let blobs = if (40..=42).contains(&k) {
            vec![blob(
                (d.u * 400.0 + bu * wing) / (400.0 + wing),
                (d.v * 400.0 + bv * wing) / (400.0 + wing),
                400.0 + wing,
            )]
        } else {
            vec![d, blob(bu, bv, wing)]
        };
        let obs = tr.update(k * DT, k as u64, &blobs);
        if let Some(o) = obs {
            assert_eq!(o.track, id, "frame {k}");
            if !(40..=42).contains(&k) {
                assert!(
                    (o.u - d.u).abs() < 1e-9 && (o.v - d.v).abs() < 1e-9,
                    "frame {k}: followed the bird"
                );
            }
        } else {
            assert!((39..=43).contains(&k), "frame {k}: lost the drone");
        }
    }
    assert_eq!(tr.primary().unwrap().id, id);
}

#[test]
fn short_occlusion_keeps_the_track_long_one_drops_it() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    for k in 0..30 {
        tr.update(k * DT, k as u64, &[drone_at(k)]);
    }
    let id = tr.primary().unwrap().id;
    for k in 30..30 + s.max_misses as i64 {
        assert!(tr.update(k * DT, k as u64, &[]).is_none());
    }
    // Re-acquired by the same track after coasting; rows resume after the probation.
    let k = 30 + s.max_misses as i64;
    for j in 0..s.probation_hits as i64 - 1 {
        assert!(tr
            .update((k + j) * DT, (k + j) as u64, &[drone_at(k + j)])
            .is_none());
        assert_eq!(tr.primary().unwrap().id, id);
    }
    let k = k + s.probation_hits as i64 - 1;
    let obs = tr.update(k * DT, k as u64, &[drone_at(k)]).unwrap();
    assert_eq!(obs.track, id);
    for j in 1..=s.max_misses as i64 + 1 {
        tr.update((k + j) * DT, (k + j) as u64, &[]);
    }
    assert!(tr.primary().is_none());
}

#[test]
fn fragments_inside_the_predicted_box_are_one_measurement() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    for k in 0..20 {
        tr.update(k * DT, k as u64, &[drone_at(k)]);
    }
    // A post hides the middle of the drone: two halves, each too small alone.
    let d = drone_at(20);
    let mut left = blob(d.u - 6.0, d.v, 170.0);
    let mut right = blob(d.u + 6.0, d.v, 170.0);
    left.x = d.x;
    left.w = d.w / 2 - 1;
    right.x = d.x + d.w / 2 + 1;
    right.w = d.w / 2 - 1;
    let obs = tr.update(20 * DT, 20, &[left, right]).unwrap();
    assert!(
        (obs.u - d.u).abs() < 1e-9 && (obs.area - 340.0).abs() < 1e-9,
        "{obs:?}"
    );
    assert_eq!(obs.w, right.x + right.w - left.x);
}

/// Drone hidden behind a post for frames 30..46; a bird of the same size crosses 5 px
/// from the drone's predicted spot at frame 37 at 500 px/s. Returns the rows on the bird.
fn rows_on_bird(s: &TrackingSettings) -> usize {
    let mut tr = Tracker::new(s);
    for k in 0..30 {
        tr.update(k * DT, k as u64, &[drone_at(k)]);
    }
    let id = tr.primary().unwrap().id;
    let mut on_bird = 0;
    for k in 30..70 {
        let bird = blob(208.0 + 20.0 * (k - 30) as f64, 305.0, 400.0);
        let mut blobs = vec![bird];
        if k >= 46 {
            blobs.push(drone_at(k));
        }
        if let Some(o) = tr.update(k * DT, k as u64, &blobs) {
            assert_eq!(o.track, id);
            if (o.v - drone_at(k).v).abs() > 1e-9 {
                on_bird += 1;
            }
        }
    }
    on_bird
}

#[test]
fn bird_passing_where_the_drone_vanished_is_not_taken_for_it() {
    assert_eq!(rows_on_bird(&TrackingSettings::default()), 0);
    // Without the probation the same scene does follow the bird: the test bites.
    let no_probation = TrackingSettings {
        probation_after_misses: 1000,
        ..Default::default()
    };
    assert!(rows_on_bird(&no_probation) > 0);
}

#[test]
fn flickering_blob_never_becomes_primary() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    for k in 0..100 {
        let area = if k % 2 == 0 { 100.0 } else { 150.0 };
        assert!(tr
            .update(k * DT, k as u64, &[blob(500.0, 500.0, area)])
            .is_none());
    }
    assert!(tr.tracks()[0].confirmed);
    assert!(tr.primary().is_none());
}

#[test]
fn protect_region_covers_the_next_position() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    for k in 0..20 {
        tr.update(k * DT, k as u64, &[drone_at(k)]);
    }
    let r = tr.protect_regions(None)[0];
    let next = drone_at(20);
    assert!(
        r.x as f64 <= next.x as f64 && (r.x + r.w) as f64 >= (next.x + next.w) as f64,
        "{r:?} {next:?}"
    );
    assert!(r.y as f64 <= next.y as f64 && (r.y + r.h) as f64 >= (next.y + next.h) as f64);
}

#[test]
fn only_a_primary_the_prior_admits_is_vouched_for() {
    let s = TrackingSettings::default();
    let mut tr = Tracker::new(&s);
    for k in 0..20 {
        tr.update(k * DT, k as u64, &[drone_at(k)]);
    }
    let box_ = tr.protect_regions(None)[0];
    let here = drone_at(20);
    // The bridge expects the drone where the primary is: its box is vouched for.
    let with = prior_at(20 * DT, here.u, here.v, 400.0, 30.0);
    assert_eq!(tr.vouched_regions(Some(&with)), vec![box_]);
    // Counter-checks: with no prior (a collection) nothing is, although the box is held;
    // a prior elsewhere vouches for its own sharp region only.
    assert!(tr.vouched_regions(None).is_empty());
    assert_eq!(tr.protect_regions(None), vec![box_]);
    let elsewhere = prior_at(20 * DT, 900.0, 600.0, 400.0, 30.0);
    assert_eq!(
        tr.vouched_regions(Some(&elsewhere)),
        vec![elsewhere.region()]
    );
}

/// A prior at (u, v) expecting `area`, `radius` px.
fn prior_at(t_us: i64, u: f64, v: f64, area: f64, radius: f64) -> ImagePrior {
    ImagePrior {
        t_us,
        u,
        v,
        radius_px: radius,
        ln_area: Some((area.ln(), 0.1)),
        span_px: area.sqrt(),
    }
}

#[test]
fn a_still_drone_at_a_sharp_prior_becomes_primary_without_moving() {
    let s = TrackingSettings::default();
    let hover = |k: i64| blob(600.0 + 0.2 * ((k as f64) * 0.9).sin(), 400.0, 400.0);
    let run = |with_prior: bool| {
        let mut tr = Tracker::new(&s);
        let mut first = None;
        for k in 0..60 {
            let p = prior_at(k * DT, 600.0, 400.0, 400.0, 20.0);
            let o = tr.update_with(k * DT, k as u64, &[hover(k)], with_prior.then_some(&p));
            if o.is_some() && first.is_none() {
                first = Some(k);
            }
        }
        first
    };
    assert_eq!(run(true), Some(s.primary_min_hits as i64 - 1));
    // Counter-check: without knowing where the drone is, a still blob is a ghost or a tree.
    assert_eq!(run(false), None);
}

#[test]
fn a_swaying_blob_at_a_vague_prior_is_not_taken_for_the_drone() {
    let s = TrackingSettings::default();
    // Foliage at the tree line: sways ±3 px in place, steady area.
    let crown = |k: i64| blob(640.0 + 3.0 * ((k as f64) * 0.5).sin(), 420.0, 300.0);
    let run = |radius: f64| {
        let mut tr = Tracker::new(&s);
        let mut rows = 0;
        for k in 0..100 {
            let p = prior_at(k * DT, 600.0, 400.0, 300.0, radius);
            rows += tr
                .update_with(k * DT, k as u64, &[crown(k)], Some(&p))
                .is_some() as u32;
        }
        rows
    };
    // The drone unseen for seconds: the prior spans hundreds of pixels.
    assert_eq!(run(400.0), 0);
    // Counter-check: were the prior sharp and the crown inside it, stillness would not bar
    // it (that is the hover rule) — the vague prior's demand for motion is what bites.
    assert!(run(40.0) > 50);
}

/// A tracker after 30 frames of the drone (`drone_at`) under a sharp prior on it, and the id
/// of its primary track.
fn primary_on_the_drone_with_a_sharp_prior(s: &TrackingSettings) -> (Tracker, u64) {
    let mut tr = Tracker::new(s);
    for k in 0..30 {
        let d = drone_at(k);
        let p = prior_at(k * DT, d.u, d.v, 400.0, 15.0);
        tr.update_with(k * DT, k as u64, &[d], Some(&p));
    }
    let id = tr.primary().unwrap().id;
    (tr, id)
}

#[test]
fn a_primary_a_sharp_prior_places_elsewhere_reports_nothing_and_is_dropped() {
    let s = TrackingSettings::default();
    let (mut tr, id) = primary_on_the_drone_with_a_sharp_prior(&s);
    // The drone's blob vanishes and its track takes a blob right next to where it expected
    // it (a bird, a tree edge) while the prior, from GNSS, puts the drone 60 px away.
    let mut reported = 0;
    for k in 30..40 {
        let d = drone_at(k);
        let beside = blob(d.u, d.v + 1.5, 400.0);
        let p = prior_at(k * DT, d.u, d.v - 60.0, 400.0, 15.0);
        reported += tr
            .update_with(k * DT, k as u64, &[beside], Some(&p))
            .is_some() as u32;
    }
    assert_eq!(reported, 0);
    assert!(tr.primary().is_none_or(|t| t.id != id));
    // Counter-check: without the prior the same track reports the blob beside the drone.
    let mut tr = Tracker::new(&s);
    for k in 0..30 {
        tr.update(k * DT, k as u64, &[drone_at(k)]);
    }
    let mut reported = 0;
    for k in 30..40 {
        let d = drone_at(k);
        reported += tr
            .update(k * DT, k as u64, &[blob(d.u, d.v + 1.5, 400.0)])
            .is_some() as u32;
    }
    assert!(reported > 5);
}

#[test]
fn a_bird_crossing_next_to_the_drone_never_takes_the_primary_with_a_prior() {
    let s = TrackingSettings::default();
    let (mut tr, id) = primary_on_the_drone_with_a_sharp_prior(&s);
    // A steadily gliding bird (no wing flicker) of the drone's size 40 px above it, crossing
    // at 12 px/frame; the drone is hidden behind a post for 30 frames meanwhile.
    for k in 30..90 {
        let d = drone_at(k);
        let bird = blob(d.u - 300.0 + 12.0 * (k - 30) as f64, d.v - 40.0, 400.0);
        let mut blobs = vec![bird];
        if !(40..70).contains(&k) {
            blobs.push(d);
        }
        let p = prior_at(k * DT, d.u, d.v, 400.0, 15.0);
        if let Some(o) = tr.update_with(k * DT, k as u64, &blobs, Some(&p)) {
            assert!(
                (o.v - d.v).abs() < 1e-6,
                "frame {k}: reported the bird {o:?}"
            );
        }
        assert!(tr
            .primary()
            .is_none_or(|t| t.id == id || (t.kf.position().y - d.v).abs() < 5.0));
    }
}

#[test]
fn a_coasting_primary_yields_to_the_drone_found_at_the_prior() {
    let s = TrackingSettings::default();
    let (mut tr, id) = primary_on_the_drone_with_a_sharp_prior(&s);
    // The primary's blob is gone (its prediction drifts on with the velocity it had) and
    // the drone, hovering, shows 40 px below where it predicts, where the prior puts it.
    let hover = |k: i64| blob(320.0 + 0.2 * (k as f64).sin(), 340.0, 400.0);
    let mut first = None;
    for k in 30..30 + s.max_misses as i64 + 10 {
        let p = prior_at(k * DT, 320.0, 340.0, 400.0, 15.0);
        if let Some(o) = tr.update_with(k * DT, k as u64, &[hover(k)], Some(&p)) {
            assert_ne!(o.track, id);
            first.get_or_insert(k);
        }
    }
    // The new track takes over once it has the primary's evidence (hits), not only when
    // the coasting primary has used up all its misses.
    let first = first.expect("the drone is reported");
    assert!(
        first < 30 + s.max_misses as i64,
        "first report at frame {first}"
    );
}
