//! An output folder that is replaced whole or not at all, and held by one run at a time.
//!
//! A run writes into a temporary folder next to its target (`.<name>.tmp-<pid>`) and, when
//! it has a result, [`Staging::commit`] swaps that folder into place (`renameat2` with
//! `RENAME_EXCHANGE`: atomic, so a reader sees the old results or the new, never a mix).
//! A failed run leaves the old results untouched. A lock file next to the target
//! (`.<name>.lock`, `flock`ed) keeps a second run out; the kernel releases it when the holder
//! dies, whatever kills it.
//!
//! Safety of the user's files: a target that exists must be a folder holding only files that
//! runs write (`known_files`), or be empty; anything else is refused, so `--out ~` can never
//! replace a home folder. Old results are removed file by file from that list, never with a
//! recursive delete.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Why an output folder cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum StagingError {
    /// The path does not name a folder (empty, `/`, `..`).
    #[error("{0:?} does not name a folder: give a path such as out/run1")]
    NoName(PathBuf),
    /// The path exists and is not a folder.
    #[error("{0} exists and is not a folder: choose another path")]
    NotAFolder(PathBuf),
    /// The folder holds something runs do not write.
    #[error(
        "{path} holds {example:?}, which tdyn did not write: choose a new or empty folder (tdyn replaces its output folder whole)"
    )]
    ForeignFiles {
        /// The folder.
        path: PathBuf,
        /// One foreign entry.
        example: String,
    },
    /// Another run holds the folder.
    #[error(
        "{path} is in use by another tdyn run ({holder}): wait for it to end, or choose another folder"
    )]
    InUse {
        /// The folder.
        path: PathBuf,
        /// "pid N", or what is known of the holder.
        holder: String,
    },
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// What failed.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> StagingError + '_ {
    move |source| StagingError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The parent folder and the last component of `target`.
fn split(target: &Path) -> Result<(PathBuf, String), StagingError> {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .filter(|n| !n.is_empty() && n != "." && n != "..")
        .ok_or_else(|| StagingError::NoName(target.to_path_buf()))?;
    let parent = match target.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, name))
}

/// Checks, without changing anything, that `target` can receive a run's output: it names a
/// folder, and if it exists it is a folder holding only `known_files` (or nothing).
pub fn check_target(target: &Path, known_files: &[&str]) -> Result<(), StagingError> {
    split(target)?;
    match std::fs::symlink_metadata(target) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(io_err(target)(e)),
        Ok(m) if !m.is_dir() => Err(StagingError::NotAFolder(target.to_path_buf())),
        Ok(_) => {
            for entry in std::fs::read_dir(target).map_err(io_err(target))? {
                let entry = entry.map_err(io_err(target))?;
                let name = entry.file_name().to_string_lossy().to_string();
                let is_file = entry.file_type().is_ok_and(|t| t.is_file());
                if !is_file || !known_files.contains(&name.as_str()) {
                    return Err(StagingError::ForeignFiles {
                        path: target.to_path_buf(),
                        example: name,
                    });
                }
            }
            Ok(())
        }
    }
}

/// The held lock file `.<name>.lock` next to the target.
#[derive(Debug)]
struct Lock {
    path: PathBuf,
    /// Holds the lock while open.
    _file: File,
}

