//! Progress display for long steps (drawn only when stderr is a terminal).

use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};

/// A spinner for a step of unknown length.
pub struct Step(ProgressBar);

impl Step {
    /// Start showing `what`.
    pub fn start(what: &str) -> Step {
        let pb = ProgressBar::new_spinner();
        pb.set_style(
            ProgressStyle::with_template("{spinner} {msg} ({elapsed})").expect("valid template"),
        );
        pb.set_message(what.to_string());
        pb.enable_steady_tick(Duration::from_millis(120));
        Step(pb)
    }

    /// Remove the spinner.
    pub fn finish(self) {
        self.0.finish_and_clear();
    }
}

/// A bar over `len` items.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} ({eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}
