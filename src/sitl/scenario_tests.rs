use super::*;
use crate::sitl::trajectory::Phase;

fn err(text: &str) -> String {
    Scenario::from_toml_str(text, "bad.toml")
        .unwrap_err()
        .to_string()
}

/// An embedded scenario's text with `edit` applied to it.
fn with(name: &str, edit: impl Fn(&str) -> String) -> String {
    let text = EMBEDDED.iter().find(|(n, _)| *n == name).unwrap().1;
    let edited = edit(text);
    assert_ne!(edited, text, "the edit changed nothing");
    edited
}

fn short_with(edit: impl Fn(&str) -> String) -> String {
    with("short", edit)
}

fn default_with(edit: impl Fn(&str) -> String) -> String {
    with("default", edit)
}

#[test]
fn embedded_scenarios_load_and_fit_the_time_budget() {
    for (name, _) in EMBEDDED {
        let s = Scenario::embedded(name).unwrap();
        assert_eq!(&s.name, name);
        let traj = s.trajectory();
        let outages = s.outages(&traj).unwrap();
        assert!(!outages.is_empty(), "{name}: no outage");
        // The landing is flown with GNSS lost for most of it.
        let landing = traj.span_named("landing").unwrap();
        let o = &outages[0];
        assert!(o.start_s > landing.start_s && o.start_s < landing.start_s + 3.0);
        assert!(o.end_s >= landing.end_s - 1e-9);
        let lost = (o.end_s - o.start_s) / (landing.end_s - landing.start_s);
        assert!(lost > 0.7, "{name}: GNSS lost for {lost:.2} of the landing");
        // Collection before the outage, approach inside it.
        let collect = s.phase_windows(&traj, Phase::Collect);
        assert_eq!(collect.len(), 1, "{collect:?}");
        assert!(collect[0].1 <= o.start_s);
        let d = traj.duration_s();
        match *name {
            "default" | "northwest" => {
                assert!((55.0..=110.0).contains(&d), "{name} flies {d:.1} s")
            }
            "short" => assert!((5.0..=45.0).contains(&d), "short flies {d:.1} s"),
            _ => {}
        }
        // The auto-framed camera sees the whole flight, the drone a usable size in it.
        let cam = s.camera_model(&traj);
        let ranges: Vec<f64> = (0..=(d as usize * 4))
            .map(|i| (traj.sample(i as f64 * 0.25).position_ned_m - cam.centre).norm())
            .collect();
        let (near, far) = ranges
            .iter()
            .fold((f64::MAX, 0.0f64), |(a, b), &r| (a.min(r), b.max(r)));
        let px = |range: f64| 0.9 * cam.fx() / range;
        eprintln!(
            "{name}: f = {:.0} px, range {near:.1}..{far:.1} m, 0.9 m drone {:.0}..{:.0} px",
            cam.fx(),
            px(far),
            px(near)
        );
        assert!(
            px(far) > 8.0,
            "{name}: the drone shrinks to {:.1} px",
            px(far)
        );
        for i in 0..=(d as usize * 4) {
            let p = traj.sample(i as f64 * 0.25).position_ned_m;
            let pr = cam.project(&p).expect("in front of the camera");
            assert!(
                cam.in_image(pr.u, pr.v),
                "{name}: {p:?} leaves the image at {pr:?}"
            );
        }
        // The renderer's tables deserialize into the renderer's own types.
        let table = |t: &toml::Table| toml::Value::Table(t.clone());
        let quad: crate::sim::drone::QuadModel = table(&s.drone).try_into().unwrap();
        assert!(quad.wheelbase_m > 0.5);
        let _: crate::sim::render::SensorSpec = table(&s.sensor).try_into().unwrap();
        let backdrop = s
            .renderer
            .get("backdrop")
            .expect("[renderer.backdrop]")
            .clone();
        let _: crate::sim::backdrop::BackdropSpec = backdrop.try_into().unwrap();
        assert!(s.renderer.get("bird").and_then(|b| b.as_bool()).is_some());
    }
    assert!(Scenario::embedded("nope").is_none());
}

#[test]
fn unknown_keys_name_file_key_and_line() {
    let e = err(&short_with(|t| t.replace("seed = 7", "seed = 7\nsede = 8")));
    assert!(e.starts_with("bad.toml: key `"), "{e}");
    assert!(e.contains("sede"), "{e}");
    assert!(!e.contains('\n'), "{e}");

    let e = err(&default_with(|t| {
        t.replace("spacing_m = 26.0", "spacing = 26.0")
    }));
    assert!(e.contains("flight.segment[1]"), "{e}");
    assert!(e.contains("unknown field `spacing`"), "{e}");
    assert!(e.contains("line "), "{e}");

    let e = err(&default_with(|t| {
        t.replace("type = \"survey\"", "type = \"orbit\"")
    }));
    assert!(e.contains("flight.segment[1].type"), "{e}");
    assert!(e.contains("orbit"), "{e}");

    let e = err(&short_with(|t| {
        t.replace("[autopilot]", "[autopilot]\nsysid = 3")
    }));
    assert!(e.contains("autopilot") && e.contains("sysid"), "{e}");

    // The renderer's tables are opaque: anything goes there.
    let ok = short_with(|t| {
        t.replace(
            "[sensor]",
            "[noise]\nanything = { nested = [1, 2] }\n[sensor]",
        )
    });
    assert!(Scenario::from_toml_str(&ok, "ok.toml").is_ok());
}

