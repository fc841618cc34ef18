//! The one place that opens iceoryx2 nodes, services and ports.
//!
//! Every service is opened with the same quality of service by every side (whoever starts
//! first creates it): safe overflow on, so a publisher never blocks on a slow or dead reader
//! and a reader always finds the newest sample; small buffers, because every reader wants
//! the latest value and detects gaps with `seq`.
//!
//! Signals: iceoryx2's own handler is disabled on every node; the binaries own SIGINT and
//! SIGTERM through `ctrlc` (iceoryx2 would otherwise take them over silently).

use core::marker::PhantomData;
use core::time::Duration;

use iceoryx2::node::NodeState;
use iceoryx2::port::listener::Listener as IoxListener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};

use crate::PROTOCOL_VERSION;
use crate::names::{BusConfig, NameError, Topic};

/// Anything that can go wrong while opening or using the bus. Messages say what to do.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The prefix or root is unusable.
    #[error(transparent)]
    Name(#[from] NameError),
    /// The iceoryx2 node could not be created.
    #[error("cannot create the iceoryx2 node {node:?}: {reason}")]
    Node {
        /// Node name.
        node: String,
        /// What went wrong and what to do.
        reason: String,
    },
    /// A service could not be opened or created.
    #[error("cannot open service {service:?}: {reason}")]
    Service {
        /// Full service name.
        service: String,
        /// What went wrong and what to do.
        reason: String,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("cannot create a {port} on {service:?}: {detail}")]
    Port {
        /// Kind of port.
        port: &'static str,
        /// Full service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// Sending failed (shared memory exhausted or a broken connection).
    #[error("sending on {0} failed")]
    Send(&'static str),
    /// Receiving failed (a broken connection).
    #[error("receiving on {0} failed")]
    Receive(&'static str),
    /// Waiting for an event failed for a reason other than a signal.
    #[error("waiting for {0} failed")]
    Wait(&'static str),
}

/// A process's connection to one robot's services.
#[derive(Debug)]
pub struct Bus {
    node: Node<ipc::Service>,
    cfg: BusConfig,
    iox: iceoryx2::config::Config,
}

impl Bus {
    /// Creates this process's iceoryx2 node for the robot of `cfg`. `node_name` shows in
    /// iceoryx2's tools (`iox2 node list`). Dead nodes that an earlier crash left behind are
    /// cleaned up here (iceoryx2 does it on node creation), so a restart never fails on
    /// leftovers.
    pub fn open(node_name: &str, cfg: &BusConfig) -> Result<Bus, BusError> {
        // iceoryx2 prints warnings (for example about a missing config file, irrelevant here
        // since the config is built in code) straight to stderr; keep only errors.
        set_log_level(LogLevel::Error);
        let iox = cfg.iceoryx_config()?;
        let name: NodeName = node_name.try_into().map_err(|_| BusError::Node {
            node: node_name.to_string(),
            reason: "invalid node name: use at most 128 ASCII characters".to_string(),
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .config(&iox)
            .create::<ipc::Service>()
            .map_err(|e| BusError::Node {
                node: node_name.to_string(),
                reason: match (format!("{e:?}").as_str(), foreign_owner(&cfg.root)) {
                    // iceoryx2 0.10 reports a node folder it may not write as InternalError.
                    ("InsufficientPermissions", _) | (_, Some(_)) => format!(
                        "no permission on {}{}: another user owns this robot's iceoryx2 files; run every tdyn process of one robot under the same account (see deploy/systemd/README.md)",
                        cfg.root,
                        foreign_owner(&cfg.root).map_or(String::new(), |uid| format!(" (owned by uid {uid})"))
                    ),
                    (other, None) => format!("{other}; check that {} is writable and /dev/shm is mounted", cfg.root),
                },
            })?;
        Ok(Bus {
            node,
            cfg: cfg.clone(),
            iox,
        })
    }

    /// The configuration this bus was opened with.
    pub fn config(&self) -> &BusConfig {
        &self.cfg
    }

    /// Removes the resources of dead processes of this robot (a peer killed with `kill -9`).
    /// Takes milliseconds: call it outside the real-time loop. Returns how many were removed.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }

    /// Number of live processes (nodes) on this robot's bus, this one included.
    pub fn live_nodes(&self) -> usize {
        let mut n = 0;
        let _ = Node::<ipc::Service>::list(&self.iox, |state| {
            if let NodeState::Alive(_) = state {
                n += 1;
            }
            CallbackProgression::Continue
        });
        n
    }

    fn pubsub<T: Topic>(&self) -> Result<PortFactoryPubSub<T>, BusError> {
        let service = self.cfg.service_name::<T>();
        let name = service_name(&service)?;
        let open = || {
            self.node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .enable_safe_overflow(qos::SAFE_OVERFLOW)
                .subscriber_max_buffer_size(T::MAX_BUFFER)
                .history_size(qos::HISTORY_SIZE)
                .max_publishers(qos::MAX_PUBLISHERS)
                .max_subscribers(qos::MAX_SUBSCRIBERS)
                .max_nodes(qos::MAX_NODES)
                .open_or_create()
        };
        let half_created = |e: &PublishSubscribeOpenOrCreateError| {
            use PublishSubscribeCreateError as C;
            use PublishSubscribeOpenError as O;
            matches!(
                e,
                PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                    O::HangsInCreation | O::ServiceInCorruptedState
                ) | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
                    C::HangsInCreation | C::ServiceInCorruptedState
                )
            )
        };
        let factory = match open() {
            Err(e) if half_created(&e) => {
                self.remove_half_created(&name, &service, MessagingPattern::PublishSubscribe);
                open()
            }
            other => other,
        }
        .map_err(|e| BusError::Service {
            reason: explain_pubsub::<T>(&e, &self.cfg),
            service: service.clone(),
        })?;
        // iceoryx2 only checks that an existing service meets our minimums: a service another
        // process created first with room for a second publisher (or other buffers) opens
        // without complaint. Read its settings back and refuse anything but the contract.
        let sc = factory.static_config();
        check_settings(
            &service,
            &[
                ("max_publishers", sc.max_publishers(), qos::MAX_PUBLISHERS),
                (
                    "max_subscribers",
                    sc.max_subscribers(),
                    qos::MAX_SUBSCRIBERS,
                ),
                ("max_nodes", sc.max_nodes(), qos::MAX_NODES),
                ("history_size", sc.history_size(), qos::HISTORY_SIZE),
                (
                    "subscriber_max_buffer_size",
                    sc.subscriber_max_buffer_size(),
                    T::MAX_BUFFER,
                ),
                (
                    "subscriber_max_borrowed_samples",
                    sc.subscriber_max_borrowed_samples(),
                    qos::SUBSCRIBER_MAX_BORROWED_SAMPLES,
                ),
                (
                    "enable_safe_overflow",
                    usize::from(sc.has_safe_overflow()),
                    usize::from(qos::SAFE_OVERFLOW),
                ),
            ],
        )?;
        Ok(factory)
    }

    /// A process that died while creating a service (killed in its first milliseconds) leaves
    /// it half created, and every later open would fail with `HangsInCreation` (after
    /// iceoryx2's one-second creation timeout). Nobody can be using a service that was never
    /// completed, so its files are removed and the open is tried once more.
    fn remove_half_created(&self, name: &ServiceName, service: &str, pattern: MessagingPattern) {
        // SAFETY: the service never finished its creation, so no process uses it; the creator
        // died (a live one finishes within iceoryx2's creation timeout, which just ran out).
        let removed = unsafe { self.node.force_remove_service(name, pattern) };
        tracing::warn!(
            "service {service:?} was left half created by a process that died while creating it: removed its files ({removed:?}), trying again"
        );
    }

    fn event<T: Topic>(&self) -> Result<PortFactoryEvent, BusError> {
        let service = self.cfg.service_name::<T>();
        let name = service_name(&service)?;
        let open = || {
            self.node
                .service_builder(&name)
                .event()
                .max_notifiers(qos::EVENT_MAX_NOTIFIERS)
                .max_listeners(qos::EVENT_MAX_LISTENERS)
                .max_nodes(qos::EVENT_MAX_NODES)
                .open_or_create()
        };
        let half_created = |e: &EventOpenOrCreateError| {
            matches!(
                e,
                EventOpenOrCreateError::EventOpenError(
                    EventOpenError::HangsInCreation | EventOpenError::ServiceInCorruptedState
                ) | EventOpenOrCreateError::EventCreateError(
                    EventCreateError::ServiceInCorruptedState
                )
            )
        };
        let factory = match open() {
            Err(e) if half_created(&e) => {
                self.remove_half_created(&name, &service, MessagingPattern::Event);
                open()
            }
            other => other,
        }
        .map_err(|e| BusError::Service {
            reason: explain_event(&e, &self.cfg, &service),
            service: service.clone(),
        })?;
        let sc = factory.static_config();
        // "none" reads as usize::MAX in the comparison below.
        let none = |v: Option<usize>| v.unwrap_or(usize::MAX);
        check_settings(
            &format!("{service} (event)"),
            &[
                (
                    "max_notifiers",
                    sc.max_notifiers(),
                    qos::EVENT_MAX_NOTIFIERS,
                ),
                (
                    "max_listeners",
                    sc.max_listeners(),
                    qos::EVENT_MAX_LISTENERS,
                ),
                ("max_nodes", sc.max_nodes(), qos::EVENT_MAX_NODES),
                (
                    "event_id_max_value",
                    sc.event_id_max_value(),
                    qos::EVENT_ID_MAX_VALUE,
                ),
                (
                    "deadline",
                    none(sc.deadline().map(|d| d.as_nanos() as usize)),
                    usize::MAX,
                ),
                (
                    "notifier_created_event",
                    none(sc.notifier_created_event().map(|e| e.as_value())),
                    usize::MAX,
                ),
                (
                    "notifier_dropped_event",
                    none(sc.notifier_dropped_event().map(|e| e.as_value())),
                    usize::MAX,
                ),
                (
                    "notifier_dead_event",
                    none(sc.notifier_dead_event().map(|e| e.as_value())),
                    usize::MAX,
                ),
            ],
        )?;
        Ok(factory)
    }

    /// A publisher of topic `T`; it also raises the topic's event when `T::NOTIFY`.
    pub fn publisher<T: Topic>(&self) -> Result<Pub<T>, BusError> {
        let service = self.cfg.service_name::<T>();
        let port_err = |port: &'static str, detail: String| BusError::Port {
            port,
            service: service.clone(),
            detail,
        };
        let publisher = self
            .pubsub::<T>()?
            .publisher_builder()
            .max_loaned_samples(qos::PUBLISHER_MAX_LOANED_SAMPLES)
            .create()
            .map_err(|e| port_err("publisher", format!("{e:?}: a topic has one publisher, and another process already publishes it: is another controller or plant running on prefix {:?}? (tdyn status --prefix {} shows who)", self.cfg.prefix, self.cfg.prefix)))?;
        let notifier = if T::NOTIFY {
            Some(
                self.event::<T>()?
                    .notifier_builder()
                    .create()
                    .map_err(|e| port_err("notifier", format!("{e:?}")))?,
            )
        } else {
            None
        };
        Ok(Pub {
            publisher,
            notifier,
        })
    }

    /// A subscriber of topic `T` keeping the newest [`Topic::BUFFER`] samples.
    pub fn subscriber<T: Topic>(&self) -> Result<Sub<T>, BusError> {
        self.subscriber_with_buffer::<T>(T::BUFFER)
    }

    /// A subscriber of topic `T` keeping up to `buffer` samples (at most
    /// [`Topic::MAX_BUFFER`]): a recorder that must see every sample takes the maximum.
    pub fn subscriber_with_buffer<T: Topic>(&self, buffer: usize) -> Result<Sub<T>, BusError> {
        let service = self.cfg.service_name::<T>();
        let subscriber = self
            .pubsub::<T>()?
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, T::MAX_BUFFER))
            .create()
            .map_err(|e| BusError::Port {
                port: "subscriber",
                service,
                detail: format!("{e:?}"),
            })?;
        Ok(Sub {
            subscriber,
            _topic: PhantomData,
        })
    }

    /// A listener on topic `T`'s event: lets a reader block until a publisher of `T` sent.
    pub fn listener<T: Topic>(&self) -> Result<Listener, BusError> {
        let service = self.cfg.service_name::<T>();
        let listener = self
            .event::<T>()?
            .listener_builder()
            .create()
            .map_err(|e| BusError::Port {
                port: "listener",
                service,
                detail: format!("{e:?}"),
            })?;
        Ok(Listener {
            listener,
            topic: T::NAME,
        })
    }
}

/// Refuses a service whose settings (name, found, contract) differ from the contract, naming
/// the first setting that differs and both values.
fn check_settings(service: &str, settings: &[(&str, usize, usize)]) -> Result<(), BusError> {
    let show = |v: usize| {
        if v == usize::MAX {
            "none".to_string()
        } else {
            v.to_string()
        }
    };
    match settings.iter().find(|(_, found, want)| found != want) {
        None => Ok(()),
        Some((name, found, want)) => Err(BusError::Service {
            service: service.to_string(),
            reason: format!(
                "the service exists with {name} = {}, the protocol requires {} (protocol/PROTOCOL.md, section 2){}: another process created it first with other settings; stop it, or let tdyn create the service",
                show(*found),
                show(*want),
                if *name == "max_publishers" && found > want {
                    ", so a second publisher could send on it"
                } else {
                    ""
                }
            ),
        }),
    }
}

/// The uid owning `root` or its `nodes/` folder when that is not this process's effective
/// uid and this process cannot write there: another user runs this robot.
fn foreign_owner(root: &str) -> Option<u32> {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    [format!("{root}nodes"), root.to_string()]
        .into_iter()
        .find_map(|dir| {
            let meta = std::fs::metadata(&dir).ok()?;
            let c = std::ffi::CString::new(dir).ok()?;
            // SAFETY: a valid NUL-terminated path.
            let writable = unsafe { libc::access(c.as_ptr(), libc::W_OK) } == 0;
            (meta.uid() != me && !writable).then_some(meta.uid())
        })
}

fn service_name(service: &str) -> Result<ServiceName, BusError> {
    service.try_into().map_err(|_| BusError::Service {
        service: service.to_string(),
        reason: "invalid service name".to_string(),
    })
}

type PortFactoryPubSub<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type PortFactoryEvent = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// The settings every tdyn service is created with, and what tdyn asks of a service that
/// another program created first. iceoryx2 lets the first process to open a service fix its
/// settings; a later one only states minimum requirements (`protocol/PROTOCOL.md`, section 2).
pub mod qos {
    /// Publish-subscribe: a full reader buffer overwrites its oldest sample, so a publisher
    /// never blocks on a slow or dead reader (required exactly).
    pub const SAFE_OVERFLOW: bool = true;
    /// Publish-subscribe: samples replayed to a late subscriber (none: readers want the
    /// newest value and find it within a period).
    pub const HISTORY_SIZE: usize = 0;
    /// Publish-subscribe: publishers per topic (one plant, one controller per robot).
    pub const MAX_PUBLISHERS: usize = 1;
    /// Publish-subscribe: subscribers per topic (controller, recorders, `tdyn status`).
    pub const MAX_SUBSCRIBERS: usize = 8;
    /// Publish-subscribe: processes (nodes) per topic.
    pub const MAX_NODES: usize = 16;
    /// Samples a publisher may hold on loan at once (per port, not a service setting).
    pub const PUBLISHER_MAX_LOANED_SAMPLES: usize = 1;
    /// Event: notifiers per event service (the topic's one publisher, with room for a
    /// restart before the dead one is cleaned up).
    pub const EVENT_MAX_NOTIFIERS: usize = 4;
    /// Event: listeners per event service.
    pub const EVENT_MAX_LISTENERS: usize = 8;
    /// Event: processes (nodes) per event service.
    pub const EVENT_MAX_NODES: usize = 16;
    /// Event: the largest event id (iceoryx2's default).
    pub const EVENT_ID_MAX_VALUE: usize = 255;
    /// Publish-subscribe: samples a subscriber may borrow at once (iceoryx2's default).
    pub const SUBSCRIBER_MAX_BORROWED_SAMPLES: usize = 2;
}

/// What a publish-subscribe service says about itself: its static configuration, fixed by
/// whichever process created it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PubSubFacts {
    /// Payload type name (`tdyn.v2.JointState`).
    pub payload_type: String,
    /// Payload size [bytes].
    pub payload_size: usize,
    /// Payload alignment [bytes].
    pub payload_alignment: usize,
    /// User header type name (`()` for tdyn: no user header).
    pub user_header_type: String,
    /// User header size [bytes].
    pub user_header_size: usize,
    /// User header alignment [bytes].
    pub user_header_alignment: usize,
    /// Safe overflow.
    pub safe_overflow: bool,
    /// History size.
    pub history_size: usize,
    /// Largest buffer a subscriber may ask for.
    pub subscriber_max_buffer_size: usize,
    /// Samples a subscriber may borrow at once.
    pub subscriber_max_borrowed_samples: usize,
    /// Publishers.
    pub max_publishers: usize,
    /// Subscribers.
    pub max_subscribers: usize,
    /// Nodes.
    pub max_nodes: usize,
}

