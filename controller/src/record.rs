//! The run record: one row per control cycle, streamed to a file while the controller runs.
//!
//! The loop never writes: it pushes each row into a preallocated lock-free ring
//! ([`rtrb`], single producer, single consumer) and a normal-priority writer thread drains it
//! into the file. So a record is bounded in memory whatever the task's length, a full ring
//! drops rows (counted) instead of stalling the loop, and a bad `--record` path fails at start,
//! not after the task. `tdyn run` turns a record into `run.csv` and `summary.json`.
//!
//! File format: 8 magic bytes `TDYNREC3`, the [`RecordHeader`] (bincode), then items, each a
//! tag byte and its bincode body: [`RecordRow`]s (tag 1) and, last, the [`LoopSummary`]
//! (tag 2). A record without the summary is from a controller that died mid-run; it still
//! reads, with [`RunRecord::complete`] false. The writer flushes after every batch (every
//! 20 ms), so a controller killed by SIGKILL leaves its rows up to at most that before; every
//! other end (the task, a signal, a lost plant, an error) writes the summary.

use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;

use serde::{Deserialize, Serialize};
use tdyn_protocol::Figures;

use crate::core::types::{MAX_AXES, MAX_JOINTS};

/// One control cycle as the controller saw it. Entries beyond the arm's `dof` (joint arrays)
/// or the task's `axes` (task arrays) are zero.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RecordRow {
    /// Task time [s].
    pub t_s: f64,
    /// `seq` of the joint state used.
    pub state_seq: u64,
    /// Controller mode (`ControllerMode` as u8).
    pub mode: u8,
    /// `command_flags` bits of the published torque.
    pub flags: u32,
    /// Joint positions [rad].
    pub q_rad: [f64; MAX_JOINTS],
    /// Joint velocities [rad/s].
    pub qd_rad_s: [f64; MAX_JOINTS],
    /// Task-space position of the tool, per task axis [m or rad].
    pub x_m: [f64; MAX_AXES],
    /// Desired task-space position [m or rad].
    pub x_d_m: [f64; MAX_AXES],
    /// Sensed force per task axis [N or N m].
    pub f_n: [f64; MAX_AXES],
    /// The sensed wrench as the law used it: force [N] then moment [N m] about the tool
    /// origin, world axes.
    pub wrench_world: [f64; 6],
    /// Desired force per task axis [N or N m].
    pub f_d_n: [f64; MAX_AXES],
    /// Published torque [N m].
    pub tau_nm: [f64; MAX_JOINTS],
    /// Compensator output `H * fc` per task axis.
    pub h_out: [f64; MAX_AXES],
    /// Tool position, world coordinates [m].
    pub tool_position_m: [f64; 3],
    /// Orientation error, world axes [rad].
    pub rot_err_rad: [f64; 3],
}

