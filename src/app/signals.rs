//! SIGINT and SIGTERM, handled alike by every command that stops cleanly (`run`, `collect`,
//! `replay`, the landing of `sim`): the first one asks the job to stop (it finishes its files
//! and reports), a second one ends the process at once with exit status 130.
//!
//! The signals are watched on a thread of their own with its own small runtime, so they are
//! seen even while the command's runtime is busy (joining a camera thread, say). Commands
//! that do not call [`install`] keep the default action: the signal ends them.
//!
//! [`InterruptibleClock`] wraps a clock so that a thread sleeping on it (a recorded video
//! held until its frame is due on a log's time line) wakes up when a stop is requested.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::OnceLock;

use tokio::sync::Notify;

use crate::clock::{Clock, SharedClock};

/// Which signal asked the job to stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// SIGINT (Ctrl-C).
    Interrupt,
    /// SIGTERM (`kill`, `systemctl stop`).
    Terminate,
}

impl Signal {
    /// The signal's name.
    pub fn name(self) -> &'static str {
        match self {
            Signal::Interrupt => "SIGINT",
            Signal::Terminate => "SIGTERM",
        }
    }

    fn code(self) -> u8 {
        match self {
            Signal::Interrupt => 1,
            Signal::Terminate => 2,
        }
    }

    fn from_code(c: u8) -> Option<Signal> {
        match c {
            1 => Some(Signal::Interrupt),
            2 => Some(Signal::Terminate),
            _ => None,
        }
    }
}

struct State {
    /// 0 while running, else the first signal's code.
    first: AtomicU8,
    notify: Notify,
}

static STATE: OnceLock<State> = OnceLock::new();

fn state() -> &'static State {
    STATE.get_or_init(|| State {
        first: AtomicU8::new(0),
        notify: Notify::new(),
    })
}

/// Start watching SIGINT and SIGTERM (once per process; later calls do nothing). The
/// handlers are in place when this returns; from then on the first signal requests a stop
/// and a second one exits with 130.
pub fn install() {
    static STARTED: OnceLock<()> = OnceLock::new();
    STARTED.get_or_init(|| {
        use tokio::signal::unix::{signal, SignalKind};
        let Ok(rt) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        else {
            return;
        };
        let streams = {
            let _in_runtime = rt.enter();
            (
                signal(SignalKind::interrupt()),
                signal(SignalKind::terminate()),
            )
        };
        let (Ok(int), Ok(term)) = streams else {
            return;
        };
        let _ = std::thread::Builder::new()
            .name("groundcam-signals".into())
            .spawn(move || rt.block_on(watch(int, term)));
    });
}

type UnixSignal = tokio::signal::unix::Signal;

async fn next(int: &mut UnixSignal, term: &mut UnixSignal) -> Option<Signal> {
    tokio::select! {
        Some(()) = int.recv() => Some(Signal::Interrupt),
        Some(()) = term.recv() => Some(Signal::Terminate),
        else => None,
    }
}

async fn watch(mut int: UnixSignal, mut term: UnixSignal) {
    let Some(first) = next(&mut int, &mut term).await else {
        return;
    };
    let s = state();
    s.first.store(first.code(), Ordering::SeqCst);
    s.notify.notify_waiters();
    eprintln!(
        "groundcam: {} received: stopping (send it again to stop at once)",
        first.name()
    );
    if let Some(second) = next(&mut int, &mut term).await {
        eprintln!("groundcam: {} again: exiting now", second.name());
        std::process::exit(crate::error::EXIT_INTERRUPTED);
    }
}

/// The signal that requested a stop, if one did.
pub fn requested() -> Option<Signal> {
    Signal::from_code(state().first.load(Ordering::SeqCst))
}

/// Resolves when SIGINT or SIGTERM requests a stop (at once if one already has); installs
/// the watcher.
pub async fn stopped() -> Signal {
    install();
    let s = state();
    let notified = s.notify.notified();
    tokio::pin!(notified);
    notified.as_mut().enable();
    if let Some(sig) = requested() {
        return sig;
    }
    notified.await;
    requested().unwrap_or(Signal::Interrupt)
}

/// A clock whose sleeps end early once a stop is requested (they sleep in slices of at most
/// 50 ms and check in between); time itself is the wrapped clock's.
pub struct InterruptibleClock {
    inner: SharedClock,
}

impl InterruptibleClock {
    /// Wrap `inner`.
    pub fn shared(inner: SharedClock) -> SharedClock {
        std::sync::Arc::new(InterruptibleClock { inner })
    }
}

impl Clock for InterruptibleClock {
    fn monotonic_us(&self) -> u64 {
        self.inner.monotonic_us()
    }

    fn unix_us(&self) -> u64 {
        self.inner.unix_us()
    }

    fn sleep_until_monotonic_us(&self, t_us: u64) {
        const SLICE_US: u64 = 50_000;
        loop {
            let now = self.inner.monotonic_us();
            if now >= t_us || requested().is_some() {
                return;
            }
            self.inner
                .sleep_until_monotonic_us(t_us.min(now.saturating_add(SLICE_US)));
        }
    }
}