/// What an event service says about itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EventFacts {
    /// Notifiers.
    pub max_notifiers: usize,
    /// Listeners.
    pub max_listeners: usize,
    /// Nodes.
    pub max_nodes: usize,
    /// Largest event id.
    pub event_id_max_value: usize,
    /// Deadline [ns], if any.
    pub deadline_ns: Option<u128>,
    /// Event id raised when a notifier is created, if any.
    pub notifier_created_event: Option<usize>,
    /// Event id raised when a notifier is dropped, if any.
    pub notifier_dropped_event: Option<usize>,
    /// Event id raised when a notifier's process died, if any.
    pub notifier_dead_event: Option<usize>,
}

fn static_details(
    cfg: &BusConfig,
    service: &str,
    pattern: MessagingPattern,
) -> Option<iceoryx2::service::static_config::StaticConfig> {
    let iox = cfg.iceoryx_config().ok()?;
    let name: ServiceName = service.try_into().ok()?;
    ipc::Service::details(&name, &iox, pattern)
        .ok()
        .flatten()
        .map(|d| d.static_details)
}

/// The static configuration of the publish-subscribe service `service` of the robot of
/// `cfg`, if it exists (whoever created it). Reads files; not for the real-time loop.
pub fn pubsub_facts(cfg: &BusConfig, service: &str) -> Option<PubSubFacts> {
    let d = static_details(cfg, service, MessagingPattern::PublishSubscribe)?;
    let ps = d.publish_subscribe();
    let t = ps.message_type_details();
    Some(PubSubFacts {
        payload_type: t.payload.type_name().to_string(),
        payload_size: t.payload.size(),
        payload_alignment: t.payload.alignment(),
        user_header_type: t.user_header.type_name().to_string(),
        user_header_size: t.user_header.size(),
        user_header_alignment: t.user_header.alignment(),
        safe_overflow: ps.has_safe_overflow(),
        history_size: ps.history_size(),
        subscriber_max_buffer_size: ps.subscriber_max_buffer_size(),
        subscriber_max_borrowed_samples: ps.subscriber_max_borrowed_samples(),
        max_publishers: ps.max_publishers(),
        max_subscribers: ps.max_subscribers(),
        max_nodes: ps.max_nodes(),
    })
}

