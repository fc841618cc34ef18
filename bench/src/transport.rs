//! The transport alone: round-trip latency of the real payloads between two processes.
//!
//! The pattern is the control loop's: the measuring side plays the plant and sends a
//! [`JointState`]; the echo side (this same executable, re-run as `tdyn bench-echo`) plays
//! the controller and answers with a [`JointTorque`] whose `answers_seq` names that state.
//! One round trip is "plant stamps state k" to "plant holds the torque answering k", the
//! end-to-end figure of the real loop minus the control law and the tick.
//!
//! Four transports, same bytes, same pattern, back to back (the next state leaves as soon as
//! the answer arrived):
//! - iceoryx2 through [`tdyn_protocol::Bus`], each side blocking in `Listener::wait` like the
//!   real loop (event notification);
//! - iceoryx2, each side busy-polling its subscriber (the transport's floor; runs on the
//!   normal scheduler, since spinning at SCHED_FIFO would starve the CPU it is pinned to);
//! - a Unix-domain datagram socket, blocking `recv`;
//! - UDP on 127.0.0.1, blocking `recv` (what robot interfaces such as Franka's use).
//!
//! The two sides are pinned to the last two CPUs the process may use (where an `isolcpus=`
//! layout puts the real-time CPUs); the blocking ones run at the loop's SCHED_FIFO priority.
//!
//! Safety of the benchmark itself: only loopback addresses; every wait is bounded; the echo
//! process dies with the measuring thread (`PR_SET_PDEATHSIG`), is killed on any error, and
//! exits by itself after a few seconds without a message.

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use serde::Serialize;
use tdyn_launch::{ChildGuard, Interrupted};
use tdyn_protocol::{
    Bus, BusConfig, ControllerMode, JointState, JointTorque, Listener, PROTOCOL_VERSION, Pub, Sub,
    plant_flags,
};
use tdyn_rt::{LatencyHistogram, RtSettings, monotonic_ns};

/// Name of the hidden subcommand that runs [`echo_main`]. The measuring side starts
/// `<current exe> bench-echo ...`, so `main` must dispatch exactly this name.
pub const ECHO_SUBCOMMAND: &str = "bench-echo";

/// A state with this `seq` tells the echo side to exit.
const STOP_SEQ: u64 = u64::MAX;

/// How long one timed round trip may take before it counts as lost [ns]. Far above the
/// worst latencies seen on a loaded VM (tens of ms), so a loss means a lost message.
const RTT_TIMEOUT_NS: u64 = 1_000_000_000;

/// Per-round-trip timeout during warm-up [ns]: the first iceoryx2 samples may be sent before
/// the ports connected (they are lost), so warm-up retries quickly.
const WARMUP_RTT_TIMEOUT_NS: u64 = 50_000_000;

/// Warm-up may take at most this long.
const WARMUP_LIMIT: Duration = Duration::from_secs(10);

/// Timed round trips lost in a row before the echo side is declared gone.
const MAX_CONSECUTIVE_LOST: u64 = 5;

/// Granularity of the echo side's idle and parent checks.
const ECHO_POLL: Duration = Duration::from_millis(100);

/// A transport under test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// iceoryx2, blocking on the event (`Listener::wait`), like the real loop.
    IoxEvent,
    /// iceoryx2, busy-polling the subscriber.
    IoxBusy,
    /// Unix-domain datagram socket, blocking `recv`.
    Uds,
    /// UDP on 127.0.0.1, blocking `recv`.
    Udp,
}

impl Transport {
    /// All transports, in report order.
    pub const ALL: [Transport; 4] = [
        Transport::IoxEvent,
        Transport::IoxBusy,
        Transport::Uds,
        Transport::Udp,
    ];

    /// Row label of the report.
    pub fn label(self) -> &'static str {
        match self {
            Transport::IoxEvent => "iceoryx2 event RTT",
            Transport::IoxBusy => "iceoryx2 busy RTT",
            Transport::Uds => "UDS RTT",
            Transport::Udp => "UDP RTT",
        }
    }

    /// Name on the command line (`--transport`).
    pub fn cli_name(self) -> &'static str {
        match self {
            Transport::IoxEvent => "iox-event",
            Transport::IoxBusy => "iox-busy",
            Transport::Uds => "uds",
            Transport::Udp => "udp",
        }
    }

    /// Whether the sides block (and so run at the loop's SCHED_FIFO priority).
    pub fn blocking(self) -> bool {
        self != Transport::IoxBusy
    }
}

