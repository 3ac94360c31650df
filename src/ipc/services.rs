//! Service names, pinned QoS, and the ports built on them.
//!
//! Every topic is a publish-subscribe service plus an event service of the same name: the
//! publisher sends, then notifies; consumers block on a WaitSet attached to the listener and
//! drain the subscriber; an adaptive waiter also polls the subscriber around an input's due
//! instant (`waiting::Pace`). All QoS values live here, so every process opens
//! every service with the same settings (iceoryx2 treats an opener's QoS as minimum
//! requirements, and a mismatch is an error).

use super::IpcError;
use super::domain::Domain;
use super::samples::{
    Command, CommandHeader, ControlRequest, ControlResponse, Estimate, NodeStatus, PlanText, PlantState, Supervisor,
    SwitchEvent,
};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{NodeBuilder, NodeName, ServiceName, ZeroCopySend, ipc};
use iceoryx2::service::port_factory::{event, publish_subscribe};
use std::cell::OnceCell;
use std::fmt::Debug;

/// `auv/plant/state`.
pub const PLANT_STATE: &str = "auv/plant/state";
/// `auv/estimate`.
pub const ESTIMATE: &str = "auv/estimate";
/// `auv/command`.
pub const COMMAND: &str = "auv/command";
/// `auv/supervisor`.
pub const SUPERVISOR: &str = "auv/supervisor";
/// `auv/status`.
pub const STATUS: &str = "auv/status";
/// `auv/switch`.
pub const SWITCH: &str = "auv/switch";
/// `auv/control/request`.
pub const CONTROL_REQUEST: &str = "auv/control/request";
/// `auv/control/response`.
pub const CONTROL_RESPONSE: &str = "auv/control/response";
/// `auv/plan`.
pub const PLAN: &str = "auv/plan";

/// The topics a link carries between the loop's host and a controller's (`auvctl join`):
/// what a controller reads (estimates, the supervisor's orders, the plan) and writes (commands,
/// heartbeats). The plant's state, switches and the control requests stay on the loop's host.
pub const LINKED_TOPICS: [&str; 5] = [ESTIMATE, SUPERVISOR, COMMAND, STATUS, PLAN];

/// Pinned QoS of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicQos {
    /// Publishers allowed at once.
    pub max_publishers: usize,
    /// Subscribers allowed at once.
    pub max_subscribers: usize,
    /// Samples a late subscriber receives on joining.
    pub history: usize,
    /// Samples a subscriber buffers (the oldest is overwritten when full).
    pub buffer: usize,
}

/// The most `--wait-for-readers` may ask for: an outside reader takes one subscriber on both
/// `auv/plant/state` and `auv/estimate`, whose QoS ([`qos`]) caps them, and the loop's own must
/// still fit — on the state the supervisor and the estimator, on the estimate the plant and up
/// to [`super::MAX_CONTROLLERS`] controllers (standbys may join).
pub fn max_outside_readers() -> usize {
    let state = qos(PLANT_STATE).max_subscribers.saturating_sub(2);
    let estimate = qos(ESTIMATE).max_subscribers.saturating_sub(1 + super::MAX_CONTROLLERS);
    state.min(estimate)
}

/// Why `readers` outside readers do not fit a loop (`linked`: the link takes one more
/// subscriber on `auv/estimate`), or `None` if they do.
pub fn outside_readers_refusal(readers: usize, linked: bool) -> Option<String> {
    let most = max_outside_readers() - usize::from(linked);
    if readers <= most {
        return None;
    }
    let link = if linked { " and the link" } else { "" };
    Some(format!(
        "--wait-for-readers {readers}: at most {most} outside readers fit: {ESTIMATE} allows {} subscribers \
         (its QoS), of which the plant{link} and up to {} controllers are the loop's own",
        qos(ESTIMATE).max_subscribers,
        super::MAX_CONTROLLERS
    ))
}