/// The static configuration of the event service `service` of the robot of `cfg`, if it
/// exists. Reads files; not for the real-time loop.
pub fn event_facts(cfg: &BusConfig, service: &str) -> Option<EventFacts> {
    let d = static_details(cfg, service, MessagingPattern::Event)?;
    let ev = d.event();
    Some(EventFacts {
        max_notifiers: ev.max_notifiers(),
        max_listeners: ev.max_listeners(),
        max_nodes: ev.max_nodes(),
        event_id_max_value: ev.event_id_max_value(),
        deadline_ns: ev.deadline().map(|d| d.as_nanos()),
        notifier_created_event: ev.notifier_created_event().map(|e| e.as_value()),
        notifier_dropped_event: ev.notifier_dropped_event().map(|e| e.as_value()),
        notifier_dead_event: ev.notifier_dead_event().map(|e| e.as_value()),
    })
}

/// The payload type this build speaks on topic `T`: name, size, alignment.
pub fn expected_type<T: Topic>() -> (&'static str, usize, usize) {
    // SAFETY: `type_name` only returns the name given by `#[type_name]`; its safety contract
    // concerns implementors (same layout across languages), which `payload.rs` upholds.
    let name = unsafe { <T as ZeroCopySend>::type_name() };
    (name, core::mem::size_of::<T>(), core::mem::align_of::<T>())
}

