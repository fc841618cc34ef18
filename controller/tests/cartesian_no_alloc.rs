//! `CartesianLaw` allocates nothing after construction: every method the core calls each
//! cycle (`step` on the plain, the null-space and the damped near-singular path,
//! `task_force`, `task_position`, `tool_position`, `gravity_torques`, `reset`), watched by a
//! counting global allocator on this thread only (parallel tests do not disturb the count).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use tdyn_analysis::{Discretization, SosFilter};
use tdyn_controller::core::cartesian::{
    AxisLawConfig, CartesianAxis, CartesianLaw, CartesianLawConfig, CartesianSettings,
    NullSpaceConfig, OrientationReference, TaskFrame,
};
use tdyn_controller::core::law::Law;
use tdyn_controller::core::task::Setpoint;
use tdyn_controller::core::types::{MAX_JOINTS, WrenchSample};
use tdyn_model::{UrdfArm, UrdfArmConfig};

struct Counting;

thread_local! {
    static WATCH: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // `try_with`: the allocator also runs while thread locals are torn down.
    let _ = WATCH.try_with(|w| {
        if w.get() {
            let _ = ALLOCS.try_with(|a| a.set(a.get() + 1));
        }
    });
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

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations on this thread while `f` runs.
fn allocations_in(f: impl FnOnce()) -> u64 {
    ALLOCS.with(|a| a.set(0));
    WATCH.with(|w| w.set(true));
    f();
    WATCH.with(|w| w.set(false));
    ALLOCS.with(|a| a.get())
}

const PANDA_REST: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

fn panda_law(axes: &[CartesianAxis], frame: TaskFrame, null_space: bool) -> CartesianLaw {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cfg = UrdfArmConfig::new("models/panda/panda.urdf", "panda_link0", "panda_hand_tcp");
    let arm = UrdfArm::load(&cfg, &repo).unwrap();
    let h = SosFilter::design(
        &[0.064, 2.56, 25.6],
        &[1.0, 160.0, 0.0],
        1e-3,
        Discretization::Tustin,
    )
    .unwrap();
    let cfg = CartesianLawConfig {
        axes: axes
            .iter()
            .map(|&axis| AxisLawConfig {
                axis,
                kp_per_s2: 400.0,
                kv_per_s: 40.0,
                h,
            })
            .collect(),
        frame,
        orientation: OrientationReference::Rpy([3.1, 0.1, -0.2]),
        null_space: null_space.then(|| NullSpaceConfig {
            kp_per_s2: vec![25.0; 7],
            kv_per_s: vec![10.0; 7],
            q_rest_rad: PANDA_REST.to_vec(),
        }),
        sigma_min_m_per_rad: 0.05,
        dls_lambda_max: 0.05,
    };
    let s = CartesianSettings::new(&cfg, &arm).unwrap();
    let mut q0 = [0.0; MAX_JOINTS];
    q0[..7].copy_from_slice(&PANDA_REST);
    CartesianLaw::new(Box::new(arm), s, &q0)
}

#[test]
fn cartesian_law_allocates_nothing_per_cycle() {
    use CartesianAxis::*;
    // The stretched pose is singular for the six-axis task only (the Panda's link offsets
    // leave the tool point free to move in x, y and z there).
    let laws: Vec<(Box<dyn Law>, bool)> = vec![
        (
            Box::new(panda_law(&[X, Y, Z, Rx, Ry, Rz], TaskFrame::World, false)),
            true,
        ),
        (
            Box::new(panda_law(&[Z, X, Y], TaskFrame::Tool, true)),
            false,
        ),
    ];
    for (mut law, singular) in laws {
        let mut sink = 0.0;
        let mut flagged = 0;
        let mut w = WrenchSample::zero();
        w.force_n = [1.0, -2.0, -30.0];
        w.moment_nm = [0.1, 0.2, -0.3];
        let mut sp = Setpoint::zero();
        let n = allocations_in(|| {
            for k in 0..2000 {
                let mut q = [0.0; MAX_JOINTS];
                let mut qd = [0.0; MAX_JOINTS];
                // The second half runs at the stretched pose (six axes: the damped path).
                let stretch = if k < 1000 { 1.0 } else { 0.0 };
                for i in 0..7 {
                    q[i] = stretch * PANDA_REST[i] + 1e-4 * (k % 100) as f64;
                    qd[i] = 0.1 - 0.03 * i as f64;
                }
                sp.x_m[0] = 0.3 + 1e-4 * k as f64;
                sp.f_n[0] = -10.0;
                let step = law.step(&q, &qd, &w, &sp);
                flagged += usize::from(step.near_singular);
                sink += step.tau_nm[3] + step.x[0] + step.h_out[0];
                sink += law.task_force(&w)[0] + law.task_position(&q)[1];
                sink += law.tool_position(&q)[2] + law.gravity_torques(&q)[1];
                if k % 500 == 0 {
                    law.reset();
                }
            }
        });
        assert!(sink.is_finite());
        if singular {
            assert!(flagged >= 1000, "the damped path ran {flagged} times");
        }
        assert_eq!(
            n,
            0,
            "allocations in 2000 cycles of a {}-axis law",
            law.axes()
        );
    }
    // The counter works: building a law allocates.
    assert!(allocations_in(|| drop(panda_law(&[X], TaskFrame::World, false))) > 0);
}
