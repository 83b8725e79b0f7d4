//! Injectable clocks: the one place that reads the time.
//!
//! Every timestamp in groundcam comes from a [`Clock`]: frame capture times, MAVLink receipt
//! times, the moment a message is written to the socket. Pure stages take these timestamps as
//! inputs and never read a clock themselves; tests substitute a [`ManualClock`], whose sleeps
//! jump straight to their deadline, so timing logic is deterministic and needs no real sleeps.
//!
//! Two time bases:
//! - **monotonic µs** ([`Clock::monotonic_us`], [`Clock::now_us`]): never jumps, never goes
//!   back. [`SystemClock`] anchors it at the UNIX time of its creation, so capture times of
//!   live frames and tlog records of the same session line up with wall-clock time without
//!   jumping when NTP steps the system clock. Capture times, latencies, timeouts and the
//!   VISION_POSITION_ESTIMATE `usec` field use it; ArduPilot jitter-corrects `usec` against
//!   its own clock, so only monotonicity matters there.
//! - **UNIX µs** ([`Clock::unix_us`]): the system's wall clock, for MAVLink 2 signing
//!   timestamps. It may jump when the system clock is set.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A source of time. Implementations must be cheap to call (tens of nanoseconds) and
/// thread-safe.
pub trait Clock: Send + Sync + 'static {
    /// Monotonic microseconds; never decreases.
    fn monotonic_us(&self) -> u64;

    /// Wall-clock microseconds since the UNIX epoch (UTC).
    fn unix_us(&self) -> u64;

    /// Block the calling thread until [`Clock::monotonic_us`] reaches `t_us`.
    fn sleep_until_monotonic_us(&self, t_us: u64);

    /// The monotonic reading as a signed capture timestamp, µs.
    fn now_us(&self) -> i64 {
        self.monotonic_us() as i64
    }

    /// Block until [`Clock::now_us`] reaches `t_us` (at once if already past).
    fn sleep_until_us(&self, t_us: i64) {
        self.sleep_until_monotonic_us(t_us.max(0) as u64);
    }

    /// Block for `dt_us` microseconds.
    fn sleep_us(&self, dt_us: i64) {
        self.sleep_until_us(self.now_us() + dt_us.max(0));
    }
}

/// A shared, dynamically typed clock, as the I/O edges hold it.
pub type SharedClock = Arc<dyn Clock>;

/// The process's real clock: UNIX time at creation plus `Instant` elapsed time for the
/// monotonic base; `SystemTime` for UNIX time.
#[derive(Debug, Clone)]
pub struct SystemClock {
    epoch: Instant,
    unix_at_epoch_us: u64,
}

impl SystemClock {
    /// A clock anchored at the current UNIX time.
    pub fn new() -> Self {
        SystemClock {
            epoch: Instant::now(),
            unix_at_epoch_us: wall_us(),
        }
    }

    /// A shared handle to a new system clock.
    pub fn shared() -> SharedClock {
        Arc::new(SystemClock::new())
    }
}

fn wall_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

impl Default for SystemClock {
    fn default() -> Self {
        SystemClock::new()
    }
}

impl Clock for SystemClock {
    fn monotonic_us(&self) -> u64 {
        // The anchor keeps 0 from ever appearing (0 reads as "unset" in MAVLink fields).
        self.unix_at_epoch_us.max(1) + self.epoch.elapsed().as_micros() as u64
    }

    fn unix_us(&self) -> u64 {
        wall_us()
    }

    fn sleep_until_monotonic_us(&self, t_us: u64) {
        let now = self.monotonic_us();
        if t_us > now {
            std::thread::sleep(Duration::from_micros(t_us - now));
        }
    }
}

/// A clock that only moves when told to (or when something sleeps on it, which jumps to the
/// deadline), for deterministic tests. Clones share the same time.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    mono: Arc<AtomicU64>,
    unix: Arc<AtomicU64>,
}

impl ManualClock {
    /// A clock reading `monotonic_us` and `unix_us`.
    pub fn new(monotonic_us: u64, unix_us: u64) -> Self {
        ManualClock {
            mono: Arc::new(AtomicU64::new(monotonic_us)),
            unix: Arc::new(AtomicU64::new(unix_us)),
        }
    }

    /// A clock whose two bases both read `t_us`.
    pub fn starting_at(t_us: i64) -> Self {
        let t = t_us.max(0) as u64;
        ManualClock::new(t, t)
    }

    /// Move both time bases forward by `us` microseconds.
    pub fn advance_us(&self, us: u64) {
        self.mono.fetch_add(us, Ordering::SeqCst);
        self.unix.fetch_add(us, Ordering::SeqCst);
    }

    /// Set the monotonic reading (tests may set any value; real clocks never go back).
    pub fn set_monotonic_us(&self, us: u64) {
        self.mono.store(us, Ordering::SeqCst);
    }

    /// Set the UNIX reading.
    pub fn set_unix_us(&self, us: u64) {
        self.unix.store(us, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn monotonic_us(&self) -> u64 {
        self.mono.load(Ordering::SeqCst)
    }

    fn unix_us(&self) -> u64 {
        self.unix.load(Ordering::SeqCst)
    }

    fn sleep_until_monotonic_us(&self, t_us: u64) {
        let before = self.mono.fetch_max(t_us, Ordering::SeqCst);
        if t_us > before {
            self.unix.fetch_add(t_us - before, Ordering::SeqCst);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn system_clock_is_monotonic_and_near_wall_time() {
        let c = SystemClock::new();
        let a = c.monotonic_us();
        let b = c.monotonic_us();
        assert!(b >= a);
        // After 2020-01-01 in UNIX µs, on both bases.
        assert!(a > 1_577_836_800_000_000 && c.unix_us() > 1_577_836_800_000_000);
        assert!((c.unix_us() as i64 - c.now_us()).abs() < 1_000_000);
    }

    #[test]
    fn manual_clock_moves_only_when_told_and_sleeps_jump() {
        let c = ManualClock::new(10, 1_000);
        let shared: SharedClock = Arc::new(c.clone());
        assert_eq!(shared.monotonic_us(), 10);
        c.advance_us(5);
        assert_eq!(shared.monotonic_us(), 15);
        assert_eq!(shared.unix_us(), 1_005);
        shared.sleep_until_us(5_000);
        assert_eq!(c.now_us(), 5_000);
        assert_eq!(c.unix_us(), 5_990);
        shared.sleep_until_us(2_000);
        assert_eq!(c.now_us(), 5_000);
        shared.sleep_us(250);
        assert_eq!(c.now_us(), 5_250);
        c.set_monotonic_us(3);
        assert_eq!(shared.monotonic_us(), 3);
    }
}