/// The services of one iceoryx2 file prefix found under a root.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PrefixInUse {
    /// The iceoryx2 file prefix (`iox2_tdyn_`).
    pub file_prefix: String,
    /// Names of its services.
    pub services: Vec<String>,
}

/// The iceoryx2 file prefixes with services of live processes under `root` (read from
/// `<root>services/`, whose files are `<file prefix><40 hex digits of the service
/// hash>.service`), and their services' names. For the message of a controller that finds no plant; reads directories,
/// not for the loop.
pub fn prefixes_in_use(root: &str) -> Vec<PrefixInUse> {
    let mut names: Vec<String> = std::fs::read_dir(format!("{root}services"))
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    let mut found: Vec<PrefixInUse> = Vec::new();
    for n in &names {
        if let Some(stem) = n.strip_suffix(".service")
            && stem.len() > 40
            && stem.is_char_boundary(stem.len() - 40)
            && stem[stem.len() - 40..]
                .bytes()
                .all(|b| b.is_ascii_hexdigit())
        {
            let prefix = &stem[..stem.len() - 40];
            if !found.iter().any(|p| p.file_prefix == prefix) {
                found.push(PrefixInUse {
                    file_prefix: prefix.to_string(),
                    services: Vec::new(),
                });
            }
        }
    }
    for p in &mut found {
        let mut iox = iceoryx2::config::Config::default();
        let (Ok(fp), Ok(r)) = (
            FileName::new(p.file_prefix.as_bytes()),
            Path::new(root.as_bytes()),
        ) else {
            continue;
        };
        iox.global.prefix = fp;
        iox.global.set_root_path(&r);
        let mut services = Vec::new();
        let _ = ipc::Service::list(&iox, |d| {
            // Only services a live process uses: a killed one leaves its files behind.
            let alive = d
                .dynamic_details
                .as_ref()
                .is_some_and(|dd| dd.nodes.iter().any(|n| matches!(n, NodeState::Alive(_))));
            if alive {
                services.push(d.static_details.name().to_string());
            }
            CallbackProgression::Continue
        });
        services.sort();
        services.dedup();
        p.services = services;
    }
    found.retain(|p| !p.services.is_empty());
    found
}