/// Arguments of the hidden `tdyn bench-echo` subcommand (started by [`measure`], not by
/// users).
#[derive(Debug, Clone, clap::Args)]
pub struct EchoArgs {
    /// Transport to answer on.
    #[arg(long, value_enum)]
    pub transport: Transport,
    /// The measuring side: its socket path (uds) or `127.0.0.1:PORT` (udp); unused for iceoryx2.
    #[arg(long, default_value = "")]
    pub peer: String,
    /// Socket path this side binds (uds only).
    #[arg(long)]
    pub path: Option<PathBuf>,
    /// iceoryx2 service prefix of this bench run.
    #[arg(long, default_value = "")]
    pub prefix: String,
    /// iceoryx2 root directory of this bench run.
    #[arg(long, default_value = "/tmp/iceoryx2/")]
    pub root: String,
    /// SCHED_FIFO priority 1-99; 0 keeps the normal scheduler.
    #[arg(long, default_value_t = 0)]
    pub priority: i32,
    /// CPU to pin this side to.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Pid of the measuring process; the echo exits at once when that is not its parent.
    #[arg(long)]
    pub parent_pid: Option<u32>,
    /// Exit after this long without a message [ms].
    #[arg(long, default_value_t = 5000)]
    pub idle_timeout_ms: u64,
}

/// Payloads sent over sockets as their raw bytes.
///
/// # Safety
///
/// Implementors are `#[repr(C)]` and `Copy`, have no implicit padding (every byte is
/// initialized, so viewing them as bytes is sound) and are valid for every bit pattern (so
/// reading them back from any bytes is sound).
unsafe trait Wire: Copy {}

// SAFETY: `JointState` is `#[repr(C)]` of u64/u32/f64 fields and arrays, laid out without
// implicit padding (the explicit `reserved` field; checked below and by the protocol's
// tests); every bit pattern of those types is valid.
unsafe impl Wire for JointState {}
// SAFETY: as for `JointState`: `#[repr(C)]`, u64/u32/f64 only, no implicit padding.
unsafe impl Wire for JointTorque {}

const _: () = assert!(size_of::<JointState>() == 8 + 8 + 4 + 4 + 64 + 64 + 64 + 4 + 4 + 8 + 8);
const _: () = assert!(size_of::<JointTorque>() == 4 * 8 + 4 + 4 + 64 + 4 + 4 + 8);

/// The bytes of `value`, exactly as they sit in memory (and in iceoryx2's shared memory).
fn as_bytes<T: Wire>(value: &T) -> &[u8] {
    // SAFETY: `value` is a valid reference, so `size_of::<T>()` bytes from it are readable
    // for the borrow's lifetime; `Wire` guarantees that all of them are initialized.
    unsafe { core::slice::from_raw_parts((value as *const T).cast::<u8>(), size_of::<T>()) }
}

