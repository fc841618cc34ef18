//! `tdyn record --live`: the Foxglove WebSocket protocol, checked with a plain WebSocket client
//! as the Foxglove app speaks it (the advertised channels, a subscription, the messages), a
//! refusal of a client offering neither subprotocol, and two independent Python clients
//! (the `websockets` package), one on the open `foxglove.websocket.v1`, one on the SDK's
//! `foxglove.sdk.v1`, that both receive every channel of a live run, `/tf` included.
//!
//! The Python tests need a Python with `websockets`: `$TDYN_BRIDGE_PYTHON`, else the virtual
//! environment `.ci/run` makes in `target/bridges-venv`. Without one they say so and pass,
//! unless `$TDYN_REQUIRE_BRIDGE_VENV` is set (as `.ci/run` does): then they fail.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use prost::Message as _;
use tdyn_tests::{Sandbox, wait_until};
use tungstenite::Message;
use tungstenite::client::IntoClientRequest;

/// Safety timeout of waits (not a timing bound).
const SAFETY: Duration = Duration::from_secs(60);

#[test]
fn live_view_advertises_every_channel_and_streams_the_robot() {
    let sb = Sandbox::new("live");
    let _plant = sb.spawn("plant", sb.command("plant-sim"));
    let mut cmd = sb.command("controller");
    cmd.args(["--forever", "--tick", "state"]);
    let _ctrl = sb.spawn("controller", cmd);
    let mut cmd = sb.command("tdyn");
    cmd.args(["record", "--quiet", "--live", "127.0.0.1:0"]);
    let mut rec = sb.spawn("record-live", cmd);
    wait_until("the live server", SAFETY, || {
        rec.log().contains("live on ws://")
    });
    let log = rec.log();
    let port: u16 = log
        .split("live on ws://127.0.0.1:")
        .nth(1)
        .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in: {log}"));

    let mut req = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, resp) = tungstenite::connect(req).expect("connect to the live server");
    assert_eq!(
        resp.headers()["sec-websocket-protocol"],
        "foxglove.sdk.v1",
        "the server speaks the Foxglove SDK protocol"
    );
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_mut() {
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    }

    // serverInfo, then the channels (one advertise or several).
    let mut channels: BTreeMap<String, (u64, String, String)> = BTreeMap::new();
    let mut server_info = false;
    let t0 = Instant::now();
    while channels.len() < 8 {
        assert!(t0.elapsed() < SAFETY, "advertised so far: {channels:?}");
        if let Message::Text(t) = ws.read().expect("a message from the server") {
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            match v["op"].as_str() {
                Some("serverInfo") => server_info = true,
                Some("advertise") => {
                    for c in v["channels"].as_array().unwrap() {
                        channels.insert(
                            c["topic"].as_str().unwrap().to_string(),
                            (
                                c["id"].as_u64().unwrap(),
                                c["schemaName"].as_str().unwrap().to_string(),
                                c["encoding"].as_str().unwrap().to_string(),
                            ),
                        );
                    }
                }
                _ => {}
            }
        }
    }
    assert!(server_info);
    assert_eq!(
        channels.keys().collect::<Vec<_>>(),
        [
            "/controller_status",
            "/controller_trace",
            "/force_sensor",
            "/joint_state",
            "/joint_states",
            "/joint_torque",
            "/log",
            "/plant_status"
        ]
    );
    assert_eq!(channels["/log"].1, "foxglove.Log");
    assert_eq!(
        channels["/joint_states"].1, "foxglove.JointStates",
        "{channels:?}"
    );
    assert_eq!(channels["/force_sensor"].1, "tdyn.v2.Wrench");
    assert_eq!(channels["/joint_torque"].2, "json");

    // Subscribe to the joints (both schemas), the force and the torque.
    let subs = [
        (1, "/joint_state"),
        (2, "/joint_states"),
        (3, "/force_sensor"),
        (4, "/joint_torque"),
    ];
    let list: Vec<serde_json::Value> = subs
        .iter()
        .map(|(id, topic)| serde_json::json!({"id": id, "channelId": channels[*topic].0}))
        .collect();
    ws.send(Message::text(
        serde_json::json!({"op": "subscribe", "subscriptions": list}).to_string(),
    ))
    .unwrap();

    let mut got: BTreeMap<u32, Vec<Vec<u8>>> = BTreeMap::new();
    let t0 = Instant::now();
    while got.values().map(Vec::len).min().unwrap_or(0) < 200 || got.len() < subs.len() {
        assert!(
            t0.elapsed() < SAFETY,
            "messages per subscription so far: {:?}",
            got.iter().map(|(k, v)| (k, v.len())).collect::<Vec<_>>()
        );
        if let Message::Binary(b) = ws.read().expect("a message from the server") {
            // messageData: opcode 1, subscription id (u32 LE), log time (u64 LE), payload.
            if b.first() == Some(&1) {
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                got.entry(sub).or_default().push(b[13..].to_vec());
            }
        }
    }
    let json = |b: &[u8]| serde_json::from_slice::<serde_json::Value>(b).unwrap();
    let seqs: Vec<u64> = got[&1]
        .iter()
        .map(|b| json(b)["seq"].as_u64().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "states in order");
    let joints = foxglove::messages::JointStates::decode(got[&2][0].as_slice()).unwrap();
    assert_eq!(joints.joints.len(), 2);
    assert!(joints.joints[0].position.unwrap().is_finite());
    let force = json(&got[&3][0]);
    assert!(force["force"]["z"].is_number(), "{force}");
    assert!(
        got[&4].iter().any(|b| json(b)["mode_name"] == "run"),
        "torques of a running controller"
    );

    ws.close(None).ok();
    rec.signal(libc::SIGINT);
    let st = rec.wait(SAFETY);
    assert_eq!(st.code(), Some(0), "{}", rec.log());
    assert!(rec.log().contains("served prefix"), "{}", rec.log());
}

