//! The mistakes a bridge written from PROTOCOL.md can make, each met by the real
//! `controller` binary with a message that names the cause: a wrong payload type (its name
//! and size next to the expected ones), a service created with other settings (the setting
//! and both values), an event service too small (the same), a wrong iceoryx2 file prefix or
//! root (the prefixes in use and where the state is), a force sensor with another number of
//! components, and states without their event (a warning at start). The test plays the
//! bridge with raw iceoryx2, as a foreign bridge would.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;
use tdyn_protocol::bus::qos;
use tdyn_protocol::names::Topic;
use tdyn_protocol::{BusConfig, ForceSensor, JointState, plant_flags, sensor_flags};
use tdyn_tests::{Sandbox, TEST_ROOT, edit, paper_scenario, run_with_timeout, wait_until};

const TIMEOUT: Duration = Duration::from_secs(60);

/// A node of the test's "bridge" under the robot's config, or another file prefix or root.
fn node(cfg: &iceoryx2::config::Config) -> Node<ipc::Service> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .config(cfg)
        .create::<ipc::Service>()
        .expect("test node")
}

fn robot(sb: &Sandbox) -> BusConfig {
    BusConfig::with_root(&sb.prefix, TEST_ROOT).unwrap()
}

fn service_name(cfg: &BusConfig, topic: &str) -> ServiceName {
    format!("{}/{topic}", cfg.prefix)
        .as_str()
        .try_into()
        .unwrap()
}