/// A payload from received bytes; `None` when the length does not match.
fn from_bytes<T: Wire>(bytes: &[u8]) -> Option<T> {
    if bytes.len() != size_of::<T>() {
        return None;
    }
    // SAFETY: `bytes` holds exactly `size_of::<T>()` readable bytes; `read_unaligned` copes
    // with the buffer's alignment, and `Wire` makes every bit pattern a valid `T`.
    Some(unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}

/// The plant's side of one transport.
trait PlantEnd {
    /// Sends a state.
    fn send_state(&mut self, state: &JointState) -> anyhow::Result<()>;
    /// Waits (briefly, bounded by `deadline_ns`) for a torque; `None` if none came yet.
    fn recv_torque(&mut self, deadline_ns: u64) -> anyhow::Result<Option<JointTorque>>;
}

/// The controller's side of one transport.
trait EchoEnd {
    /// Waits at most about `timeout` for a state.
    fn recv_state(&mut self, timeout: Duration) -> anyhow::Result<Option<JointState>>;
    /// Sends a torque.
    fn send_torque(&mut self, torque: &JointTorque) -> anyhow::Result<()>;
}

/// A connected datagram socket of either family.
trait Datagram {
    fn send_bytes(&self, bytes: &[u8]) -> std::io::Result<usize>;
    fn recv_bytes(&self, buf: &mut [u8]) -> std::io::Result<usize>;
}

impl Datagram for UnixDatagram {
    fn send_bytes(&self, bytes: &[u8]) -> std::io::Result<usize> {
        self.send(bytes)
    }
    fn recv_bytes(&self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.recv(buf)
    }
}

impl Datagram for UdpSocket {
    fn send_bytes(&self, bytes: &[u8]) -> std::io::Result<usize> {
        self.send(bytes)
    }
    fn recv_bytes(&self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.recv(buf)
    }
}

/// Either side over a blocking datagram socket (with a read timeout, so waits stay bounded).
struct SocketEnd<S: Datagram> {
    sock: S,
    buf: [u8; 512],
}

impl<S: Datagram> SocketEnd<S> {
    fn new(sock: S) -> SocketEnd<S> {
        SocketEnd {
            sock,
            buf: [0; 512],
        }
    }

    fn send<T: Wire>(&mut self, value: &T) -> anyhow::Result<()> {
        let bytes = as_bytes(value);
        let n = self
            .sock
            .send_bytes(bytes)
            .context("socket send failed: the peer process is gone")?;
        if n != bytes.len() {
            bail!("socket sent {n} of {} bytes", bytes.len());
        }
        Ok(())
    }

    fn recv<T: Wire>(&mut self) -> anyhow::Result<Option<T>> {
        match self.sock.recv_bytes(&mut self.buf) {
            Ok(n) => Ok(from_bytes(&self.buf[..n])),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(e).context("socket recv failed: the peer process is gone"),
        }
    }
}

impl<S: Datagram> PlantEnd for SocketEnd<S> {
    fn send_state(&mut self, state: &JointState) -> anyhow::Result<()> {
        self.send(state)
    }
    fn recv_torque(&mut self, _deadline_ns: u64) -> anyhow::Result<Option<JointTorque>> {
        self.recv()
    }
}

impl<S: Datagram> EchoEnd for SocketEnd<S> {
    fn recv_state(&mut self, _timeout: Duration) -> anyhow::Result<Option<JointState>> {
        self.recv()
    }
    fn send_torque(&mut self, torque: &JointTorque) -> anyhow::Result<()> {
        self.send(torque)
    }
}

/// The plant over iceoryx2, as the real plant talks: publish the state (which notifies),
/// then wait for the torque's event (or spin on the subscriber).
struct IoxPlant {
    state_pub: Pub<JointState>,
    torque_sub: Sub<JointTorque>,
    /// `None` when busy-polling.
    torque_listener: Option<Listener>,
    _bus: Bus,
}

impl PlantEnd for IoxPlant {
    fn send_state(&mut self, state: &JointState) -> anyhow::Result<()> {
        self.state_pub.publish(state)?;
        Ok(())
    }
    fn recv_torque(&mut self, deadline_ns: u64) -> anyhow::Result<Option<JointTorque>> {
        match &self.torque_listener {
            Some(listener) => {
                let left_ns = deadline_ns
                    .saturating_sub(monotonic_ns())
                    .min(ECHO_POLL.as_nanos() as u64);
                listener.wait(Duration::from_nanos(left_ns))?;
                Ok(self.torque_sub.take_latest()?)
            }
            None => loop {
                if let Some(t) = self.torque_sub.take_latest()? {
                    return Ok(Some(t));
                }
                if monotonic_ns() >= deadline_ns {
                    return Ok(None);
                }
                core::hint::spin_loop();
            },
        }
    }
}

/// The controller over iceoryx2, as the real controller on `--tick state` talks.
struct IoxEcho {
    state_sub: Sub<JointState>,
    /// `None` when busy-polling.
    state_listener: Option<Listener>,
    torque_pub: Pub<JointTorque>,
    _bus: Bus,
}

impl EchoEnd for IoxEcho {
    fn recv_state(&mut self, timeout: Duration) -> anyhow::Result<Option<JointState>> {
        match &self.state_listener {
            Some(listener) => {
                listener.wait(timeout)?;
                Ok(self.state_sub.take_latest()?)
            }
            None => {
                let deadline_ns = monotonic_ns() + timeout.as_nanos() as u64;
                loop {
                    if let Some(s) = self.state_sub.take_latest()? {
                        return Ok(Some(s));
                    }
                    if monotonic_ns() >= deadline_ns {
                        return Ok(None);
                    }
                    core::hint::spin_loop();
                }
            }
        }
    }
    fn send_torque(&mut self, torque: &JointTorque) -> anyhow::Result<()> {
        self.torque_pub.publish(torque)?;
        Ok(())
    }
}

fn bus_config(prefix: &str, root: &str) -> anyhow::Result<BusConfig> {
    BusConfig::with_root(prefix, root).context("bench iceoryx2 prefix/root")
}

/// What one transport measurement needs.
#[derive(Debug, Clone)]
pub struct TransportRequest {
    /// Transport to measure.
    pub transport: Transport,
    /// Untimed round trips first (connections, caches, page faults).
    pub warmup: u64,
    /// Timed round trips; `None` runs for `budget`.
    pub round_trips: Option<u64>,
    /// How long the timed phase may last (also bounds an explicit `round_trips`).
    pub budget: Duration,
    /// SCHED_FIFO priority of both sides for blocking transports.
    pub priority: Option<i32>,
    /// Directory for the Unix sockets (created if missing).
    pub work_dir: PathBuf,
    /// iceoryx2 service prefix of this measurement (unique per bench run and transport).
    pub iox_prefix: String,
    /// iceoryx2 root directory of this bench run (at most 40 characters).
    pub iox_root: String,
    /// The ctrl-c flag: when set, the measurement ends with [`Interrupted`].
    pub stop: Arc<AtomicBool>,
}

/// Round-trip figures of one transport.
#[derive(Debug, Clone)]
pub struct TransportResult {
    /// Which transport.
    pub transport: Transport,
    /// Round-trip times [ns].
    pub rtt: LatencyHistogram,
    /// Timed round trips that got no answer within 1 s.
    pub lost: u64,
    /// Warm-up round trips done.
    pub warmup: u64,
    /// SCHED_FIFO priority the measuring (plant) side obtained.
    pub plant_priority: Option<i32>,
    /// SCHED_FIFO priority the echo (controller) side obtained.
    pub echo_priority: Option<i32>,
    /// Anything the reader should know (missing rights, a killed echo).
    pub notes: Vec<String>,
}

/// Measures one transport: starts the echo process, runs warm-up and timed round trips,
/// stops it. Runs on its own thread, which takes the real-time settings (and ends with
/// them), so the caller's thread keeps its scheduling.
pub fn measure(req: &TransportRequest) -> anyhow::Result<TransportResult> {
    let req = req.clone();
    std::thread::Builder::new()
        .name("bench-rtt".into())
        .spawn(move || measure_here(&req))
        .context("cannot start the measuring thread")?
        .join()
        .map_err(|_| anyhow!("the measuring thread panicked"))?
}

fn measure_here(req: &TransportRequest) -> anyhow::Result<TransportResult> {
    let t = req.transport;
    std::fs::create_dir_all(&req.work_dir).with_context(|| {
        format!(
            "cannot create {}: is /tmp writable?",
            req.work_dir.display()
        )
    })?;
    // One CPU per side, like controller and plant on a deployment (busy-polling sides on one
    // CPU would crawl at time-slice speed): the last two CPUs this process may use, which is
    // where an isolcpus= layout usually puts the real-time ones.
    let (plant_cpu, echo_cpu) = match allowed_cpus().as_slice() {
        [.., a, b] => (Some(*a), Some(*b)),
        _ => (None, None),
    };
    let priority = if t.blocking() { req.priority } else { None };
    let rt = tdyn_rt::setup::apply(&RtSettings {
        realtime: true,
        priority,
        cpu: plant_cpu,
        lock_memory: Some(true),
        prefault_stack_kib: Some(64),
    });
    let mut notes: Vec<String> = rt
        .warnings
        .iter()
        .map(|w| format!("{}: {w}", t.label()))
        .collect();

    let mut echo =
        Command::new(std::env::current_exe().context("cannot find the tdyn executable to re-run")?);
    echo.arg(ECHO_SUBCOMMAND)
        .args(["--transport", t.cli_name()])
        .args(["--priority", &priority.unwrap_or(0).to_string()])
        .args(["--parent-pid", &std::process::id().to_string()]);
    if let Some(cpu) = echo_cpu {
        echo.args(["--cpu", &cpu.to_string()]);
    }
    echo.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());

    let uds_plant = req.work_dir.join(format!("plant-{}.sock", t.cli_name()));
    let uds_echo = req.work_dir.join(format!("echo-{}.sock", t.cli_name()));
    // The plant side binds first; it connects once the echo side said where it listens.
    let pending = match t {
        Transport::IoxEvent | Transport::IoxBusy => {
            let bus = Bus::open(
                "tdyn-bench-plant",
                &bus_config(&req.iox_prefix, &req.iox_root)?,
            )?;
            let plant = IoxPlant {
                state_pub: bus.publisher::<JointState>()?,
                torque_sub: bus.subscriber::<JointTorque>()?,
                torque_listener: if t.blocking() {
                    Some(bus.listener::<JointTorque>()?)
                } else {
                    None
                },
                _bus: bus,
            };
            echo.args(["--prefix", &req.iox_prefix, "--root", &req.iox_root]);
            Pending::Iox(Box::new(plant))
        }
        Transport::Uds => {
            let _ = std::fs::remove_file(&uds_plant);
            let _ = std::fs::remove_file(&uds_echo);
            let sock = UnixDatagram::bind(&uds_plant)
                .with_context(|| format!("cannot bind {}", uds_plant.display()))?;
            sock.set_read_timeout(Some(ECHO_POLL))?;
            echo.arg("--peer")
                .arg(&uds_plant)
                .arg("--path")
                .arg(&uds_echo);
            Pending::Uds(sock)
        }
        Transport::Udp => {
            let sock =
                UdpSocket::bind("127.0.0.1:0").context("cannot bind a UDP socket on 127.0.0.1")?;
            sock.set_read_timeout(Some(ECHO_POLL))?;
            echo.args(["--peer", &sock.local_addr()?.to_string()]);
            Pending::Udp(sock)
        }
    };

    let mut child = ChildGuard::spawn(&mut echo, "the bench echo process", false)
        .context("cannot start the bench echo process")?;
    let ready = wait_ready(&mut child, Duration::from_secs(10))?;
    let mut end: Box<dyn PlantEnd> = match pending {
        Pending::Iox(plant) => plant,
        Pending::Uds(sock) => {
            sock.connect(&uds_echo)
                .with_context(|| format!("cannot connect to {}", uds_echo.display()))?;
            Box::new(SocketEnd::new(sock))
        }
        Pending::Udp(sock) => {
            sock.connect(("127.0.0.1", ready.port))
                .context("cannot connect the UDP socket")?;
            Box::new(SocketEnd::new(sock))
        }
    };
    let outcome = ping_pong(end.as_mut(), req);
    stop_echo(end.as_mut(), &mut child, &mut notes, t);
    drop(end);
    let _ = std::fs::remove_file(&uds_plant);
    let _ = std::fs::remove_file(&uds_echo);
    let (rtt, lost, warmup) = outcome?;
    Ok(TransportResult {
        transport: t,
        rtt,
        lost,
        warmup,
        plant_priority: rt.priority,
        echo_priority: ready.priority,
        notes,
    })
}

