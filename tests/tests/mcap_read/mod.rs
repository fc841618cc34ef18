//! Reading an MCAP file back with the `mcap` crate (no Python): every message with its
//! channel, schema and log time, and the metadata records.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;

/// One message of a recording.
#[derive(Debug, Clone)]
pub struct Msg {
    /// Channel topic (`/joint_state`, ...).
    pub topic: String,
    /// Schema name.
    pub schema: String,
    /// Schema encoding (`jsonschema`, `protobuf`).
    pub schema_encoding: String,
    /// Message encoding (`json`, `protobuf`).
    pub encoding: String,
    /// Log time [ns].
    pub log_time: u64,
    /// The encoded message.
    pub data: Vec<u8>,
}

impl Msg {
    /// A JSON message, parsed.
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.data)
            .unwrap_or_else(|e| panic!("{}: not JSON: {e}", self.topic))
    }
}

/// Every message that reads, and whether the file read to its end (a file cut short, as a
/// killed recorder leaves it, reads up to its last whole chunk and then fails).
pub fn read(path: &Path) -> (Vec<Msg>, bool) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = Vec::new();
    let stream = mcap::MessageStream::new(&bytes).expect("an MCAP file (magic)");
    for m in stream {
        match m {
            Ok(m) => {
                let schema = m.channel.schema.as_ref();
                out.push(Msg {
                    topic: m.channel.topic.clone(),
                    schema: schema.map(|s| s.name.clone()).unwrap_or_default(),
                    schema_encoding: schema.map(|s| s.encoding.clone()).unwrap_or_default(),
                    encoding: m.channel.message_encoding.clone(),
                    log_time: m.log_time,
                    data: m.data.to_vec(),
                })
            }
            Err(_) => return (out, false),
        }
    }
    (out, true)
}

/// The metadata records, by name.
pub fn metadata(path: &Path) -> BTreeMap<String, BTreeMap<String, String>> {
    let bytes = std::fs::read(path).unwrap();
    let mut out = BTreeMap::new();
    for r in mcap::read::LinearReader::new(&bytes).unwrap().flatten() {
        if let mcap::records::Record::Metadata(m) = r {
            out.insert(m.name.clone(), m.metadata.clone());
        }
    }
    out
}

/// The messages of one channel.
pub fn of<'a>(msgs: &'a [Msg], topic: &str) -> Vec<&'a Msg> {
    msgs.iter().filter(|m| m.topic == topic).collect()
}
