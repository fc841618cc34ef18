//! One recording: the Foxglove channels of a robot, an MCAP file and/or the live WebSocket
//! server behind them, the log time of each sample, and the completeness counts.
//!
//! Not for a real-time thread: writing encodes, takes the SDK's lock and may write to the
//! file. The bus recorder ([`crate::bus`]) feeds it from a writer thread of its own.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use foxglove::{Channel, ChannelBuilder, Context, McapWriterHandle, RawChannel, Schema};
use serde::{Deserialize, Serialize};
use tdyn_protocol::{
    ControllerStatus, ControllerTrace, ForceSensor, JointState, JointTorque, PlantStatus,
    plant_flags,
};

use crate::scene::{self, ArmModel, Events};
use crate::schema::{self, CHANNELS};
use crate::seq::{Seen, SeqTracker, TopicCounts};

/// One sample of any topic of a robot.
#[derive(Debug, Clone, Copy)]
pub enum Sample {
    /// joint_state.
    JointState(JointState),
    /// force_sensor.
    Force(ForceSensor),
    /// joint_torque.
    Torque(JointTorque),
    /// controller_trace.
    Trace(ControllerTrace),
    /// controller_status.
    ControllerStatus(ControllerStatus),
    /// plant_status.
    PlantStatus(PlantStatus),
}

/// The iceoryx2 topics, in the order of [`RecordingSummary::topics`].
pub const TOPICS: [&str; 6] = [
    "joint_state",
    "force_sensor",
    "joint_torque",
    "controller_trace",
    "controller_status",
    "plant_status",
];

impl Sample {
    /// Index of its topic in [`TOPICS`].
    pub fn topic(&self) -> usize {
        match self {
            Sample::JointState(_) => 0,
            Sample::Force(_) => 1,
            Sample::Torque(_) => 2,
            Sample::Trace(_) => 3,
            Sample::ControllerStatus(_) => 4,
            Sample::PlantStatus(_) => 5,
        }
    }

    /// (publisher instance id, seq): what completeness is judged on.
    fn seq_key(&self) -> (u64, u64) {
        match self {
            Sample::JointState(s) => (s.plant_id, s.seq),
            Sample::Force(s) => (s.plant_id, s.seq),
            Sample::Torque(s) => (s.controller_id, s.seq),
            Sample::Trace(s) => (0, s.seq),
            Sample::ControllerStatus(s) => (s.controller_id, s.seq),
            Sample::PlantStatus(s) => (s.plant_id, s.seq),
        }
    }
}

/// Errors of a recording. Messages say what to do.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The output file cannot be created.
    #[error("cannot create {path}: {reason}")]
    Create {
        /// The file.
        path: String,
        /// Why, and what to do.
        reason: String,
    },
    /// Writing or closing the MCAP file failed.
    #[error("writing {path} failed: {reason}")]
    Write {
        /// The file.
        path: String,
        /// The cause.
        reason: String,
    },
    /// The live server could not start.
    #[error("cannot serve the Foxglove WebSocket on {addr}: {reason}")]
    Live {
        /// host:port asked for.
        addr: String,
        /// Why, and what to do.
        reason: String,
    },
    /// The robot's bus could not be opened.
    #[error(transparent)]
    Bus(#[from] tdyn_protocol::BusError),
    /// A record file to convert could not be read.
    #[error(transparent)]
    Record(#[from] tdyn_controller::record::RecordError),
    /// A thread of the recorder failed.
    #[error("the recorder's {0} thread failed: {1}")]
    Thread(&'static str, String),
}

/// Where the live WebSocket server listens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveAddr {
    /// Host or IP address to bind (`127.0.0.1` for this machine only, `0.0.0.0` for all).
    pub host: String,
    /// TCP port; 0 lets the system choose (the chosen one is in [`Recording::live_port`]).
    pub port: u16,
}

impl std::fmt::Display for LiveAddr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.host, self.port)
    }
}

