//! Reading tdyn scenario files, shared by every process that reads one (controller, plant-sim,
//! bridges, `tdyn`).
//!
//! - [`read_scenario`] ([`file`]): the file's text, refusing what is not a regular file (a
//!   FIFO would hang the reader) or is larger than [`MAX_SCENARIO_BYTES`] (`/dev/zero` would
//!   never end).
//! - [`parse_toml`]: serde from TOML; the error names the line, the key and what was expected.
//! - [`ConfigError`] (file, line, key, message) and [`KeyError`] (a key relative to its table,
//!   and the problem): the two shapes every validation reports with, so a message always reads
//!   `file:line: key: what is wrong and what to do`.
//! - [`check`]: small validators (finite, positive, arrays with exactly one value per joint).
#![warn(missing_docs)]

pub mod check;
pub mod exact;
pub mod file;

use std::path::Path;

/// Largest scenario file read [bytes]. Real scenarios are a few KiB; the cap keeps a wrong
/// path (a device, a log file) from exhausting memory.
pub const MAX_SCENARIO_BYTES: u64 = 4 * 1024 * 1024;

/// A configuration that cannot be used. Displays as `file:line: key: message`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}{}: {key}: {message}", line.map_or(String::new(), |l| format!(":{l}")))]
pub struct ConfigError {
    /// File the configuration came from (`<built-in paper scenario>` for the default).
    pub file: String,
    /// Line of the problem, when the parser knows it.
    pub line: Option<usize>,
    /// Full key path, e.g. `controller.axes.z.h_den` (`-` for the file as a whole).
    pub key: String,
    /// What is wrong and what is expected.
    pub message: String,
}

impl ConfigError {
    /// An error about `key` of `file`.
    pub fn new(file: &str, key: impl Into<String>, message: impl Into<String>) -> ConfigError {
        ConfigError {
            file: file.to_string(),
            line: None,
            key: key.into(),
            message: message.into(),
        }
    }
}

/// A problem with one key, relative to the table being validated (`link_length_m[1]`), before
/// anyone knows the file or the table's place in it. [`KeyError::under`] prefixes a table,
/// [`KeyError::in_file`] makes it a [`ConfigError`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {problem}")]
pub struct KeyError {
    /// Key path relative to the validated table.
    pub key: String,
    /// What is wrong and what to do.
    pub problem: String,
}

impl KeyError {
    /// A problem with `key`.
    pub fn new(key: impl Into<String>, problem: impl Into<String>) -> KeyError {
        KeyError {
            key: key.into(),
            problem: problem.into(),
        }
    }

    /// The same error with `table.` in front of its key.
    pub fn under(self, table: &str) -> KeyError {
        KeyError {
            key: if self.key.is_empty() {
                table.to_string()
            } else {
                format!("{table}.{}", self.key)
            },
            problem: self.problem,
        }
    }

    /// The error as it reads for `file`, with the table path `table` in front of its key.
    pub fn in_file(self, file: &str, table: &str) -> ConfigError {
        let k = self.under(table);
        ConfigError::new(file, k.key, k.problem)
    }
}

/// Name used in messages for the built-in scenario.
pub const BUILT_IN: &str = "<built-in paper scenario>";

/// Reads scenario text: `path`, or `built_in` (the paper scenario compiled into the caller)
/// when `None`. Returns (name for messages, text). Refuses anything that is not a regular
/// file, and files over [`MAX_SCENARIO_BYTES`], before reading them (see [`file`]).
pub fn read_scenario(path: Option<&Path>, built_in: &str) -> Result<(String, String), ConfigError> {
    let Some(p) = path else {
        return Ok((BUILT_IN.to_string(), built_in.to_string()));
    };
    let name = p.display().to_string();
    file::read_scenario_file(p)
        .map(|text| (name.clone(), text))
        .map_err(|e| {
            // The file error's text starts with the path; the ConfigError names it already.
            let text = e.to_string();
            let message = text
                .strip_prefix(&format!("{name}: "))
                .unwrap_or(&text)
                .to_string();
            ConfigError::new(&name, "-", message)
        })
}

/// Parses TOML `text` (from `file`) into `T`, keeping serde's message (which names the key and
/// what was expected) and the line it points at.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    file: &str,
    text: &str,
) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e: toml::de::Error| ConfigError {
        file: file.to_string(),
        line: e
            .span()
            .map(|s| text[..s.start.min(text.len())].lines().count().max(1)),
        key: "parse".to_string(),
        message: e.message().trim().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_read_file_line_key_message() {
        let e = ConfigError {
            file: "s.toml".into(),
            line: Some(12),
            key: "plant.substeps".into(),
            message: "must be at least 1".into(),
        };
        assert_eq!(
            e.to_string(),
            "s.toml:12: plant.substeps: must be at least 1"
        );
        let k = KeyError::new("mass_kg[1]", "must be >= 0 kg").in_file("s.toml", "plant.arm");
        assert_eq!(
            k.to_string(),
            "s.toml: plant.arm.mass_kg[1]: must be >= 0 kg"
        );
    }

    #[test]
    fn parse_errors_name_the_line() {
        #[derive(Debug, serde::Deserialize)]
        #[allow(dead_code)]
        struct T {
            a: f64,
        }
        let e = parse_toml::<T>("s.toml", "\n\na = \"x\"\n").unwrap_err();
        assert_eq!(e.line, Some(3), "{e}");
        assert!(
            e.message.contains("float") || e.message.contains("f64"),
            "{e}"
        );
    }

    #[test]
    fn a_fifo_is_refused_naming_the_file_once() {
        let dir = std::env::temp_dir().join(format!("tdyn-scn-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fifo = dir.join("fifo.toml");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read_scenario(Some(&fifo), "").unwrap_err();
        assert!(e.message.contains("not a regular file"), "{e}");
        assert_eq!(e.to_string().matches("fifo.toml").count(), 1, "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(
            read_scenario(None, "x = 1").unwrap(),
            (BUILT_IN.to_string(), "x = 1".to_string())
        );
    }
}
