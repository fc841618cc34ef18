//! The C ABI as a C program calls it (through the extern functions), against a controller
//! played by the test over real iceoryx2: bad settings are refused naming the field, a
//! second bridge naming the first, calls out of order or from another thread with what to
//! do; the endpoint keeps the arm on its brakes until a controller commands it, binds that
//! controller, enforces the plant's own limits, refuses another controller's torques, holds
//! then applies the safe torque, and takes the final command as the release.

use core::ffi::CStr;
use std::ffi::CString;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use tdyn_bridge_c::*;
use tdyn_protocol::{
    Bus, BusConfig, ControllerMode, JointState, JointTorque, Pub, Sub, command_flags,
};

const ROOT: &str = "/tmp/tdyn-t/";

/// A fresh prefix per test (parallel tests share nothing).
fn prefix(test: &str) -> CString {
    static N: AtomicUsize = AtomicUsize::new(0);
    CString::new(format!(
        "abi{}-{}-{test}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ))
    .unwrap()
}

fn root() -> CString {
    std::fs::create_dir_all(ROOT).unwrap();
    CString::new(ROOT).unwrap()
}

/// A valid two-joint config on `prefix`.
fn config(prefix: &CString, root: &CString, clock: u32) -> TdynBridgeConfig {
    let mut c = core::mem::MaybeUninit::<TdynBridgeConfig>::uninit();
    // SAFETY: a writable config.
    unsafe { tdyn_bridge_config_init(c.as_mut_ptr(), 2) };
    // SAFETY: just initialised.
    let mut c = unsafe { c.assume_init() };
    c.prefix = prefix.as_ptr();
    c.root = root.as_ptr();
    c.clock = clock;
    c.log_events = 0;
    c.hold_cycles = 3;
    c.safe_damping_nms_per_rad[..2].fill(10.0);
    c.tau_max_nm[..2].fill(100.0);
    // 1e5 N m/s at 1 kHz: at most 100 N m per period.
    c.tau_rate_max_nm_per_s[..2].fill(1e5);
    c
}

fn last_error() -> String {
    // SAFETY: the library returns a NUL-terminated buffer of this thread.
    unsafe { CStr::from_ptr(tdyn_last_error()) }
        .to_string_lossy()
        .into_owned()
}

fn open(c: &TdynBridgeConfig) -> Result<*mut TdynBridge, (i32, String)> {
    let mut b = core::ptr::null_mut();
    // SAFETY: valid pointers.
    let rc = unsafe { tdyn_bridge_open(c, &mut b) };
    if rc == TDYN_OK {
        assert!(!b.is_null());
        Ok(b)
    } else {
        assert!(b.is_null(), "no handle on failure");
        Err((rc, last_error()))
    }
}

fn refused(c: &TdynBridgeConfig, code: i32, needle: &str) {
    match open(c) {
        Ok(b) => {
            // SAFETY: our handle.
            unsafe { tdyn_bridge_close(b) };
            panic!("accepted a config that should be refused with {needle:?}");
        }
        Err((rc, msg)) => {
            assert_eq!(rc, code, "{msg}");
            assert!(msg.contains(needle), "{msg:?} does not name {needle:?}");
        }
    }
}

#[test]
fn open_refuses_bad_settings_naming_the_field() {
    let (p, r) = (prefix("bad"), root());
    let good = config(&p, &r, TDYN_CLOCK_LOCKSTEP);
    refused(
        &TdynBridgeConfig { dof: 0, ..good },
        TDYN_ERR_ARGUMENT,
        "tdyn_bridge_config.dof: 0 joints",
    );
    refused(
        &TdynBridgeConfig { dof: 9, ..good },
        TDYN_ERR_ARGUMENT,
        "give 1 to 8",
    );
    let mut c = good;
    c.tau_max_nm[1] = 0.0;
    refused(&c, TDYN_ERR_ARGUMENT, "tau_max_nm[1]: 0");
    let mut c = good;
    c.tau_rate_max_nm_per_s[0] = f64::NAN;
    refused(&c, TDYN_ERR_ARGUMENT, "tau_rate_max_nm_per_s[0]: NaN");
    let mut c = good;
    c.safe_damping_nms_per_rad[1] = -1.0;
    refused(&c, TDYN_ERR_ARGUMENT, "safe_damping_nms_per_rad[1]");
    refused(
        &TdynBridgeConfig { clock: 7, ..good },
        TDYN_ERR_ARGUMENT,
        "clock: 7",
    );
    refused(
        &TdynBridgeConfig {
            force_components: 4,
            ..good
        },
        TDYN_ERR_ARGUMENT,
        "force_components: 4",
    );
    refused(
        &TdynBridgeConfig {
            period_ns: 0,
            ..good
        },
        TDYN_ERR_ARGUMENT,
        "period_ns",
    );
    refused(
        &TdynBridgeConfig {
            republish_ns: 0,
            ..good
        },
        TDYN_ERR_ARGUMENT,
        "republish_ns",
    );
    refused(
        &TdynBridgeConfig {
            abi_version: 99,
            ..good
        },
        TDYN_ERR_ABI,
        "abi_version is 99",
    );
    let spaced = CString::new("has space").unwrap();
    refused(
        &TdynBridgeConfig {
            prefix: spaced.as_ptr(),
            ..good
        },
        TDYN_ERR_ARGUMENT,
        "\"has space\"",
    );
    let mut b = core::ptr::null_mut();
    // SAFETY: a NULL config is refused, not read.
    assert_eq!(
        unsafe { tdyn_bridge_open(core::ptr::null(), &mut b) },
        TDYN_ERR_ARGUMENT
    );
    assert!(last_error().contains("cfg is NULL"));
    // SAFETY: as above.
    assert_eq!(
        unsafe { tdyn_bridge_open(&good, core::ptr::null_mut()) },
        TDYN_ERR_ARGUMENT
    );
    // The good one opens.
    let b = open(&good).unwrap();
    // SAFETY: our handle.
    unsafe { tdyn_bridge_close(b) };
}

#[test]
fn a_second_bridge_on_a_prefix_is_refused_naming_the_first() {
    let (p, r) = (prefix("second"), root());
    let c = config(&p, &r, TDYN_CLOCK_REALTIME);
    let first = open(&c).unwrap();
    refused(
        &c,
        TDYN_ERR_CLAIMED,
        &format!(
            "another plant is running on prefix {:?}: pid {}",
            p.to_str().unwrap(),
            std::process::id()
        ),
    );
    // SAFETY: our handle.
    unsafe { tdyn_bridge_close(first) };
    // Closed: the prefix is free again.
    let again = open(&c).unwrap();
    // SAFETY: our handle.
    unsafe { tdyn_bridge_close(again) };
}

fn reading(q: [f64; 2]) -> TdynReading {
    // SAFETY: all-zero is a valid reading.
    let mut r: TdynReading = unsafe { core::mem::zeroed() };
    r.q_rad[..2].copy_from_slice(&q);
    r.qd_rad_s[..2].copy_from_slice(&[1.0, -1.0]);
    r
}

fn zero_command() -> TdynCommand {
    // SAFETY: all-zero is a valid command.
    unsafe { core::mem::zeroed() }
}

#[test]
fn calls_out_of_order_or_from_another_thread_are_refused() {
    let (p, r) = (prefix("order"), root());
    let b = open(&config(&p, &r, TDYN_CLOCK_REALTIME)).unwrap();
    let mut cmd = zero_command();
    // SAFETY: our handle and valid pointers throughout.
    unsafe {
        assert_eq!(tdyn_bridge_take_torque(b, &mut cmd), TDYN_ERR_ORDER);
        assert!(
            last_error().contains("before tdyn_bridge_publish"),
            "{}",
            last_error()
        );
        assert_eq!(
            tdyn_bridge_publish(b, &reading([0.1, 0.2]), core::ptr::null_mut()),
            TDYN_OK
        );
        assert_eq!(
            tdyn_bridge_publish(b, &reading([0.1, 0.2]), core::ptr::null_mut()),
            TDYN_ERR_ORDER
        );
        assert!(
            last_error().contains("twice without taking a decision"),
            "{}",
            last_error()
        );
        assert_eq!(
            tdyn_bridge_publish(
                core::ptr::null_mut(),
                &reading([0.0; 2]),
                core::ptr::null_mut()
            ),
            TDYN_ERR_ARGUMENT
        );
        assert!(last_error().contains("handle is NULL"));
        assert_eq!(
            tdyn_bridge_publish(b, core::ptr::null(), core::ptr::null_mut()),
            TDYN_ERR_ARGUMENT
        );
    }
    let handle = b as usize;
    let (rc, msg) = std::thread::spawn(move || {
        let mut cmd = zero_command();
        // SAFETY: the handle is alive; the library refuses the foreign thread before use.
        let rc = unsafe { tdyn_bridge_take_torque(handle as *mut TdynBridge, &mut cmd) };
        (rc, last_error())
    })
    .join()
    .unwrap();
    assert_eq!(rc, TDYN_ERR_ORDER);
    assert!(msg.contains("another thread"), "{msg}");
    // SAFETY: our handle.
    unsafe {
        assert_eq!(tdyn_bridge_take_torque(b, &mut cmd), TDYN_OK);
        tdyn_bridge_close(b);
    }
}

/// The test's controller: reads states, sends torques.
struct FakeController {
    states: Sub<JointState>,
    torques: Pub<JointTorque>,
    _bus: Bus,
}

impl FakeController {
    fn new(prefix: &CString) -> FakeController {
        let cfg = BusConfig::with_root(prefix.to_str().unwrap(), ROOT).unwrap();
        let bus = Bus::open("fake-controller", &cfg).unwrap();
        FakeController {
            states: bus.subscriber::<JointState>().unwrap(),
            torques: bus.publisher::<JointTorque>().unwrap(),
            _bus: bus,
        }
    }

    fn state(&self) -> JointState {
        for _ in 0..2000 {
            if let Some(s) = self.states.take_latest().unwrap() {
                return s;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        panic!("no joint_state from the bridge");
    }

    fn send(
        &self,
        id: u64,
        seq: u64,
        answers: u64,
        tau: [f64; 2],
        mode: ControllerMode,
        flags: u32,
    ) {
        let mut t = JointTorque {
            seq,
            answers_seq: answers,
            dof: 2,
            mode: mode as u32,
            flags,
            controller_id: id,
            ..JointTorque::default()
        };
        t.tau_nm[..2].copy_from_slice(&tau);
        self.torques.publish(&t).unwrap();
    }
}

/// Waits (lockstep) until the period is decided.
fn decide(b: *mut TdynBridge) -> TdynCommand {
    let mut cmd = zero_command();
    for _ in 0..100 {
        // SAFETY: our handle.
        match unsafe { tdyn_bridge_wait_torque(b, 20_000_000, &mut cmd) } {
            TDYN_OK => return cmd,
            TDYN_TIMEOUT => continue,
            rc => panic!("wait_torque: {rc}: {}", last_error()),
        }
    }
    panic!("no decision within 2 s");
}

fn info(b: *mut TdynBridge) -> TdynControllerInfo {
    // SAFETY: zeroed is valid; our handle.
    unsafe {
        let mut i: TdynControllerInfo = core::mem::zeroed();
        assert_eq!(tdyn_bridge_read_controller(b, &mut i), TDYN_OK);
        i
    }
}

fn counts(b: *mut TdynBridge) -> TdynBridgeCounts {
    let mut c = TdynBridgeCounts::default();
    // SAFETY: our handle.
    assert_eq!(unsafe { tdyn_bridge_read_counts(b, &mut c) }, TDYN_OK);
    c
}

fn publish(b: *mut TdynBridge, q: [f64; 2]) -> u64 {
    let mut seq = u64::MAX;
    // SAFETY: our handle, valid pointers.
    assert_eq!(
        unsafe { tdyn_bridge_publish(b, &reading(q), &mut seq) },
        TDYN_OK,
        "{}",
        last_error()
    );
    seq
}

#[test]
fn lockstep_endpoint_brakes_binds_limits_refuses_others_and_takes_the_final_command() {
    let (p, r) = (prefix("lockstep"), root());
    let b = open(&config(&p, &r, TDYN_CLOCK_LOCKSTEP)).unwrap();
    let ctrl = FakeController::new(&p);
    const A: u64 = 0xA;
    const B: u64 = 0xB;

    // State 0: on the brakes, nobody bound, lockstep; no answer yet: nothing is decided.
    assert_eq!(publish(b, [0.1, 0.2]), 0);
    let s = ctrl.state();
    assert_eq!((s.seq, s.stamp_ns, s.dof, s.controller_id), (0, 0, 2, 0));
    assert_ne!(s.status & TDYN_PLANT_BRAKED, 0);
    assert_ne!(s.status & TDYN_PLANT_LOCKSTEP, 0);
    assert_eq!(s.q_rad[..2], [0.1, 0.2]);
    let mut cmd = zero_command();
    // SAFETY: our handle.
    assert_eq!(
        unsafe { tdyn_bridge_wait_torque(b, 2_000_000, &mut cmd) },
        TDYN_TIMEOUT
    );
    assert_eq!(info(b).mode, TDYN_MODE_NONE);

    // A answers state 0 asking for far more than the plant allows: its torque limit is
    // 100 N m, its rate limit 100 N m per period from zero.
    ctrl.send(A, 0, 0, [500.0, -20.0], ControllerMode::Run, 0);
    let cmd = decide(b);
    assert_eq!(cmd.apply, TDYN_APPLY_TORQUE);
    assert_eq!(cmd.tau_nm[..2], [100.0, -20.0]);
    assert_eq!(
        (cmd.fresh, cmd.answered, cmd.controller_id, cmd.answers_seq),
        (1, 1, A, 0)
    );
    assert_eq!(cmd.plant_flags & TDYN_PLANT_BRAKED, 0);
    let i = info(b);
    assert_eq!(
        (i.controller_id, i.present, i.mode, i.released),
        (A, 1, TDYN_MODE_RUN, 0)
    );

    // State 1 reports A as the bound controller and the torque applied; its stamp is the
    // simulated time.
    assert_eq!(publish(b, [0.1, 0.2]), 1);
    let s = ctrl.state();
    assert_eq!((s.seq, s.stamp_ns, s.controller_id), (1, 1_000_000, A));
    assert_eq!(s.tau_applied_nm[..2], [100.0, -20.0]);
    // B's answer to state 1 is refused and counted; it decides nothing.
    ctrl.send(B, 0, 1, [-90.0, 90.0], ControllerMode::Run, 0);
    // SAFETY: our handle.
    assert_eq!(
        unsafe { tdyn_bridge_wait_torque(b, 20_000_000, &mut cmd.clone()) },
        TDYN_TIMEOUT
    );
    assert_eq!(counts(b).foreign_torques, 1);

    // A's final command answers state 0 (the one its last run torque answered): it is the
    // answer all the same, and releases the arm to the safe torque -D qd.
    ctrl.send(
        A,
        1,
        0,
        [30.0, 30.0],
        ControllerMode::Stopped,
        command_flags::FINAL,
    );
    let cmd = decide(b);
    assert_eq!(cmd.controller_mode, TDYN_MODE_STOPPED);
    assert_ne!(cmd.plant_flags & TDYN_PLANT_SAFE_TORQUE, 0);
    assert_eq!(
        cmd.tau_nm[..2],
        [-10.0, 10.0],
        "-D qd with D = 10, qd = (1, -1)"
    );
    let i = info(b);
    assert_eq!((i.present, i.released, i.mode), (0, 1, TDYN_MODE_STOPPED));
    assert_ne!(i.flags & command_flags::FINAL, 0);

    // After the release another controller may take over.
    publish(b, [0.1, 0.2]);
    ctrl.send(B, 1, 2, [5.0, 5.0], ControllerMode::Run, 0);
    let cmd = decide(b);
    assert_eq!((cmd.controller_id, cmd.tau_nm[0]), (B, 5.0));

    // An interrupt ends a wait without a decision.
    publish(b, [0.1, 0.2]);
    // SAFETY: our handle.
    unsafe {
        tdyn_bridge_interrupt(b);
        assert_eq!(
            tdyn_bridge_wait_torque(b, 1_000_000_000, &mut cmd.clone()),
            TDYN_INTERRUPTED
        );
        tdyn_bridge_close(b);
    }
}

#[test]
fn realtime_endpoint_holds_the_last_torque_then_applies_the_safe_torque() {
    let (p, r) = (prefix("realtime"), root());
    let b = open(&config(&p, &r, TDYN_CLOCK_REALTIME)).unwrap();
    let ctrl = FakeController::new(&p);
    // Before any controller: the brakes, whatever the wait.
    publish(b, [0.0, 0.0]);
    let mut cmd = zero_command();
    // SAFETY: our handle.
    assert_eq!(unsafe { tdyn_bridge_take_torque(b, &mut cmd) }, TDYN_OK);
    assert_eq!(cmd.apply, TDYN_APPLY_BRAKE);
    assert_ne!(cmd.plant_flags & TDYN_PLANT_BRAKED, 0);
    // A controller commands once, then falls silent.
    publish(b, [0.0, 0.0]);
    let s = ctrl.state();
    assert_eq!(s.controller_id, 0);
    assert!(s.stamp_ns > 0, "real time: CLOCK_MONOTONIC");
    ctrl.send(0xC, 0, s.seq, [40.0, -40.0], ControllerMode::Run, 0);
    // SAFETY: our handle.
    assert_eq!(
        unsafe { tdyn_bridge_wait_torque(b, 500_000_000, &mut cmd) },
        TDYN_OK
    );
    assert_eq!(
        (cmd.apply, cmd.fresh, cmd.answered),
        (TDYN_APPLY_TORQUE, 1, 1)
    );
    assert_eq!(cmd.tau_nm[..2], [40.0, -40.0]);
    // hold_cycles = 3: held three periods, then the safe torque.
    for k in 1..=5 {
        publish(b, [0.0, 0.0]);
        // SAFETY: our handle.
        assert_eq!(unsafe { tdyn_bridge_take_torque(b, &mut cmd) }, TDYN_OK);
        assert_eq!(cmd.fresh, 0);
        if k <= 3 {
            assert_eq!(cmd.tau_nm[..2], [40.0, -40.0], "period {k}: held");
            assert_ne!(cmd.plant_flags & TDYN_PLANT_HOLDING_TORQUE, 0);
        } else {
            assert_eq!(cmd.tau_nm[..2], [-10.0, 10.0], "period {k}: safe torque");
            assert_ne!(cmd.plant_flags & TDYN_PLANT_SAFE_TORQUE, 0);
        }
    }
    let i = info(b);
    assert_eq!((i.controller_id, i.present, i.missed_cycles), (0xC, 0, 5));
    let c = counts(b);
    assert_eq!(
        (c.cycles, c.braked_cycles, c.missed_torques, c.safe_entries),
        (7, 1, 5, 1)
    );
    // SAFETY: our handle.
    unsafe { tdyn_bridge_close(b) };
}

#[test]
fn struct_sizes_are_what_the_header_declares() {
    // The numbers a binding that declares the structs itself (Python's ctypes) checks.
    assert_eq!(
        tdyn_bridge_sizeof(TDYN_STRUCT_CONFIG),
        24 + 4 * 8 + 3 * 64 + 8 + 8
    );
    assert_eq!(
        tdyn_bridge_sizeof(TDYN_STRUCT_READING),
        64 + 64 + 24 + 24 + 4 + 4
    );
    assert_eq!(tdyn_bridge_sizeof(TDYN_STRUCT_COMMAND), 64 + 6 * 4 + 3 * 8);
    assert_eq!(
        tdyn_bridge_sizeof(TDYN_STRUCT_CONTROLLER_INFO),
        8 + 4 * 4 + 2 * 8
    );
    assert_eq!(tdyn_bridge_sizeof(TDYN_STRUCT_COUNTS), 11 * 8 + 48);
    assert_eq!(tdyn_bridge_sizeof(0), 0);
    assert_eq!(tdyn_bridge_abi_version(), TDYN_BRIDGE_ABI_VERSION);
}
