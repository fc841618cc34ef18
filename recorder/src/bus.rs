//! Recording a running robot from its bus: a drain thread and a writer thread, both at normal
//! priority, in whatever process runs them (`tdyn record`, `tdyn run --mcap`).
//!
//! - The **drain** thread holds one subscriber per topic with the largest buffer the topic
//!   allows ([`Topic::MAX_BUFFER`], 512 samples: half a second at 1 kHz, 5 ms of a lockstep
//!   run at 100x real time) and empties them every [`DRAIN_PERIOD`] while samples come fast,
//!   every [`DRAIN_PERIOD_IDLE`] once they come at 1 kHz ([`next_period`]), handing the
//!   samples on in batches. It does nothing else, so that no file write or compression ever delays it.
//! - The **writer** thread encodes, writes ([`Recording::write`]) and ends a chunk every
//!   [`FLUSH_EVERY_S`].
//!
//! The robot's publishers are untouched: every service has safe overflow, so a subscriber
//! that falls behind loses its own oldest samples (counted as gaps through `seq`) and never
//! slows a publisher; the controller's own subscribers keep their small buffers.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tdyn_protocol::names::Topic;
use tdyn_protocol::{
    Bus, BusConfig, ControllerStatus, ControllerTrace, ForceSensor, JointState, JointTorque,
    PlantStatus,
};

use crate::recording::{
    FLUSH_EVERY_S, RecordError, Recording, RecordingOptions, RecordingSummary, Sample,
    process_cpu_s, thread_cpu_s,
};
use crate::seq::TopicCounts;

/// How often the drain thread empties the subscribers. A 512-sample buffer lasts 5 ms at the
/// 100 kHz a lockstep run reaches here, so this leaves room for scheduling delays of a few
/// milliseconds; at 1 kHz it is half a second.
pub const DRAIN_PERIOD: Duration = Duration::from_micros(500);

/// The drain period at real-time rates: 2 samples per topic per drain at 1 kHz (a 512-sample
/// buffer would last 0.5 s), a quarter of the wake-ups; a lockstep run starting meanwhile
/// fills 200 of 512 before the next drain, which then goes back to [`DRAIN_PERIOD`].
pub const DRAIN_PERIOD_IDLE: Duration = Duration::from_millis(2);

/// Samples of one topic in one drain above which the drain hurries ([`DRAIN_PERIOD`]), and
/// below which, for [`CALM_DRAINS`] drains in a row, it relaxes ([`DRAIN_PERIOD_IDLE`]).
const BUSY_FILL: usize = 16;
const CALM_FILL: usize = 4;
const CALM_DRAINS: u32 = 50;

/// The next drain period from the largest number of samples one topic gave in this drain
/// (`fill`) and the count of calm drains before it.
pub fn next_period(fill: usize, calm: &mut u32, now: Duration) -> Duration {
    if fill > BUSY_FILL {
        *calm = 0;
        return DRAIN_PERIOD;
    }
    if fill <= CALM_FILL {
        *calm = calm.saturating_add(1);
    } else {
        *calm = 0;
    }
    if *calm >= CALM_DRAINS {
        DRAIN_PERIOD_IDLE
    } else {
        now
    }
}

/// The subscribers of every topic.
struct Subs {
    state: tdyn_protocol::Sub<JointState>,
    force: tdyn_protocol::Sub<ForceSensor>,
    torque: tdyn_protocol::Sub<JointTorque>,
    trace: tdyn_protocol::Sub<ControllerTrace>,
    cstatus: tdyn_protocol::Sub<ControllerStatus>,
    pstatus: tdyn_protocol::Sub<PlantStatus>,
}

impl Subs {
    fn open(bus: &Bus) -> Result<Subs, tdyn_protocol::BusError> {
        Ok(Subs {
            state: bus.subscriber_with_buffer::<JointState>(JointState::MAX_BUFFER)?,
            force: bus.subscriber_with_buffer::<ForceSensor>(ForceSensor::MAX_BUFFER)?,
            torque: bus.subscriber_with_buffer::<JointTorque>(JointTorque::MAX_BUFFER)?,
            trace: bus.subscriber_with_buffer::<ControllerTrace>(ControllerTrace::MAX_BUFFER)?,
            cstatus: bus
                .subscriber_with_buffer::<ControllerStatus>(ControllerStatus::MAX_BUFFER)?,
            pstatus: bus.subscriber_with_buffer::<PlantStatus>(PlantStatus::MAX_BUFFER)?,
        })
    }