/// Loop figures of a run (SPEC section 5), as measured by the controller.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopSummary {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles whose work ended after their deadline, plus releases skipped.
    pub deadline_misses: u64,
    /// Longest run of consecutive misses.
    pub max_consecutive_misses: u64,
    /// Cycles without a new joint state.
    pub stale_cycles: u64,
    /// Joint states that arrived but were never used (overwritten by a newer one).
    pub skipped_states: u64,
    /// Releases of the controller's own clock skipped because it woke a period or more late
    /// (`tick = "timer"`; counted in `deadline_misses` too).
    pub skipped_releases: u64,
    /// Times safe mode was entered.
    pub safe_entries: u64,
    /// Cycles in safe mode.
    pub safe_cycles: u64,
    /// Cycles with a saturated torque.
    pub saturated: u64,
    /// Cycles with a rate-limited torque.
    pub rate_limited: u64,
    /// Cycles on which a non-finite torque was replaced.
    pub non_finite_torques: u64,
    /// Cycles with a near-singular Jacobian.
    pub near_singular: u64,
    /// Times the rate limit restarted from the plant's applied torque.
    pub reseeds: u64,
    /// Samples of another plant instance, refused.
    pub foreign_samples: u64,
    /// Plant instances followed after the first.
    pub plant_restarts: u64,
    /// Publishes and waits that failed.
    pub bus_errors: u64,
    /// Cycles that ran on the joint state of the cycle before (`REPEATED_STATE` rows).
    pub repeated_cycles: u64,
    /// Largest lead of task time over the plant's seq [periods] (state clocking: a cycle
    /// without a new state moves task time on one period).
    pub lead_cycles: u64,
    /// Cycles whose force set-point would have pulled on a one-sided contact, clamped to zero.
    pub pull_clamps: u64,
    /// Times contact was lost while a force was commanded (a contact supervisor's count).
    pub contact_losses: u64,
    /// How the loop ended: `task_done`, `stopped` (SIGINT, SIGTERM or SIGHUP),
    /// `plant_lost` (no state for `controller.watchdog.plant_lost_s`) or `bound_elsewhere`
    /// (the plant obeys another controller).
    pub end: String,
    /// The task ran to its end, ended in run mode, and spent at most
    /// `controller.watchdog.max_safe_share` of its cycles in safe mode.
    pub completed_in_run: bool,
    /// Wake-up latency.
    pub wake_latency: Figures,
    /// Compute time (release to publish).
    pub compute: Figures,
    /// Slack to the deadline.
    pub slack: Figures,
    /// Age of the newest joint state at use (real-time plants only).
    pub sample_age: Figures,
    /// Wall time of the loop [s].
    pub wall_s: f64,
    /// Real-time setup warnings.
    pub rt_warnings: Vec<String>,
    /// SCHED_FIFO priority obtained.
    pub rt_priority: Option<i32>,
    /// What the phase lock did (`tick = "locked"` only).
    pub lock: Option<tdyn_rt::LockReport>,
}

/// What a record says about its run before the first row.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecordHeader {
    /// Scenario name.
    pub scenario: String,
    /// Control period [s].
    pub period_s: f64,
    /// `timer` or `state`.
    pub tick: String,
    /// Whether the plant ran in lockstep.
    pub plant_lockstep: bool,
    /// Joints of the arm (entries of the joint arrays in use).
    pub dof: usize,
    /// Task axis names (entries of the task arrays in use).
    pub axes: Vec<String>,
}

/// A whole record, as read back.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// Scenario name.
    pub scenario: String,
    /// Control period [s].
    pub period_s: f64,
    /// `timer` or `state`.
    pub tick: String,
    /// Whether the plant ran in lockstep.
    pub plant_lockstep: bool,
    /// Joints of the arm.
    pub dof: usize,
    /// Task axis names.
    pub axes: Vec<String>,
    /// Rows, one per cycle.
    pub rows: Vec<RecordRow>,
    /// Rows the writer could not keep up with (dropped, counted).
    pub rows_dropped: u64,
    /// Loop figures.
    pub summary: LoopSummary,
    /// The summary was written: the controller ended normally.
    pub complete: bool,
}

/// Errors writing or reading a record file.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// File system.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Encoding.
    #[error("{path}: not a tdyn record ({detail})")]
    Format {
        /// File.
        path: String,
        /// Cause.
        detail: String,
    },
}

/// Magic bytes and version at the head of a record file.
const MAGIC: &[u8; 8] = b"TDYNREC3";
const TAG_ROW: u8 = 1;
const TAG_SUMMARY: u8 = 2;

/// Rows the ring holds: 4 s at 1 kHz, far beyond any writer hiccup.
pub const RING_ROWS: usize = 4096;

fn encode<T: Serialize>(w: &mut impl Write, v: &T) -> Result<(), String> {
    bincode::serde::encode_into_std_write(v, w, bincode::config::standard())
        .map(|_| ())
        .map_err(|e| e.to_string())
}

/// The loop's end of the record: pushing never blocks or allocates.
#[derive(Debug)]
pub struct RecordSink {
    producer: rtrb::Producer<RecordRow>,
    dropped: u64,
}

