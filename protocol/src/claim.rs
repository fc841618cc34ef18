//! One commanding controller and one plant per robot: a process claims its role on a prefix
//! before it opens any port, and a second claimant is refused with a message that names the
//! running one.
//!
//! A claim is an exclusive `flock` on `<root>tdyn/<file prefix><role>.lock`, held for the
//! life of the process. The kernel drops the lock when the holder dies (even by SIGKILL), so
//! a dead holder never blocks its successor: that is the takeover path after a crash. The
//! file holds the holder's pid, program and start time, for the refusal message. A holder
//! removes the file when it releases the claim (so short-lived prefixes leave nothing
//! behind); a claimant checks after locking that the file it locked is still the one at the
//! path, so a removal racing with its open cannot give the role to two processes.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::os::unix::io::AsRawFd;
use std::path::PathBuf;

use crate::names::BusConfig;

/// The roles of which a robot has exactly one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The commanding controller.
    Controller,
    /// The plant: plant-sim or a bridge to real drives.
    Plant,
}

impl Role {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Role::Controller => "controller",
            Role::Plant => "plant",
        }
    }
}

/// A claim that could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum ClaimError {
    /// Another live process holds the role.
    #[error(
        "another {role} is running on prefix {prefix:?}: {holder}; a robot has one {role}: stop that one first, or use another --prefix"
    )]
    Held {
        /// The role.
        role: &'static str,
        /// The robot's prefix.
        prefix: String,
        /// Who holds it (pid, program, since when), as its claim file says.
        holder: String,
    },
    /// The claim file cannot be created or locked.
    #[error("cannot claim the {role} role of prefix {prefix:?} ({path}): {reason}")]
    Io {
        /// The role.
        role: &'static str,
        /// The robot's prefix.
        prefix: String,
        /// The claim file.
        path: String,
        /// What went wrong and what to do.
        reason: String,
    },
}

/// A held claim; dropping it (or the process ending) releases the role.
#[derive(Debug)]
pub struct Claim {
    file: File,
    path: PathBuf,
    role: Role,
}

impl Drop for Claim {
    fn drop(&mut self) {
        // Removed while still locked: a claimant that opened the old file sees, after its
        // lock, that the path no longer names it, and tries again.
        let _ = std::fs::remove_file(&self.path);
        // SAFETY: our own open descriptor.
        unsafe { libc::flock(self.file.as_raw_fd(), libc::LOCK_UN) };
    }
}

impl Claim {
    /// Claims `role` on the robot of `cfg`, or says who holds it.
    pub fn acquire(cfg: &BusConfig, role: Role) -> Result<Claim, ClaimError> {
        let dir = PathBuf::from(format!("{}tdyn", cfg.root));
        let path = dir.join(format!("{}{}.lock", cfg.file_prefix(), role.name()));
        let io = |reason: String| ClaimError::Io {
            role: role.name(),
            prefix: cfg.prefix.clone(),
            path: path.display().to_string(),
            reason,
        };
        let permission = |e: &std::io::Error| {
            if e.kind() == std::io::ErrorKind::PermissionDenied {
                "permission denied: another user owns this robot's files; run every tdyn process of one robot under the same account (see deploy/systemd/README.md)".to_string()
            } else {
                format!("{e}; check that the iceoryx2 root {} is writable", cfg.root)
            }
        };
        if !dir.is_dir() {
            std::fs::create_dir_all(&dir).map_err(|e| io(permission(&e)))?;
            // Owner and group only, like iceoryx2's own folders.
            let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o750));
        }
        let mut file = loop {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .mode(0o600)
                .open(&path)
                .map_err(|e| io(permission(&e)))?;
            // SAFETY: a valid open descriptor; flock has no memory effects.
            let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
            if rc != 0 {
                let err = std::io::Error::last_os_error();
                if err.raw_os_error() == Some(libc::EWOULDBLOCK) {
                    let mut holder = String::new();
                    let _ = file.read_to_string(&mut holder);
                    let holder = holder.trim();
                    return Err(ClaimError::Held {
                        role: role.name(),
                        prefix: cfg.prefix.clone(),
                        holder: if holder.is_empty() {
                            "a process that is still starting".to_string()
                        } else {
                            holder.to_string()
                        },
                    });
                }
                return Err(io(format!("flock failed: {err}")));
            }
            // The previous holder may have removed the file between our open and our lock:
            // then we locked an orphan, and must lock the file that is at the path now.
            let same = match (file.metadata(), std::fs::metadata(&path)) {
                (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
                _ => false,
            };
            if same {
                break file;
            }
        };
        let exe = std::env::current_exe()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|_| "?".to_string());
        let since = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let text = format!(
            "pid {} ({exe}), holding since unix time {since}\n",
            std::process::id()
        );
        file.set_len(0)
            .and_then(|_| file.rewind())
            .and_then(|_| file.write_all(text.as_bytes()))
            .map_err(|e| io(format!("cannot write the claim file: {e}")))?;
        Ok(Claim { file, path, role })
    }

    /// The claim file.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// The role held.
    pub fn role(&self) -> Role {
        self.role
    }
}

/// A new instance id: random, non-zero (0 means "none" on the wire). Call once per process
/// at start-up.
pub fn new_instance_id() -> u64 {
    let mut v = 0u64;
    // SAFETY: getrandom writes at most 8 bytes into `v`.
    let n = unsafe { libc::getrandom((&mut v as *mut u64).cast(), 8, 0) };
    if n != 8 {
        // No entropy source: pid and time still tell processes apart.
        v = (u64::from(std::process::id()) << 32)
            ^ std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(1, |d| d.as_nanos() as u64);
    }
    v.max(1)
}

/// Who holds `role` on the robot of `cfg` right now (the claim file's text), if its process
/// is alive. For displays only (`tdyn status`): it does not touch the lock, so it can never
/// make a starting process fail.
pub fn holder(cfg: &BusConfig, role: Role) -> Option<String> {
    let path = PathBuf::from(format!(
        "{}tdyn/{}{}.lock",
        cfg.root,
        cfg.file_prefix(),
        role.name()
    ));
    let text = std::fs::read_to_string(path).ok()?;
    let pid: u32 = text
        .strip_prefix("pid ")?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    std::path::Path::new(&format!("/proc/{pid}"))
        .exists()
        .then(|| text.trim().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_claim_is_refused_naming_the_holder_and_a_released_one_is_free() {
        let root = format!("/tmp/tdyn-claim-{}/", std::process::id());
        let cfg = BusConfig::with_root("claimtest", &root).unwrap();
        let first = Claim::acquire(&cfg, Role::Controller).unwrap();
        // flock is per open file description: a second open in the same process conflicts
        // just as another process would.
        let err = Claim::acquire(&cfg, Role::Controller).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("another controller is running on prefix \"claimtest\"")
                && msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        assert!(holder(&cfg, Role::Controller).is_some());
        // The other role is independent.
        let plant = Claim::acquire(&cfg, Role::Plant).unwrap();
        drop(first);
        let again = Claim::acquire(&cfg, Role::Controller).unwrap();
        let path = again.path().to_path_buf();
        drop((again, plant));
        assert!(!path.exists(), "a released claim leaves no file behind");
        let _ = std::fs::remove_dir_all(&root);
    }
}