impl std::str::FromStr for LiveAddr {
    type Err = String;
    fn from_str(s: &str) -> Result<LiveAddr, String> {
        let (host, port) = s
            .rsplit_once(':')
            .ok_or_else(|| format!("{s:?} is not ADDR:PORT: give for example 127.0.0.1:8765"))?;
        let port = port
            .parse::<u16>()
            .map_err(|_| format!("{s:?}: the port {port:?} is not a number from 0 to 65535"))?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() {
            return Err(format!(
                "{s:?}: no address before the port: give for example 127.0.0.1:{port}"
            ));
        }
        Ok(LiveAddr {
            host: host.to_string(),
            port,
        })
    }
}

/// What to record to.
#[derive(Debug, Clone, Default)]
pub struct RecordingOptions {
    /// The MCAP file to create (must not exist yet).
    pub out: Option<PathBuf>,
    /// Serve the Foxglove WebSocket protocol there.
    pub live: Option<LiveAddr>,
    /// Joint names for `/joint_states` (default: the arm's, else `q1`, `q2`, ...).
    pub joint_names: Vec<String>,
    /// The arm's model and task axes: with it the recording has `/tf`, `/robot` and the tool's
    /// poses ([`crate::scene`]).
    pub arm: Option<ArmModel>,
    /// Key-value pairs for the file's `tdyn` metadata record (prefix, scenario, axes...).
    pub metadata: BTreeMap<String, String>,
    /// The robot runs in lockstep (faster than real time, nothing real time to protect):
    /// the bus recorder's drain thread takes SCHED_FIFO 1 where allowed (see
    /// [`crate::bus`]). Never for a real-time robot.
    pub lockstep_drain_fifo: bool,
}

/// What a recording wrote, per topic.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecordingSummary {
    /// The MCAP file, if one was written.
    pub file: Option<PathBuf>,
    /// Its size [bytes].
    pub file_bytes: u64,
    /// Counts per topic, by iceoryx2 topic name (see [`TOPICS`]).
    pub topics: BTreeMap<String, TopicCounts>,
    /// Messages written per channel (every channel, `/joint_states` included).
    pub channels: BTreeMap<String, u64>,
    /// Messages written in all channels.
    pub messages: u64,
    /// Samples the recorder lost in all (sum of the topics' gaps).
    pub gaps: u64,
    /// Seqs the publishers skipped in all (not sent, so not missing from the file).
    pub skipped: u64,
    /// Messages the live view could not send to a client that fell behind (its queue full).
    pub live_dropped: u64,
    /// Wall time from the first subscription to the close [s].
    pub wall_s: f64,
    /// CPU time of the recorder's own threads (drain and writer) [s].
    pub threads_cpu_s: f64,
    /// CPU time of the whole process [s] (a standalone `tdyn record`: the recorder).
    pub process_cpu_s: f64,
}

/// Seconds between two forced chunk ends: a recorder killed without warning leaves a file
/// that reads up to at most this much before its end.
pub const FLUSH_EVERY_S: f64 = 1.0;

struct Channels {
    joint_states: Channel<foxglove::messages::JointStates>,
    json: [Arc<RawChannel>; 6],
    log: Channel<foxglove::messages::Log>,
    scene: Option<SceneChannels>,
}

/// The channels drawn from the arm's model.
struct SceneChannels {
    model: ArmModel,
    tf: Channel<foxglove::messages::FrameTransforms>,
    robot: Channel<foxglove::messages::SceneUpdate>,
    tool: Channel<foxglove::messages::PoseInFrame>,
    setpoint: Channel<foxglove::messages::PoseInFrame>,
    /// The tool's pose at the newest joint state (what a set-point's orientation is built on).
    last_tool: Option<tdyn_model::ToolPose>,
    /// Log time at which `/robot` is written again (every [`ROBOT_EVERY_NS`], so that a viewer
    /// joining live or seeking in a file finds it).
    next_robot_ns: u64,
}

/// Log time between two `/robot` messages [ns].
const ROBOT_EVERY_NS: u64 = 1_000_000_000;