impl Lock {
    /// Takes the lock or says who holds it. The lock file is removed on release, so a
    /// taker checks that the file it locked is still the one at the path (else a holder
    /// removed it in between, and it tries again).
    fn take(path: &Path, target: &Path) -> Result<Lock, StagingError> {
        for _ in 0..100 {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(path)
                .map_err(io_err(path))?;
            // SAFETY: flock on a file descriptor we own.
            let rc = unsafe {
                libc::flock(
                    std::os::fd::AsRawFd::as_raw_fd(&file),
                    libc::LOCK_EX | libc::LOCK_NB,
                )
            };
            if rc != 0 {
                let err = std::io::Error::last_os_error();
                if err.raw_os_error() != Some(libc::EWOULDBLOCK) {
                    return Err(io_err(path)(err));
                }
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                let holder = match text.trim().parse::<u32>() {
                    Ok(pid) => format!("pid {pid}"),
                    Err(_) => "a process that is just starting".to_string(),
                };
                return Err(StagingError::InUse {
                    path: target.to_path_buf(),
                    holder,
                });
            }
            let same = match (file.metadata(), std::fs::metadata(path)) {
                (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
                _ => false,
            };
            if !same {
                continue;
            }
            file.set_len(0).map_err(io_err(path))?;
            file.rewind().map_err(io_err(path))?;
            write!(file, "{}", std::process::id()).map_err(io_err(path))?;
            file.flush().map_err(io_err(path))?;
            return Ok(Lock {
                path: path.to_path_buf(),
                _file: file,
            });
        }
        Err(StagingError::InUse {
            path: target.to_path_buf(),
            holder: "processes that keep taking and releasing it".to_string(),
        })
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        // Remove the file while still holding the lock; `take` copes with the race.
        let _ = std::fs::remove_file(&self.path);
        // `_file` closes after this, which releases the lock.
    }
}

/// A run's temporary output folder, with the lock on its target. Dropping it without
/// [`Staging::commit`] removes the temporary folder and leaves the target as it was.
#[derive(Debug)]
pub struct Staging {
    target: PathBuf,
    tmp: PathBuf,
    known_files: Vec<String>,
    committed: bool,
    // Last: released after the temporary folder is gone.
    _lock: Lock,
}

impl Staging {
    /// Locks `target` and creates the temporary folder next to it (creating the parent
    /// folders if needed). Leftovers of runs that died (`.<name>.tmp-*`, `.<name>.old-*`) are
    /// removed first: under the lock no live run owns them.
    pub fn claim(target: &Path, known_files: &[&str]) -> Result<Staging, StagingError> {
        check_target(target, known_files)?;
        let (parent, name) = split(target)?;
        std::fs::create_dir_all(&parent).map_err(io_err(&parent))?;
        let lock = Lock::take(&parent.join(format!(".{name}.lock")), target)?;
        // Checked again under the lock: another run may have written it meanwhile.
        check_target(target, known_files)?;
        let known: Vec<String> = known_files.iter().map(|s| s.to_string()).collect();
        if let Ok(entries) = std::fs::read_dir(&parent) {
            let tmp_mark = format!(".{name}.tmp-");
            let old_mark = format!(".{name}.old-");
            for e in entries.flatten() {
                let n = e.file_name().to_string_lossy().to_string();
                if n.starts_with(&tmp_mark) || n.starts_with(&old_mark) {
                    remove_output_folder(&e.path(), &known);
                }
            }
        }
        let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
        std::fs::create_dir(&tmp).map_err(io_err(&tmp))?;
        Ok(Staging {
            target: target.to_path_buf(),
            tmp,
            known_files: known,
            committed: false,
            _lock: lock,
        })
    }

    /// The temporary folder to write into.
    pub fn dir(&self) -> &Path {
        &self.tmp
    }

    /// The final folder.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Puts the temporary folder in place of the target, atomically where the file system
    /// allows, and removes the old results. Returns the target.
    pub fn commit(mut self) -> Result<PathBuf, StagingError> {
        let target_exists = std::fs::symlink_metadata(&self.target).is_ok();
        if target_exists {
            if exchange(&self.tmp, &self.target).is_err() {
                // No RENAME_EXCHANGE here (some file systems): move the old folder aside
                // first. A reader may see no folder for a moment, never a mixed one.
                let (parent, name) = split(&self.target)?;
                let old = parent.join(format!(".{name}.old-{}", std::process::id()));
                std::fs::rename(&self.target, &old).map_err(io_err(&self.target))?;
                std::fs::rename(&self.tmp, &self.target).map_err(io_err(&self.target))?;
                remove_output_folder(&old, &self.known_files);
            } else {
                // The old results now sit at the temporary path.
                remove_output_folder(&self.tmp, &self.known_files);
            }
        } else {
            std::fs::rename(&self.tmp, &self.target).map_err(io_err(&self.target))?;
        }
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            remove_output_folder(&self.tmp, &self.known_files);
        }
    }
}

