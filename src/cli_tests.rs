//! Tests of the command-line value parsers.

use super::*;

#[test]
fn value_parsers() {
    assert_eq!(parse_triple("-30, -30,0").unwrap(), [-30.0, -30.0, 0.0]);
    assert!(parse_triple("1,2").is_err());
    assert!(parse_triple("1,x,2").unwrap_err().contains("\"x\""));
    assert!(parse_origin("91,0,0").unwrap_err().contains("latitude"));
    assert_eq!(parse_image_size("1440x1080").unwrap(), (1440, 1080));
    assert!(parse_image_size("1440").is_err());
}

#[test]
fn speeds_windows_offsets_and_counts_are_checked_when_parsed() {
    // Issue 15: --speed 0/-1/NaN and --align-window -5 were taken as given.
    for bad in ["0", "-1", "NaN", "inf", "21", "x"] {
        assert!(parse_speed(bad).is_err(), "{bad}");
    }
    assert_eq!(parse_speed("2.5"), Ok(2.5));
    for bad in ["-5", "0", "NaN", "1e9"] {
        assert!(parse_positive_seconds(bad).is_err(), "{bad}");
    }
    assert_eq!(parse_seconds("-3.5"), Ok(-3.5));
    assert!(parse_seconds("inf").is_err());
    assert!(parse_unix_seconds("-1").is_err());
    assert!(parse_sample_count("1000000000")
        .unwrap_err()
        .contains("1 to 2000000"));
    assert!(parse_sample_count("0").is_err());
    assert_eq!(parse_sample_count("200000"), Ok(200_000));
}

#[test]
fn the_command_line_refuses_bad_values_as_usage_errors() {
    use clap::Parser;
    for args in [
        &["groundcam", "run", "--video", "v.avi", "--speed=0"][..],
        &["groundcam", "run", "--video", "v.avi", "--speed=-1"],
        &["groundcam", "run", "--video", "v.avi", "--speed", "NaN"],
        &[
            "groundcam",
            "replay",
            "--tlog",
            "t",
            "--video",
            "v",
            "--model",
            "m",
            "--speed=0",
        ],
        &["groundcam", "synth", "--n", "1000000000", "--out", "x.csv"],
        &[
            "groundcam",
            "train",
            "--video",
            "v",
            "--tlog",
            "t",
            "--align",
            "auto",
            "--align-window=-5",
            "--out",
            "m.json",
        ],
        // One meaning of --time-offset: it and --video-start exclude each other.
        &[
            "groundcam",
            "train",
            "--video",
            "v",
            "--tlog",
            "t",
            "--video-start",
            "1",
            "--time-offset",
            "2",
            "--out",
            "m.json",
        ],
    ] {
        let e = Cli::try_parse_from(args).expect_err(&args.join(" "));
        assert_eq!(e.exit_code(), 2, "{}", args.join(" "));
    }
}
