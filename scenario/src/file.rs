//! Reading a scenario file so that no path can hang or exhaust a process: the file must be a
//! regular file (a FIFO would block the open or the read until some writer appears, a device
//! such as `/dev/zero` never ends) and at most [`MAX_SCENARIO_BYTES`] long.
//!
//! The controller, the plant, bridges and the `tdyn` command all read scenarios through
//! this one function (directly, or through [`crate::read_scenario`]).

use std::fs::OpenOptions;
use std::io::Read;
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::Path;

pub use crate::MAX_SCENARIO_BYTES;

/// Why a scenario file cannot be used. Every message names the file and says what to pass.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioFileError {
    /// The file cannot be opened (missing, no permission).
    #[error("{path}: cannot open the scenario file: {source}")]
    Open {
        /// The path as given.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a regular file (a folder, a FIFO, a device, a socket).
    #[error("{path}: is a {kind}, not a regular file: pass a scenario TOML file")]
    NotRegular {
        /// The path as given.
        path: String,
        /// What it is instead.
        kind: &'static str,
    },
    /// Larger than the cap.
    #[error(
        "{path}: {size} bytes or more, larger than the {max} bytes a scenario file may have: is this the right file?"
    )]
    TooLarge {
        /// The path as given.
        path: String,
        /// Size seen (at least this many bytes).
        size: u64,
        /// The cap.
        max: u64,
    },
    /// Reading failed after the open.
    #[error("{path}: cannot read the scenario file: {source}")]
    Read {
        /// The path as given.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Not UTF-8 text.
    #[error(
        "{path}: not UTF-8 text (first bad byte at offset {offset}): a scenario is a TOML text file"
    )]
    NotUtf8 {
        /// The path as given.
        path: String,
        /// Offset of the first invalid byte.
        offset: usize,
    },
}

/// Reads a scenario file: a regular file of at most [`MAX_SCENARIO_BYTES`], UTF-8.
pub fn read_scenario_file(path: &Path) -> Result<String, ScenarioFileError> {
    read_capped(path, MAX_SCENARIO_BYTES)
}

/// Reads `path` as UTF-8 text if it is a regular file of at most `max_bytes`.
pub fn read_capped(path: &Path, max_bytes: u64) -> Result<String, ScenarioFileError> {
    let shown = path.display().to_string();
    // O_NONBLOCK: opening a FIFO for reading blocks until a writer opens it; non-blocking,
    // the open returns at once and the check below refuses it. Regular files ignore the flag.
    // O_NOCTTY: a terminal given as the path must not become our controlling terminal.
    let file = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)
        .map_err(|source| ScenarioFileError::Open {
            path: shown.clone(),
            source,
        })?;
    // fstat of what was opened, not a second look-up of the name (which could have changed).
    let meta = file.metadata().map_err(|source| ScenarioFileError::Read {
        path: shown.clone(),
        source,
    })?;
    let ft = meta.file_type();
    if !ft.is_file() {
        let kind = if ft.is_dir() {
            "folder"
        } else if ft.is_fifo() {
            "FIFO (named pipe)"
        } else if ft.is_char_device() {
            "character device"
        } else if ft.is_block_device() {
            "block device"
        } else if ft.is_socket() {
            "socket"
        } else {
            "special file"
        };
        return Err(ScenarioFileError::NotRegular { path: shown, kind });
    }
    if meta.len() > max_bytes {
        return Err(ScenarioFileError::TooLarge {
            path: shown,
            size: meta.len(),
            max: max_bytes,
        });
    }
    // The file may grow between the fstat and the read: never read more than the cap + 1.
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(max_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(|source| ScenarioFileError::Read {
            path: shown.clone(),
            source,
        })?;
    if bytes.len() as u64 > max_bytes {
        return Err(ScenarioFileError::TooLarge {
            path: shown,
            size: bytes.len() as u64,
            max: max_bytes,
        });
    }
    String::from_utf8(bytes).map_err(|e| ScenarioFileError::NotUtf8 {
        path: shown,
        offset: e.utf8_error().valid_up_to(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("tdyn-scenario-file-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn scenario_file_reads_a_regular_file() {
        let dir = scratch("regular");
        let p = dir.join("s.toml");
        std::fs::write(&p, "[scenario]\nname = \"x\"\n").unwrap();
        assert_eq!(
            read_scenario_file(&p).unwrap(),
            "[scenario]\nname = \"x\"\n"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn scenario_file_refuses_dev_zero_without_reading_it() {
        let e = read_scenario_file(Path::new("/dev/zero")).unwrap_err();
        assert!(
            matches!(
                e,
                ScenarioFileError::NotRegular {
                    kind: "character device",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("/dev/zero"), "{e}");
    }

    #[test]
    fn scenario_file_refuses_a_fifo_without_blocking() {
        let dir = scratch("fifo");
        let p = dir.join("pipe.toml");
        let c = std::ffi::CString::new(p.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: `c` is a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        // No writer ever opens the FIFO: a blocking open would hang this test forever.
        let e = read_scenario_file(&p).unwrap_err();
        assert!(
            matches!(
                e,
                ScenarioFileError::NotRegular {
                    kind: "FIFO (named pipe)",
                    ..
                }
            ),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn scenario_file_refuses_a_folder_and_a_missing_file() {
        let dir = scratch("folder");
        let e = read_scenario_file(&dir).unwrap_err();
        assert!(
            matches!(e, ScenarioFileError::NotRegular { kind: "folder", .. }),
            "{e}"
        );
        let e = read_scenario_file(&dir.join("missing.toml")).unwrap_err();
        assert!(matches!(e, ScenarioFileError::Open { .. }), "{e}");
        assert!(e.to_string().contains("missing.toml"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn scenario_file_size_cap_is_inclusive() {
        let dir = scratch("cap");
        let p = dir.join("s.toml");
        std::fs::write(&p, "a".repeat(100)).unwrap();
        assert_eq!(read_capped(&p, 100).unwrap().len(), 100);
        let e = read_capped(&p, 99).unwrap_err();
        assert!(
            matches!(
                e,
                ScenarioFileError::TooLarge {
                    size: 100,
                    max: 99,
                    ..
                }
            ),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn scenario_file_refuses_binary_content() {
        let dir = scratch("binary");
        let p = dir.join("s.toml");
        std::fs::write(&p, b"name = \"\xff\xfe\"").unwrap();
        let e = read_scenario_file(&p).unwrap_err();
        assert!(
            matches!(e, ScenarioFileError::NotUtf8 { offset: 8, .. }),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
