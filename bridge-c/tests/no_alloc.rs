//! Nothing allocates after `tdyn_bridge_open`: a counting global allocator watches the
//! endpoint's publish and wait (the C ABI's calls, through their extern functions) for
//! thousands of lockstep periods against a controller played by the test.
//!
//! As in `tests/tests/no_alloc.rs`, one allocation is iceoryx2's own: 0.10's `loan_uninit`
//! creates one 48-byte chunk state per published sample. The test counts the samples the
//! endpoint published in the watched calls and holds the allocations to exactly that number.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ffi::CString;
use std::time::Duration;

use tdyn_bridge_c::*;
use tdyn_protocol::{Bus, BusConfig, ControllerMode, JointState, JointTorque};

struct Counting;

thread_local! {
    static WATCH: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only counts, per thread.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn note() {
    let _ = WATCH.try_with(|w| {
        if w.get() {
            let _ = ALLOCS.try_with(|a| a.set(a.get() + 1));
        }
    });
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn watched<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = ALLOCS.with(Cell::get);
    WATCH.with(|w| w.set(true));
    let r = f();
    WATCH.with(|w| w.set(false));
    (r, ALLOCS.with(Cell::get) - before)
}

const WARM_UP: u64 = 200;
const WATCHED: u64 = 3000;
const STATUS_EVERY: u64 = 100;

#[test]
fn endpoint_publish_and_wait_never_allocate() {
    std::fs::create_dir_all("/tmp/tdyn-t/").unwrap();
    let prefix = CString::new(format!("abi{}-noalloc", std::process::id())).unwrap();
    let root = CString::new("/tmp/tdyn-t/").unwrap();
    let mut cfg = core::mem::MaybeUninit::<TdynBridgeConfig>::uninit();
    // SAFETY: a writable config, then initialised.
    let mut cfg = unsafe {
        tdyn_bridge_config_init(cfg.as_mut_ptr(), 2);
        cfg.assume_init()
    };
    cfg.prefix = prefix.as_ptr();
    cfg.root = root.as_ptr();
    cfg.clock = TDYN_CLOCK_LOCKSTEP;
    cfg.status_every_cycles = STATUS_EVERY;
    cfg.log_events = 0;
    cfg.tau_max_nm[..2].fill(100.0);
    cfg.tau_rate_max_nm_per_s[..2].fill(1e5);
    let mut b = core::ptr::null_mut();
    // SAFETY: valid pointers.
    assert_eq!(unsafe { tdyn_bridge_open(&cfg, &mut b) }, TDYN_OK);

    let bus = Bus::open(
        "noalloc-controller",
        &BusConfig::with_root(prefix.to_str().unwrap(), "/tmp/tdyn-t/").unwrap(),
    )
    .unwrap();
    let states = bus.subscriber::<JointState>().unwrap();
    let torques = bus.publisher::<JointTorque>().unwrap();

    // SAFETY: all-zero is a valid reading and command.
    let (mut reading, mut cmd): (TdynReading, TdynCommand) = unsafe { core::mem::zeroed() };
    let (mut allocs, mut samples) = (0, 0);
    for k in 0..WARM_UP + WATCHED {
        reading.q_rad[0] = k as f64 * 1e-4;
        let watch = k >= WARM_UP;
        // SAFETY: our handle and valid pointers.
        let (rc, n) =
            watched(|| unsafe { tdyn_bridge_publish(b, &reading, core::ptr::null_mut()) });
        assert_eq!(rc, TDYN_OK);
        // The controller's part, not watched: read state k, answer it.
        let s = loop {
            if let Some(s) = states.take_latest().unwrap() {
                break s;
            }
            std::thread::sleep(Duration::from_micros(20));
        };
        assert_eq!(s.seq, k);
        let mut t = JointTorque {
            seq: k,
            answers_seq: k,
            dof: 2,
            mode: ControllerMode::Run as u32,
            controller_id: 7,
            ..JointTorque::default()
        };
        t.tau_nm[0] = (k % 50) as f64;
        torques.publish(&t).unwrap();
        // SAFETY: our handle and valid pointers.
        let (rc, m) = watched(|| unsafe { tdyn_bridge_wait_torque(b, 1_000_000_000, &mut cmd) });
        assert_eq!(rc, TDYN_OK);
        assert_eq!(cmd.answers_seq, k);
        if watch {
            allocs += n + m;
            // force_sensor and joint_state, and plant_status on every STATUS_EVERY-th period.
            samples += 2 + u64::from((k + 1) % STATUS_EVERY == 0);
        }
    }
    // SAFETY: our handle.
    unsafe { tdyn_bridge_close(b) };
    assert_eq!(
        allocs, samples,
        "{allocs} allocations in {WATCHED} periods that published {samples} samples: the endpoint allocates on its own"
    );
}