/// The port a `tdyn record --live 127.0.0.1:0` printed.
fn live_port(rec: &tdyn_tests::Proc) -> u16 {
    let log = rec.log();
    log.split("live on ws://127.0.0.1:")
        .nth(1)
        .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in: {log}"))
}

fn workspace() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn live_view_refuses_a_client_offering_neither_subprotocol_and_accepts_the_open_one() {
    let sb = Sandbox::new("live_subprotocols");
    let _plant = sb.spawn("plant", sb.command("plant-sim"));
    let mut cmd = sb.command("tdyn");
    cmd.args(["record", "--quiet", "--live", "127.0.0.1:0"]);
    let _rec = sb.spawn("record-live", cmd);
    wait_until("the live server", SAFETY, || {
        _rec.log().contains("live on ws://")
    });
    let port = live_port(&_rec);
    let connect = |proto: &str| {
        let mut req = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", proto.parse().unwrap());
        tungstenite::connect(req)
    };
    match connect("chat.v2") {
        Err(tungstenite::Error::Http(resp)) => {
            assert_eq!(resp.status(), 400);
            let body = String::from_utf8_lossy(resp.body().as_deref().unwrap_or_default());
            assert!(body.contains("foxglove.websocket.v1"), "{body}");
        }
        other => panic!("a client offering neither subprotocol must be refused: {other:?}"),
    }
    let (mut ws, resp) = connect("foxglove.websocket.v1").expect("the open subprotocol connects");
    assert_eq!(
        resp.headers()["sec-websocket-protocol"],
        "foxglove.websocket.v1"
    );
    match ws.read().unwrap() {
        Message::Text(t) => assert!(t.contains("\"serverInfo\""), "{t}"),
        m => panic!("serverInfo first, not {m:?}"),
    }
}

/// The Python with `websockets`, or `None` (with the reason printed) to skip.
fn python() -> Option<std::path::PathBuf> {
    let candidate = std::env::var_os("TDYN_BRIDGE_PYTHON")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| workspace().join("target/bridges-venv/bin/python"));
    let ok = std::process::Command::new(&candidate)
        .args(["-c", "import websockets"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(candidate);
    }
    let why = format!(
        "{} cannot import websockets: create it with `python3 -m venv target/bridges-venv && target/bridges-venv/bin/pip install websockets` (as .ci/run does), or set $TDYN_BRIDGE_PYTHON",
        candidate.display()
    );
    assert!(
        std::env::var_os("TDYN_REQUIRE_BRIDGE_VENV").is_none(),
        "the Foxglove client tests must run here: {why}"
    );
    eprintln!("skipped: {why}");
    None
}

