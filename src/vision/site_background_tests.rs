use super::*;

/// A textured scene (a tree line's kind of contrast: tens of grey levels pixel to pixel).
fn texture(x: usize, y: usize) -> u8 {
    let h = (x as u64 * 7919 + y as u64 * 104_729) % 61;
    (90 + h + (x / 4) as u64 % 3 * 20) as u8
}

fn scene(w: usize, h: usize) -> Vec<u8> {
    (0..w * h).map(|i| texture(i % w, i / w)).collect()
}

#[test]
fn the_median_of_a_flight_leaves_out_the_drone_that_crossed_it() {
    let (w, h) = (40, 30);
    let mut rec = BackgroundRecorder::new();
    for k in 0..12 {
        let mut f = scene(w, h);
        // A 6×6 dark drone, somewhere else in every sample.
        let (dx, dy) = (3 * k % 34, (5 * k) % 24);
        for y in dy..dy + 6 {
            for x in dx..dx + 6 {
                f[y * w + x] = 10;
            }
        }
        rec.push(w, h, &f);
    }
    let bg = rec.median().expect("12 samples");
    assert_eq!(bg.pixels, scene(w, h));
}

#[test]
fn too_few_samples_give_no_median_and_a_frame_of_another_size_is_ignored() {
    let mut rec = BackgroundRecorder::new();
    for _ in 0..MIN_SAMPLES - 1 {
        rec.push(4, 3, &[1; 12]);
    }
    assert!(rec.median().is_none());
    rec.push(3, 4, &[9; 12]);
    assert_eq!(rec.samples(), MIN_SAMPLES - 1);
    rec.push(4, 3, &[1; 12]);
    assert_eq!(rec.median().unwrap().pixels, vec![1; 12]);
}

#[test]
fn a_long_flight_keeps_samples_spread_over_all_of_it() {
    let mut rec = BackgroundRecorder::new();
    for k in 0..200u8 {
        rec.push(1, 1, &[k]);
    }
    assert!(rec.samples() <= MAX_SAMPLES && rec.samples() >= MAX_SAMPLES / 2);
    let kept: Vec<u8> = rec.samples.iter().map(|s| s[0]).collect();
    assert_eq!(kept[0], 0);
    assert!(*kept.last().unwrap() >= 150, "{kept:?}");
    // The median sits in the middle of the flight, not at its start.
    let m = rec.median().unwrap().at(0, 0);
    assert!((80..=120).contains(&m), "{m}");
}

#[test]
fn the_sampler_takes_one_frame_per_interval() {
    let mut s = Sampler::default();
    let taken: Vec<i64> = (0..100)
        .map(|k| k * 200_000)
        .filter(|&t| s.take(t))
        .collect();
    assert_eq!(
        taken,
        vec![
            0, 2_000_000, 4_000_000, 6_000_000, 8_000_000, 10_000_000, 12_000_000, 14_000_000,
            16_000_000, 18_000_000
        ]
    );
}

#[test]
fn the_band_finds_the_exposure_change_and_refuses_a_moved_camera() {
    let (w, h) = (60, 40);
    let site = SiteBackground::new(w, h, scene(w, h)).unwrap();
    let p = Patch {
        x: 25,
        y: 15,
        w: 8,
        h: 6,
    };
    // Today's light: 8 % brighter; the drone inside the patch.
    let today = |x: usize, y: usize| 1.08 * texture(x, y) as f64;
    let f = fit_band(&site, &p, w, h, today).expect("fit");
    assert!((f.gain - 1.08).abs() < 1e-9, "{f:?}");
    assert!(f.agrees());
    // A drone-sized patch of today's band off the site (an object parked on it since)
    // is outvoted by the rest of the band.
    let parked = |x: usize, y: usize| match (x, y) {
        (22..=24, 12..=14) => 20.0,
        _ => today(x, y),
    };
    let f = fit_band(&site, &p, w, h, parked).expect("fit");
    assert!((f.gain - 1.08).abs() < 1e-3 && f.agrees(), "{f:?}");
    // The same light with the camera moved by two pixels: the texture no longer lines up.
    let moved = |x: usize, y: usize| 1.08 * texture(x + 2, y) as f64;
    let f = fit_band(&site, &p, w, h, moved).expect("fit");
    assert!(!f.agrees(), "{f:?}");
    // A background of another size is not fitted at all.
    assert!(fit_band(&site, &p, w + 1, h, today).is_none());
}

#[test]
fn a_saved_background_loads_back_and_a_broken_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.background.png");
    let bg = SiteBackground::new(40, 30, scene(40, 30)).unwrap();
    bg.save(&path).unwrap();
    assert_eq!(SiteBackground::load(&path).unwrap(), bg);
    std::fs::write(&path, b"not a png").unwrap();
    let e = SiteBackground::load(&path).unwrap_err().to_string();
    assert!(e.contains("m.background.png"), "{e}");
    assert_eq!(
        beside_model(Path::new("/a/model.json")),
        Path::new("/a/model.background.png")
    );
}
