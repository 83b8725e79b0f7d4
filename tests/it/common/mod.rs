//! Shared helpers of the integration tests: the fake autopilot, the pymavlink peer and
//! condition waits.
//! Every wait has a timeout and checks a condition; none sleeps for synchronisation.
#![allow(dead_code)]

pub mod fake_autopilot;
pub mod mavpeer;

use std::future::Future;
use std::time::Duration;

use groundcam::link::{AutopilotLink, LinkState, LinkStats, MavLink};

/// Await `fut` for at most `secs` seconds; panics naming `what` on timeout.
pub async fn within<T>(secs: f64, what: &str, fut: impl Future<Output = T>) -> T {
    tokio::time::timeout(Duration::from_secs_f64(secs), fut)
        .await
        .unwrap_or_else(|_| panic!("timed out after {secs} s waiting for {what}"))
}

/// Wait until the link's state satisfies `pred`.
pub async fn wait_state(link: &MavLink, secs: f64, pred: impl Fn(LinkState) -> bool) -> LinkState {
    let mut w = link.watch_state();
    let s = within(secs, "a link state", w.wait_for(|s| pred(*s)))
        .await
        .map(|s| *s);
    s.expect("link alive")
}

/// Wait until the link's counters satisfy `pred`, re-checking whenever a message arrives
/// (and at least every 20 ms, since counters move without messages too).
pub async fn wait_stats(
    link: &MavLink,
    secs: f64,
    what: &str,
    pred: impl Fn(&LinkStats) -> bool,
) -> LinkStats {
    let mut inbox = link.subscribe();
    within(secs, what, async {
        loop {
            let s = link.stats();
            if pred(&s) {
                return s;
            }
            let _ = tokio::time::timeout(Duration::from_millis(20), inbox.recv()).await;
        }
    })
    .await
}
