//! Service names and the iceoryx2 configuration behind them.
//!
//! A robot (or a test) is identified by a *service prefix*, `tdyn` by default. Each topic's
//! service is `<prefix>/<topic>`, and the iceoryx2 files of that robot carry a file prefix
//! derived from it (`iox2_tdyn_`), so two robots, or two parallel tests, share neither
//! service names nor files in `/dev/shm`.

use iceoryx2::prelude::{FileName, Path, SemanticString};

use crate::payload::{
    ControllerStatus, ControllerTrace, ForceSensor, JointState, JointTorque, PlantStatus,
};

/// Default service prefix.
pub const DEFAULT_PREFIX: &str = "tdyn";

/// Environment variable that moves iceoryx2's file-system root (default `/tmp/iceoryx2/`).
/// Keep it short: listener sockets live there and Unix socket paths are limited to 108 bytes.
pub const ROOT_ENV: &str = "TDYN_IOX_ROOT";

/// Environment variable that sets the service prefix when no `--prefix` flag is given.
pub const PREFIX_ENV: &str = "TDYN_PREFIX";

/// A topic: a payload type bound to a service name and its quality of service.
///
/// Every topic has exactly one publisher per robot (`max_publishers = 1`): one plant or
/// bridge publishes the state and force topics, one controller the torque, trace and its
/// status. A second publisher is refused by iceoryx2 itself, on top of the start-up claim
/// (see [`crate::claim`]).
pub trait Topic:
    core::fmt::Debug + Copy + Default + iceoryx2::prelude::ZeroCopySend + 'static
{
    /// Service name below the prefix.
    const NAME: &'static str;
    /// Whether publishers also raise an event, so that a reader can block until new data.
    const NOTIFY: bool;
    /// Samples a real-time reader keeps. Those readers all want the newest value, so this is
    /// small; with safe overflow a slow reader loses old samples and the writer never blocks.
    const BUFFER: usize;
    /// Largest buffer any reader may ask for: a recorder that must not lose a sample at
    /// 1 kHz while it writes a file takes this many. Fixed by whoever creates the service.
    const MAX_BUFFER: usize;
}

impl Topic for JointState {
    const NAME: &'static str = "joint_state";
    const NOTIFY: bool = true;
    const BUFFER: usize = 2;
    const MAX_BUFFER: usize = 512;
}
impl Topic for ForceSensor {
    const NAME: &'static str = "force_sensor";
    const NOTIFY: bool = false;
    const BUFFER: usize = 2;
    const MAX_BUFFER: usize = 512;
}
impl Topic for JointTorque {
    const NAME: &'static str = "joint_torque";
    const NOTIFY: bool = true;
    const BUFFER: usize = 2;
    const MAX_BUFFER: usize = 512;
}
impl Topic for ControllerStatus {
    const NAME: &'static str = "controller_status";
    const NOTIFY: bool = false;
    const BUFFER: usize = 1;
    const MAX_BUFFER: usize = 16;
}
impl Topic for PlantStatus {
    const NAME: &'static str = "plant_status";
    const NOTIFY: bool = false;
    const BUFFER: usize = 1;
    const MAX_BUFFER: usize = 16;
}
impl Topic for ControllerTrace {
    const NAME: &'static str = "controller_trace";
    const NOTIFY: bool = false;
    const BUFFER: usize = 512;
    const MAX_BUFFER: usize = 512;
}

/// Longest root plus prefix whose event socket paths fit in a Unix socket address.
pub const MAX_ROOT_AND_PREFIX: usize = 65;

/// Where a robot's services live.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusConfig {
    /// Service prefix (`tdyn` by default): letters, digits, `_`, `-`, `.` and `/`.
    pub prefix: String,
    /// iceoryx2 file-system root, ending in `/` (`/tmp/iceoryx2/` by default).
    pub root: String,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            prefix: DEFAULT_PREFIX.to_string(),
            root: "/tmp/iceoryx2/".to_string(),
        }
    }
}

/// A prefix or root that iceoryx2 cannot use.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum NameError {
    /// The prefix has a character outside the allowed set, or is empty.
    #[error(
        "service prefix {0:?} is not usable: use 1-64 characters from letters, digits, '_', '-', '.', '/'"
    )]
    BadPrefix(String),
    /// The prefix is too long for the iceoryx2 root in use.
    #[error(
        "service prefix {prefix:?} is {len} characters, too long for the iceoryx2 root {root:?}: with that root a prefix has at most {max} characters (iceoryx2's event sockets live at <root><prefix>..., and Unix socket paths are limited to 108 bytes); use a shorter prefix or root"
    )]
    PrefixTooLong {
        /// The prefix.
        prefix: String,
        /// Its length.
        len: usize,
        /// The root.
        root: String,
        /// The longest prefix that works with this root.
        max: usize,
    },
    /// The root is not an absolute path or is too long for a Unix socket path.
    #[error(
        "iceoryx2 root {0:?} is not usable: give an absolute directory of at most 40 characters (Unix socket paths are limited to 108 bytes)"
    )]
    BadRoot(String),
}

