//! `tdyn record --live`: the Foxglove WebSocket protocol, checked with a plain WebSocket client
//! as the Foxglove app speaks it: the advertised channels, a subscription, the messages.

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
    while channels.len() < 7 {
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
            "/plant_status"
        ]
    );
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