/// An open recording.
pub struct Recording {
    ctx: Arc<Context>,
    channels: Channels,
    mcap: Option<(PathBuf, McapWriterHandle<BufWriter<File>>)>,
    #[cfg(feature = "live")]
    live: Option<crate::live::LiveServer>,
    joint_names: Vec<String>,
    trackers: [SeqTracker; 6],
    /// The plant runs in lockstep (its joint states say so): controller topics are put on
    /// the plant's simulated clock (see [`Recording::write`]).
    lockstep: bool,
    /// Stamp of the newest joint state written.
    last_state_stamp_ns: Option<u64>,
    /// Messages written per channel (every channel of the recording, from 0).
    written: BTreeMap<&'static str, u64>,
    events: Events,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("file", &self.mcap.as_ref().map(|m| &m.0))
            .field("lockstep", &self.lockstep)
            .finish_non_exhaustive()
    }
}

fn json_channel(ctx: &Arc<Context>, topic: &str) -> Arc<RawChannel> {
    let (name, schema) = schema::json_schema(topic).expect("a JSON channel");
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding("json")
        .schema(Schema::new(name, "jsonschema", schema))
        .build_raw()
        .expect("a channel with a message encoding builds")
}

impl Recording {
    /// Creates the file (refusing one that exists) and/or starts the live server, and
    /// advertises every channel.
    pub fn create(opts: &RecordingOptions) -> Result<Recording, RecordError> {
        // A context of its own: two recordings in one process (tests) never mix.
        let ctx = Context::new();
        let mcap = match &opts.out {
            Some(path) => Some((path.clone(), open_mcap(&ctx, path)?)),
            None => None,
        };
        #[cfg(feature = "live")]
        let live = match &opts.live {
            Some(addr) => {
                let server = crate::live::LiveServer::start(
                    &addr.host,
                    addr.port,
                    format!("tdyn {}", env!("CARGO_PKG_VERSION")),
                )
                .map_err(|e| RecordError::Live {
                    addr: addr.to_string(),
                    reason: format!(
                        "{e}; is the port in use? choose another PORT, or 0 for any free one"
                    ),
                })?;
                ctx.add_sink(server.sink());
                Some(server)
            }
            None => None,
        };
        #[cfg(not(feature = "live"))]
        if let Some(addr) = &opts.live {
            return Err(RecordError::Live {
                addr: addr.to_string(),
                reason: "this tdyn was built without the live view: build it with `cargo build --release -p tdyn --features live` (on by default)".into(),
            });
        }
        let channels = Channels {
            joint_states: ChannelBuilder::new(schema::JOINT_STATES)
                .context(&ctx)
                .build::<foxglove::messages::JointStates>(),
            json: [
                schema::JOINT_STATE,
                schema::FORCE_SENSOR,
                schema::JOINT_TORQUE,
                schema::CONTROLLER_TRACE,
                schema::CONTROLLER_STATUS,
                schema::PLANT_STATUS,
            ]
            .map(|t| json_channel(&ctx, t)),
            log: ChannelBuilder::new(scene::LOG).context(&ctx).build(),
            scene: opts.arm.clone().map(|model| SceneChannels {
                model,
                tf: ChannelBuilder::new(scene::TF).context(&ctx).build(),
                robot: ChannelBuilder::new(scene::ROBOT).context(&ctx).build(),
                tool: ChannelBuilder::new(scene::TOOL_POSE).context(&ctx).build(),
                setpoint: ChannelBuilder::new(scene::TOOL_POSE_SETPOINT)
                    .context(&ctx)
                    .build(),
                last_tool: None,
                next_robot_ns: 0,
            }),
        };
        debug_assert_eq!(CHANNELS.len(), 1 + channels.json.len());
        let mut written: BTreeMap<&'static str, u64> = CHANNELS.iter().map(|c| (*c, 0)).collect();
        written.insert(scene::LOG, 0);
        if channels.scene.is_some() {
            for c in [
                scene::TF,
                scene::ROBOT,
                scene::TOOL_POSE,
                scene::TOOL_POSE_SETPOINT,
            ] {
                written.insert(c, 0);
            }
        }
        let joint_names = match (&opts.arm, opts.joint_names.is_empty()) {
            (Some(a), true) => a.arm.joint_names().to_vec(),
            _ => opts.joint_names.clone(),
        };
        let rec = Recording {
            ctx,
            channels,
            mcap,
            #[cfg(feature = "live")]
            live,
            joint_names,
            trackers: [SeqTracker::new(); 6],
            lockstep: false,
            last_state_stamp_ns: None,
            written,
            events: Events::default(),
        };
        if let Some((path, h)) = &rec.mcap {
            let mut meta = opts.metadata.clone();
            meta.insert("tdyn_version".into(), env!("CARGO_PKG_VERSION").into());
            meta.insert(
                "protocol_version".into(),
                tdyn_protocol::PROTOCOL_VERSION.to_string(),
            );
            meta.insert(
                "log_time".into(),
                "the sample's stamp_ns: CLOCK_MONOTONIC of the machine in real time; with a lockstep plant, simulated time (state seq * period), controller topics at the stamp of the state they answer".into(),
            );
            if let Some(offset) = monotonic_to_unix_offset_ns() {
                meta.insert("unix_minus_monotonic_ns".into(), offset.to_string());
            }
            h.write_metadata("tdyn", meta)
                .map_err(|e| write_error(path, &e.to_string()))?;
        }
        Ok(rec)
    }