/// The CPUs this process may run on, in increasing order (empty if unknown).
pub(crate) fn allowed_cpus() -> Vec<usize> {
    // SAFETY: `set` is a zeroed cpu_set_t that sched_getaffinity fills; CPU_ISSET reads
    // inside it for indices below CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&cpu| libc::CPU_ISSET(cpu, &set))
            .collect()
    }
}

/// The plant side, bound but not yet connected to the echo side.
enum Pending {
    Iox(Box<IoxPlant>),
    Uds(UnixDatagram),
    Udp(UdpSocket),
}

/// What the echo side reports once its ports exist.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Ready {
    /// Its UDP port (0 for the others).
    port: u16,
    /// The SCHED_FIFO priority it obtained.
    priority: Option<i32>,
}

/// The echo side's ready line: `ready port=<u16> priority=<1-99|none>`.
fn ready_line(ready: Ready) -> String {
    let prio = ready.priority.map_or("none".to_string(), |p| p.to_string());
    format!("ready port={} priority={prio}", ready.port)
}

fn parse_ready(line: &str) -> Option<Ready> {
    let rest = line.trim().strip_prefix("ready")?;
    let mut ready = Ready {
        port: 0,
        priority: None,
    };
    for field in rest.split_whitespace() {
        match field.split_once('=')? {
            ("port", v) => ready.port = v.parse().ok()?,
            ("priority", "none") => ready.priority = None,
            ("priority", v) => ready.priority = Some(v.parse().ok()?),
            _ => {}
        }
    }
    Some(ready)
}

