//! Issue 15: no panic, no hang, and an exit status a supervisor can trust.
//!
//! The whole sweep:
//! - [`cli_table`]: every defect the sweep found, run as the user ran it, with the exit status
//!   and message the contract gives (README "Exit status");
//! - [`signals`]: SIGINT/SIGTERM on `replay`, `sim`, `run` and `collect`;
//! - [`links`]: stray and junk clients on `tcpin`, a ground station on `udpin`, a GPS fix type
//!   the dialect lacks (pymavlink as the peer);
//! - [`props`]: mutated model files, features CSVs and tlogs (500 cases each; 10 000 with
//!   `-- --ignored`).

mod cli_table;
mod fixtures;
mod links;
mod props;
mod props_files;
mod signals;
mod table_inputs;