/// Runs the controller with `scenario` (the paper's by default) and returns (exit code,
/// stderr).
fn controller(sb: &Sandbox, scenario: Option<&str>) -> (Option<i32>, String) {
    let mut cmd = sb.command("controller");
    if let Some(text) = scenario {
        cmd.arg("--scenario").arg(sb.write("scenario.toml", text));
    }
    let o = run_with_timeout(cmd, TIMEOUT);
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The paper scenario waiting only 1 s for a plant.
fn quick_scenario() -> String {
    edit(
        &paper_scenario(),
        "wait_for_plant_s = 10.0",
        "wait_for_plant_s = 1.0",
    )
}

#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v1.JointState")]
#[repr(C)]
struct OldJointState {
    seq: u64,
    stamp_ns: u64,
    q_rad: [f64; 8],
}

#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("tdyn.v2.JointState")]
#[repr(C)]
struct ShortJointState {
    seq: u64,
    stamp_ns: u64,
    q_rad: [f64; 2],
}

#[test]
fn wrong_payload_type_names_the_expected_and_found_type_and_size() {
    let sb = Sandbox::new("msg_type");
    let cfg = robot(&sb);
    let n = node(&cfg.iceoryx_config().unwrap());
    let _old = n
        .service_builder(&service_name(&cfg, "joint_state"))
        .publish_subscribe::<OldJointState>()
        .subscriber_max_buffer_size(512)
        .max_publishers(1)
        .create()
        .unwrap();
    let (code, err) = controller(&sb, None);
    assert_eq!(code, Some(4), "{err}");
    assert!(
        err.contains("the service carries payload type \"tdyn.v1.JointState\" (size 80 bytes, alignment 8), this build expects payload type \"tdyn.v2.JointState\" (size 240 bytes, alignment 8) of tdyn protocol v2"),
        "{err}"
    );
    assert!(err.contains("wrong type name"), "{err}");

    let sb = Sandbox::new("msg_size");
    let cfg = robot(&sb);
    let n = node(&cfg.iceoryx_config().unwrap());
    let _short = n
        .service_builder(&service_name(&cfg, "joint_state"))
        .publish_subscribe::<ShortJointState>()
        .subscriber_max_buffer_size(512)
        .create()
        .unwrap();
    let (code, err) = controller(&sb, None);
    assert_eq!(code, Some(4), "{err}");
    assert!(
        err.contains("payload type \"tdyn.v2.JointState\" (size 32 bytes"),
        "{err}"
    );
    assert!(
        err.contains("the same type name with another size"),
        "{err}"
    );
}

#[test]
fn a_service_created_with_other_settings_names_the_setting_and_both_values() {
    let sb = Sandbox::new("msg_settings");
    let cfg = robot(&sb);
    let n = node(&cfg.iceoryx_config().unwrap());
    // iceoryx2's defaults: a reader buffer of at most 2, where tdyn's recorders need 512.
    let _svc = n
        .service_builder(&service_name(&cfg, "joint_state"))
        .publish_subscribe::<JointState>()
        .create()
        .unwrap();
    let (code, err) = controller(&sb, None);
    assert_eq!(code, Some(4), "{err}");
    assert!(
        err.contains(&format!(
            "the service exists with subscriber_max_buffer_size = 2, tdyn needs at least {}",
            JointState::MAX_BUFFER
        )),
        "{err}"
    );
    assert!(err.contains("PROTOCOL.md, section 2"), "{err}");
}

#[test]
fn an_event_service_too_small_names_the_setting_and_both_values() {
    let sb = Sandbox::new("msg_event");
    let cfg = robot(&sb);
    let n = node(&cfg.iceoryx_config().unwrap());
    let _ev = n
        .service_builder(&service_name(&cfg, "joint_state"))
        .event()
        .max_listeners(1)
        .create()
        .unwrap();
    let (code, err) = controller(&sb, None);
    assert_eq!(code, Some(4), "{err}");
    assert!(
        err.contains(&format!(
            "the event service exists with max_listeners = 1, tdyn needs at least {}",
            qos::EVENT_MAX_LISTENERS
        )),
        "{err}"
    );
}

/// A joint_state service of the right type and tdyn's settings on `n`'s config.
fn state_service(
    n: &Node<ipc::Service>,
    cfg: &BusConfig,
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, JointState, ()> {
    n.service_builder(&service_name(cfg, "joint_state"))
        .publish_subscribe::<JointState>()
        .enable_safe_overflow(qos::SAFE_OVERFLOW)
        .subscriber_max_buffer_size(JointState::MAX_BUFFER)
        .history_size(qos::HISTORY_SIZE)
        .max_publishers(qos::MAX_PUBLISHERS)
        .max_subscribers(qos::MAX_SUBSCRIBERS)
        .max_nodes(qos::MAX_NODES)
        // The controller may open it first (the fake plant starts on its own thread).
        .open_or_create()
        .unwrap()
}

#[test]
fn no_plant_under_a_wrong_file_prefix_says_where_the_state_is() {
    let sb = Sandbox::new("msg_file_prefix");
    let cfg = robot(&sb);
    // The bridge forgot the file prefix rule: its service is under iceoryx2's default-like
    // prefix, not iox2_<prefix>_.
    let wrong = format!("iox2_w{}_", std::process::id());
    let mut iox = cfg.iceoryx_config().unwrap();
    iox.global.prefix = FileName::new(wrong.as_bytes()).unwrap();
    let n = node(&iox);
    let _svc = state_service(&n, &cfg);
    let (code, err) = controller(&sb, Some(&quick_scenario()));
    assert_eq!(code, Some(3), "{err}");
    assert!(
        err.contains(&format!(
            "no joint_state arrived on {}/joint_state (iceoryx2 file prefix {}, root {TEST_ROOT}) within 1 s",
            sb.prefix,
            cfg.file_prefix()
        )),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "\"{}/joint_state\" exists under file prefix {wrong}, but prefix \"{}\" must use the iceoryx2 file prefix {}",
            sb.prefix,
            sb.prefix,
            cfg.file_prefix()
        )),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "file prefix {wrong} with service prefix \"{}\"",
            sb.prefix
        )),
        "{err}"
    );
}