/// Waits for the echo side's ready line on its stdout (other lines are ignored).
fn wait_ready(child: &mut ChildGuard, timeout: Duration) -> anyhow::Result<Ready> {
    let stdout = child
        .child_mut()
        .and_then(|c| c.stdout.take())
        .context("the bench echo process has no stdout pipe")?;
    let (tx, rx) = mpsc::channel();
    // The reader ends when the echo process closes its stdout (it exits).
    std::thread::Builder::new()
        .name("bench-echo-out".into())
        .spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if let Some(ready) = parse_ready(&line) {
                    let _ = tx.send(ready);
                }
            }
        })
        .context("cannot start the echo reader thread")?;
    let end = Instant::now() + timeout;
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(ready) => return Ok(ready),
            Err(_) if !child.is_running() => {
                bail!(
                    "the bench echo process exited before it was ready (its error is printed above); is `{ECHO_SUBCOMMAND}` wired in main?"
                )
            }
            Err(_) if Instant::now() >= end => {
                bail!(
                    "the bench echo process was not ready within {} s",
                    timeout.as_secs()
                )
            }
            // The reader ended (stdout closed) while the child still runs: keep polling it.
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                std::thread::sleep(Duration::from_millis(50))
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
        }
    }
}

/// A state as the plant sends it (7 joints in use, the paper's arm).
fn state(seq: u64, stamp_ns: u64) -> JointState {
    let mut s = JointState {
        seq,
        stamp_ns,
        dof: 7,
        status: plant_flags::SIMULATED,
        ..JointState::default()
    };
    for i in 0..7 {
        s.q_rad[i] = 0.1 * i as f64;
        s.qd_rad_s[i] = 0.01 * i as f64;
    }
    s
}

