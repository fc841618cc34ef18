//! What every tdyn process does first: logging to stderr, and a stop flag that SIGINT,
//! SIGTERM and SIGHUP set (through `ctrlc`; iceoryx2's own signal handling is disabled on
//! every node, see `tdyn-protocol`).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Logs to stderr at `$RUST_LOG` (default `info`), without module targets.
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_target(false)
        .with_writer(std::io::stderr)
        .init();
}

/// A flag that ctrl-c (and SIGTERM, SIGHUP) sets. The loops poll it.
pub fn stop_flag() -> Result<Arc<AtomicBool>, String> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .map_err(|e| format!("cannot install the ctrl-c handler: {e}"))?;
    Ok(stop)
}
