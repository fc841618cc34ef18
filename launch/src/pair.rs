//! The controller/plant pair: start plant-sim, then the controller; follow the controller's
//! progress on controller_status; stop both on request; return both ends, mapped.
//!
//! Both children die with the launching process, even when it is killed with SIGKILL
//! ([`ChildGuard`]: `PR_SET_PDEATHSIG` in a `pre_exec` hook). Start the pair from a thread
//! that outlives it (the main thread): the kernel's death signal follows the forking thread.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tdyn_controller::Tick;
use tdyn_plant_sim::config::Clock;
use tdyn_protocol::{Bus, BusConfig, ControllerStatus, Sub};

use crate::binaries::Binaries;
use crate::child::ChildGuard;
use crate::exit::{ControllerExit, ProcessEnd, describe_plant};

/// Where the children's stdout and stderr go.
#[derive(Debug, Clone)]
pub enum ChildOutput {
    /// This process's own stdout and stderr.
    Inherit,
    /// Appended to this file (both children, both streams).
    File(PathBuf),
    /// Each whole line (both children, both streams) handed to this function, from a reader
    /// thread (a console prints them above its progress line).
    Lines(LineSink),
}

/// What receives the children's lines ([`ChildOutput::Lines`]).
#[derive(Clone)]
pub struct LineSink(pub std::sync::Arc<dyn Fn(&str) + Send + Sync>);

impl std::fmt::Debug for LineSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LineSink")
    }
}

/// Everything the pair is started with.
#[derive(Debug, Clone)]
pub struct PairSpec {
    /// The two executables.
    pub binaries: Binaries,
    /// Scenario file both read (a regular file this process wrote or checked).
    pub scenario: PathBuf,
    /// Service prefix and iceoryx2 root (passed as `--prefix` and `TDYN_IOX_ROOT`).
    pub bus: BusConfig,
    /// The plant's clock (`plant-sim --clock`).
    pub plant_clock: Clock,
    /// The controller's tick (`controller --tick`).
    pub tick: Tick,
    /// Where the controller writes its run record (`controller --record`).
    pub record: Option<PathBuf>,
    /// Where the plant writes its summary (`plant-sim --summary`).
    pub plant_summary: Option<PathBuf>,
    /// Where the children's output goes.
    pub output: ChildOutput,
    /// How long each child gets to stop after SIGINT before it is killed.
    pub stop_grace: Duration,
    /// Ask both for no real-time treatment (`--no-rt`: shared machines).
    pub no_rt: bool,
    /// `RUST_LOG` for both (None: what this process has, else their default `info`).
    pub log_filter: Option<String>,
}

