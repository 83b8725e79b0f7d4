//! Crash safety of the tlog writer: a process writing a tlog is killed with SIGKILL; every
//! record whose `write_message` had returned is in the file, which reads back without error.
//!
//! The writer is this same test binary re-run as a child (`GROUNDCAM_TLOG_CHILD=path`): it
//! prints the index of each record after writing it; the parent kills it once it has seen
//! enough lines. No sleeps: the lines are the synchronisation.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};

use groundcam::telemetry::tlog::{read_file, TlogSlice};
use groundcam::telemetry::{MavMessage, TlogWriter};
use mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA;
use mavlink::{MavHeader, MavlinkVersion};

const CHILD_ENV: &str = "GROUNDCAM_TLOG_CHILD";
const T0: u64 = 1_700_000_000_000_000;

/// Not a test of its own: the child process of the test below (run with `--ignored`).
#[test]
#[ignore = "child process of records_written_before_sigkill_are_on_disk"]
fn child_writer() {
    let path = std::env::var(CHILD_ENV).expect("run by the crash test");
    let mut w = TlogWriter::create(path.as_ref()).unwrap();
    let stdout = std::io::stdout();
    for i in 0u32.. {
        let msg = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: i,
            lat: i as i32,
            ..Default::default()
        });
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: i as u8,
        };
        w.write_message(T0 + i as u64 * 1000, header, MavlinkVersion::V2, &msg)
            .unwrap();
        let mut out = stdout.lock();
        writeln!(out, "{i}").unwrap();
        out.flush().unwrap();
    }
}

#[test]
fn records_written_before_sigkill_are_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.tlog");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "tlog_crash::child_writer",
            "--ignored",
            "--nocapture",
        ])
        .env(CHILD_ENV, &path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut confirmed = None;
    for line in lines.by_ref() {
        let line = line.unwrap();
        if let Ok(i) = line.trim().parse::<u32>() {
            confirmed = Some(i);
            if i >= 2000 {
                break;
            }
        }
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    let confirmed = confirmed.expect("child wrote records");

    let data = read_file(&path).unwrap();
    let mut it = TlogSlice::new(&data);
    let records: Vec<_> = it.by_ref().collect();
    let report = it.report();
    assert_eq!(report.skipped_ranges, 0, "{report}");
    assert!(
        records.len() as u32 > confirmed,
        "{} records, {confirmed} confirmed",
        records.len()
    );
    for (i, r) in records.iter().enumerate() {
        assert_eq!(r.t_us, T0 + i as u64 * 1000);
    }
}
