//! The integration tests, as modules of one test binary: each binary links OpenCV, tokio and
//! mavlink, so one binary links once (`cargo test --test it`; filter with a module path, e.g.
//! `cargo test --test it -- link_udp::`).
//!
//! Python peers live beside this crate: `tests/tlog_peer.py` and `tests/interop/*.py`, run
//! from the venv `scripts/setup.sh` creates.

mod common;

mod bridge_run;
mod cli_regress;
mod collect;
mod detect_cli;
mod link_pymavlink;
mod link_serial;
mod link_tcp;
mod link_udp;
mod live_http;
mod reliability;
mod sim_replay;
mod sitl_ardupilot;
mod sitl_link;
mod sitl_live_world;
mod sitl_pymavlink;
mod sitl_sim_state;
mod tlog_crash;
mod tlog_pymavlink;
mod tlog_real_logs;
mod train_session;
mod train_video;