/// One round trip: the RTT [ns], or `None` when no answer came before `timeout_ns`.
fn round_trip(end: &mut dyn PlantEnd, seq: u64, timeout_ns: u64) -> anyhow::Result<Option<u64>> {
    let t0_ns = monotonic_ns();
    end.send_state(&state(seq, t0_ns))?;
    let deadline_ns = t0_ns + timeout_ns;
    loop {
        // A late answer to an earlier, lost round trip does not match: keep waiting for ours.
        if let Some(torque) = end.recv_torque(deadline_ns)?
            && torque.answers_seq == seq
        {
            return Ok(Some(monotonic_ns() - t0_ns));
        }
        if monotonic_ns() >= deadline_ns {
            return Ok(None);
        }
    }
}

/// Warm-up then timed round trips. Returns (RTTs, lost, warm-up done).
fn ping_pong(
    end: &mut dyn PlantEnd,
    req: &TransportRequest,
) -> anyhow::Result<(LatencyHistogram, u64, u64)> {
    let mut seq = 0;
    let mut warm = 0;
    let warm_end = Instant::now() + WARMUP_LIMIT;
    while warm < req.warmup {
        if req.stop.load(Ordering::Relaxed) {
            return Err(
                Interrupted("stopped by ctrl-c during the transport round trips".into()).into(),
            );
        }
        if Instant::now() >= warm_end {
            bail!(
                "{}: only {warm} of {} warm-up round trips answered within {} s: the echo side is not answering",
                req.transport.label(),
                req.warmup,
                WARMUP_LIMIT.as_secs()
            );
        }
        if round_trip(end, seq, WARMUP_RTT_TIMEOUT_NS)?.is_some() {
            warm += 1;
        }
        seq += 1;
    }
    let mut rtt = LatencyHistogram::new();
    let mut lost = 0;
    let mut lost_in_a_row = 0;
    let timed_end = Instant::now() + req.budget;
    let max = req.round_trips.unwrap_or(u64::MAX);
    let mut done = 0;
    while done < max && Instant::now() < timed_end {
        if req.stop.load(Ordering::Relaxed) {
            return Err(
                Interrupted("stopped by ctrl-c during the transport round trips".into()).into(),
            );
        }
        match round_trip(end, seq, RTT_TIMEOUT_NS)? {
            Some(ns) => {
                rtt.record(ns);
                lost_in_a_row = 0;
            }
            None => {
                lost += 1;
                lost_in_a_row += 1;
                if lost_in_a_row >= MAX_CONSECUTIVE_LOST {
                    bail!(
                        "{}: {lost_in_a_row} round trips in a row got no answer within 1 s: the echo side stopped",
                        req.transport.label()
                    );
                }
            }
        }
        seq += 1;
        done += 1;
    }
    Ok((rtt, lost, warm))
}

