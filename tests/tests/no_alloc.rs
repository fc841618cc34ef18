//! Nothing on the hot path allocates: a counting global allocator watches the real loops, the
//! controller's `ControllerLoop::cycle` and the plant's `BridgeLoop::cycle` (release, receive,
//! judge, law, conditioning, publish, count, record, trace), each on its own thread in
//! lockstep with the other, for thousands of cycles after a warm-up: the paper's planar arm,
//! and the 7-joint Panda from its URDF (the Cartesian law on six axes with the null-space
//! posture task, against the simulated URDF arm on its table).
//!
//! One exception lives upstream: iceoryx2 0.10's `Publisher::loan_uninit` (and so every
//! send) creates a 48-byte reference-counted chunk state (`ChunkMutSharedState::new`), one
//! heap allocation per published sample. tdyn cannot avoid it through iceoryx2's public API.
//! The test counts the samples each loop published in the watched window and holds the
//! allocations to exactly that number, so any allocation of tdyn's own fails it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use tdyn_controller::{RunOptions, Validated};
use tdyn_plant_sim::arm_backend::ArmBackend;
use tdyn_plant_sim::bridge::{Backend, BridgeLoop, RunnerOptions};
use tdyn_plant_sim::config::{Clock, PlantKind, ValidatedPlant};
use tdyn_plant_sim::physics::{ArmSim, Sim};
use tdyn_plant_sim::sim_backend::SimBackend;
use tdyn_protocol::BusConfig;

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
    // `try_with`: the allocator also runs while thread locals are torn down.
    let _ = WATCH.try_with(|w| {
        if w.get() {
            let _ = ALLOCS.try_with(|a| a.set(a.get() + 1));
        }
    });
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations of this thread while `f` runs.
fn watched<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = ALLOCS.with(Cell::get);
    WATCH.with(|w| w.set(true));
    let r = f();
    WATCH.with(|w| w.set(false));
    (r, ALLOCS.with(Cell::get) - before)
}

const WARM_UP: u64 = 500;
const WATCHED: u64 = 5000;
/// controller_status and plant_status go out every this many cycles (the scenarios').
const STATUS_EVERY: u64 = 100;

/// The simulator the scenario's plant table describes, as plant-sim builds it.
fn backend(plant: &ValidatedPlant) -> Box<dyn Backend> {
    match &plant.kind {
        PlantKind::Planar(sim) => Box::new(SimBackend::new(Sim::new(sim).unwrap())),
        PlantKind::Urdf { arm, sim } => {
            Box::new(ArmBackend::new(ArmSim::new(arm.clone(), sim).unwrap()))
        }
    }
}