/// The iceoryx2 root every process uses unless told otherwise (`$TDYN_IOX_ROOT` unset).
pub const DEFAULT_ROOT: &str = "/tmp/iceoryx2/";

/// What is in use on this machine next to what the robot of `cfg` expects: for the message
/// of a reader that waited in vain for `service`. Names the file and service prefixes under
/// this root (and under the default root when this one is another), and says where
/// `service` exists under a wrong file prefix or root.
pub fn describe_prefixes_in_use(cfg: &BusConfig, service: &str) -> String {
    let own = cfg.file_prefix();
    let mut roots = vec![cfg.root.clone()];
    if cfg.root != DEFAULT_ROOT {
        roots.push(DEFAULT_ROOT.to_string());
    }
    let mut parts = Vec::new();
    let mut hints = Vec::new();
    for root in &roots {
        let other_root = *root != cfg.root;
        for p in prefixes_in_use(root) {
            let mut prefixes: Vec<&str> = p
                .services
                .iter()
                .filter_map(|s| s.rsplit_once('/').map(|(pre, _)| pre))
                .collect();
            prefixes.sort();
            prefixes.dedup();
            let has_service = p.services.iter().any(|s| s == service);
            if has_service && p.file_prefix != own {
                hints.push(format!(
                    "{service:?} exists under file prefix {}{}, but prefix {:?} must use the iceoryx2 file prefix {own} (global.prefix; '/' in a prefix becomes '+'): fix the bridge's iceoryx2 config",
                    p.file_prefix,
                    if other_root { format!(" in root {root}") } else { String::new() },
                    cfg.prefix
                ));
            } else if has_service && other_root {
                hints.push(format!(
                    "{service:?} exists under root {root}, not under this controller's root {}: start both with the same $TDYN_IOX_ROOT",
                    cfg.root
                ));
            }
            let mine = p.file_prefix == own && !other_root;
            // What concerns this robot first: its own prefix and any that holds the service.
            let rank = if has_service {
                0
            } else if mine {
                1
            } else {
                2
            };
            parts.push((
                rank,
                format!(
                    "file prefix {}{} with service prefix{} {}{}",
                    p.file_prefix,
                    if other_root {
                        format!(" under root {root}")
                    } else {
                        String::new()
                    },
                    if prefixes.len() == 1 { "" } else { "es" },
                    prefixes
                        .iter()
                        .map(|p| format!("{p:?}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                    if mine { " (this controller's own)" } else { "" }
                ),
            ));
        }
    }
    parts.sort_by_key(|(rank, _)| *rank);
    let mut parts: Vec<String> = parts.into_iter().map(|(_, p)| p).collect();
    // Parallel tests can leave many robots on one machine: name a few, count the rest.
    const SHOWN: usize = 8;
    let more = parts.len().saturating_sub(SHOWN);
    parts.truncate(SHOWN);
    if more > 0 {
        parts.push(format!("and {more} more"));
    }
    let mut text = if parts.is_empty() {
        format!(
            "no iceoryx2 services of any robot under {}",
            roots.join(" or ")
        )
    } else {
        format!("in use on this machine: {}", parts.join("; "))
    };
    for h in hints {
        text.push_str("; ");
        text.push_str(&h);
    }
    text
}

fn explain_pubsub<T: Topic>(e: &PublishSubscribeOpenOrCreateError, cfg: &BusConfig) -> String {
    use PublishSubscribeCreateError as C;
    use PublishSubscribeOpenError as O;
    let service = cfg.service_name::<T>();
    let facts = || pubsub_facts(cfg, &service);
    let created_by_other = |setting: &str, has: String, needs: String| {
        format!(
            "the service exists with {setting} = {has}, tdyn needs {needs}: the program that created it first fixed its settings (see protocol/PROTOCOL.md, section 2); stop it and create the service with tdyn's settings, or use another --prefix"
        )
    };
    let unknown = || "?".to_string();
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::IncompatibleTypes) => {
            let (name, size, align) = expected_type::<T>();
            let expected = format!(
                "this build expects payload type {name:?} (size {size} bytes, alignment {align}) of tdyn protocol v{PROTOCOL_VERSION}"
            );
            match facts() {
                None => format!("the peer uses another payload type; {expected}"),
                Some(f) if f.user_header_type != "()" || f.user_header_size != 0 => format!(
                    "the service has a user header of type {:?} (size {}, alignment {}); tdyn sends none (type \"()\", size 0, alignment 1): create the service without a user header",
                    f.user_header_type, f.user_header_size, f.user_header_alignment
                ),
                Some(f) if f.payload_type != name || f.payload_size != size => format!(
                    "the service carries payload type {:?} (size {} bytes, alignment {}), {expected}: {}",
                    f.payload_type,
                    f.payload_size,
                    f.payload_alignment,
                    if f.payload_type != name {
                        "a peer of another tdyn release, or a bridge with a wrong type name; use the type names of protocol/PROTOCOL.md"
                    } else {
                        "the same type name with another size: compare the bridge's struct field by field with protocol/PROTOCOL.md"
                    }
                ),
                Some(f) if f.payload_alignment < align => format!(
                    "the service carries {name:?} with alignment {}, tdyn needs at least {align}: declare the struct with its natural alignment (no packing)",
                    f.payload_alignment
                ),
                Some(_) => format!(
                    "payload and user header match ({name:?}, {size} bytes), so iceoryx2's own message header differs: the peer uses another iceoryx2 version than tdyn's 0.10"
                ),
            }
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::InsufficientPermissions)
        | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(C::InsufficientPermissions) => {
            "the service belongs to another user; run every tdyn process of one robot under the same account (see deploy/systemd/README.md)".to_string()
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::IncompatibleOverflowBehavior) => {
            created_by_other(
                "safe overflow",
                facts().map_or_else(unknown, |f| f.safe_overflow.to_string()),
                qos::SAFE_OVERFLOW.to_string(),
            )
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::DoesNotSupportRequestedMinBufferSize) => {
            created_by_other(
                "subscriber_max_buffer_size",
                facts().map_or_else(unknown, |f| f.subscriber_max_buffer_size.to_string()),
                format!("at least {}", T::MAX_BUFFER),
            )
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::DoesNotSupportRequestedMinHistorySize) => {
            created_by_other(
                "history_size",
                facts().map_or_else(unknown, |f| f.history_size.to_string()),
                format!("at least {}", qos::HISTORY_SIZE),
            )
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::DoesNotSupportRequestedAmountOfPublishers) => {
            created_by_other(
                "max_publishers",
                facts().map_or_else(unknown, |f| f.max_publishers.to_string()),
                format!("at least {}", qos::MAX_PUBLISHERS),
            )
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::DoesNotSupportRequestedAmountOfSubscribers) => {
            created_by_other(
                "max_subscribers",
                facts().map_or_else(unknown, |f| f.max_subscribers.to_string()),
                format!("at least {}", qos::MAX_SUBSCRIBERS),
            )
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::DoesNotSupportRequestedAmountOfNodes) => {
            created_by_other(
                "max_nodes",
                facts().map_or_else(unknown, |f| f.max_nodes.to_string()),
                format!("at least {}", qos::MAX_NODES),
            )
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::ExceedsMaxNumberOfNodes) => {
            format!(
                "the service already has its most processes (max_nodes = {}): close the readers you do not need",
                facts().map_or_else(unknown, |f| f.max_nodes.to_string())
            )
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::ServiceInCorruptedState)
        | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
            C::ServiceInCorruptedState | C::HangsInCreation,
        ) => format!(
            "the service files are corrupted (a process died while creating them) and removing them did not help; stop every tdyn process of prefix {:?}, then remove this robot's files only: rm -rf {}services/{fp}* {}nodes/{fp}* /dev/shm/{fp}* (or use another --prefix)",
            cfg.prefix,
            cfg.root,
            cfg.root,
            fp = cfg.file_prefix()
        ),
        other => format!("{other:?}"),
    }
}

