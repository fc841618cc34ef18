//! The live view: a WebSocket server speaking the Foxglove WebSocket protocol, fed by the
//! recording's channels as a Foxglove SDK sink ([`foxglove::Sink`]).
//!
//! Our own server, not the SDK's: the SDK's (0.30) accepts only its own subprotocol
//! `foxglove.sdk.v1`, and clients built on the open specification (Lichtblick, PlotJuggler's
//! Foxglove plugin, the `foxglove-websocket` clients, older Foxglove Studio) offer
//! `foxglove.websocket.v1`. Both subprotocols share the messages used here, so this server
//! accepts either: `serverInfo` and `advertise` on connect, `subscribe` and `unsubscribe`
//! from the client, and binary `messageData` frames (opcode 1, subscription id u32 LE, log
//! time u64 LE, payload). Protobuf schemas are advertised base64-encoded, JSON schemas as
//! text, as the protocol asks.
//!
//! Threads: one accepting connections, one per client. The sink ([`LiveSink::log`], called in
//! the recorder's writer thread) only copies a frame into each subscribed client's bounded
//! queue; a client that cannot keep up loses frames (counted), never slows the recording.
//! Channels named in [`DECIMATED`] (the arm's transforms and poses, one per cycle) are sent at
//! most every [`DECIMATED_EVERY_NS`] of log time: a viewer draws at 60 Hz at best.

use std::collections::BTreeMap;
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use foxglove::{ChannelId, FoxgloveError, Metadata, RawChannel, Sink, SinkId};
use serde_json::{Value, json};
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::{Message, WebSocket};

/// The subprotocols accepted, in order of preference.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// Channels sent to live clients at a reduced rate (one per cycle in the file).
pub const DECIMATED: [&str; 3] = ["/tf", "/tool_pose", "/tool_pose_setpoint"];

/// Least log time between two messages of a [`DECIMATED`] channel to live clients [ns] (50 Hz).
pub const DECIMATED_EVERY_NS: u64 = 20_000_000;

/// Frames queued per client before it loses frames (a second of every channel at 1 kHz).
const CLIENT_QUEUE: usize = 8192;

/// How long a client thread waits for the client's next message before sending what is
/// queued for it.
const CLIENT_POLL: Duration = Duration::from_millis(2);

/// What the server knows of one channel.
#[derive(Debug, Clone)]
struct ChannelInfo {
    id: u64,
    advert: Value,
}

/// One connected client.
#[derive(Debug)]
struct Client {
    /// Subscription ids by channel id.
    subs: Mutex<BTreeMap<u64, Vec<u32>>>,
    queue: SyncSender<Vec<u8>>,
}

#[derive(Debug)]
struct Shared {
    name: String,
    channels: Mutex<Vec<ChannelInfo>>,
    clients: Mutex<Vec<Arc<Client>>>,
    /// Next log time at which each decimated channel is sent again.
    next_due: Mutex<BTreeMap<u64, u64>>,
    dropped: AtomicU64,
    stop: AtomicBool,
}

/// The sink the recording's context feeds ([`foxglove::Context::add_sink`]).
#[derive(Debug)]
pub struct LiveSink {
    id: SinkId,
    shared: Arc<Shared>,
}

/// A running live server. [`LiveServer::stop`] ends it (dropping it does too).
#[derive(Debug)]
pub struct LiveServer {
    port: u16,
    shared: Arc<Shared>,
    accept: Option<JoinHandle<()>>,
    sink: Arc<LiveSink>,
}