    /// Empties every queue into `batch`. Force before state: a plant publishes the force of
    /// a cycle just before its state, so the file keeps that order. A queue that held its
    /// whole buffer may have overflowed since the last drain (the only way a safe-overflow
    /// queue loses a sample): marked in `batch.full`. Returns the largest number of samples
    /// one topic gave.
    fn drain(&self, batch: &mut Batch) -> Result<usize, tdyn_protocol::BusError> {
        let out = &mut batch.samples;
        let force = self.force.take_each(|s| out.push(Sample::Force(*s)))?;
        let state = self.state.take_each(|s| out.push(Sample::JointState(*s)))?;
        let torque = self.torque.take_each(|s| out.push(Sample::Torque(*s)))?;
        let trace = self.trace.take_each(|s| out.push(Sample::Trace(*s)))?;
        let cstatus = self
            .cstatus
            .take_each(|s| out.push(Sample::ControllerStatus(*s)))?;
        let pstatus = self
            .pstatus
            .take_each(|s| out.push(Sample::PlantStatus(*s)))?;
        // In the order of TOPICS.
        batch.full = [
            state >= JointState::MAX_BUFFER,
            force >= ForceSensor::MAX_BUFFER,
            torque >= JointTorque::MAX_BUFFER,
            trace >= ControllerTrace::MAX_BUFFER,
            cstatus >= ControllerStatus::MAX_BUFFER,
            pstatus >= PlantStatus::MAX_BUFFER,
        ];
        Ok(force.max(state).max(torque).max(trace))
    }
}

/// What one drain took.
#[derive(Default)]
struct Batch {
    samples: Vec<Sample>,
    /// Per topic (order of [`crate::TOPICS`]): its queue was full.
    full: [bool; 6],
}

/// A recorder running in this process. Stop it with [`Recorder::stop`]; dropping it stops it
/// too (and throws the summary away).
#[derive(Debug)]
pub struct Recorder {
    stop: Arc<AtomicBool>,
    drain: Option<JoinHandle<Result<f64, String>>>,
    writer: Option<JoinHandle<Result<RecordingSummary, RecordError>>>,
    progress: Arc<std::sync::Mutex<[TopicCounts; 6]>>,
    received: Arc<AtomicU64>,
    live_port: Option<u16>,
    started: Instant,
}

impl Recorder {
    /// Creates the recording (the file, the live server), subscribes to every topic of the
    /// robot of `bus`, and returns once the subscribers exist: everything a publisher sends
    /// from then on reaches the recording (a robot started after this call is recorded from
    /// its first sample).
    pub fn start(bus: &BusConfig, opts: &RecordingOptions) -> Result<Recorder, RecordError> {
        let recording = Recording::create(opts)?;
        let live_port = recording.live_port();
        let stop = Arc::new(AtomicBool::new(false));
        let progress = Arc::new(std::sync::Mutex::new([TopicCounts::default(); 6]));
        let received = Arc::new(AtomicU64::new(0));
        let (tx, rx) = mpsc::channel::<Batch>();
        let (ready_tx, ready_rx) = mpsc::channel::<Result<(), RecordError>>();
        let started = Instant::now();

        let cfg = bus.clone();
        let stop_d = stop.clone();
        let received_d = received.clone();
        let fifo = opts.lockstep_drain_fifo;
        let drain = std::thread::Builder::new()
            .name("tdyn-rec-drain".into())
            .spawn(move || -> Result<f64, String> {
                raise_drain_priority(fifo);
                // Ports of iceoryx2's ipc service are not Send: created in this thread.
                let opened = Bus::open("tdyn-record", &cfg)
                    .and_then(|bus| Subs::open(&bus).map(|subs| (bus, subs)));
                let (_bus, subs) = match opened {
                    Ok(v) => {
                        let _ = ready_tx.send(Ok(()));
                        v
                    }
                    Err(e) => {
                        let msg = e.to_string();
                        let _ = ready_tx.send(Err(e.into()));
                        return Err(msg);
                    }
                };
                let mut period = DRAIN_PERIOD;
                let mut calm = 0;
                loop {
                    let last = stop_d.load(Ordering::Acquire);
                    let mut batch = Batch::default();
                    let fill = subs.drain(&mut batch).map_err(|e| e.to_string())?;
                    period = next_period(fill, &mut calm, period);
                    received_d.fetch_add(batch.samples.len() as u64, Ordering::Relaxed);
                    if !batch.samples.is_empty() && tx.send(batch).is_err() {
                        return Err("the writer thread ended early".into());
                    }
                    if last {
                        return Ok(thread_cpu_s());
                    }
                    std::thread::sleep(period);
                }
            })
            .map_err(|e| RecordError::Thread("drain", e.to_string()))?;

        let progress_w = progress.clone();
        let writer = std::thread::Builder::new()
            .name("tdyn-rec-write".into())
            .spawn(move || write_loop(recording, rx, &progress_w))
            .map_err(|e| RecordError::Thread("writer", e.to_string()))?;

        let rec = Recorder {
            stop,
            drain: Some(drain),
            writer: Some(writer),
            progress,
            received,
            live_port,
            started,
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(rec),
            Ok(Err(e)) => {
                // Nothing was recorded: leave no empty file behind.
                drop(rec);
                if let Some(out) = &opts.out {
                    let _ = std::fs::remove_file(out);
                }
                Err(e)
            }
            Err(_) => Err(RecordError::Thread(
                "drain",
                "it ended before subscribing".into(),
            )),
        }
    }