fn explain_event(e: &EventOpenOrCreateError, cfg: &BusConfig, service: &str) -> String {
    use EventOpenError as O;
    let facts = || event_facts(cfg, service);
    let show = |v: Option<String>| v.unwrap_or_else(|| "?".to_string());
    let other = |setting: &str, has: String, needs: String| {
        format!(
            "the event service exists with {setting} = {has}, tdyn needs {needs}: the program that created it first fixed its settings (see protocol/PROTOCOL.md, section 2); stop it and create the service with tdyn's settings, or use another --prefix"
        )
    };
    match e {
        EventOpenOrCreateError::EventOpenError(O::DoesNotSupportRequestedAmountOfNotifiers) => other(
            "max_notifiers",
            show(facts().map(|f| f.max_notifiers.to_string())),
            format!("at least {}", qos::EVENT_MAX_NOTIFIERS),
        ),
        EventOpenOrCreateError::EventOpenError(O::DoesNotSupportRequestedAmountOfListeners) => other(
            "max_listeners",
            show(facts().map(|f| f.max_listeners.to_string())),
            format!("at least {}", qos::EVENT_MAX_LISTENERS),
        ),
        EventOpenOrCreateError::EventOpenError(O::DoesNotSupportRequestedAmountOfNodes) => other(
            "max_nodes",
            show(facts().map(|f| f.max_nodes.to_string())),
            format!("at least {}", qos::EVENT_MAX_NODES),
        ),
        EventOpenOrCreateError::EventOpenError(O::ExceedsMaxNumberOfNodes) => format!(
            "the event service already has its most processes (max_nodes = {}): close the readers you do not need",
            show(facts().map(|f| f.max_nodes.to_string()))
        ),
        EventOpenOrCreateError::EventOpenError(O::InsufficientPermissions)
        | EventOpenOrCreateError::EventCreateError(EventCreateError::InsufficientPermissions) => {
            "the event service belongs to another user; run every tdyn process of one robot under the same account (see deploy/systemd/README.md)".to_string()
        }
        other => format!("event service: {other:?}"),
    }
}