/// Base64 (RFC 4648, with padding): how the protocol carries a binary (protobuf) schema.
pub fn base64(data: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for chunk in data.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= chunk.len() {
                out.push(ABC[((n >> shift) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// The `advertise` entry of a channel.
fn advert(channel: &RawChannel) -> Value {
    let (name, encoding, schema) = match channel.schema() {
        Some(s) if s.encoding == "protobuf" || s.encoding == "flatbuffer" => {
            (s.name.clone(), s.encoding.clone(), base64(&s.data))
        }
        Some(s) => (
            s.name.clone(),
            s.encoding.clone(),
            String::from_utf8_lossy(&s.data).into_owned(),
        ),
        None => (String::new(), String::new(), String::new()),
    };
    json!({
        "id": channel_id(channel.id()),
        "topic": channel.topic(),
        "encoding": channel.message_encoding(),
        "schemaName": name,
        "schema": schema,
        "schemaEncoding": encoding,
    })
}

fn channel_id(c: ChannelId) -> u64 {
    u64::from(c)
}

impl Sink for LiveSink {
    fn id(&self) -> SinkId {
        self.id
    }

    fn log(
        &self,
        channel: &RawChannel,
        msg: &[u8],
        metadata: &Metadata,
    ) -> Result<(), FoxgloveError> {
        let id = channel_id(channel.id());
        let clients = self
            .shared
            .clients
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        if clients.is_empty() {
            return Ok(());
        }
        if DECIMATED.contains(&channel.topic()) {
            let mut due = self
                .shared
                .next_due
                .lock()
                .unwrap_or_else(|p| p.into_inner());
            let next = due.entry(id).or_insert(0);
            if metadata.log_time < *next {
                return Ok(());
            }
            *next = metadata.log_time.saturating_add(DECIMATED_EVERY_NS);
        }
        for c in clients.iter() {
            let subs = c.subs.lock().unwrap_or_else(|p| p.into_inner());
            for &sub in subs.get(&id).into_iter().flatten() {
                let mut frame = Vec::with_capacity(13 + msg.len());
                frame.push(1u8);
                frame.extend_from_slice(&sub.to_le_bytes());
                frame.extend_from_slice(&metadata.log_time.to_le_bytes());
                frame.extend_from_slice(msg);
                match c.queue.try_send(frame) {
                    Ok(()) | Err(TrySendError::Disconnected(_)) => {}
                    Err(TrySendError::Full(_)) => {
                        self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
        Ok(())
    }

    fn add_channels(&self, channels: &[&Arc<RawChannel>]) -> Option<Vec<ChannelId>> {
        let mut known = self
            .shared
            .channels
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        for ch in channels {
            known.push(ChannelInfo {
                id: channel_id(ch.id()),
                advert: advert(ch),
            });
        }
        None
    }
}

/// The subprotocol to answer a client offering `offered` (a `Sec-WebSocket-Protocol`
/// header's comma-separated list), if it offers one of [`SUBPROTOCOLS`].
pub fn choose_subprotocol<'a>(offered: impl IntoIterator<Item = &'a str>) -> Option<&'static str> {
    let offered: Vec<&str> = offered
        .into_iter()
        .flat_map(|h| h.split(','))
        .map(str::trim)
        .collect();
    SUBPROTOCOLS.into_iter().find(|p| offered.contains(p))
}

impl LiveServer {
    /// Binds `host:port` (port 0: any free one) and starts accepting clients.
    pub fn start(host: &str, port: u16, name: String) -> std::io::Result<LiveServer> {
        let listener = TcpListener::bind((host, port))?;
        let port = listener.local_addr()?.port();
        listener.set_nonblocking(true)?;
        let shared = Arc::new(Shared {
            name,
            channels: Mutex::new(Vec::new()),
            clients: Mutex::new(Vec::new()),
            next_due: Mutex::new(BTreeMap::new()),
            dropped: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let sh = shared.clone();
        let accept = std::thread::Builder::new()
            .name("tdyn-live-accept".into())
            .spawn(move || accept_loop(&listener, &sh))?;
        let sink = Arc::new(LiveSink {
            id: SinkId::next(),
            shared: shared.clone(),
        });
        Ok(LiveServer {
            port,
            shared,
            accept: Some(accept),
            sink,
        })
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// The sink to add to the recording's context.
    pub fn sink(&self) -> Arc<LiveSink> {
        self.sink.clone()
    }

    /// Frames lost so far because a client's queue was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Closes every connection and stops accepting.
    pub fn stop(mut self) {
        self.finish();
    }

    fn finish(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(a) = self.accept.take() {
            let _ = a.join();
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.finish();
    }
}

fn accept_loop(listener: &TcpListener, shared: &Arc<Shared>) {
    let mut threads: Vec<JoinHandle<()>> = Vec::new();
    while !shared.stop.load(Ordering::Acquire) {
        match listener.accept() {
            Ok((stream, _)) => {
                let sh = shared.clone();
                if let Ok(t) = std::thread::Builder::new()
                    .name("tdyn-live-client".into())
                    .spawn(move || serve_client(stream, &sh))
                {
                    threads.push(t);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!("live view: accepting a connection failed: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
        }
        threads.retain(|t| !t.is_finished());
    }
    for t in threads {
        let _ = t.join();
    }
}

/// The handshake: answers with the subprotocol chosen, or refuses with a 400 that says which
/// ones are spoken.
#[allow(clippy::result_large_err)] // tungstenite's callback signature
fn handshake(req: &Request, mut resp: Response) -> Result<Response, ErrorResponse> {
    let offered = req
        .headers()
        .get_all("sec-websocket-protocol")
        .iter()
        .filter_map(|h| h.to_str().ok());
    match choose_subprotocol(offered) {
        Some(p) => {
            resp.headers_mut().insert(
                "sec-websocket-protocol",
                p.parse().expect("a valid header value"),
            );
            Ok(resp)
        }
        None => {
            let mut e = ErrorResponse::new(Some(format!(
                "offer one of the subprotocols {} (Sec-WebSocket-Protocol)",
                SUBPROTOCOLS.join(", ")
            )));
            *e.status_mut() = tungstenite::http::StatusCode::BAD_REQUEST;
            Err(e)
        }
    }
}

fn serve_client(stream: TcpStream, shared: &Arc<Shared>) {
    // The listener is non-blocking; the handshake reads blocking, with a bound.
    if stream.set_nonblocking(false).is_err()
        || stream
            .set_read_timeout(Some(Duration::from_secs(10)))
            .is_err()
    {
        return;
    }
    let _ = stream.set_nodelay(true);
    let Ok(mut ws) = tungstenite::accept_hdr(stream, handshake) else {
        return;
    };
    if ws.get_ref().set_read_timeout(Some(CLIENT_POLL)).is_err() {
        return;
    }
    let (tx, rx) = sync_channel(CLIENT_QUEUE);
    let client = Arc::new(Client {
        subs: Mutex::new(BTreeMap::new()),
        queue: tx,
    });
    let hello = {
        let channels = shared.channels.lock().unwrap_or_else(|p| p.into_inner());
        [
            json!({
                "op": "serverInfo",
                "name": shared.name,
                "capabilities": [],
                "supportedEncodings": [],
                "metadata": {},
                "sessionId": format!("{}", std::process::id()),
            }),
            json!({
                "op": "advertise",
                "channels": channels.iter().map(|c| c.advert.clone()).collect::<Vec<_>>(),
            }),
        ]
    };
    for m in hello {
        if ws.send(Message::text(m.to_string())).is_err() {
            return;
        }
    }
    shared
        .clients
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .push(client.clone());
    let _ = client_loop(&mut ws, &client, &rx, shared);
    shared
        .clients
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .retain(|c| !Arc::ptr_eq(c, &client));
    let _ = ws.close(None);
    let _ = ws.flush();
}

fn client_loop(
    ws: &mut WebSocket<TcpStream>,
    client: &Client,
    rx: &Receiver<Vec<u8>>,
    shared: &Shared,
) -> Result<(), tungstenite::Error> {
    loop {
        if shared.stop.load(Ordering::Acquire) {
            return Ok(());
        }
        match ws.read() {
            Ok(Message::Text(t)) => on_request(&t, client, shared),
            Ok(Message::Close(_)) => return Ok(()),
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => return Err(e),
        }
        let mut wrote = false;
        while let Ok(frame) = rx.try_recv() {
            ws.write(Message::binary(frame))?;
            wrote = true;
        }
        if wrote {
            ws.flush()?;
        }
    }
}

/// A client's JSON request: `subscribe` and `unsubscribe` (others are ignored, as the
/// protocol allows for capabilities not advertised).
fn on_request(text: &str, client: &Client, shared: &Shared) {
    let Ok(v) = serde_json::from_str::<Value>(text) else {
        return;
    };
    let mut subs = client.subs.lock().unwrap_or_else(|p| p.into_inner());
    match v["op"].as_str() {
        Some("subscribe") => {
            let known = shared.channels.lock().unwrap_or_else(|p| p.into_inner());
            for s in v["subscriptions"].as_array().into_iter().flatten() {
                let (Some(id), Some(ch)) = (s["id"].as_u64(), s["channelId"].as_u64()) else {
                    continue;
                };
                if known.iter().any(|c| c.id == ch) {
                    subs.entry(ch).or_default().push(id as u32);
                }
            }
        }
        Some("unsubscribe") => {
            for id in v["subscriptionIds"].as_array().into_iter().flatten() {
                if let Some(id) = id.as_u64() {
                    for list in subs.values_mut() {
                        list.retain(|s| u64::from(*s) != id);
                    }
                }
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_the_rfc_vectors() {
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), coded, "{plain:?}");
        }
    }

    #[test]
    fn both_subprotocols_are_accepted_the_sdks_first_others_refused() {
        assert_eq!(
            choose_subprotocol(["foxglove.websocket.v1"]),
            Some("foxglove.websocket.v1")
        );
        assert_eq!(
            choose_subprotocol(["foxglove.websocket.v1, foxglove.sdk.v1"]),
            Some("foxglove.sdk.v1")
        );
        assert_eq!(choose_subprotocol(["foxglove.sdk.v1.1"]), None);
        assert_eq!(choose_subprotocol(["chat", "x"]), None);
    }
}
