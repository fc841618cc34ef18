//! Where the `controller` and `plant-sim` executables are: `$TDYN_BIN_DIR`, or the folder of
//! the running executable (cargo puts all of a workspace's binaries in one folder).

use std::path::{Path, PathBuf};

/// Environment variable naming the folder that holds `controller` and `plant-sim`.
pub const BIN_DIR_ENV: &str = "TDYN_BIN_DIR";

/// A sibling executable is missing.
#[derive(Debug, thiserror::Error)]
#[error(
    "{path} not found: build all binaries first (cargo build --release) or set {BIN_DIR_ENV} to the folder holding controller and plant-sim"
)]
pub struct MissingBinary {
    /// Where it was looked for.
    pub path: PathBuf,
}

/// The two executables of a pair.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Binaries {
    /// `controller`.
    pub controller: PathBuf,
    /// `plant-sim`.
    pub plant: PathBuf,
}

impl Binaries {
    /// Finds both in `$TDYN_BIN_DIR`, else next to the running executable.
    pub fn locate() -> Result<Binaries, MissingBinary> {
        Ok(Binaries {
            controller: sibling_binary("controller")?,
            plant: sibling_binary("plant-sim")?,
        })
    }
}

/// The folder searched: `$TDYN_BIN_DIR`, else the running executable's folder.
pub fn bin_dir() -> PathBuf {
    match std::env::var_os(BIN_DIR_ENV) {
        Some(d) => PathBuf::from(d),
        None => std::env::current_exe()
            .ok()
            .and_then(|exe| exe.parent().map(Path::to_path_buf))
            .unwrap_or_else(|| PathBuf::from(".")),
    }
}

/// The executable `name` in [`bin_dir`], if it exists there.
pub fn sibling_binary(name: &str) -> Result<PathBuf, MissingBinary> {
    let path = bin_dir().join(name);
    if path.is_file() {
        Ok(path)
    } else {
        Err(MissingBinary { path })
    }
}