#[test]
fn bad_values_name_the_key() {
    let cases: Vec<(String, &str)> = vec![
        (
            default_with(|t| t.replace("heights_m = [2.5, 7.5, 13.0]", "heights_m = []")),
            "flight.segment[1].heights_m",
        ),
        (
            default_with(|t| t.replace("north_m = [14.0, 40.0]", "north_m = [40.0, 14.0]")),
            "flight.segment[1].north_m",
        ),
        (
            short_with(|t| t.replace("segment = \"landing\"", "segment = \"approach\"")),
            "gnss_outage[0].segment",
        ),
        (
            short_with(|t| {
                t.replace(
                    "start_offset_s = 1.0",
                    "start_offset_s = 1.0\nstart_s = 3.0",
                )
            }),
            "gnss_outage[0].segment",
        ),
        (
            short_with(|t| t.replace("end_offset_s = 0.0", "end_offset_s = -30.0")),
            "gnss_outage[0].end_s",
        ),
        (
            short_with(|t| t.replace("fps = 25.0", "fps = 0.0")),
            "camera.fps",
        ),
        (
            short_with(|t| t.replace("lat_deg = 47.397742", "lat_deg = 97.0")),
            "site",
        ),
        (
            short_with(|t| t.replace("system_id = 1", "system_id = 0")),
            "autopilot.system_id",
        ),
        (
            short_with(|t| t.replace("max_accel_mps2 = 5.0", "max_accel_mps2 = -1.0")),
            "flight.max_accel_mps2",
        ),
        (
            default_with(|t| t.replace("[15.0, 7.0, -3.5]", "[15.0, nan, -3.5]")),
            "flight.segment[2].points_ned_m[1]",
        ),
        (
            default_with(|t| {
                t.replace(
                    "points_ned_m = [[38.0, 14.0, -11.0], [15.0, 7.0, -3.5], [22.0, -6.0, -7.0]]",
                    "points_ned_m = []",
                )
            }),
            "flight.segment[2].points_ned_m",
        ),
        (
            short_with(|t| t.replace("name = \"collect_2\"", "name = \"collect_1\"")),
            "flight.segment[1].name",
        ),
    ];
    for (text, key) in cases {
        let e = err(&text);
        assert!(e.contains(&format!("key `{key}`")), "want {key}: {e}");
        let parsed: Error = Scenario::from_toml_str(&text, "bad.toml").unwrap_err();
        assert_eq!(parsed.exit_code(), 2);
    }
}

#[test]
fn absolute_windows_and_fixed_camera() {
    let text = short_with(|t| {
        t.replace(
            "segment = \"landing\"\nstart_offset_s = 1.0\nend_offset_s = 0.0",
            "start_s = 2.0\nend_s = 4.5\nfix_type = 3\nh_acc_m = 8.0\nsilent = true",
        )
        .replace(
            "focal_px = \"auto\"",
            "focal_px = 1200.0\naim_ned_m = [18.0, 0.0, -3.0]",
        )
    });
    let s = Scenario::from_toml_str(&text, "x.toml").unwrap();
    let traj = s.trajectory();
    let o = &s.outages(&traj).unwrap()[0];
    assert_eq!((o.start_s, o.end_s), (2.0, 4.5));
    assert_eq!(o.profile.fix_type, 3);
    assert!(o.profile.silent);
    assert_eq!(o.profile.h_acc_m, 8.0);
    let cam = s.camera_model(&traj);
    assert_eq!(cam.fx(), 1200.0);
    let aim = cam
        .project(&nalgebra::Vector3::new(18.0, 0.0, -3.0))
        .unwrap();
    assert!((aim.u - 720.0).abs() < 1e-6 && (aim.v - 540.0).abs() < 1e-6);
}

#[test]
fn load_reads_files_and_names_missing_ones() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.toml");
    std::fs::write(&p, EMBEDDED[1].1).unwrap();
    assert_eq!(Scenario::load(&p).unwrap().name, "short");
    let e = Scenario::load(&dir.path().join("missing.toml")).unwrap_err();
    assert!(e.to_string().contains("missing.toml"), "{e}");
}
