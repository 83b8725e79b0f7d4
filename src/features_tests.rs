//! Tests of the features CSV reader and writer.

use super::*;

fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.csv");
    std::fs::write(&p, text).unwrap();
    (dir, p)
}

#[test]
fn round_trip_keeps_every_value() {
    let table = FeatureTable {
        rows: vec![FeatureRow {
            t: 0.04,
            frame: 1,
            obs: Observation {
                u: 100.125,
                v: 200.0 / 3.0,
                area: 51.7,
                w: Some(8.0),
                h: Some(7.0),
                att: None,
            },
            track: Some(3),
            ned: Some(Vector3::new(1.0 / 3.0, -2.5, -12.0)),
        }],
        has_bbox: true,
        labelled: true,
    };
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.csv");
    write_features(&p, &table).unwrap();
    let back = read_features(&p, true).unwrap();
    assert_eq!(back.rows, table.rows);
    assert!(back.has_bbox && back.labelled);
}

#[test]
fn attitude_columns_round_trip_and_rows_without_one_stay_without() {
    let row = |t: f64, att: Option<Attitude>| FeatureRow {
        t,
        frame: (t * 25.0) as u64,
        obs: Observation {
            u: 10.0,
            v: 20.0,
            area: 30.0,
            w: Some(5.0),
            h: Some(4.0),
            att,
        },
        track: Some(1),
        ned: Some(Vector3::new(1.0, 2.0, -3.0)),
    };
    let att = Attitude {
        roll: 0.01,
        pitch: -0.2 / 3.0,
        yaw: -3.1,
    };
    let table = FeatureTable {
        rows: vec![row(0.0, Some(att)), row(0.04, None)],
        has_bbox: true,
        labelled: true,
    };
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.csv");
    write_features(&p, &table).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.starts_with("t,frame,u,v,area,w,h,track,n,e,d,roll,pitch,yaw\n"));
    assert_eq!(read_features(&p, true).unwrap().rows, table.rows);

    let (_d, p) = write("t,frame,u,v,area,roll,yaw\n0,0,1,2,3,0,0\n");
    let e = read_features(&p, false).unwrap_err().to_string();
    assert!(e.contains("roll, pitch, yaw"), "{e}");

    let (_d, p) = write("t,frame,u,v,area,roll,pitch,yaw\n0,0,1,2,3,0,,0\n");
    let e = read_features(&p, false).unwrap_err().to_string();
    assert!(
        e.contains("f.csv") && e.contains("line 2: roll, pitch and yaw"),
        "{e}"
    );
}

#[test]
fn columns_by_name_unknown_ignored() {
    let (_d, p) = write("area,extra,v,u,frame,t,d,e,n\n10,zz,2,3,4,0.5,-1,2,3\n");
    let t = read_features(&p, true).unwrap();
    let r = t.rows[0];
    assert_eq!((r.obs.u, r.obs.v, r.obs.area, r.frame), (3.0, 2.0, 10.0, 4));
    assert_eq!(r.ned.unwrap(), Vector3::new(3.0, 2.0, -1.0));
    assert!(!t.has_bbox);
}

#[test]
fn errors_name_file_line_and_column() {
    let (_d, p) = write("t,frame,u,v\n0,0,1,2\n");
    let e = read_features(&p, false).unwrap_err().to_string();
    assert!(
        e.contains("f.csv") && e.contains("missing required column `area`"),
        "{e}"
    );

    let (_d, p) = write("t,frame,u,v,area,n,e,d\n0,0,1,2,3,0,0,0\n0.04,1,1,x,3,0,0,0\n");
    let e = read_features(&p, true).unwrap_err().to_string();
    assert!(e.contains("line 3, column `v`: not a number"), "{e}");

    let (_d, p) = write("t,frame,u,v,area,n,e,d\n0,0,1,2,NaN,0,0,0\n");
    let e = read_features(&p, true).unwrap_err().to_string();
    assert!(
        e.contains("line 2, column `area`: not a finite number"),
        "{e}"
    );

    let (_d, p) = write("t,frame,u,v,area\n0,0,1,2,3\n");
    let e = read_features(&p, true).unwrap_err().to_string();
    assert!(e.contains("missing label columns `n`, `e`, `d`"), "{e}");

    let (_d, p) = write("t,frame,u,v,area,n,e,d\n");
    let e = read_features(&p, true).unwrap_err().to_string();
    assert!(e.ends_with("no data rows"), "{e}");

    let (_d, p) = write("t,frame,u,v,area\n0,0,1,2\n");
    let e = read_features(&p, false).unwrap_err();
    assert_eq!(e.exit_code(), 2);
    assert!(!e.to_string().contains('\n'));
}

