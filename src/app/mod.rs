//! The binary's edge: runs each subcommand, reads and writes files, prints reports.
//! Errors become `anyhow` here; [`exit_code`] maps them onto DESIGN.md §3's exit codes.

pub mod bench_align;
pub mod bench_bridge;
pub mod bench_integrity;
pub mod bench_regress;
pub mod bench_sites;
mod bench_sites_plot;
pub mod bench_vision;
pub mod collect;
pub mod detect;
pub mod eval;
pub mod fly_sitl;
pub mod fly_sitl_io;
pub mod fly_sitl_report;
pub mod plots;
pub mod replay;
pub mod run;
pub mod signals;
pub mod sim;
pub mod sitl_run;
pub mod synth;
pub mod train;

use crate::cli::{BenchKind, Cli, Command};
use crate::config::Settings;

/// Set up `tracing` on stderr; `verbose` counts `-v` flags. `RUST_LOG` overrides.
pub fn init_logging(verbose: u8) {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("groundcam={level}")));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// Exit code for an error (DESIGN.md §3, README "Exit status"): 2 for bad input,
/// configuration or usage wherever it was found (a URL from the command line or from a
/// config file alike), 130 for a job stopped by SIGINT/SIGTERM, 1 for a failure while
/// running. The first library error in the chain decides.
pub fn exit_code(err: &anyhow::Error) -> u8 {
    for cause in err.chain() {
        if let Some(e) = cause.downcast_ref::<crate::Error>() {
            return e.exit_code() as u8;
        }
        if cause.downcast_ref::<crate::link::url::UrlError>().is_some() {
            return 2;
        }
    }
    1
}

/// The one-line message of an error: its text, then each cause whose text it does not
/// already contain (an I/O error's "(os error 2)" appears once, not twice).
pub fn error_line(err: &anyhow::Error) -> String {
    let mut line = err.to_string();
    for cause in err.chain().skip(1) {
        let c = cause.to_string();
        if !line.contains(&c) {
            line.push_str(": ");
            line.push_str(&c);
        }
    }
    line.replace('\n', " ")
}

/// Run one command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    let settings = Settings::load(cli.global.config.as_deref())?;
    // The commands that stop cleanly take SIGINT and SIGTERM from the start: a signal in an
    // early step (a sim's training) is kept and ends the job at its next stop point. `sim
    // --fast` flies on simulated time with no stop point: the signal's default action ends it.
    let stops_cleanly = match &cli.command {
        Command::Run(_) | Command::Collect(_) | Command::Replay(_) | Command::FlySitl(_) => true,
        Command::Sim(a) => !a.fast,
        _ => false,
    };
    if stops_cleanly {
        signals::install();
    }
    match &cli.command {
        Command::Synth(a) => synth::run(a),
        Command::Train(a) => train::run(a, &settings),
        Command::Eval(a) => eval::run(a, &settings),
        Command::Detect(a) => detect::run(&settings, a),
        Command::Run(a) => run::run(a, &settings),
        Command::Collect(a) => collect::run(a, &settings),
        Command::Sim(a) => sim::run(a, &settings),
        Command::FlySitl(a) => fly_sitl::run(a, &settings),
        Command::Replay(a) => replay::run(a, &settings),
        Command::Bench(b) => match &b.which {
            BenchKind::Regress(a) => bench_regress::run(a, &settings),
            BenchKind::Vision(a) => bench_vision::run(&settings, a),
            BenchKind::Bridge(a) => bench_bridge::run(a, &settings),
            BenchKind::Integrity(a) => bench_integrity::run(a, &settings),
            BenchKind::Align(a) => bench_align::run(&a.sessions, &settings, a.json),
            BenchKind::Sites(a) => bench_sites::run(a, &settings),
        },
    }
}
