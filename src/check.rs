//! Checking and parsing helpers for settings files, a leaf module: every stage validates
//! its own settings with [`Check`] and reads "auto"-or-value keys as [`AutoOr`];
//! [`crate::config`] only composes the stages' settings.

use serde::{Deserialize, Deserializer, Serialize};

use crate::error::{Error, Result};

/// Deserialize TOML `text` into `T`; an error names `origin`, the key path and the line.
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, origin: &str) -> Result<T> {
    let de = toml::Deserializer::new(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        let line = inner
            .span()
            .map(|s| format!(" (line {})", line_of(text, s.start)))
            .unwrap_or_default();
        Error::Config {
            path: origin.to_string(),
            key: if key == "." {
                "<top level>".into()
            } else {
                key
            },
            msg: format!("{}{}", inner.message().trim(), line),
        }
    })
}

fn line_of(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())].matches('\n').count() + 1
}

/// Range and consistency checks that produce [`Error::Config`] naming the key.
pub struct Check<'a> {
    origin: &'a str,
}

impl<'a> Check<'a> {
    /// Checks whose errors name the file `origin`.
    pub fn new(origin: &'a str) -> Self {
        Check { origin }
    }

    /// An error for `key` with message `msg`.
    pub fn fail(&self, key: &str, msg: impl Into<String>) -> Error {
        Error::Config {
            path: self.origin.to_string(),
            key: key.to_string(),
            msg: msg.into(),
        }
    }

    /// `lo <= value <= hi`, finite.
    pub fn range(&self, key: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
        if !value.is_finite() || value < lo || value > hi {
            return Err(self.fail(key, format!("{value} is outside [{lo}, {hi}]")));
        }
        Ok(())
    }

    /// `value > 0`, finite.
    pub fn positive(&self, key: &str, value: f64) -> Result<()> {
        if !value.is_finite() || value <= 0.0 {
            return Err(self.fail(key, format!("{value} must be a positive number")));
        }
        Ok(())
    }

    /// `value >= 1` (a count).
    pub fn at_least_one(&self, key: &str, value: usize) -> Result<()> {
        if value == 0 {
            return Err(self.fail(key, "must be at least 1"));
        }
        Ok(())
    }
}

/// A setting that is either the string `"auto"` or an explicit value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AutoOr<T> {
    /// Let the algorithm choose (documented per setting).
    Auto,
    /// An explicit value.
    Value(T),
}

impl<T: Copy> AutoOr<T> {
    /// The explicit value, or `auto()` when automatic.
    pub fn resolve(self, auto: impl FnOnce() -> T) -> T {
        match self {
            AutoOr::Auto => auto(),
            AutoOr::Value(v) => v,
        }
    }
}

impl<T: Serialize> Serialize for AutoOr<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            AutoOr::Auto => s.serialize_str("auto"),
            AutoOr::Value(v) => v.serialize(s),
        }
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for AutoOr<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw<T> {
            Str(String),
            Val(T),
        }
        match Raw::<T>::deserialize(d) {
            Ok(Raw::Str(s)) if s == "auto" => Ok(AutoOr::Auto),
            Ok(Raw::Str(s)) => Err(serde::de::Error::custom(format!(
                "expected \"auto\" or a number, found \"{s}\""
            ))),
            Ok(Raw::Val(v)) => Ok(AutoOr::Value(v)),
            Err(_) => Err(serde::de::Error::custom("expected \"auto\" or a number")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_or_parses_both_forms() {
        #[derive(Deserialize)]
        struct T {
            a: AutoOr<f64>,
            b: AutoOr<f64>,
        }
        let t: T = toml::from_str("a = \"auto\"\nb = 2.5\n").unwrap();
        assert_eq!(t.a, AutoOr::Auto);
        assert_eq!(t.b, AutoOr::Value(2.5));
        assert!(toml::from_str::<T>("a = \"big\"\nb = 1.0\n").is_err());
    }
}