    /// The port the live server listens on (useful with port 0), if it runs.
    pub fn live_port(&self) -> Option<u16> {
        #[cfg(feature = "live")]
        {
            self.live.as_ref().map(|l| l.port())
        }
        #[cfg(not(feature = "live"))]
        {
            None
        }
    }

    /// Writes one sample. Log time is the sample's own stamp; when the plant runs in
    /// lockstep (its stamps are simulated time, `seq * period`) the controller's topics are
    /// logged at the stamp of the state they answer (torque, trace) or of the newest state
    /// (statuses), so that the whole file lies on one timeline; their own CLOCK_MONOTONIC
    /// stamps stay in the messages. A repeated `seq` is counted and not written again.
    /// `buffer_was_full`: the sample came from a subscriber queue found full (see
    /// [`SeqTracker::observe`]).
    pub fn write(&mut self, s: &Sample, buffer_was_full: bool) -> Seen {
        let (instance, seq) = s.seq_key();
        let seen = self.trackers[s.topic()].observe(instance, seq, buffer_was_full);
        if seen == Seen::Repeat {
            return seen;
        }
        match s {
            Sample::JointState(j) => {
                self.lockstep = j.status & plant_flags::LOCKSTEP != 0;
                self.last_state_stamp_ns = Some(j.stamp_ns);
                self.channels
                    .joint_states
                    .log_with_time(&schema::joint_states(j, &self.joint_names), j.stamp_ns);
                self.count(schema::JOINT_STATES);
                self.log_json(0, &schema::joint_state_json(j), j.stamp_ns);
                self.write_scene(j);
                let event = self.events.on_state(j);
                self.log_events(event, j.stamp_ns);
            }
            Sample::Force(f) => self.log_json(1, &schema::wrench_json(f), f.stamp_ns),
            Sample::Torque(t) => {
                let at = if self.lockstep {
                    t.answers_stamp_ns
                } else {
                    t.stamp_ns
                };
                self.log_json(2, &schema::joint_torque_json(t), at);
            }
            Sample::Trace(t) => {
                let at = if self.lockstep {
                    t.state_stamp_ns
                } else {
                    t.stamp_ns
                };
                self.log_json(3, &schema::trace_json(t), at);
                self.write_setpoint(t, at);
                let event = self.events.on_trace(t);
                self.log_events(event, at);
            }
            Sample::ControllerStatus(c) => {
                let at = self.status_time(c.stamp_ns);
                self.log_json(4, &schema::controller_status_json(c), at);
                let events = self.events.on_controller_status(c);
                self.log_events(events, at);
            }
            Sample::PlantStatus(p) => {
                let at = self.status_time(p.stamp_ns);
                self.log_json(5, &schema::plant_status_json(p), at);
                let events = self.events.on_plant_status(p);
                self.log_events(events, at);
            }
        }
        seen
    }

    fn count(&mut self, channel: &'static str) {
        *self.written.entry(channel).or_default() += 1;
    }