/// Asks the echo side to exit, waits 3 s, then kills it (noted).
fn stop_echo(
    end: &mut dyn PlantEnd,
    child: &mut ChildGuard,
    notes: &mut Vec<String>,
    t: Transport,
) {
    let _ = end.send_state(&state(STOP_SEQ, monotonic_ns()));
    match child.wait_timeout(Duration::from_secs(3)) {
        Some(status) if status.success() => {}
        Some(status) => notes.push(format!(
            "{}: the echo process exited with {status}",
            t.label()
        )),
        None => {
            child.kill();
            notes.push(format!(
                "{}: the echo process did not stop when asked; killed it",
                t.label()
            ));
        }
    }
}

/// The torque the echo side answers `s` with: a trivial law (joint damping), so the answer
/// depends on the state like a real one does.
fn answer(s: &JointState, seq: u64) -> JointTorque {
    let mut t = JointTorque {
        seq,
        stamp_ns: monotonic_ns(),
        answers_seq: s.seq,
        answers_stamp_ns: s.stamp_ns,
        version: PROTOCOL_VERSION,
        dof: s.dof,
        mode: ControllerMode::Run as u32,
        ..JointTorque::default()
    };
    for i in 0..(s.dof as usize).min(t.tau_nm.len()) {
        t.tau_nm[i] = -2.0 * s.qd_rad_s[i];
    }
    t
}