/// Runs the real controller and plant loops of scenario `text` (read as `file`, so relative
/// paths resolve) in lockstep on two threads and asserts that, in the watched window, each
/// allocates exactly once per sample it published (iceoryx2's chunk state) and nothing else;
/// and that the cycles ran the real task in run mode.
fn loops_allocate_only_iceoryx2s_chunk_states(label: &str, file: &str, text: &str) {
    assert!(text.contains("status_every_cycles = 100   # controller_status"));
    let cfg = Validated::from_text(file, text).unwrap();
    let plant = ValidatedPlant::from_text(file, text).unwrap();
    assert!(
        cfg.task_cycles() > WARM_UP + WATCHED,
        "{label}: the task must outlast the watched window"
    );
    std::fs::create_dir_all(tdyn_tests::TEST_ROOT).unwrap();
    let bus = BusConfig::with_root(
        &format!("na{}{label}", std::process::id()),
        tdyn_tests::TEST_ROOT,
    )
    .unwrap();
    let stop_plant = Arc::new(AtomicBool::new(false));
    let plant_samples = Arc::new(AtomicU64::new(u64::MAX));

    let plant_thread = {
        let (bus, stop, samples) = (bus.clone(), stop_plant.clone(), plant_samples.clone());
        std::thread::spawn(move || {
            let opts = RunnerOptions {
                bus,
                clock: Clock::Lockstep,
                torque_timing: Default::default(),
                period_ns: plant.period_ns,
                hold_cycles: plant.raw.bridge.hold_cycles,
                safe_damping: plant.safe_damping,
                tau_max_nm: plant.tau_max_nm,
                tau_step_max_nm: plant.tau_step_max_nm,
                status_every_cycles: STATUS_EVERY,
                max_cycles: None,
                rt: Default::default(),
                stop,
                republish_ns: 100_000_000,
            };
            let mut backend = backend(&plant);
            let mut lp = BridgeLoop::start(&backend, &opts).unwrap();
            for _ in 0..WARM_UP {
                assert!(lp.cycle(&mut backend));
            }
            let (ran, allocs) = watched(|| (0..WATCHED).all(|_| lp.cycle(&mut backend)));
            assert!(ran, "the plant ran every watched cycle");
            // Force and state every cycle, plant_status every STATUS_EVERY cycles.
            samples.store(2 * WATCHED + WATCHED / STATUS_EVERY, Ordering::SeqCst);
            let summary = {
                while lp.cycle(&mut backend) {}
                lp.finish()
            };
            (allocs, summary)
        })
    };

    let opts = RunOptions {
        bus,
        record: Some(
            std::env::temp_dir().join(format!("tdyn-na-{}-{label}.bin", std::process::id())),
        ),
        tick: None,
        stop: Arc::new(AtomicBool::new(false)),
        run_forever: false,
    };
    let mut lp = tdyn_controller::shell::ControllerLoop::start(&cfg, &opts)
        .unwrap()
        .expect("a plant");
    for _ in 0..WARM_UP {
        assert!(lp.cycle().is_none());
    }
    let (ends, ctrl_allocs) = watched(|| (0..WATCHED).filter_map(|_| lp.cycle()).count());
    assert_eq!(ends, 0, "the controller ran every watched cycle");
    let outcome = {
        let end = loop {
            if let Some(e) = lp.cycle() {
                break e;
            }
        };
        lp.finish(end).unwrap()
    };
    stop_plant.store(true, Ordering::SeqCst);
    let (plant_allocs, plant_summary) = plant_thread.join().unwrap();
    let _ = std::fs::remove_file(opts.record.as_ref().unwrap());

    // Torque and trace every cycle, controller_status every STATUS_EVERY cycles.
    let ctrl_samples = 2 * WATCHED + WATCHED / STATUS_EVERY;
    let plant_samples = plant_samples.load(Ordering::SeqCst);
    eprintln!(
        "{label}: watched {WATCHED} cycles: controller {ctrl_allocs} allocations for {ctrl_samples} samples sent, plant {plant_allocs} for {plant_samples}"
    );
    assert_eq!(
        ctrl_allocs,
        ctrl_samples,
        "{label}: controller loop: beyond iceoryx2's one chunk state per sample, {} allocations of tdyn's own",
        ctrl_allocs as i64 - ctrl_samples as i64
    );
    assert_eq!(
        plant_allocs,
        plant_samples,
        "{label}: plant loop: beyond iceoryx2's one chunk state per sample, {} allocations of tdyn's own",
        plant_allocs as i64 - plant_samples as i64
    );
    // The cycles ran the real task, in contact, in run mode.
    assert!(outcome.summary.completed_in_run, "{:?}", outcome.summary);
    assert_eq!(outcome.summary.safe_entries, 0);
    assert_eq!(plant_summary.missed_torques, 0);
    assert!(plant_summary.cycles >= WARM_UP + WATCHED);
}

#[test]
fn real_controller_and_plant_loops_never_allocate() {
    let text = tdyn_tests::paper_scenario();
    loops_allocate_only_iceoryx2s_chunk_states("paper", "paper", &text);
}

/// The 7-joint arm: the URDF model's terms, the six-axis Cartesian law with the null space,
/// the record's wider rows and the URDF plant's RK4 on the table, all inside the two loops.
#[test]
fn real_loops_of_the_seven_joint_panda_never_allocate() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/panda_press.toml");
    let text = std::fs::read_to_string(&path).expect("deploy/scenarios/panda_press.toml");
    let cfg = Validated::from_text(&path.display().to_string(), &text).unwrap();
    assert_eq!(cfg.shell.dof, 7, "the Panda has 7 joints");
    loops_allocate_only_iceoryx2s_chunk_states("panda", &path.display().to_string(), &text);
}