    /// `/tf`, the tool's pose and (every second) `/robot` of joint state `j`.
    fn write_scene(&mut self, j: &JointState) {
        let Some(sc) = &mut self.channels.scene else {
            return;
        };
        let mut wrote = Vec::new();
        if let Some(tf) = sc.model.frame_transforms(j) {
            sc.tf.log_with_time(&tf, j.stamp_ns);
            wrote.push(scene::TF);
        }
        sc.last_tool = sc.model.tool(j);
        if let Some(tool) = &sc.last_tool {
            sc.tool
                .log_with_time(&scene::pose_in_world(tool, j.stamp_ns), j.stamp_ns);
            wrote.push(scene::TOOL_POSE);
        }
        if j.stamp_ns >= sc.next_robot_ns {
            sc.robot
                .log_with_time(&sc.model.robot_scene(j.stamp_ns), j.stamp_ns);
            sc.next_robot_ns = j.stamp_ns.saturating_add(ROBOT_EVERY_NS);
            wrote.push(scene::ROBOT);
        }
        for c in wrote {
            self.count(c);
        }
    }

    /// The set-point pose of cycle `t`, on the tool's pose at the newest state.
    fn write_setpoint(&mut self, t: &ControllerTrace, at: u64) {
        let Some(sc) = &self.channels.scene else {
            return;
        };
        let Some(sp) = sc.last_tool.and_then(|tool| sc.model.setpoint(t, &tool)) else {
            return;
        };
        sc.setpoint
            .log_with_time(&scene::pose_in_world(&sp, at), at);
        self.count(scene::TOOL_POSE_SETPOINT);
    }

    fn log_events(&mut self, events: impl IntoIterator<Item = scene::Event>, at: u64) {
        for e in events {
            self.channels.log.log_with_time(&e.to_log(at), at);
            self.count(scene::LOG);
        }
    }

    /// Logs `msg` on JSON channel `i` (of `channels.json`, the CHANNELS after /joint_states)
    /// and counts it.
    fn log_json(&mut self, i: usize, msg: &[u8], log_time_ns: u64) {
        log_at(&self.channels.json[i], msg, log_time_ns);
        self.count(CHANNELS[1 + i]);
    }

    fn status_time(&self, stamp_ns: u64) -> u64 {
        match (self.lockstep, self.last_state_stamp_ns) {
            (true, Some(t)) => t,
            _ => stamp_ns,
        }
    }

    /// Counts per topic so far, in the order of [`TOPICS`].
    pub fn counts(&self) -> [TopicCounts; 6] {
        self.trackers.map(|t| t.counts())
    }

    /// Ends the current chunk and hands it to the operating system, so that a recorder
    /// killed from now on leaves a file that reads up to here.
    pub fn flush(&self) -> Result<(), RecordError> {
        if let Some((path, h)) = &self.mcap {
            h.flush().map_err(|e| write_error(path, &e.to_string()))?;
        }
        Ok(())
    }

    /// Writes the summary as a `tdyn.summary` metadata record, closes the file (its index
    /// and footer) and stops the live server. `summary` gets the file, its size and the
    /// counts.
    pub fn close(mut self, mut summary: RecordingSummary) -> Result<RecordingSummary, RecordError> {
        fill_counts(&mut summary, &self.counts());
        summary.channels = self
            .written
            .iter()
            .map(|(c, n)| (c.to_string(), *n))
            .collect();
        summary.messages = self.written.values().sum();
        #[cfg(feature = "live")]
        if let Some(live) = self.live.take() {
            summary.live_dropped = live.dropped();
            live.stop();
        }
        if let Some((path, h)) = self.mcap.take() {
            let mut meta = BTreeMap::new();
            for (name, c) in &summary.topics {
                meta.insert(format!("{name}.written"), c.written.to_string());
                meta.insert(format!("{name}.gaps"), c.gaps.to_string());
                meta.insert(format!("{name}.skipped"), c.skipped.to_string());
                meta.insert(format!("{name}.repeats"), c.repeats.to_string());
                meta.insert(format!("{name}.restarts"), c.restarts.to_string());
            }
            for (channel, n) in &summary.channels {
                meta.insert(format!("{channel}.messages"), n.to_string());
            }
            meta.insert("messages".into(), summary.messages.to_string());
            meta.insert("gaps".into(), summary.gaps.to_string());
            h.write_metadata("tdyn.summary", meta)
                .map_err(|e| write_error(&path, &e.to_string()))?;
            let mut w = h.close().map_err(|e| write_error(&path, &e.to_string()))?;
            std::io::Write::flush(&mut w).map_err(|e| write_error(&path, &e.to_string()))?;
            summary.file_bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
            summary.file = Some(path);
        }
        drop(self.ctx);
        Ok(summary)
    }
}