/// The QoS of `name`.
pub fn qos(name: &str) -> TopicQos {
    match name {
        // One plant; a late joiner (monitor, new controller) wants the latest state.
        // Buffers hold a few hundred ms of a fast realtime loop, so a consumer descheduled
        // while the plant catches up loses nothing.
        PLANT_STATE => TopicQos { max_publishers: 2, max_subscribers: 16, history: 1, buffer: 64 },
        ESTIMATE => TopicQos { max_publishers: 2, max_subscribers: 16, history: 1, buffer: 64 },
        // Every controller publishes here, so a tick can carry several commands.
        COMMAND => TopicQos { max_publishers: 16, max_subscribers: 4, history: 0, buffer: 256 },
        SUPERVISOR => TopicQos { max_publishers: 4, max_subscribers: 32, history: 1, buffer: 4 },
        // History so that a supervisor or monitor that joins late sees who is up.
        STATUS => TopicQos { max_publishers: 32, max_subscribers: 8, history: 16, buffer: 64 },
        SWITCH => TopicQos { max_publishers: 2, max_subscribers: 8, history: 16, buffer: 16 },
        CONTROL_REQUEST => TopicQos { max_publishers: 8, max_subscribers: 2, history: 0, buffer: 16 },
        CONTROL_RESPONSE => TopicQos { max_publishers: 2, max_subscribers: 8, history: 0, buffer: 16 },
        // The supervisor and a link publish it; a joining controller's host reads the latest.
        PLAN => TopicQos { max_publishers: 2, max_subscribers: 4, history: 1, buffer: 1 },
        other => panic!("no QoS for unknown topic {other}"),
    }
}

/// A topic's two services.
pub struct Topic<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static = ()> {
    name: &'static str,
    data: publish_subscribe::PortFactory<ipc::Service, T, H>,
    event: event::PortFactory<ipc::Service>,
}

/// A publisher and its notifier.
pub struct Outbox<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static = ()> {
    name: &'static str,
    publisher: Publisher<ipc::Service, T, H>,
    notifier: Notifier<ipc::Service>,
}

/// A subscriber without a listener: for a process that reads a topic but never waits for
/// it (its publisher's notifications then skip it).
pub struct Reader<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static = ()> {
    name: &'static str,
    subscriber: Subscriber<ipc::Service, T, H>,
}
/// A subscriber and its listener.
pub struct Inbox<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static = ()> {
    reader: Reader<T, H>,
    listener: Listener<ipc::Service>,
}

fn open_topic<T, H>(node: &Node<ipc::Service>, name: &'static str) -> Result<Topic<T, H>, IpcError>
where
    T: Debug + ZeroCopySend + Copy + 'static,
    H: Debug + ZeroCopySend + Copy + 'static,
{
    let service_name: ServiceName = name.try_into().map_err(|e| IpcError::setup(format!("service name {name}"), e))?;
    let q = qos(name);
    let data = node
        .service_builder(&service_name)
        .publish_subscribe::<T>()
        .user_header::<H>()
        .max_publishers(q.max_publishers)
        .max_subscribers(q.max_subscribers)
        .history_size(q.history)
        .subscriber_max_buffer_size(q.buffer)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| IpcError::setup(format!("opening {name}"), e))?;
    let event = node
        .service_builder(&service_name)
        .event()
        .max_notifiers(q.max_publishers + 2)
        .max_listeners(q.max_subscribers + 2)
        .open_or_create()
        .map_err(|e| IpcError::setup(format!("opening the event service {name}"), e))?;
    Ok(Topic { name, data, event })
}

impl<T, H> Topic<T, H>
where
    T: Debug + ZeroCopySend + Copy + 'static,
    H: Debug + ZeroCopySend + Copy + Default + 'static,
{
    /// Subscribers on this topic now, over every process of the domain.
    pub fn subscribers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.data.dynamic_config().number_of_subscribers()
    }

    /// A publisher (and notifier) on this topic.
    pub fn outbox(&self) -> Result<Outbox<T, H>, IpcError> {
        let publisher = self
            .data
            .publisher_builder()
            .create()
            .map_err(|e| IpcError::setup(format!("publisher on {}", self.name), e))?;
        let notifier = self
            .event
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::setup(format!("notifier on {}", self.name), e))?;
        Ok(Outbox { name: self.name, publisher, notifier })
    }

    /// A listener alone, woken by every sample sent on this topic: for a process that moves
    /// the samples by other means (the link, which holds its own ports).
    pub fn listener(&self) -> Result<Listener<ipc::Service>, IpcError> {
        self.event.listener_builder().create().map_err(|e| IpcError::setup(format!("listener on {}", self.name), e))
    }

    /// A notifier alone: wakes this topic's listeners without a sample (the link, after it
    /// published samples that came from the far side).
    pub fn notifier(&self) -> Result<Notifier<ipc::Service>, IpcError> {
        self.event.notifier_builder().create().map_err(|e| IpcError::setup(format!("notifier on {}", self.name), e))
    }

    /// A subscriber alone on this topic (see [`Reader`]).
    pub fn reader(&self) -> Result<Reader<T, H>, IpcError> {
        let subscriber = self
            .data
            .subscriber_builder()
            .create()
            .map_err(|e| IpcError::setup(format!("subscriber on {}", self.name), e))?;
        Ok(Reader { name: self.name, subscriber })
    }
    /// A subscriber (and listener) on this topic.
    pub fn inbox(&self) -> Result<Inbox<T, H>, IpcError> {
        Ok(Inbox { reader: self.reader()?, listener: self.listener()? })
    }
}