/// Publisher of one topic. Sending never blocks (safe overflow) and never allocates.
#[derive(Debug)]
pub struct Pub<T: Topic> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Option<Notifier<ipc::Service>>,
}

impl<T: Topic> Pub<T> {
    /// Sends `value` to every subscriber (overwriting their oldest sample when full) and
    /// wakes listeners. Returns the number of subscribers reached.
    pub fn publish(&self, value: &T) -> Result<usize, BusError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|_| BusError::Send(T::NAME))?;
        let reached = sample
            .write_payload(*value)
            .send()
            .map_err(|_| BusError::Send(T::NAME))?;
        if let Some(n) = &self.notifier {
            n.notify().map_err(|_| BusError::Send(T::NAME))?;
        }
        Ok(reached)
    }
}

/// Subscriber of one topic.
#[derive(Debug)]
pub struct Sub<T: Topic> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    _topic: PhantomData<T>,
}

impl<T: Topic> Sub<T> {
    /// Drains the queue and returns the newest sample, or `None` when nothing new arrived.
    /// Never blocks, never allocates.
    pub fn take_latest(&self) -> Result<Option<T>, BusError> {
        let mut latest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|_| BusError::Receive(T::NAME))?
        {
            latest = Some(*sample);
        }
        Ok(latest)
    }

    /// Drains the queue, handing every sample to `f` in order.
    pub fn take_each(&self, mut f: impl FnMut(&T)) -> Result<usize, BusError> {
        let mut n = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|_| BusError::Receive(T::NAME))?
        {
            f(&sample);
            n += 1;
        }
        Ok(n)
    }
}