fn log_at(ch: &RawChannel, msg: &[u8], log_time_ns: u64) {
    ch.log_with_meta(msg, foxglove::PartialMetadata::with_log_time(log_time_ns));
}

fn write_error(path: &Path, reason: &str) -> RecordError {
    RecordError::Write {
        path: path.display().to_string(),
        reason: reason.to_string(),
    }
}

/// Fills the per-topic counts and their gaps and skips into `summary` (the messages per
/// channel are the recording's own: [`Recording::close`]).
pub fn fill_counts(summary: &mut RecordingSummary, counts: &[TopicCounts; 6]) {
    summary.topics = TOPICS
        .iter()
        .zip(counts)
        .map(|(n, c)| (n.to_string(), *c))
        .collect();
    summary.gaps = counts.iter().map(|c| c.gaps).sum();
    summary.skipped = counts.iter().map(|c| c.skipped).sum();
}

fn open_mcap(
    ctx: &Arc<Context>,
    path: &Path,
) -> Result<McapWriterHandle<BufWriter<File>>, RecordError> {
    let create = |reason: String| RecordError::Create {
        path: path.display().to_string(),
        reason,
    };
    let file = File::create_new(path).map_err(|e| {
        create(match e.kind() {
            std::io::ErrorKind::AlreadyExists => {
                "it exists already: remove it or choose another --out".to_string()
            }
            std::io::ErrorKind::NotFound => "its folder does not exist".to_string(),
            _ => format!("{e}"),
        })
    })?;
    let options = foxglove::McapWriteOptions::default()
        .compression(Some(foxglove::McapCompression::Lz4))
        // Chunks end by size or at each flush (every FLUSH_EVERY_S), whichever comes first.
        .chunk_size(Some(4 * 1024 * 1024));
    ctx.mcap_writer_with_options(options)
        .create(BufWriter::with_capacity(256 * 1024, file))
        .map_err(|e| create(e.to_string()))
}

/// CLOCK_REALTIME minus CLOCK_MONOTONIC now [ns]: what turns a real-time stamp into Unix
/// time (written into the file's metadata; the log times stay as stamped).
fn monotonic_to_unix_offset_ns() -> Option<i64> {
    let unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?
        .as_nanos() as i64;
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to write into.
    if unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) } != 0 {
        return None;
    }
    Some(unix - (ts.tv_sec * 1_000_000_000 + ts.tv_nsec))
}