#[test]
fn no_plant_under_another_root_says_where_the_state_is() {
    let sb = Sandbox::new("msg_root");
    // The bridge forgot $TDYN_IOX_ROOT: its services are under iceoryx2's default root.
    let default_root = BusConfig::with_root(&sb.prefix, tdyn_protocol::bus::DEFAULT_ROOT).unwrap();
    let n = node(&default_root.iceoryx_config().unwrap());
    let _svc = state_service(&n, &default_root);
    let (code, err) = controller(&sb, Some(&quick_scenario()));
    assert_eq!(code, Some(3), "{err}");
    assert!(
        err.contains(&format!(
            "\"{}/joint_state\" exists under root /tmp/iceoryx2/, not under this controller's root {TEST_ROOT}: start both with the same $TDYN_IOX_ROOT",
            sb.prefix
        )),
        "{err}"
    );
}

/// The test's bridge: publishes state and force of one seq every 20 ms until stopped, with
/// the given force components, with or without the joint_state event.
fn fake_plant(
    sb: &Sandbox,
    components: u32,
    notify: bool,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    let cfg = robot(sb);
    std::thread::spawn(move || {
        let n = node(&cfg.iceoryx_config().unwrap());
        let open = |topic: &str| service_name(&cfg, topic);
        let state_svc = state_service(&n, &cfg);
        let force_svc = n
            .service_builder(&open("force_sensor"))
            .publish_subscribe::<ForceSensor>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(ForceSensor::MAX_BUFFER)
            .history_size(0)
            .max_publishers(1)
            .max_subscribers(8)
            .max_nodes(16)
            .open_or_create()
            .unwrap();
        let state_pub = state_svc.publisher_builder().create().unwrap();
        let force_pub = force_svc.publisher_builder().create().unwrap();
        let notifier = notify.then(|| {
            n.service_builder(&open("joint_state"))
                .event()
                .max_notifiers(4)
                .max_listeners(8)
                .max_nodes(16)
                .open_or_create()
                .unwrap()
                .notifier_builder()
                .create()
                .unwrap()
        });
        let q = tdyn_tests::paper_start_q();
        let mut state = JointState {
            dof: 2,
            status: plant_flags::LOCKSTEP | plant_flags::SIMULATED,
            plant_id: 42,
            ..JointState::default()
        };
        state.q_rad[..2].copy_from_slice(&q);
        let force = ForceSensor {
            components,
            status: sensor_flags::VALID,
            plant_id: 42,
            ..ForceSensor::default()
        };
        // A lockstep plant that waits for the answer to state 0: it re-publishes it.
        while !stop.load(Ordering::Relaxed) {
            force_pub.send_copy(force).unwrap();
            state_pub.send_copy(state).unwrap();
            if let Some(nt) = &notifier {
                nt.notify().unwrap();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    })
}

#[test]
fn a_force_sensor_with_another_number_of_components_is_refused_at_start() {
    let sb = Sandbox::new("msg_components");
    let stop = Arc::new(AtomicBool::new(false));
    let plant = fake_plant(&sb, 2, true, stop.clone());
    let (code, err) = controller(&sb, None);
    stop.store(true, Ordering::Relaxed);
    plant.join().unwrap();
    assert_eq!(code, Some(4), "{err}");
    assert!(
        err.contains("its force_sensor reports components = 2; this controller needs 3 (the force, in world axes)"),
        "{err}"
    );
}

#[test]
fn states_without_their_event_are_warned_at_start() {
    let sb = Sandbox::new("msg_no_event");
    let stop = Arc::new(AtomicBool::new(false));
    let plant = fake_plant(&sb, 3, false, stop.clone());
    let mut ctrl = sb.spawn("controller", sb.command("controller"));
    let needle = "without its event (the event service of the same name): with tick = \"state\" against a lockstep plant every cycle waits for an event that never comes";
    wait_until("the controller's warning", TIMEOUT, || {
        ctrl.log().contains(needle) || !ctrl.running()
    });
    let log = ctrl.log();
    if ctrl.running() {
        ctrl.signal(libc::SIGINT);
        ctrl.wait(TIMEOUT);
    }
    stop.store(true, Ordering::Relaxed);
    plant.join().unwrap();
    assert!(log.contains(needle), "{log}");
    assert!(log.contains("PROTOCOL.md, section 4"), "{log}");
}