/// Event listener of one topic: blocks until a publisher sent (or a timeout).
#[derive(Debug)]
pub struct Listener {
    listener: IoxListener<ipc::Service>,
    topic: &'static str,
}

impl Listener {
    /// Waits at most `timeout` for the topic's event and consumes all pending ones. Returns
    /// `true` if an event came, `false` on timeout or when a signal interrupted the wait
    /// (the caller then checks its stop flag), and an error when the wait itself failed
    /// (the caller counts it, and treats a persistent one as a fault).
    ///
    /// Waits with `ppoll` on the listener's file descriptor (a high-resolution timeout), not
    /// with iceoryx2's `timed_wait`, whose socket receive timeout Linux rounds up to whole
    /// jiffies (4 ms at HZ = 250): a sub-millisecond wait for a sample that does not come
    /// would otherwise overrun a 1 kHz period several times over.
    pub fn wait(&self, timeout: Duration) -> Result<bool, BusError> {
        if self
            .listener
            .try_wait(|_| {})
            .map_err(|_| BusError::Wait(self.topic))?
            > 0
        {
            return Ok(true);
        }
        // SAFETY: the descriptor belongs to the listener, which outlives this call.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
        if rc == 0 {
            return Ok(false);
        }
        if rc < 0 {
            // A signal (the caller checks its stop flag) is not an error; anything else is,
            // and must not turn into a busy spin at real-time priority.
            return if std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR) {
                Ok(false)
            } else {
                Err(BusError::Wait(self.topic))
            };
        }
        match self.listener.try_wait(|_| {}) {
            Ok(n) => Ok(n > 0),
            Err(_) => Err(BusError::Wait(self.topic)),
        }
    }

    /// Consumes pending events without blocking.
    pub fn drain(&self) -> Result<(), BusError> {
        self.listener
            .try_wait(|_| {})
            .map(|_| ())
            .map_err(|_| BusError::Wait(self.topic))
    }
}
