//! The terminal side of `tdyn status --watch` on a terminal: finds every robot running under
//! the iceoryx2 root, follows their status and trace topics, and redraws the screen in place
//! (alternate screen, like `top`) until `q` or ctrl-c. Plain ANSI escapes and termios: the
//! screen is a few lines of text, which needs no terminal library.

use std::collections::BTreeMap;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use tdyn_protocol::claim::{Role, holder};
use tdyn_protocol::{Bus, BusConfig, ControllerStatus, ControllerTrace, PlantStatus, Sub};

use super::view::{RobotView, render};

/// One tick: a force sample per robot and a redraw.
const TICK: Duration = Duration::from_millis(100);

/// How often the robots under the root are looked for again.
const RESCAN: Duration = Duration::from_secs(1);

/// The service prefixes of the robots running under `root`: a controller or plant claims its
/// role there (`<root>tdyn/<file prefix><role>.lock`, see `tdyn_protocol::claim`), and a
/// live holder makes a running robot.
pub fn running_robots(root: &str) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(format!("{root}tdyn")) else {
        return Vec::new();
    };
    let mut out: Vec<String> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let rest = name.strip_prefix("iox2_")?;
            let fp = rest
                .strip_suffix("_controller.lock")
                .or_else(|| rest.strip_suffix("_plant.lock"))?;
            // The file prefix writes '/' as '+' (a prefix never holds '+').
            let prefix = fp.replace('+', "/");
            let cfg = BusConfig::with_root(&prefix, root).ok()?;
            (holder(&cfg, Role::Controller).is_some() || holder(&cfg, Role::Plant).is_some())
                .then_some(prefix)
        })
        .collect();
    out.sort();
    out.dedup();
    out
}

/// The ports of one followed robot.
struct Ports {
    _bus: Bus,
    c: Sub<ControllerStatus>,
    p: Sub<PlantStatus>,
    t: Sub<ControllerTrace>,
}

impl Ports {
    fn open(cfg: &BusConfig) -> Result<Ports, tdyn_protocol::BusError> {
        let bus = Bus::open("tdyn-status-top", cfg)?;
        Ok(Ports {
            c: bus.subscriber::<ControllerStatus>()?,
            p: bus.subscriber::<PlantStatus>()?,
            // The newest trace per tick is all the view needs.
            t: bus.subscriber_with_buffer::<ControllerTrace>(1)?,
            _bus: bus,
        })
    }
}

/// A robot on the screen: its view, and its ports unless they could not be opened (another
/// user's robot, say), which the view then says instead of ending.
struct Followed {
    view: RobotView,
    ports: Option<Ports>,
}

impl Followed {
    fn open(cfg: &BusConfig) -> Followed {
        let mut view = RobotView::new(&cfg.prefix);
        let ports = Ports::open(cfg)
            .map_err(|e| view.problem = Some(e.to_string()))
            .ok();
        Followed { view, ports }
    }

    fn tick(&mut self) {
        let Some(ports) = &self.ports else { return };
        let read = (|| -> Result<_, tdyn_protocol::BusError> {
            Ok((
                ports.c.take_latest()?,
                ports.p.take_latest()?,
                ports.t.take_latest()?,
            ))
        })();
        match read {
            Ok((c, p, t)) => self.view.update(c, p, t),
            Err(e) => self.view.problem = Some(e.to_string()),
        }
    }
}

/// Raw-ish terminal for the life of the view: no echo, keys one at a time (ctrl-c still
/// signals), the alternate screen, no cursor. Restored on drop, also on an error or a panic.
struct Terminal {
    saved: Option<libc::termios>,
}