/// CPU time of the calling thread [s].
pub fn thread_cpu_s() -> f64 {
    cpu_clock(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// CPU time of the whole process [s].
pub fn process_cpu_s() -> f64 {
    cpu_clock(libc::CLOCK_PROCESS_CPUTIME_ID)
}

fn cpu_clock(clock: libc::clockid_t) -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to write into.
    if unsafe { libc::clock_gettime(clock, &mut ts) } != 0 {
        return 0.0;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_address_is_host_and_port_with_a_clear_refusal() {
        assert_eq!(
            "127.0.0.1:8765".parse::<LiveAddr>().unwrap(),
            LiveAddr {
                host: "127.0.0.1".into(),
                port: 8765
            }
        );
        assert_eq!("[::1]:0".parse::<LiveAddr>().unwrap().host, "::1");
        for bad in ["8765", "host:", "host:99999", ":8765"] {
            let e = bad.parse::<LiveAddr>().unwrap_err();
            assert!(e.contains(bad), "{bad}: {e}");
        }
    }

    fn state(seq: u64) -> Sample {
        let mut s = JointState {
            seq,
            stamp_ns: 1_000_000 * seq,
            dof: 2,
            plant_id: 7,
            status: plant_flags::LOCKSTEP,
            ..JointState::default()
        };
        s.q_rad[1] = seq as f64 * 0.5;
        Sample::JointState(s)
    }

    fn torque(seq: u64) -> Sample {
        Sample::Torque(JointTorque {
            seq,
            stamp_ns: 9_000_000_000_000 + seq,
            answers_seq: seq,
            answers_stamp_ns: 1_000_000 * seq,
            dof: 2,
            controller_id: 3,
            ..JointTorque::default()
        })
    }

    /// (channel topic, log time, JSON or raw bytes) of every message in `bytes`, as far as
    /// the file reads.
    fn messages(bytes: &[u8]) -> (Vec<(String, u64, Vec<u8>)>, bool) {
        let mut out = Vec::new();
        for m in mcap::MessageStream::new(bytes).unwrap() {
            match m {
                Ok(m) => out.push((m.channel.topic.clone(), m.log_time, m.data.to_vec())),
                Err(_) => return (out, false),
            }
        }
        (out, true)
    }

    #[test]
    fn a_recording_reads_back_whole_and_a_cut_one_up_to_its_last_chunk() {
        let dir = std::env::temp_dir().join(format!("tdyn-rec-rt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("r.mcap");
        let mut rec = Recording::create(&RecordingOptions {
            out: Some(path.clone()),
            joint_names: vec!["shoulder".into(), "elbow".into()],
            ..Default::default()
        })
        .unwrap();
        for k in 0..2000 {
            assert_ne!(rec.write(&state(k), false), Seen::Repeat);
            if k == 10 {
                // The lockstep plant's re-publish: counted, not written again.
                assert_eq!(rec.write(&state(k), false), Seen::Repeat);
            }
            if k != 1500 {
                rec.write(&torque(k), true);
            }
            if k == 999 {
                rec.flush().unwrap();
            }
        }
        // What a killed recorder leaves: everything up to the last flush, no footer.
        let cut = std::fs::read(&path).unwrap();
        let summary = rec.close(RecordingSummary::default()).unwrap();
        assert_eq!(summary.topics["joint_state"].written, 2000);
        assert_eq!(summary.topics["joint_state"].repeats, 1);
        assert_eq!(summary.topics["joint_torque"].gaps, 1);
        assert_eq!(summary.gaps, 1);
        // Every channel counts, /joint_states too.
        assert_eq!(summary.channels[schema::JOINT_STATES], 2000);
        assert_eq!(summary.messages, 2000 + 2000 + 1999);

        let whole = std::fs::read(&path).unwrap();
        let (msgs, complete) = messages(&whole);
        assert!(complete);
        let of = |topic: &str| msgs.iter().filter(|m| m.0 == topic).collect::<Vec<_>>();
        assert_eq!(of(schema::JOINT_STATES).len(), 2000);
        assert_eq!(of(schema::JOINT_STATE).len(), 2000);
        assert_eq!(of(schema::JOINT_TORQUE).len(), 1999);
        // Log time: the stamp; a lockstep plant puts the torque on the state's clock.
        let t = of(schema::JOINT_TORQUE)[5];
        assert_eq!(t.1, 5_000_000);
        let v: serde_json::Value = serde_json::from_slice(&of(schema::JOINT_STATE)[7].2).unwrap();
        assert_eq!(v["seq"], 7);
        assert_eq!(v["q_rad"][1], 3.5);
        assert_eq!(of(schema::JOINT_STATE)[7].1, 7_000_000);

        let (partial, complete) = messages(&cut);
        assert!(
            !complete,
            "a file without its footer does not read to the end"
        );
        let states = partial
            .iter()
            .filter(|m| m.0 == schema::JOINT_STATE)
            .count();
        assert_eq!(states, 1000, "everything before the flush reads");

        // The summary is in the file too.
        let summary_meta = mcap::read::Summary::read(&whole).unwrap().unwrap();
        assert!(!summary_meta.metadata_indexes.is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_existing_file_is_refused_and_left_as_it_was() {
        let dir = std::env::temp_dir().join(format!("tdyn-rec-exists-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("x.mcap");
        std::fs::write(&path, b"precious").unwrap();
        let e = Recording::create(&RecordingOptions {
            out: Some(path.clone()),
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("exists already"), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), b"precious");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