impl RecordSink {
    /// Hands one row to the writer; a full ring drops it (counted).
    pub fn push(&mut self, row: RecordRow) {
        if self.producer.push(row).is_err() {
            self.dropped += 1;
        }
    }

    /// Rows dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// A record file created at start, not yet written.
#[derive(Debug)]
pub struct RecordFile {
    path: PathBuf,
    out: BufWriter<std::fs::File>,
}

/// The writer thread and its file.
#[derive(Debug)]
pub struct RecordWriter {
    path: PathBuf,
    thread: Option<JoinHandle<Result<BufWriter<std::fs::File>, String>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl RecordWriter {
    /// Creates `path` now, so that a path that cannot be written fails at start, before the
    /// controller waits for a plant or runs a task. Nothing is written yet.
    pub fn create(path: &Path) -> Result<RecordFile, RecordError> {
        let file = std::fs::File::create(path).map_err(|source| RecordError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Ok(RecordFile {
            path: path.to_path_buf(),
            out: BufWriter::new(file),
        })
    }

    /// Writes `header` into `file` and starts the writer thread. Call before the real-time
    /// setup: the thread must run at normal priority, unpinned.
    pub fn start(
        file: RecordFile,
        header: &RecordHeader,
    ) -> Result<(RecordWriter, RecordSink), RecordError> {
        let RecordFile { path, mut out } = file;
        let p = path.display().to_string();
        out.write_all(MAGIC).map_err(|source| RecordError::Io {
            path: p.clone(),
            source,
        })?;
        encode(&mut out, header).map_err(|detail| RecordError::Format {
            path: p.clone(),
            detail,
        })?;
        let (producer, mut consumer) = rtrb::RingBuffer::new(RING_ROWS);
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let done = stop.clone();
        let thread = std::thread::Builder::new()
            .name("tdyn-ctrl-rec".into())
            .spawn(move || -> Result<BufWriter<std::fs::File>, String> {
                loop {
                    let finished = done.load(std::sync::atomic::Ordering::Acquire);
                    let mut wrote = false;
                    while let Ok(row) = consumer.pop() {
                        out.write_all(&[TAG_ROW]).map_err(|e| e.to_string())?;
                        encode(&mut out, &row)?;
                        wrote = true;
                    }
                    // Whole rows reach the file every batch: a killed controller leaves
                    // them (a row cut by the kill is dropped by the reader).
                    if wrote {
                        out.flush().map_err(|e| e.to_string())?;
                    }
                    if finished {
                        return Ok(out);
                    }
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
            })
            .map_err(|source| RecordError::Io { path: p, source })?;
        Ok((
            RecordWriter {
                path,
                thread: Some(thread),
                stop,
            },
            RecordSink {
                producer,
                dropped: 0,
            },
        ))
    }

    /// Drains the ring, appends the summary and closes the file.
    pub fn finish(mut self, summary: &LoopSummary, dropped: u64) -> Result<(), RecordError> {
        let p = self.path.display().to_string();
        self.stop.store(true, std::sync::atomic::Ordering::Release);
        let mut out = self
            .thread
            .take()
            .map(|t| t.join())
            .ok_or_else(|| RecordError::Format {
                path: p.clone(),
                detail: "writer already finished".into(),
            })?
            .map_err(|_| RecordError::Format {
                path: p.clone(),
                detail: "the writer thread panicked".into(),
            })?
            .map_err(|detail| RecordError::Format {
                path: p.clone(),
                detail,
            })?;
        let io = |source| RecordError::Io {
            path: p.clone(),
            source,
        };
        out.write_all(&[TAG_SUMMARY]).map_err(io)?;
        encode(&mut out, &(summary, dropped)).map_err(|detail| RecordError::Format {
            path: p.clone(),
            detail,
        })?;
        out.flush().map_err(|source| RecordError::Io {
            path: p.clone(),
            source,
        })
    }
}

impl Drop for RecordWriter {
    /// A writer dropped without [`RecordWriter::finish`] (an error path, a panic) still
    /// drains its ring into the file: the rows survive, without the summary.
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Release);
        if let Some(t) = self.thread.take()
            && let Ok(Ok(mut out)) = t.join()
        {
            let _ = out.flush();
        }
    }
}

impl RunRecord {
    /// Reads a record written by [`RecordWriter`]. A record cut short (the controller died)
    /// reads up to its last whole row, with `complete` false.
    pub fn read(path: &Path) -> Result<RunRecord, RecordError> {
        let p = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|source| RecordError::Io {
            path: p.clone(),
            source,
        })?;
        let mut r = BufReader::new(file);
        let fmt = |detail: String| RecordError::Format {
            path: p.clone(),
            detail,
        };
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic)
            .map_err(|_| fmt("too short".into()))?;
        if &magic != MAGIC {
            return Err(fmt(
                "bad magic: not written by this tdyn version's controller".into(),
            ));
        }
        let cfg = bincode::config::standard();
        let header: RecordHeader =
            bincode::serde::decode_from_std_read(&mut r, cfg).map_err(|e| fmt(e.to_string()))?;
        let mut rec = RunRecord {
            scenario: header.scenario,
            period_s: header.period_s,
            tick: header.tick,
            plant_lockstep: header.plant_lockstep,
            dof: header.dof,
            axes: header.axes,
            ..RunRecord::default()
        };
        let mut tag = [0u8; 1];
        while r.read_exact(&mut tag).is_ok() {
            match tag[0] {
                TAG_ROW => match bincode::serde::decode_from_std_read(&mut r, cfg) {
                    Ok(row) => rec.rows.push(row),
                    Err(_) => break,
                },
                TAG_SUMMARY => {
                    let (summary, dropped): (LoopSummary, u64) =
                        bincode::serde::decode_from_std_read(&mut r, cfg)
                            .map_err(|e| fmt(e.to_string()))?;
                    rec.summary = summary;
                    rec.rows_dropped = dropped;
                    rec.complete = true;
                    break;
                }
                other => return Err(fmt(format!("unknown item tag {other}"))),
            }
        }
        Ok(rec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_streams_through_a_file_and_a_cut_one_still_reads() {
        let dir = std::env::temp_dir().join(format!("tdyn-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("r.bin");
        let header = RecordHeader {
            scenario: "t".into(),
            period_s: 1e-3,
            tick: "state".into(),
            plant_lockstep: true,
            dof: 2,
            axes: vec!["y".into(), "z".into()],
        };
        let file = RecordWriter::create(&path).unwrap();
        let (writer, mut sink) = RecordWriter::start(file, &header).unwrap();
        for k in 0..10_000u64 {
            let mut row = RecordRow {
                t_s: k as f64 * 1e-3,
                state_seq: k,
                ..Default::default()
            };
            row.f_n[1] = -99.5;
            sink.push(row);
            if k % 1000 == 0 {
                std::thread::sleep(std::time::Duration::from_millis(30));
            }
        }
        let summary = LoopSummary {
            cycles: 10_000,
            ..Default::default()
        };
        writer.finish(&summary, sink.dropped()).unwrap();
        let rec = RunRecord::read(&path).unwrap();
        assert!(rec.complete);
        assert_eq!(rec.rows.len() as u64 + rec.rows_dropped, 10_000);
        assert_eq!(rec.summary.cycles, 10_000);
        assert_eq!(rec.axes, vec!["y", "z"]);
        assert_eq!(rec.rows[5].f_n[1], -99.5);
        // Cut in the middle of the rows: what is whole still reads.
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let cut = RunRecord::read(&path).unwrap();
        assert!(!cut.complete && !cut.rows.is_empty());
        std::fs::write(&path, b"garbage!").unwrap();
        assert!(
            RunRecord::read(&path)
                .unwrap_err()
                .to_string()
                .contains("not a tdyn record")
        );
        // A path that cannot be written fails at start, before any run.
        let bad = dir.join("no/such/dir/r.bin");
        assert!(RecordWriter::create(&bad).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
