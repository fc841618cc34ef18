//! tdyn-recorder: a running robot's topics to MCAP (Foxglove, PlotJuggler) and live to the
//! Foxglove app, without touching its 1 kHz loop.
//!
//! - [`schema`]: channel names, schemas and the encoding of each payload (pure).
//! - [`scene`]: the arm in 3-D (`/tf`, `/robot`, the tool's poses) from its model, and the
//!   events (`/log`), in Foxglove's schemas (pure).
//! - [`seq`]: completeness per topic from the payloads' `seq` (gaps, repeats, restarts; pure).
//! - [`recording`]: one recording: the Foxglove channels, the MCAP file and/or the live
//!   WebSocket server (feature `live`), the log time of each sample, the summary.
//! - `live` (feature `live`): the live view's WebSocket server, speaking the Foxglove
//!   WebSocket protocol under both `foxglove.websocket.v1` and `foxglove.sdk.v1`.
//! - [`bus`]: [`Recorder`], recording from a robot's iceoryx2 bus in a drain thread and a
//!   writer thread (`tdyn record`, `tdyn run --mcap`).
//! - [`layout`]: a Foxglove layout made for one arm (its joints, the task's axes; pure).
//! - [`convert`]: a controller's `--record` file to MCAP (`tdyn convert`).
//!
//! Nothing here runs in a real-time thread, and nothing here changes what a robot's
//! publishers do: subscribers only, with the buffers the services allow.
#![warn(missing_docs)]

pub mod bus;
pub mod convert;
pub mod layout;
#[cfg(feature = "live")]
pub mod live;
pub mod recording;
pub mod scene;
pub mod schema;
pub mod seq;

pub use bus::Recorder;
pub use recording::{
    LiveAddr, RecordError, Recording, RecordingOptions, RecordingSummary, Sample, TOPICS,
};
pub use scene::ArmModel;
pub use seq::TopicCounts;