impl BusConfig {
    /// A config for `prefix`, with the root taken from [`ROOT_ENV`] when set.
    pub fn new(prefix: &str) -> Result<BusConfig, NameError> {
        let root = std::env::var(ROOT_ENV).unwrap_or_else(|_| "/tmp/iceoryx2/".to_string());
        BusConfig::with_root(prefix, &root)
    }

    /// The prefix from `flag`, else from [`PREFIX_ENV`], else [`DEFAULT_PREFIX`].
    pub fn from_flag_or_env(flag: Option<&str>) -> Result<BusConfig, NameError> {
        let prefix = match flag {
            Some(p) => p.to_string(),
            None => std::env::var(PREFIX_ENV).unwrap_or_else(|_| DEFAULT_PREFIX.to_string()),
        };
        BusConfig::new(&prefix)
    }

    /// A config for `prefix` under an explicit iceoryx2 root.
    pub fn with_root(prefix: &str, root: &str) -> Result<BusConfig, NameError> {
        let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/');
        if prefix.is_empty() || prefix.len() > 64 || !prefix.chars().all(ok_char) {
            return Err(NameError::BadPrefix(prefix.to_string()));
        }
        let mut root = root.to_string();
        if !root.ends_with('/') {
            root.push('/');
        }
        if !root.starts_with('/') || root.len() > 40 {
            return Err(NameError::BadRoot(root));
        }
        // Measured with iceoryx2 0.10: a listener's socket path is the root, the file prefix
        // (`iox2_<prefix>_`), a 30-digit id and `.event`: 107 bytes at most, so root and
        // prefix together may take 65.
        let max = MAX_ROOT_AND_PREFIX - root.len();
        if prefix.len() > max {
            return Err(NameError::PrefixTooLong {
                prefix: prefix.to_string(),
                len: prefix.len(),
                root,
                max,
            });
        }
        Ok(BusConfig {
            prefix: prefix.to_string(),
            root,
        })
    }

    /// Full service name of topic `T`.
    pub fn service_name<T: Topic>(&self) -> String {
        format!("{}/{}", self.prefix, T::NAME)
    }

    /// The iceoryx2 file prefix of this robot: `iox2_` plus the service prefix with `/`
    /// replaced, plus `_`.
    pub fn file_prefix(&self) -> String {
        format!("iox2_{}_", self.prefix.replace('/', "+"))
    }

    /// The iceoryx2 configuration for this robot.
    pub fn iceoryx_config(&self) -> Result<iceoryx2::config::Config, NameError> {
        let mut cfg = iceoryx2::config::Config::default();
        cfg.global.prefix = FileName::new(self.file_prefix().as_bytes())
            .map_err(|_| NameError::BadPrefix(self.prefix.clone()))?;
        let root =
            Path::new(self.root.as_bytes()).map_err(|_| NameError::BadRoot(self.root.clone()))?;
        cfg.global.set_root_path(&root);
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn service_names_live_under_the_prefix() {
        let cfg = BusConfig::with_root("lab/arm1", "/tmp/x").unwrap();
        assert_eq!(cfg.service_name::<JointState>(), "lab/arm1/joint_state");
        assert_eq!(cfg.service_name::<JointTorque>(), "lab/arm1/joint_torque");
        assert_eq!(cfg.file_prefix(), "iox2_lab+arm1_");
        assert_eq!(cfg.root, "/tmp/x/");
        assert!(cfg.iceoryx_config().is_ok());
    }

    #[test]
    fn bad_prefix_and_root_are_refused_with_a_reason() {
        let e = BusConfig::with_root("has space", "/tmp/x").unwrap_err();
        assert!(e.to_string().contains("letters, digits"));
        assert!(BusConfig::with_root("", "/tmp/x").is_err());
        let e = BusConfig::with_root("ok", "relative/dir").unwrap_err();
        assert!(e.to_string().contains("absolute"));
        assert!(BusConfig::with_root("ok", &format!("/tmp/{}", "d".repeat(60))).is_err());
        // The longest prefix that passes works (measured: 51 with the default root).
        assert!(BusConfig::with_root(&"p".repeat(51), "/tmp/iceoryx2/").is_ok());
        let e = BusConfig::with_root(&"p".repeat(52), "/tmp/iceoryx2/").unwrap_err();
        assert!(e.to_string().contains("at most 51 characters"), "{e}");
    }
}