#[test]
fn python_clients_on_both_subprotocols_receive_every_channel_tf_included() {
    let Some(py) = python() else { return };
    let sb = Sandbox::new("live_python");
    // The recorder and both clients first, the robot after them: the clients see its start
    // (the controller's first mode is an event on /log).
    let mut cmd = sb.command("tdyn");
    cmd.args([
        "record",
        "--quiet",
        "--wait-for-robot",
        "600",
        "--live",
        "127.0.0.1:0",
    ])
    .arg("--scenario")
    .arg(workspace().join("deploy/scenarios/paper.toml"));
    let mut rec = sb.spawn("record-live", cmd);
    wait_until("the live server", SAFETY, || {
        rec.log().contains("live on ws://")
    });
    let port = live_port(&rec);
    let mut clients = Vec::new();
    for proto in ["foxglove.websocket.v1", "foxglove.sdk.v1"] {
        let ready = sb.dir.join(format!("{proto}.ready"));
        let mut cmd = std::process::Command::new(&py);
        cmd.arg(workspace().join("tests/foxglove_client.py"))
            .args(["--url", &format!("ws://127.0.0.1:{port}")])
            .args(["--subprotocol", proto, "--want", "20", "--timeout", "300"])
            .arg("--ready")
            .arg(&ready);
        clients.push((proto, ready, sb.spawn(proto, cmd)));
    }
    for (proto, ready, _) in &clients {
        wait_until(&format!("the {proto} client to subscribe"), SAFETY, || {
            ready.exists()
        });
    }
    let _plant = sb.spawn("plant", sb.command("plant-sim"));
    let mut cmd = sb.command("controller");
    cmd.args(["--forever", "--tick", "state"]);
    let _ctrl = sb.spawn("controller", cmd);

    for (proto, _, mut client) in clients {
        let st = client.wait(Duration::from_secs(400));
        let log = client.log();
        assert!(st.success(), "{proto}: {log}");
        let line = log
            .lines()
            .rev()
            .find(|l| l.starts_with('{'))
            .unwrap_or_else(|| panic!("{proto}: no result in {log}"));
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["subprotocol"], proto);
        let ch = v["channels"].as_object().unwrap();
        let mut topics: Vec<&String> = ch.keys().collect();
        topics.sort();
        assert_eq!(
            topics,
            [
                "/controller_status",
                "/controller_trace",
                "/force_sensor",
                "/joint_state",
                "/joint_states",
                "/joint_torque",
                "/log",
                "/plant_status",
                "/robot",
                "/tf",
                "/tool_pose",
                "/tool_pose_setpoint"
            ],
            "{proto}"
        );
        for (topic, c) in ch {
            assert!(
                c["messages"].as_u64().unwrap() >= 1,
                "{proto}: nothing on {topic}: {c}"
            );
        }
        assert_eq!(ch["/tf"]["schemaName"], "foxglove.FrameTransforms");
        assert_eq!(ch["/tf"]["encoding"], "protobuf");
        assert_eq!(ch["/tf"]["schemaEncoding"], "protobuf");
        assert!(ch["/tf"]["messages"].as_u64().unwrap() >= 20, "{proto}");
        let b64 = ch["/tf"]["first_payload"].as_str().unwrap();
        let bytes = decode_base64(b64);
        let tf = foxglove::messages::FrameTransforms::decode(bytes.as_slice()).unwrap();
        let frames: Vec<&str> = tf
            .transforms
            .iter()
            .map(|t| t.child_frame_id.as_str())
            .collect();
        assert_eq!(frames, ["link1", "link2", "tool"], "{proto}");
        let log_bytes = decode_base64(ch["/log"]["first_payload"].as_str().unwrap());
        let first = foxglove::messages::Log::decode(log_bytes.as_slice()).unwrap();
        assert!(first.message.starts_with("controller mode"), "{first:?}");
    }
    rec.signal(libc::SIGINT);
    let st = rec.wait(SAFETY);
    assert_eq!(st.code(), Some(0), "{}", rec.log());
}

/// Base64 (RFC 4648) to bytes: the Python client's payloads.
fn decode_base64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let mut out = Vec::new();
    for chunk in s.as_bytes().chunks(4) {
        let n = chunk.iter().filter(|&&c| c != b'=').count();
        let mut acc = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            let v = if c == b'=' { 0 } else { u32::from(val(c)) };
            acc |= v << (18 - 6 * i);
        }
        let bytes = [(acc >> 16) as u8, (acc >> 8) as u8, acc as u8];
        out.extend_from_slice(&bytes[..n - 1]);
    }
    out
}