/// The hidden `tdyn bench-echo` subcommand: answers each state with a torque until told to
/// stop, until its parent is gone, or after `--idle-timeout-ms` without a message.
pub fn echo_main(args: EchoArgs) -> anyhow::Result<()> {
    // SAFETY: plain syscalls; PR_SET_PDEATHSIG only takes a signal number.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0,
            0,
            0,
        )
    };
    let parent_gone = || {
        // SAFETY: getppid has no preconditions.
        let ppid = unsafe { libc::getppid() } as u32;
        args.parent_pid.is_some_and(|p| p != ppid)
    };
    if parent_gone() {
        bail!("bench-echo: the measuring process is gone; nothing to answer");
    }
    let priority = (args.priority > 0).then_some(args.priority);
    let rt = tdyn_rt::setup::apply(&RtSettings {
        realtime: true,
        priority,
        cpu: args.cpu,
        lock_memory: Some(true),
        prefault_stack_kib: Some(64),
    });
    let mut port = 0;
    let mut end: Box<dyn EchoEnd> = match args.transport {
        Transport::IoxEvent | Transport::IoxBusy => {
            let bus = Bus::open("tdyn-bench-echo", &bus_config(&args.prefix, &args.root)?)?;
            Box::new(IoxEcho {
                state_sub: bus.subscriber::<JointState>()?,
                state_listener: if args.transport.blocking() {
                    Some(bus.listener::<JointState>()?)
                } else {
                    None
                },
                torque_pub: bus.publisher::<JointTorque>()?,
                _bus: bus,
            })
        }
        Transport::Uds => {
            let path = args
                .path
                .as_deref()
                .context("bench-echo --transport uds needs --path")?;
            let _ = std::fs::remove_file(path);
            let sock = UnixDatagram::bind(path)
                .with_context(|| format!("cannot bind {}", path.display()))?;
            sock.connect(Path::new(&args.peer))
                .with_context(|| format!("cannot connect to {}", args.peer))?;
            sock.set_read_timeout(Some(ECHO_POLL))?;
            Box::new(SocketEnd::new(sock))
        }
        Transport::Udp => {
            let peer: SocketAddr = args
                .peer
                .parse()
                .with_context(|| format!("--peer {:?} is not an address", args.peer))?;
            if !peer.ip().is_loopback() {
                bail!(
                    "--peer {peer} is not a loopback address: the benchmark only talks on 127.0.0.1"
                );
            }
            let sock =
                UdpSocket::bind("127.0.0.1:0").context("cannot bind a UDP socket on 127.0.0.1")?;
            sock.connect(peer)?;
            sock.set_read_timeout(Some(ECHO_POLL))?;
            port = sock.local_addr()?.port();
            Box::new(SocketEnd::new(sock))
        }
    };
    println!(
        "{}",
        ready_line(Ready {
            port,
            priority: rt.priority
        })
    );
    std::io::Write::flush(&mut std::io::stdout())?;

    let idle = Duration::from_millis(args.idle_timeout_ms);
    let mut last_msg = Instant::now();
    let mut seq = 0;
    loop {
        match end.recv_state(ECHO_POLL)? {
            Some(s) if s.seq == STOP_SEQ => return Ok(()),
            Some(s) => {
                end.send_torque(&answer(&s, seq))?;
                seq += 1;
                last_msg = Instant::now();
            }
            None => {
                if parent_gone() {
                    bail!("bench-echo: the measuring process is gone");
                }
                if last_msg.elapsed() >= idle {
                    bail!(
                        "bench-echo: no message for {} ms; exiting",
                        args.idle_timeout_ms
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        echo: EchoArgs,
    }

    #[test]
    fn wire_bytes_round_trip_the_payloads() {
        let s = state(42, 123_456);
        let back: JointState = from_bytes(as_bytes(&s)).unwrap();
        assert_eq!(
            (back.seq, back.stamp_ns, back.dof, back.q_rad),
            (42, 123_456, 7, s.q_rad)
        );
        let t = answer(&s, 9);
        let back: JointTorque = from_bytes(as_bytes(&t)).unwrap();
        assert_eq!(
            (back.seq, back.answers_seq, back.answers_stamp_ns),
            (9, 42, 123_456)
        );
        assert_eq!(back.tau_nm, t.tau_nm);
        assert!(
            from_bytes::<JointTorque>(as_bytes(&s)).is_none(),
            "a state must not read as a torque"
        );
    }

    #[test]
    fn ready_line_round_trips() {
        for ready in [
            Ready {
                port: 40123,
                priority: Some(80),
            },
            Ready {
                port: 0,
                priority: None,
            },
        ] {
            assert_eq!(parse_ready(&ready_line(ready)), Some(ready));
        }
        assert_eq!(parse_ready("hello"), None);
    }

    #[test]
    fn echo_args_parse_what_the_measuring_side_passes() {
        let cli = Cli::try_parse_from([
            "x",
            "--transport",
            "udp",
            "--peer",
            "127.0.0.1:5000",
            "--priority",
            "80",
            "--parent-pid",
            "1",
            "--cpu",
            "1",
        ])
        .unwrap();
        assert_eq!(cli.echo.transport, Transport::Udp);
        assert_eq!(
            (cli.echo.priority, cli.echo.cpu, cli.echo.parent_pid),
            (80, Some(1), Some(1))
        );
        for t in Transport::ALL {
            let cli = Cli::try_parse_from(["x", "--transport", t.cli_name()]).unwrap();
            assert_eq!(cli.echo.transport, t);
        }
    }
}
