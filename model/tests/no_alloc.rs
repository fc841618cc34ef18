//! `terms()`, `tool_pose()`, `gravity_torques()` and `potential_energy_j()` allocate nothing
//! after the arm is loaded (a counting global allocator in this test binary; it counts on
//! the test's own thread only, since the harness's threads allocate when they like).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use tdyn_model::{Arm, Joints, UrdfArm, UrdfArmConfig};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Whether this thread's allocations count.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    // try_with: a thread being torn down has no thread-locals left (and does not count).
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn arm_methods_allocate_nothing_after_load() {
    COUNTING.with(|c| c.set(true));
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cfg = UrdfArmConfig::new("models/panda/panda.urdf", "panda_link0", "panda_hand_tcp");
    let arm = UrdfArm::load(&cfg, &repo).unwrap();
    let mut q = Joints::zeros();
    let mut qd = Joints::zeros();
    let mut sink = 0.0;
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for k in 0..1000 {
        for i in 0..7 {
            q[i] = 0.001 * (k + i) as f64;
            qd[i] = 0.5 - 0.1 * i as f64;
        }
        let t = arm.terms(&q, &qd);
        sink += t.mass[(0, 0)] + t.bias[3] + t.jacobian[(2, 4)] + t.jdot_qd[1];
        sink += arm.tool_pose(&q).position_m[2];
        sink += arm.gravity_torques(&q)[1];
        sink += arm.potential_energy_j(&q);
        sink += arm.limits().upper[0];
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert!(sink.is_finite());
    assert_eq!(after - before, 0, "allocations during 1000 cycles");
    // The counter works: loading an arm allocates.
    let _again = UrdfArm::load(&cfg, &repo).unwrap();
    assert!(ALLOCATIONS.load(Ordering::Relaxed) > after);
}
