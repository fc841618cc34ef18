//! `tdyn status --watch` in a real terminal (a tmux pane): it finds the robot running under
//! its iceoryx2 root, shows its mode and figures, redraws them in place as they change, and
//! quits on `q`. Needs tmux (`.ci/run` installs it when missing).

use std::process::Command;
use std::time::{Duration, Instant};

use tdyn_tests::{Sandbox, bin, wait_until};

/// Safety timeout of waits (not a timing bound).
const SAFETY: Duration = Duration::from_secs(60);

/// A tmux server of this test alone (its own socket), killed on drop.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn cmd(&self) -> Command {
        let mut c = Command::new("tmux");
        c.args(["-L", &self.socket]);
        c
    }

    fn screen(&self) -> String {
        let o = self
            .cmd()
            .args(["capture-pane", "-p", "-t", "view"])
            .output()
            .expect("tmux capture-pane");
        String::from_utf8_lossy(&o.stdout).to_string()
    }

    fn running(&self) -> bool {
        self.cmd()
            .args(["has-session", "-t", "view"])
            .output()
            .is_ok_and(|o| o.status.success())
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.cmd().arg("kill-server").output();
    }
}

/// The number after `word` on the first line that has it.
fn number_after(screen: &str, word: &str) -> Option<u64> {
    screen
        .split(word)
        .nth(1)?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[test]
fn status_watch_redraws_every_running_robot_in_place_and_quits_on_q() {
    assert!(
        Command::new("tmux").arg("-V").output().is_ok(),
        "this test needs tmux: apt-get install tmux (.ci/run does it)"
    );
    let sb = Sandbox::new("status_tui");
    // A root of this test alone: the view shows every robot under its root, and the other
    // tests' robots live under the shared test root.
    let root = format!("/tmp/tdyn-tui-{}/", std::process::id());
    std::fs::create_dir_all(&root).unwrap();
    let with_root = |name: &str| {
        let mut c = sb.command(name);
        c.env("TDYN_IOX_ROOT", &root);
        c
    };
    let plant = sb.spawn("plant", with_root("plant-sim"));
    let mut ctrl = with_root("controller");
    ctrl.args(["--forever", "--tick", "state"]);
    let controller = sb.spawn("controller", ctrl);

    let tmux = Tmux {
        socket: format!("tdyn-test-{}", std::process::id()),
    };
    // No TDYN_PREFIX for the view: it must find the robot by itself.
    let view = format!(
        "env -u TDYN_PREFIX TDYN_IOX_ROOT={root} {} status --watch",
        bin("tdyn").display()
    );
    let st = tmux
        .cmd()
        .args([
            "new-session",
            "-d",
            "-s",
            "view",
            "-x",
            "120",
            "-y",
            "40",
            &view,
        ])
        .status()
        .expect("tmux new-session");
    assert!(st.success());

    wait_until("the robot in run mode on the screen", SAFETY, || {
        let s = tmux.screen();
        s.contains(&format!("{}  RUN", sb.prefix)) && s.contains("set-point")
    });
    let first = tmux.screen();
    let cycles_1 = number_after(&first, "cycles ").expect("a cycle count");
    for want in [
        "1 robot under",
        "wake-up",
        "compute",
        "plant applying",
        "end2end",
        "normal force (task axis 2 of 2)",
        "force ",
    ] {
        assert!(first.contains(want), "{want:?} not on the screen:\n{first}");
    }
    // It redraws in place: the figures change, and the screen still holds one block.
    let t0 = Instant::now();
    let later = loop {
        let s = tmux.screen();
        if number_after(&s, "cycles ").is_some_and(|c| c > cycles_1 + 500) {
            break s;
        }
        assert!(t0.elapsed() < SAFETY, "the cycle count never moved:\n{s}");
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(
        later.matches(&format!("{}  RUN", sb.prefix)).count(),
        1,
        "redrawn in place, not appended:\n{later}"
    );
    assert_eq!(later.matches("tdyn status ").count(), 1, "{later}");

    // q ends it and gives the terminal back.
    let st = tmux
        .cmd()
        .args(["send-keys", "-t", "view", "q"])
        .status()
        .unwrap();
    assert!(st.success());
    wait_until("tdyn status to quit on q", SAFETY, || !tmux.running());
    drop((controller, plant));
    let _ = std::fs::remove_dir_all(&root);
}