/// Atomically exchanges two paths (Linux `renameat2(RENAME_EXCHANGE)`).
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    let ca = std::ffi::CString::new(a.as_os_str().as_bytes())?;
    let cb = std::ffi::CString::new(b.as_os_str().as_bytes())?;
    // SAFETY: both are valid NUL-terminated paths; AT_FDCWD resolves them like rename(2).
    let rc = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            ca.as_ptr(),
            libc::AT_FDCWD,
            cb.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Removes an output folder: its known files one by one, then the folder if it is empty.
/// Anything else in it stays (and so does the folder), with a warning.
fn remove_output_folder(dir: &Path, known: &[String]) {
    for f in known {
        let _ = std::fs::remove_file(dir.join(f));
    }
    if let Err(e) = std::fs::remove_dir(dir)
        && e.kind() != std::io::ErrorKind::NotFound
    {
        tracing::warn!(
            "{} was left in place: it holds files tdyn did not write ({e})",
            dir.display()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const KNOWN: &[&str] = &["a.csv", "b.json"];

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("tdyn-staging-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().to_string())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn staging_commit_replaces_the_old_results_whole() {
        let root = scratch("commit");
        let target = root.join("out");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("a.csv"), "old").unwrap();
        std::fs::write(target.join("b.json"), "old").unwrap();
        let s = Staging::claim(&target, KNOWN).unwrap();
        std::fs::write(s.dir().join("a.csv"), "new").unwrap();
        assert_eq!(
            std::fs::read_to_string(target.join("a.csv")).unwrap(),
            "old",
            "nothing changes before the commit"
        );
        s.commit().unwrap();
        assert_eq!(
            std::fs::read_to_string(target.join("a.csv")).unwrap(),
            "new"
        );
        assert!(
            !target.join("b.json").exists(),
            "no old file stays beside the new ones"
        );
        assert_eq!(
            entries(&root),
            vec!["out"],
            "no lock, temporary or old folder left"
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn staging_dropped_without_commit_leaves_the_old_results() {
        let root = scratch("discard");
        let target = root.join("out");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("a.csv"), "old").unwrap();
        let s = Staging::claim(&target, KNOWN).unwrap();
        std::fs::write(s.dir().join("b.json"), "new").unwrap();
        drop(s);
        assert_eq!(entries(&target), vec!["a.csv"]);
        assert_eq!(entries(&root), vec!["out"]);
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn staging_refuses_a_held_folder_naming_the_holder() {
        let root = scratch("held");
        let target = root.join("out");
        let first = Staging::claim(&target, KNOWN).unwrap();
        let e = Staging::claim(&target, KNOWN).unwrap_err();
        // flock locks belong to the open file, so a second open in this process conflicts
        // just as another process would.
        assert!(
            e.to_string().contains(&format!(
                "in use by another tdyn run (pid {})",
                std::process::id()
            )),
            "{e}"
        );
        drop(first);
        Staging::claim(&target, KNOWN).expect("free again after release");
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn staging_refuses_folders_with_foreign_files_and_non_folders() {
        let root = scratch("foreign");
        std::fs::write(root.join("thesis.tex"), "precious").unwrap();
        let e = Staging::claim(&root, KNOWN).unwrap_err();
        assert!(
            matches!(e, StagingError::ForeignFiles { ref example, .. } if example == "thesis.tex"),
            "{e}"
        );
        assert!(root.join("thesis.tex").exists());
        let e = check_target(&root.join("thesis.tex"), KNOWN).unwrap_err();
        assert!(matches!(e, StagingError::NotAFolder(_)), "{e}");
        for bad in ["", "/", "..", "a/.."] {
            assert!(
                matches!(
                    check_target(Path::new(bad), KNOWN),
                    Err(StagingError::NoName(_))
                ),
                "{bad:?}"
            );
        }
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn staging_removes_leftovers_of_a_dead_run() {
        let root = scratch("leftover");
        let target = root.join("out");
        let dead = root.join(".out.tmp-999999999");
        std::fs::create_dir(&dead).unwrap();
        std::fs::write(dead.join("a.csv"), "half-written").unwrap();
        let s = Staging::claim(&target, KNOWN).unwrap();
        assert!(!dead.exists());
        drop(s);
        std::fs::remove_dir_all(&root).unwrap();
    }
}
