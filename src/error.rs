//! The library's error type.
//!
//! Every error renders as one line that names what was wrong and where (file, row, column,
//! key, byte offset). The binary maps the variants onto exit codes: input, configuration and
//! usage problems exit with 2, failures while running with 1 (DESIGN.md §3), a job stopped
//! by SIGINT or SIGTERM with 130 (the shell's 128 + SIGINT).

use std::path::Path;

/// Library-wide error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file's content is invalid: a CSV cell, a model field, a tlog record, a video.
    /// `place` names the file (and, inside `msg`, the row/column/field/offset).
    #[error("{place}: {msg}")]
    BadInput { place: String, msg: String },

    /// A configuration value is invalid or unknown.
    #[error("{path}: key `{key}`: {msg}")]
    Config {
        path: String,
        key: String,
        msg: String,
    },

    /// An input or output path could not be opened, read or written.
    #[error("{path}: {op}: {source}")]
    Io {
        path: String,
        op: &'static str,
        #[source]
        source: std::io::Error,
    },

    /// Arguments that contradict each other or name something that does not exist.
    #[error("{0}")]
    Usage(String),

    /// A failure while running (link lost for good, a source that never came back...).
    #[error("{0}")]
    Runtime(String),

    /// Stopped by SIGINT or SIGTERM before the job was done; what was written says so.
    #[error("{0}")]
    Interrupted(String),
}

impl Error {
    /// An invalid-content error for `place` (usually a file path).
    pub fn bad_input(place: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::BadInput {
            place: place.as_ref().display().to_string(),
            msg: msg.into(),
        }
    }

    /// An I/O error on `path` while doing `op` ("open", "read", "write", "create").
    pub fn io(path: impl AsRef<Path>, op: &'static str, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().display().to_string(),
            op,
            source,
        }
    }

    /// The process exit code this error should produce (DESIGN.md §3).
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::BadInput { .. } | Error::Config { .. } | Error::Io { .. } | Error::Usage(_) => 2,
            Error::Runtime(_) => 1,
            Error::Interrupted(_) => EXIT_INTERRUPTED,
        }
    }
}

/// Exit code of a job stopped by SIGINT or SIGTERM (128 + SIGINT, as shells report it).
pub const EXIT_INTERRUPTED: i32 = 130;

/// Library result alias.
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_are_one_line_and_name_the_place() {
        let e = Error::bad_input("data/f.csv", "row 3, column `area`: not a number: \"x\"");
        assert_eq!(
            e.to_string(),
            "data/f.csv: row 3, column `area`: not a number: \"x\""
        );
        assert_eq!(e.exit_code(), 2);
        let e = Error::io(
            "/nope/m.json",
            "create",
            std::io::Error::from(std::io::ErrorKind::NotFound),
        );
        assert!(e.to_string().starts_with("/nope/m.json: create: "));
        assert!(!e.to_string().contains('\n'));
        assert_eq!(Error::Runtime("link lost".into()).exit_code(), 1);
        assert_eq!(Error::Interrupted("stopped".into()).exit_code(), 130);
    }
}