impl Terminal {
    fn enter() -> Terminal {
        // SAFETY: tcgetattr/tcsetattr on stdin with a valid termios.
        let saved = unsafe {
            let mut t: libc::termios = core::mem::zeroed();
            if libc::tcgetattr(0, &mut t) == 0 {
                let saved = t;
                t.c_lflag &= !(libc::ICANON | libc::ECHO);
                t.c_cc[libc::VMIN] = 0;
                t.c_cc[libc::VTIME] = 0;
                libc::tcsetattr(0, libc::TCSANOW, &t);
                Some(saved)
            } else {
                None
            }
        };
        print!("\x1b[?1049h\x1b[?25l\x1b[2J");
        let _ = std::io::stdout().flush();
        Terminal { saved }
    }

    /// (columns, rows) of the terminal.
    fn size() -> (usize, usize) {
        // SAFETY: TIOCGWINSZ fills a winsize.
        unsafe {
            let mut ws: libc::winsize = core::mem::zeroed();
            if libc::ioctl(1, libc::TIOCGWINSZ, &mut ws) == 0 && ws.ws_col > 0 {
                (usize::from(ws.ws_col), usize::from(ws.ws_row))
            } else {
                (100, 40)
            }
        }
    }

    /// Whether `q` was pressed (reads what is pending on stdin, never blocks).
    fn quit_pressed() -> bool {
        let mut buf = [0u8; 64];
        // SAFETY: reading into a local buffer; VMIN = VTIME = 0 make it return at once.
        let n = unsafe { libc::read(0, buf.as_mut_ptr().cast(), buf.len()) };
        n > 0 && buf[..n as usize].iter().any(|&b| b == b'q' || b == b'Q')
    }

    fn draw(lines: &[String]) {
        let mut out = String::from("\x1b[H");
        for l in lines {
            out.push_str(l);
            out.push_str("\x1b[K\r\n");
        }
        out.push_str("\x1b[J");
        print!("{out}");
        let _ = std::io::stdout().flush();
    }
}

impl Drop for Terminal {
    fn drop(&mut self) {
        print!("\x1b[?25h\x1b[?1049l");
        let _ = std::io::stdout().flush();
        if let Some(t) = &self.saved {
            // SAFETY: restoring the attributes read at start.
            unsafe { libc::tcsetattr(0, libc::TCSANOW, t) };
        }
    }
}

/// The local time of day, for the header (from the C library: no time zone crate).
fn clock() -> String {
    // SAFETY: time and localtime_r with valid pointers.
    unsafe {
        let t = libc::time(core::ptr::null_mut());
        let mut tm: libc::tm = core::mem::zeroed();
        libc::localtime_r(&t, &mut tm);
        format!("{:02}:{:02}:{:02}", tm.tm_hour, tm.tm_min, tm.tm_sec)
    }
}

/// Runs the view until `q` or ctrl-c. `only`: follow that robot alone (`--prefix`); else every
/// robot under `root`.
pub fn run(root: &str, only: Option<&BusConfig>, stop: &AtomicBool) -> Result<()> {
    let mut robots: BTreeMap<String, Followed> = BTreeMap::new();
    let mut last_scan: Option<Instant> = None;
    let _term = Terminal::enter();
    loop {
        if last_scan.is_none_or(|t| t.elapsed() >= RESCAN) {
            let found: Vec<BusConfig> = match only {
                Some(cfg) => vec![cfg.clone()],
                None => running_robots(root)
                    .iter()
                    .filter_map(|p| BusConfig::with_root(p, root).ok())
                    .collect(),
            };
            // Robots that ended leave the screen; new ones join it.
            robots.retain(|p, _| found.iter().any(|c| &c.prefix == p));
            for cfg in found {
                if !robots.contains_key(&cfg.prefix) {
                    robots.insert(cfg.prefix.clone(), Followed::open(&cfg));
                }
            }
            last_scan = Some(Instant::now());
        }
        for r in robots.values_mut() {
            r.tick();
        }
        let views: Vec<RobotView> = robots.values().map(|r| r.view.clone()).collect();
        let (w, h) = Terminal::size();
        Terminal::draw(&render(&views, root, &clock(), w, h));
        let next = Instant::now() + TICK;
        while Instant::now() < next {
            if stop.load(Ordering::Relaxed) || Terminal::quit_pressed() {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}
