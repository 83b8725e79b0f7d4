//! groundcam binary: parse the command line, set up logging, run the command.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = groundcam::cli::Cli::parse();
    groundcam::app::init_logging(cli.global.verbose);
    match groundcam::app::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("groundcam: error: {}", groundcam::app::error_line(&err));
            ExitCode::from(groundcam::app::exit_code(&err))
        }
    }
}