#[test]
fn values_outside_their_physical_range_are_refused_with_line_and_column() {
    // Issue 15: one u = 1e300 reached the camera calibration and panicked there.
    let head = "t,frame,u,v,area,n,e,d,roll,pitch,yaw\n0,0,1,2,3,0,0,0,0,0,0\n";
    for (row, column) in [
        ("0.04,1,1e300,2,3,0,0,0,0,0,0", "u"),
        ("0.04,1,1,-2e6,3,0,0,0,0,0,0", "v"),
        ("0.04,1,1,2,1e13,0,0,0,0,0,0", "area"),
        ("0.04,1,1,2,3,2e7,0,0,0,0,0", "n"),
        ("0.04,1,1,2,3,0,0,-1e8,0,0,0", "d"),
        ("1e11,1,1,2,3,0,0,0,0,0,0", "t"),
        ("0.04,1,1,2,3,0,0,0,0,0,7", "yaw"),
    ] {
        let (_d, p) = write(&format!("{head}{row}\n"));
        let e = read_features(&p, true).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("line 3, column `{column}`: ")) && msg.contains("outside"),
            "{row}: {msg}"
        );
        assert_eq!(e.exit_code(), 2);
    }
    let (_d, p) = write("t,frame,u,v,area,w,h,track\n0,0,1,2,3,-1,2,0\n");
    let e = read_features(&p, false).unwrap_err().to_string();
    assert!(e.contains("column `w`"), "{e}");
    let (_d, p) = write("t,frame,u,v,area,track\n0,0,1,2,3,-4\n");
    let e = read_features(&p, false).unwrap_err().to_string();
    assert!(e.contains("column `track`: not a track id"), "{e}");
}

#[test]
fn a_session_file_torn_in_its_last_line_keeps_every_complete_row() {
    let full = "t,frame,u,v,area\n0,0,1,2,3\n0.04,1,1,2,3\n";
    // Cut in the middle of a row (too few fields) and inside the last number (the row would
    // parse, with a wrong value): both are left out, and the line is named.
    for tail in ["0.08,2,1", "0.08,2,1,2,3"] {
        let (_d, p) = write(&format!("{full}{tail}"));
        let (t, torn) = read_session_features(&p).unwrap();
        assert_eq!(t.rows.len(), 2, "{tail}");
        assert_eq!(
            torn,
            Some(TornLine {
                line: 4,
                bytes: tail.len()
            })
        );
        // The plain reader stays strict about a user's file.
        if tail == "0.08,2,1" {
            assert!(read_features(&p, false).is_err());
        }
    }
    let (_d, p) = write(full);
    let (t, torn) = read_session_features(&p).unwrap();
    assert_eq!((t.rows.len(), torn), (2, None));
    // A torn line that is not the last one is still an error.
    let (_d, p) = write("t,frame,u,v,area\n0,0,1\n0.04,1,1,2,3\n");
    assert!(read_session_features(&p).is_err());
}

#[test]
fn line_numbers_are_right_with_crlf_line_ends() {
    // A spreadsheet's CSV: the csv crate's own line count is one short after "\r\n".
    for end in ["\n", "\r\n"] {
        let text = [
            "t,frame,u,v,area",
            "0,0,1,2,3",
            "0,1,1,2,3",
            "0,2,1e300,2,3",
            "",
        ]
        .join(end);
        let (_d, p) = write(&text);
        let e = read_features(&p, false).unwrap_err().to_string();
        assert!(e.contains("line 4, column `u`"), "{end:?}: {e}");
        let text = ["t,frame,u,v,area", "0,0,1,2,3", "0,1,1", ""].join(end);
        let (_d, p) = write(&text);
        let e = read_features(&p, false).unwrap_err().to_string();
        assert!(e.contains(": line 3: "), "{end:?}: {e}");
    }
}
