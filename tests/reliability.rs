//! Issue 15: no panic, no hang, and an exit status a supervisor can trust.
//!
//! One test binary (each links OpenCV) for the whole sweep:
//! - [`cli_table`]: every defect the sweep found, run as the user ran it, with the exit status
//!   and message the contract gives (README "Exit status");
//! - [`signals`]: SIGINT/SIGTERM on `replay`, `sim`, `run` and `collect`;
//! - [`links`]: stray and junk clients on `tcpin`, a ground station on `udpin`, a GPS fix type
//!   the dialect lacks (pymavlink as the peer);
//! - [`props`]: mutated model files, features CSVs and tlogs (500 cases each; 10 000 with
//!   `-- --ignored`).

#[path = "common/mod.rs"]
mod common;

#[path = "reliability/cli_table.rs"]
mod cli_table;
#[path = "reliability/fixtures.rs"]
mod fixtures;
#[path = "reliability/links.rs"]
mod links;
#[path = "reliability/props.rs"]
mod props;
#[path = "reliability/props_files.rs"]
mod props_files;
#[path = "reliability/signals.rs"]
mod signals;
#[path = "reliability/table_inputs.rs"]
mod table_inputs;
