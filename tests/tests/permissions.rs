//! Who may command the arm (issue 4, item 6): only processes of the user that owns a robot's
//! iceoryx2 services. A second Unix user, created here, runs the real binaries against a
//! robot whose processes run as root: it must be refused with a message that says why, and
//! the root side must never see its torques or serve it state.
//!
//! These tests need root (to create the user and to switch to it); CI and the dev machine
//! run them as root. Built by another user they are ignored, with the reason
//! (`cfg(tdyn_not_root)` from tests/build.rs).

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use tdyn_tests::{Sandbox, TEST_ROOT, bin, edit, paper_scenario, read_plant_summary, wait_until};

const OTHER_USER: &str = "tdyn-other";
const SAFETY: Duration = Duration::from_secs(60);

/// uid and gid of the second user, created on first use (the tests run as root: see the
/// module's note).
fn other_user() -> (u32, u32) {
    static USER: OnceLock<(u32, u32)> = OnceLock::new();
    *USER.get_or_init(|| {
        // SAFETY: geteuid has no preconditions.
        assert_eq!(
            unsafe { libc::geteuid() },
            0,
            "the permission tests need root (to create user {OTHER_USER} and run a process as it)"
        );
        if lookup(OTHER_USER).is_none() {
            let st = std::process::Command::new("useradd")
                .args(["-M", "-r", "-s", "/usr/sbin/nologin", OTHER_USER])
                .status()
                .expect("useradd");
            // A parallel test may have created it in the meantime; the lookup decides.
            if !st.success() {
                eprintln!("useradd {OTHER_USER}: {st}");
            }
        }
        let ids = lookup(OTHER_USER).unwrap_or_else(|| panic!("cannot create user {OTHER_USER}"));
        assert_ne!(ids.0, 0, "{OTHER_USER} must not be root");
        ids
    })
}

fn lookup(name: &str) -> Option<(u32, u32)> {
    let c = std::ffi::CString::new(name).unwrap();
    // SAFETY: getpwnam with a valid C string; the result is read at once (the tests that
    // call it are serialised by the OnceLock above).
    let pw = unsafe { libc::getpwnam(c.as_ptr()) };
    if pw.is_null() {
        None
    } else {
        // SAFETY: non-null result of getpwnam.
        Some(unsafe { ((*pw).pw_uid, (*pw).pw_gid) })
    }
}

/// Whether every folder from `/` down to `path`'s parent lets others through, and `path`
/// lets others execute it.
fn others_can_execute(path: &Path) -> bool {
    let mode = |p: &Path| std::fs::metadata(p).map_or(0, |m| m.permissions().mode());
    mode(path) & 0o001 != 0
        && path
            .ancestors()
            .skip(1)
            .all(|d| d.as_os_str().is_empty() || mode(d) & 0o001 != 0)
}