impl<T, H> Outbox<T, H>
where
    T: Debug + ZeroCopySend + Copy + 'static,
    H: Debug + ZeroCopySend + Copy + Default + 'static,
{
    /// Sends `value` with `header` and wakes the listeners.
    pub fn send_with_header(&self, header: H, value: T) -> Result<(), IpcError> {
        let mut sample =
            self.publisher.loan_uninit().map_err(|e| IpcError::runtime(format!("loaning on {}", self.name), e))?;
        *sample.user_header_mut() = header;
        sample.write_payload(value).send().map_err(|e| IpcError::runtime(format!("sending on {}", self.name), e))?;
        self.notifier.notify().map_err(|e| IpcError::runtime(format!("notifying on {}", self.name), e))?;
        Ok(())
    }

    /// Sends `value` (default header) and wakes the listeners.
    pub fn send(&self, value: T) -> Result<(), IpcError> {
        self.send_with_header(H::default(), value)
    }
}

impl<T, H> Inbox<T, H>
where
    T: Debug + ZeroCopySend + Copy + 'static,
    H: Debug + ZeroCopySend + Copy + 'static,
{
    /// The listener, to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Clears pending wake-ups and hands every buffered sample (oldest first) to `f`.
    pub fn drain(&self, f: impl FnMut(H, T)) -> Result<(), IpcError> {
        super::waiting::Pending::clear_wake_ups(self)?;
        self.take(f)
    }

    /// Hands every buffered sample (oldest first) to `f`, leaving the wake-ups: for an inbox
    /// a [`super::Waiter`] watches, which clears them itself before it blocks (a wake-up
    /// costs a syscall or two to clear, and a spinning waiter needs none).
    pub fn take(&self, f: impl FnMut(H, T)) -> Result<(), IpcError> {
        self.reader.take(f)
    }

    /// [`Inbox::drain`] with each sample's sender ([`Reader::take_from`]).
    pub fn drain_from(&self, f: impl FnMut(u32, H, T)) -> Result<(), IpcError> {
        super::waiting::Pending::clear_wake_ups(self)?;
        self.take_from(f)
    }

    /// [`Inbox::take`] with each sample's sender ([`Reader::take_from`]).
    pub fn take_from(&self, f: impl FnMut(u32, H, T)) -> Result<(), IpcError> {
        self.reader.take_from(f)
    }
}

impl<T, H> Reader<T, H>
where
    T: Debug + ZeroCopySend + Copy + 'static,
    H: Debug + ZeroCopySend + Copy + 'static,
{
    /// Hands every buffered sample (oldest first) to `f`.
    pub fn take(&self, mut f: impl FnMut(H, T)) -> Result<(), IpcError> {
        self.take_from(|_, header, sample| f(header, sample))
    }

    /// Hands every buffered sample (oldest first) to `f` with its sender's pid
    /// ([`super::senders::sender_pid`]).
    pub fn take_from(&self, mut f: impl FnMut(u32, H, T)) -> Result<(), IpcError> {
        while let Some(sample) =
            self.subscriber.receive().map_err(|e| IpcError::runtime(format!("receiving on {}", self.name), e))?
        {
            f(super::senders::sender_pid(sample.header().publisher_id()), *sample.user_header(), *sample);
        }
        Ok(())
    }
}
impl<T, H> super::waiting::Pending for Inbox<T, H>
where
    T: Debug + ZeroCopySend + Copy + 'static,
    H: Debug + ZeroCopySend + Copy + 'static,
{
    fn pending(&self) -> bool {
        // A failed connection is "pending" too: the drain that follows reports it.
        self.reader.subscriber.has_samples().unwrap_or(true)
    }

    fn clear_wake_ups(&self) -> Result<(), IpcError> {
        let name = self.reader.name;
        self.listener.try_wait(|_| {}).map_err(|e| IpcError::runtime(format!("waking on {name}"), e))?;
        Ok(())
    }
}

