//! The run record: one row per control cycle, kept in memory preallocated for the whole
//! task (so recording never allocates in the loop) and written once at exit with bincode.
//! `tdyn run` turns it into `run.csv` and `summary.json`.

use serde::{Deserialize, Serialize};
use tdyn_protocol::Figures;

/// One control cycle as the controller saw it.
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
    pub q_rad: [f64; 2],
    /// Joint velocities [rad/s].
    pub qd_rad_s: [f64; 2],
    /// Tip position [m] (y, z).
    pub x_m: [f64; 2],
    /// Desired tip position [m].
    pub x_d_m: [f64; 2],
    /// Sensed force [N].
    pub f_n: [f64; 2],
    /// Desired force [N].
    pub f_d_n: [f64; 2],
    /// Published torque [N m].
    pub tau_nm: [f64; 2],
    /// Compensator output `H * fc` [m/s^2].
    pub h_out: [f64; 2],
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
}

/// What a run leaves behind.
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
    /// Rows, one per cycle (up to the preallocated capacity).
    pub rows: Vec<RecordRow>,
    /// Rows that did not fit the preallocated capacity.
    pub rows_dropped: u64,
    /// Loop figures.
    pub summary: LoopSummary,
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
const MAGIC: &[u8; 8] = b"TDYNREC1";

impl RunRecord {
    /// Writes the record to `path` (bincode, after an 8-byte magic).
    pub fn write(&self, path: &std::path::Path) -> Result<(), RecordError> {
        let p = path.display().to_string();
        let mut bytes = MAGIC.to_vec();
        let body =
            bincode::serde::encode_to_vec(self, bincode::config::standard()).map_err(|e| {
                RecordError::Format {
                    path: p.clone(),
                    detail: e.to_string(),
                }
            })?;
        bytes.extend_from_slice(&body);
        std::fs::write(path, bytes).map_err(|source| RecordError::Io { path: p, source })
    }

    /// Reads a record written by [`RunRecord::write`].
    pub fn read(path: &std::path::Path) -> Result<RunRecord, RecordError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
            path: p.clone(),
            source,
        })?;
        if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
            return Err(RecordError::Format {
                path: p,
                detail: "bad magic".into(),
            });
        }
        let (rec, _) =
            bincode::serde::decode_from_slice(&bytes[MAGIC.len()..], bincode::config::standard())
                .map_err(|e| RecordError::Format {
                path: p,
                detail: e.to_string(),
            })?;
        Ok(rec)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_round_trips_through_a_file() {
        let mut rec = RunRecord {
            scenario: "t".into(),
            period_s: 1e-3,
            tick: "state".into(),
            ..Default::default()
        };
        rec.rows.push(RecordRow {
            t_s: 0.5,
            state_seq: 7,
            f_n: [0.0, -99.5],
            ..Default::default()
        });
        rec.summary.cycles = 1;
        let dir = std::env::temp_dir().join(format!("tdyn-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("r.bin");
        rec.write(&path).unwrap();
        assert_eq!(RunRecord::read(&path).unwrap(), rec);
        std::fs::write(&path, b"garbage").unwrap();
        assert!(
            RunRecord::read(&path)
                .unwrap_err()
                .to_string()
                .contains("not a tdyn record")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