/// Binary `name`, at a path the other user can execute (copied to a 0755 folder if the
/// build folder is not traversable by others).
fn binary_for_other(name: &str) -> PathBuf {
    let p = bin(name);
    if others_can_execute(&p) {
        return p;
    }
    let dir = std::env::temp_dir().join(format!("tdyn-perm-bin-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    let copy = dir.join(name);
    if !copy.exists() {
        std::fs::copy(&p, &copy).unwrap();
        std::fs::set_permissions(&copy, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    assert!(
        others_can_execute(&copy),
        "{} not executable by others",
        copy.display()
    );
    copy
}

/// A command running binary `name` of this sandbox as the other user.
fn as_other(sb: &Sandbox, name: &str, ids: (u32, u32)) -> std::process::Command {
    // Same environment as the root side (prefix, root, log level), other user.
    let root_side = sb.command(name);
    let mut c = std::process::Command::new(binary_for_other(name));
    for (k, v) in root_side.get_envs() {
        if let Some(v) = v {
            c.env(k, v);
        }
    }
    c.current_dir(&sb.dir)
        .stdin(std::process::Stdio::null())
        .uid(ids.0)
        .gid(ids.1);
    c
}

/// The sandbox folder must be readable by the other user (it reads the scenario there).
fn open_sandbox(sb: &Sandbox) {
    std::fs::set_permissions(&sb.dir, std::fs::Permissions::from_mode(0o755)).unwrap();
}

fn short_wait_scenario(sb: &Sandbox) -> PathBuf {
    let text = edit(
        &paper_scenario(),
        "wait_for_plant_s = 10.0",
        "wait_for_plant_s = 1.0",
    );
    let p = sb.write("s.toml", &text);
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
    p
}

/// Files of this robot under the iceoryx2 root and in /dev/shm are owner-only (iceoryx2's
/// default, i.e. its `dev_permissions` feature is off). The one exception is iceoryx2's
/// 16-byte `…global_mgmt` file in /dev/shm, which it creates 0666 by design.
fn assert_owner_only(sb: &Sandbox) {
    let mark = format!("iox2_{}_", sb.prefix);
    let mut checked = 0;
    let mut visit = |p: &Path, m: &std::fs::Metadata| {
        let mode = m.permissions().mode() & 0o777;
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if name.ends_with(".global_mgmt") {
            return;
        }
        assert_eq!(
            mode & 0o007,
            0,
            "{} is accessible by other users: mode {mode:o}",
            p.display()
        );
        if m.is_file() {
            assert_eq!(mode & 0o077, 0, "{}: mode {mode:o}", p.display());
        }
        checked += 1;
    };
    for dir in [
        PathBuf::from(TEST_ROOT),
        PathBuf::from(TEST_ROOT).join("services"),
        PathBuf::from(TEST_ROOT).join("nodes"),
        PathBuf::from("/dev/shm"),
    ] {
        if dir.ends_with("services") || dir.ends_with("nodes") {
            visit(&dir, &std::fs::metadata(&dir).unwrap());
        }
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            if e.file_name().to_string_lossy().starts_with(&mark)
                && let Ok(m) = e.metadata()
            {
                visit(&e.path(), &m);
            }
        }
    }
    assert!(
        checked > 5,
        "found only {checked} iceoryx2 files of the robot"
    );
}

/// The refusal must say what is wrong and what to do.
fn assert_clear_refusal(who: &str, code: Option<i32>, log: &str) {
    assert!(
        code.is_some_and(|c| c != 0),
        "{who} as {OTHER_USER} must fail: {code:?}\n{log}"
    );
    assert!(!log.contains("panicked"), "{who}: {log}");
    assert!(
        log.contains("another user") && log.contains("same account"),
        "{who} as {OTHER_USER}: the message must say that another user owns the robot's services and to run under the same account; got:\n{log}"
    );
}

/// A controller of another user against a plant run by root: refused with a clear message;
/// from its own iceoryx2 root (where it can create a node) it cannot open the plant's
/// joint_state either; the plant never accepts a torque and stays in its safe torque.
#[test]
#[cfg_attr(
    tdyn_not_root,
    ignore = "needs root: creates a second Unix user and runs a process as it"
)]
fn other_users_controller_is_refused_and_the_plant_accepts_no_torque() {
    let ids = other_user();
    let sb = Sandbox::new("perm_ctrl");
    open_sandbox(&sb);
    let scenario = short_wait_scenario(&sb);
    let summary = sb.dir.join("plant.bin");
    let mut plant_cmd = sb.command("plant-sim");
    plant_cmd
        .arg("--scenario")
        .arg(&scenario)
        .arg("--summary")
        .arg(&summary);
    let mut plant = sb.spawn("plant", plant_cmd);
    let bus = tdyn_tests::test_bus(&sb, "test-peer");
    let states = bus.subscriber::<tdyn_protocol::JointState>().unwrap();
    wait_until("the plant's first state", SAFETY, || {
        states.take_latest().unwrap().is_some()
    });
    assert_owner_only(&sb);

    // 1. Same root and prefix as the plant.
    let mut c = as_other(&sb, "controller", ids);
    c.arg("--scenario").arg(&scenario);
    let mut ctrl = sb.spawn("other-controller", c);
    let st = ctrl.wait(SAFETY);
    let log_same_root = ctrl.log();
    // 2. Its own root, same prefix: it can create a node there, but the plant's services
    //    and shared memory stay out of reach.
    let own_root = format!("/tmp/tdyn-o{}/", std::process::id());
    let mut c = as_other(&sb, "controller", ids);
    c.arg("--scenario")
        .arg(&scenario)
        .env("TDYN_IOX_ROOT", &own_root);
    let mut ctrl2 = sb.spawn("other-controller-own-root", c);
    let st2 = ctrl2.wait(SAFETY);
    let _ = std::fs::remove_dir_all(&own_root);

    assert!(plant.running(), "plant:\n{}", plant.log());
    plant.signal(libc::SIGINT);
    assert!(plant.wait(SAFETY).success(), "plant:\n{}", plant.log());
    let s = read_plant_summary(&summary);
    eprintln!(
        "other user's controller: same root -> {st}: {}; own root -> {st2}; plant: {} cycles, {} braked, {} rejected",
        log_same_root.trim(),
        s.cycles,
        s.braked_cycles,
        s.rejected_torques
    );
    assert!(s.cycles > 0);
    assert_eq!(
        (
            s.braked_cycles,
            s.safe_cycles,
            s.max_consecutive_missed,
            s.rejected_torques,
            s.foreign_torques
        ),
        (s.cycles, 0, 0, 0, 0),
        "the plant never got a torque (so missed none: no controller ever connected) and stayed on its brakes"
    );
    assert_eq!(
        st2.code(),
        Some(3),
        "from its own root the other user finds no joint_state:\n{}",
        ctrl2.log()
    );
    assert!(!ctrl2.log().contains("plant found"), "{}", ctrl2.log());
    assert!(!log_same_root.contains("plant found"), "{log_same_root}");
    assert_clear_refusal("controller", st.code(), &log_same_root);
}

/// A plant (bridge) of another user while a root controller waits: refused with a clear
/// message, and the controller never receives a joint_state from it.
#[test]
#[cfg_attr(
    tdyn_not_root,
    ignore = "needs root: creates a second Unix user and runs a process as it"
)]
fn other_users_plant_is_refused_and_the_controller_gets_no_state() {
    let ids = other_user();
    let sb = Sandbox::new("perm_plant");
    open_sandbox(&sb);
    let scenario = short_wait_scenario(&sb);
    // The root controller opens the robot's services first and waits for a plant.
    let mut ctrl_cmd = sb.command("controller");
    ctrl_cmd
        .arg("--scenario")
        .arg(&scenario)
        .env("RUST_LOG", "info");
    let mut ctrl = sb.spawn("controller", ctrl_cmd);
    wait_until("the controller waiting for a plant", SAFETY, || {
        ctrl.log().contains("waiting for joint_state")
    });
    let mut c = as_other(&sb, "plant-sim", ids);
    c.arg("--scenario")
        .arg(&scenario)
        .args(["--cycles", "2000"]);
    let mut plant = sb.spawn("other-plant", c);
    let st = plant.wait(SAFETY);
    let cst = ctrl.wait(SAFETY);
    eprintln!(
        "other user's plant: {st}: {}; root controller: {cst}",
        plant.log().trim()
    );
    assert_eq!(
        cst.code(),
        Some(3),
        "the root controller never saw a state:\n{}",
        ctrl.log()
    );
    assert!(!ctrl.log().contains("plant found"), "{}", ctrl.log());
    assert_clear_refusal("plant-sim", st.code(), &plant.log());
}

/// The binaries' files are reachable by the other user in this setup (else the tests above
/// would prove nothing but a missing execute bit): it can run `--check`.
#[test]
#[cfg_attr(
    tdyn_not_root,
    ignore = "needs root: creates a second Unix user and runs a process as it"
)]
fn other_user_can_run_the_binaries_at_all() {
    let ids = other_user();
    let sb = Sandbox::new("perm_exec");
    open_sandbox(&sb);
    let mut c = as_other(&sb, "controller", ids);
    c.arg("--check");
    let o = tdyn_tests::run_with_timeout(c, SAFETY);
    assert!(
        o.status.success(),
        "controller --check as {OTHER_USER}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let meta = std::fs::metadata(binary_for_other("controller")).unwrap();
    assert_eq!(meta.mode() & 0o001, 0o001);
}
