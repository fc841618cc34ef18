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
                .enable_safe_overflow(true)
                .subscriber_max_buffer_size(T::MAX_BUFFER)
                .history_size(0)
                .max_publishers(1)
                .max_subscribers(8)
                .max_nodes(16)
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
        match open() {
            Err(e) if half_created(&e) => {
                self.remove_half_created(&name, &service, MessagingPattern::PublishSubscribe);
                open()
            }
            other => other,
        }
        .map_err(|e| BusError::Service {
            reason: explain_pubsub(&e, &self.cfg),
            service,
        })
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
                .max_notifiers(4)
                .max_listeners(8)
                .max_nodes(16)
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
        match open() {
            Err(e) if half_created(&e) => {
                self.remove_half_created(&name, &service, MessagingPattern::Event);
                open()
            }
            other => other,
        }
        .map_err(|e| BusError::Service {
            service,
            reason: format!("event service: {e:?}"),
        })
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
            .max_loaned_samples(1)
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

fn explain_pubsub(e: &PublishSubscribeOpenOrCreateError, cfg: &BusConfig) -> String {
    use PublishSubscribeCreateError as C;
    use PublishSubscribeOpenError as O;
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::IncompatibleTypes) => format!(
            "the peer uses another payload type: it speaks another tdyn protocol version (this build speaks v{PROTOCOL_VERSION}); build both sides from the same tdyn release"
        ),
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::InsufficientPermissions)
        | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(C::InsufficientPermissions) => {
            "the service belongs to another user; run every tdyn process of one robot under the same account (see deploy/systemd/README.md)".to_string()
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            O::IncompatibleOverflowBehavior
            | O::DoesNotSupportRequestedMinBufferSize
            | O::DoesNotSupportRequestedAmountOfPublishers
            | O::DoesNotSupportRequestedAmountOfSubscribers
            | O::DoesNotSupportRequestedAmountOfNodes,
        ) => format!(
            "the service exists with other settings ({e:?}): it was created by a program that is not tdyn v{PROTOCOL_VERSION}; stop it or use another --prefix"
        ),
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