/// A node of the run's domain and the topics it uses, each opened on first use: a process
/// opens only its own (the estimator four of the nine), which is most of what starting a
/// process of the loop costs (measured: 0.7–1 ms a topic, 7–20 ms for all nine, against ~1 ms
/// for the node). The supervisor creates them all before it starts the loop
/// ([`Services::open_all`]), so every other process only opens.
pub struct Services {
    node: Node<ipc::Service>,
    plant_state: OnceCell<Topic<PlantState>>,
    estimate: OnceCell<Topic<Estimate>>,
    command: OnceCell<Topic<Command, CommandHeader>>,
    supervisor: OnceCell<Topic<Supervisor>>,
    status: OnceCell<Topic<NodeStatus>>,
    switch: OnceCell<Topic<SwitchEvent>>,
    control_request: OnceCell<Topic<ControlRequest>>,
    control_response: OnceCell<Topic<ControlResponse>>,
    plan: OnceCell<Topic<PlanText>>,
}

/// The topic in `cell`, opened (or created) on `node` the first time it is asked for.
fn lazy<'a, T, H>(
    node: &Node<ipc::Service>,
    cell: &'a OnceCell<Topic<T, H>>,
    name: &'static str,
) -> Result<&'a Topic<T, H>, IpcError>
where
    T: Debug + ZeroCopySend + Copy + 'static,
    H: Debug + ZeroCopySend + Copy + 'static,
{
    if let Some(topic) = cell.get() {
        return Ok(topic);
    }
    let topic = open_topic(node, name)?;
    Ok(cell.get_or_init(|| topic))
}

impl Services {
    /// Creates the node `node_name` in `domain`; topics open when first asked for. The node
    /// leaves signals to [`crate::signals`].
    pub fn open(domain: &Domain, node_name: &str) -> Result<Self, IpcError> {
        let config = domain.iceoryx_config()?;
        let name = NodeName::new(node_name).map_err(|e| IpcError::setup(format!("node name {node_name}"), e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| IpcError::setup(format!("node {node_name} in domain {}", domain.name()), e))?;
        domain.protect_shared_memory();
        Ok(Self {
            node,
            plant_state: OnceCell::new(),
            estimate: OnceCell::new(),
            command: OnceCell::new(),
            supervisor: OnceCell::new(),
            status: OnceCell::new(),
            switch: OnceCell::new(),
            control_request: OnceCell::new(),
            control_response: OnceCell::new(),
            plan: OnceCell::new(),
        })
    }

    /// Opens (creates, in a new domain) every topic: the supervisor does, before it starts the
    /// loop, so that the others find them and they live as long as the run.
    pub fn open_all(&self) -> Result<(), IpcError> {
        self.plant_state()?;
        self.estimate()?;
        self.command()?;
        self.supervisor()?;
        self.status()?;
        self.switch()?;
        self.control_request()?;
        self.control_response()?;
        self.plan()?;
        Ok(())
    }

    /// `auv/plant/state`.
    pub fn plant_state(&self) -> Result<&Topic<PlantState>, IpcError> {
        lazy(&self.node, &self.plant_state, PLANT_STATE)
    }

    /// `auv/estimate`.
    pub fn estimate(&self) -> Result<&Topic<Estimate>, IpcError> {
        lazy(&self.node, &self.estimate, ESTIMATE)
    }

    /// `auv/command`.
    pub fn command(&self) -> Result<&Topic<Command, CommandHeader>, IpcError> {
        lazy(&self.node, &self.command, COMMAND)
    }

    /// `auv/supervisor`.
    pub fn supervisor(&self) -> Result<&Topic<Supervisor>, IpcError> {
        lazy(&self.node, &self.supervisor, SUPERVISOR)
    }

    /// `auv/status`.
    pub fn status(&self) -> Result<&Topic<NodeStatus>, IpcError> {
        lazy(&self.node, &self.status, STATUS)
    }

    /// `auv/switch`.
    pub fn switch(&self) -> Result<&Topic<SwitchEvent>, IpcError> {
        lazy(&self.node, &self.switch, SWITCH)
    }

    /// `auv/control/request`.
    pub fn control_request(&self) -> Result<&Topic<ControlRequest>, IpcError> {
        lazy(&self.node, &self.control_request, CONTROL_REQUEST)
    }

    /// `auv/control/response`.
    pub fn control_response(&self) -> Result<&Topic<ControlResponse>, IpcError> {
        lazy(&self.node, &self.control_response, CONTROL_RESPONSE)
    }

    /// `auv/plan`.
    pub fn plan(&self) -> Result<&Topic<PlanText>, IpcError> {
        lazy(&self.node, &self.plan, PLAN)
    }

    /// The node.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}