    /// Counts per topic written so far (for a progress line).
    pub fn progress(&self) -> [TopicCounts; 6] {
        *self.progress.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Samples of any topic received so far (at once, unlike [`Recorder::progress`]): zero
    /// means no process publishes on the prefix.
    pub fn received(&self) -> u64 {
        self.received.load(Ordering::Relaxed)
    }

    /// The live server's port, when it runs.
    pub fn live_port(&self) -> Option<u16> {
        self.live_port
    }

    /// Whether a thread of the recorder has ended on its own (an error): the caller should
    /// stop it to learn why.
    pub fn failed(&self) -> bool {
        self.drain.as_ref().is_some_and(|d| d.is_finished())
            || self.writer.as_ref().is_some_and(|w| w.is_finished())
    }

    /// Drains what is still queued, closes the file cleanly (index, summary, footer) and
    /// returns what was recorded.
    pub fn stop(mut self) -> Result<RecordingSummary, RecordError> {
        self.finish()
    }

    fn finish(&mut self) -> Result<RecordingSummary, RecordError> {
        self.stop.store(true, Ordering::Release);
        let drain = self
            .drain
            .take()
            .map(|d| d.join())
            .ok_or_else(|| RecordError::Thread("drain", "stopped twice".into()))?;
        let writer = self
            .writer
            .take()
            .map(|w| w.join())
            .ok_or_else(|| RecordError::Thread("writer", "stopped twice".into()))?;
        let mut summary =
            writer.map_err(|_| RecordError::Thread("writer", "panicked".into()))??;
        let drain_cpu = drain
            .map_err(|_| RecordError::Thread("drain", "panicked".into()))?
            .map_err(|e| RecordError::Thread("drain", e))?;
        summary.threads_cpu_s += drain_cpu;
        summary.wall_s = self.started.elapsed().as_secs_f64();
        summary.process_cpu_s = process_cpu_s();
        Ok(summary)
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.drain.is_some() {
            let _ = self.finish();
        }
    }
}

/// Nice value of the drain thread where the system allows it (root or CAP_SYS_NICE).
pub const DRAIN_NICE: i32 = -10;

/// Gives the drain thread a larger share of the normal scheduler: still not real time (a
/// SCHED_FIFO loop preempts it at once), but a build or another busy process on the same
/// CPUs holds it off less. With `fifo` (a lockstep run, where nothing is real time and the
/// robot runs about 100x faster than real time, filling 512 samples in 5 ms), SCHED_FIFO
/// priority 1 instead: below any real-time loop, above every normal process. Where the
/// system refuses, it keeps the default (counted gaps say whether that mattered).
fn raise_drain_priority(fifo: bool) {
    // SAFETY: gettid has no preconditions; setpriority and sched_setscheduler on our own
    // thread id only change this thread (Linux applies both to a single thread).
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::pid_t;
        let param = libc::sched_param { sched_priority: 1 };
        if !(fifo && libc::sched_setscheduler(tid, libc::SCHED_FIFO, &param) == 0) {
            libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, DRAIN_NICE);
        }
    }
}

fn write_loop(
    mut recording: Recording,
    rx: mpsc::Receiver<Batch>,
    progress: &std::sync::Mutex<[TopicCounts; 6]>,
) -> Result<RecordingSummary, RecordError> {
    let flush_every = Duration::from_secs_f64(FLUSH_EVERY_S);
    let mut last_flush = Instant::now();
    loop {
        match rx.recv_timeout(flush_every) {
            Ok(batch) => {
                for s in &batch.samples {
                    recording.write(s, batch.full[s.topic()]);
                }
            }
            // The drain thread ended (stopped or failed): everything it sent is written.
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
        }
        if last_flush.elapsed() >= flush_every {
            recording.flush()?;
            *progress.lock().unwrap_or_else(|p| p.into_inner()) = recording.counts();
            last_flush = Instant::now();
        }
    }
    let summary = RecordingSummary {
        threads_cpu_s: thread_cpu_s(),
        ..RecordingSummary::default()
    };
    recording.close(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_drain_hurries_at_once_and_relaxes_only_after_a_calm_run() {
        let mut calm = 0;
        let mut p = DRAIN_PERIOD;
        for _ in 0..CALM_DRAINS - 1 {
            p = next_period(2, &mut calm, p);
            assert_eq!(p, DRAIN_PERIOD);
        }
        p = next_period(1, &mut calm, p);
        assert_eq!(p, DRAIN_PERIOD_IDLE, "1 kHz: relaxed");
        // A fill in between keeps the current period; a burst hurries at once.
        assert_eq!(next_period(8, &mut calm, p), DRAIN_PERIOD_IDLE);
        assert_eq!(next_period(200, &mut calm, p), DRAIN_PERIOD);
        assert_eq!(calm, 0);
    }
}