/// Starting the pair failed.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// A child could not be started.
    #[error("cannot start {path}: {source}")]
    Spawn {
        /// The executable.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The log file could not be opened.
    #[error("cannot open the log file {path}: {source}")]
    Log {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// How the pair ended.
#[derive(Debug, Clone, Copy)]
pub struct PairExit {
    /// The controller's end, by its documented exit codes.
    pub controller: ControllerExit,
    /// The plant's end.
    pub plant: ProcessEnd,
    /// Whether a stop was requested (the stop flag was set) before the controller ended.
    pub stop_requested: bool,
    /// Whether the controller had to be killed after the grace period.
    pub controller_killed: bool,
    /// Whether the plant had to be killed after the grace period.
    pub plant_killed: bool,
    /// The plant ended before the controller reported anything, which the launcher took as a
    /// failed start and stopped the controller for (instead of letting it wait for a plant).
    pub plant_failed_first: bool,
    /// The controller's last status seen.
    pub last_status: Option<ControllerStatus>,
}

impl PairExit {
    /// Both ended with exit 0 and nobody had to be killed.
    pub fn clean(&self) -> bool {
        self.controller == ControllerExit::Done
            && self.plant.success()
            && !self.controller_killed
            && !self.plant_killed
    }

    /// One line on how both ended.
    pub fn describe(&self) -> String {
        format!(
            "controller {}{}; plant-sim {}{}",
            self.controller.describe(),
            if self.controller_killed {
                " (killed after the stop grace period)"
            } else {
                ""
            },
            describe_plant(self.plant),
            if self.plant_killed {
                " (killed after the stop grace period)"
            } else {
                ""
            }
        )
    }
}

/// controller_status, read by the launcher. Field order: the port drops before its node.
#[derive(Debug)]
struct StatusFeed {
    sub: Sub<ControllerStatus>,
    _bus: Bus,
}

/// A running pair. Dropping it kills both (use [`Pair::stop`] for a graceful end).
#[derive(Debug)]
pub struct Pair {
    // Field order: the controller is killed first on drop.
    controller: ChildGuard,
    plant: ChildGuard,
    status: Option<StatusFeed>,
    grace: Duration,
    last_status: Option<ControllerStatus>,
}

/// How often the supervisor looks at the children and the status topic (an exit wakes it at
/// once, see [`ExitWatch`]).
const POLL: Duration = Duration::from_millis(5);

/// Wakes a wait at a child's exit: a pidfd (Linux 5.3+) polled with the wait's timeout, so
/// that the supervisor and the stop of the plant see an exit when it happens, not at the next
/// poll (a lockstep run's end waited up to a poll for each child). Without pidfds it sleeps
/// the timeout, as a plain poll would.
#[derive(Debug)]
struct ExitWatch(Option<std::os::fd::OwnedFd>);

impl ExitWatch {
    /// The watch of our own, not yet reaped, child `pid` (so the pid cannot have been reused).
    fn of(pid: u32) -> ExitWatch {
        // SAFETY: plain syscall; a non-negative result is a new descriptor we own.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
        ExitWatch((fd >= 0).then(|| {
            // SAFETY: `fd` was just returned by pidfd_open and nothing else owns it.
            unsafe { std::os::fd::FromRawFd::from_raw_fd(fd as libc::c_int) }
        }))
    }

    /// Waits until the child exits or `timeout` passes.
    fn wait(&self, timeout: Duration) {
        let Some(fd) = &self.0 else {
            std::thread::sleep(timeout);
            return;
        };
        let mut pfd = libc::pollfd {
            fd: std::os::fd::AsRawFd::as_raw_fd(fd),
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd and timespec; no signal mask change.
        unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
    }
}

fn child_io(output: &ChildOutput) -> Result<(Stdio, Stdio), LaunchError> {
    match output {
        ChildOutput::Inherit => Ok((Stdio::inherit(), Stdio::inherit())),
        ChildOutput::File(path) => {
            let open = || {
                std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(path)
                    .map_err(|source| LaunchError::Log {
                        path: path.clone(),
                        source,
                    })
            };
            Ok((Stdio::from(open()?), Stdio::from(open()?)))
        }
        ChildOutput::Lines(sink) => {
            let pipe_error = |source| LaunchError::Log {
                path: PathBuf::from("(a pipe for the children's lines)"),
                source,
            };
            let (reader, writer) = std::io::pipe().map_err(pipe_error)?;
            let writer2 = writer.try_clone().map_err(pipe_error)?;
            let sink = sink.clone();
            // Ends when every writing end is closed: both children gone.
            std::thread::Builder::new()
                .name("tdyn-child-lines".into())
                .spawn(move || {
                    use std::io::BufRead;
                    for line in std::io::BufReader::new(reader).lines() {
                        match line {
                            Ok(l) => (sink.0)(&l),
                            Err(_) => break,
                        }
                    }
                })
                .map_err(pipe_error)?;
            Ok((Stdio::from(writer), Stdio::from(writer2)))
        }
    }
}

impl Pair {
    /// Starts plant-sim, then the controller, both on `spec.bus`, and subscribes to the
    /// controller's status. If the controller cannot start, the plant is stopped again.
    pub fn start(spec: &PairSpec) -> Result<Pair, LaunchError> {
        let root = spec.bus.root.clone();
        let mut plant_cmd = Command::new(&spec.binaries.plant);
        plant_cmd
            .env("TDYN_IOX_ROOT", &root)
            .arg("--scenario")
            .arg(&spec.scenario)
            .args([
                "--prefix",
                &spec.bus.prefix,
                "--clock",
                spec.plant_clock.name(),
            ])
            .stdin(Stdio::null());
        if let Some(p) = &spec.plant_summary {
            plant_cmd.arg("--summary").arg(p);
        }
        if spec.no_rt {
            plant_cmd.arg("--no-rt");
        }
        if let Some(f) = &spec.log_filter {
            plant_cmd.env("RUST_LOG", f);
        }
        let (out, err) = child_io(&spec.output)?;
        plant_cmd.stdout(out).stderr(err);
        let mut plant =
            ChildGuard::spawn(&mut plant_cmd, "plant-sim", false).map_err(|source| {
                LaunchError::Spawn {
                    path: spec.binaries.plant.clone(),
                    source,
                }
            })?;

        let mut ctrl_cmd = Command::new(&spec.binaries.controller);
        ctrl_cmd
            .env("TDYN_IOX_ROOT", &root)
            .arg("--scenario")
            .arg(&spec.scenario)
            .args(["--prefix", &spec.bus.prefix, "--tick", spec.tick.name()])
            .stdin(Stdio::null());
        if let Some(r) = &spec.record {
            ctrl_cmd.arg("--record").arg(r);
        }
        if spec.no_rt {
            ctrl_cmd.arg("--no-rt");
        }
        if let Some(f) = &spec.log_filter {
            ctrl_cmd.env("RUST_LOG", f);
        }
        let (out, err) = match child_io(&spec.output) {
            Ok(io) => io,
            Err(e) => {
                plant.stop(libc::SIGINT, spec.stop_grace);
                return Err(e);
            }
        };
        ctrl_cmd.stdout(out).stderr(err);
        let controller = match ChildGuard::spawn(&mut ctrl_cmd, "controller", false) {
            Ok(c) => c,
            Err(source) => {
                plant.stop(libc::SIGINT, spec.stop_grace);
                return Err(LaunchError::Spawn {
                    path: spec.binaries.controller.clone(),
                    source,
                });
            }
        };
        // Progress only: without it the pair still runs, so a failure here is just logged.
        let status = match Bus::open("tdyn-launch", &spec.bus).and_then(|bus| {
            Ok(StatusFeed {
                sub: bus.subscriber::<ControllerStatus>()?,
                _bus: bus,
            })
        }) {
            Ok(feed) => Some(feed),
            Err(e) => {
                tracing::warn!("no progress from controller_status: {e}");
                None
            }
        };
        Ok(Pair {
            controller,
            plant,
            status,
            grace: spec.stop_grace,
            last_status: None,
        })
    }

    /// Process ids (controller, plant).
    pub fn pids(&self) -> (u32, u32) {
        (self.controller.pid(), self.plant.pid())
    }

    /// The newest controller_status, if a new one arrived since the last call.
    pub fn poll_status(&mut self) -> Option<ControllerStatus> {
        let feed = self.status.as_ref()?;
        match feed.sub.take_latest() {
            Ok(Some(s)) => {
                self.last_status = Some(s);
                Some(s)
            }
            _ => None,
        }
    }

    /// Runs until the controller exits, calling `on_status` with each new controller_status.
    /// When `stop` is set, asks the controller to stop (SIGINT; killed after the grace
    /// period). When the plant ends before the controller reported anything, the start
    /// failed: the controller is stopped rather than left waiting for a plant. Then the plant
    /// is stopped the same way, and both ends are returned.
    pub fn supervise(
        mut self,
        stop: &AtomicBool,
        on_status: &mut dyn FnMut(&ControllerStatus),
    ) -> PairExit {
        let mut stop_requested = false;
        let mut plant_failed_first = false;
        let mut stop_deadline: Option<Instant> = None;
        let mut controller_killed = false;
        let controller_exit = ExitWatch::of(self.controller.pid());
        let controller_status = loop {
            if let Some(st) = self.controller.try_wait() {
                break Some(st);
            }
            if stop_deadline.is_none() {
                let plant_gone = !plant_failed_first
                    && self.last_status.is_none()
                    && self.plant.try_wait().is_some();
                if plant_gone {
                    plant_failed_first = true;
                }
                if stop.load(Ordering::Relaxed) || plant_gone {
                    stop_requested = !plant_gone;
                    self.controller.signal(libc::SIGINT);
                    stop_deadline = Some(Instant::now() + self.grace);
                }
            } else if stop_deadline.is_some_and(|d| Instant::now() >= d) {
                tracing::warn!(
                    "the controller did not stop within {:?} of SIGINT: killing it",
                    self.grace
                );
                controller_killed = true;
                break self.controller.kill();
            }
            if let Some(s) = self.poll_status() {
                on_status(&s);
            }
            controller_exit.wait(POLL);
        };
        // One last look: the final status may have come just before the exit.
        if let Some(s) = self.poll_status() {
            on_status(&s);
        }
        // Asked here and waited for on its pidfd, so that the stop below finds it gone at
        // once (its own wait polls).
        let mut grace = self.grace;
        if self.plant.try_wait().is_none() {
            let asked = Instant::now();
            let plant_exit = ExitWatch::of(self.plant.pid());
            self.plant.signal(libc::SIGINT);
            plant_exit.wait(self.grace);
            // What is left of the grace period, for a plant that ignored the signal.
            grace = self
                .grace
                .saturating_sub(asked.elapsed())
                .max(Duration::from_millis(1));
        }
        let plant = self.plant.stop(libc::SIGINT, grace);
        PairExit {
            controller: ControllerExit::from_end(
                controller_status.map_or(ProcessEnd::Exited(-1), ProcessEnd::from_status),
            ),
            plant: plant
                .status
                .map_or(ProcessEnd::Exited(-1), ProcessEnd::from_status),
            stop_requested,
            controller_killed,
            plant_killed: plant.killed,
            plant_failed_first,
            last_status: self.last_status,
        }
    }

    /// Stops both now: the controller first (SIGINT, so that it publishes its final
    /// `stopped` command and writes its record), then the plant; each is killed after the
    /// grace period.
    pub fn stop(mut self) -> PairExit {
        let c = self.controller.stop(libc::SIGINT, self.grace);
        let p = self.plant.stop(libc::SIGINT, self.grace);
        PairExit {
            controller: ControllerExit::from_end(
                c.status
                    .map_or(ProcessEnd::Exited(-1), ProcessEnd::from_status),
            ),
            plant: p
                .status
                .map_or(ProcessEnd::Exited(-1), ProcessEnd::from_status),
            stop_requested: true,
            controller_killed: c.killed,
            plant_killed: p.killed,
            plant_failed_first: false,
            last_status: self.last_status,
        }
    }
}
