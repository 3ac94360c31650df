//! The `auv-link` process (cargo feature `link`): iceoryx2's link between this host's domain
//! and another's over a Zenoh session — a `Tunnel` over a `ZenohCarrier` (crates
//! `iceoryx2-link`, `iceoryx2-link-tunnel`, `iceoryx2-integrations-zenoh-link-carrier`, 0.10,
//! marked experimental upstream). It relays the [`LINKED_TOPICS`] both ways, each sample as
//! the bytes it is (our layouts are fixed-size `repr(C)`, so the far side reads what a local
//! subscriber would), and their notifications, so that the far side's WaitSets wake as they
//! do here.
//!
//! What we found, and why this module is shaped as it is:
//! - The link mirrors a remote service with iceoryx2's default QoS (2 publishers, a buffer of
//!   2) when none exists locally. Our QoS must win, so this process opens every topic first
//!   through [`Services`] — the QoS are then those of [`crate::ipc::services::qos`].
//! - The link's node holds ports on every service it bridges: one more publisher and one more
//!   subscriber on each (the QoS leave room; `--wait-for-readers` counts it).
//! - The link wakes (its `listener()`) only for the far side's activity, on a process-local
//!   service that a WaitSet of ours cannot hold. A thread turns each of its wakes into an
//!   event on this domain that the WaitSet watches beside the listeners of our own topics, so
//!   that a sample is carried as soon as it is sent on either side, with no polling.
//! - Zenoh's default scouting finds every peer on the network by multicast: it is off; the
//!   two sides meet only at the endpoint given.

use super::PipelineError;
use super::linking::{Endpoint, LinkSide};
use crate::ipc::services::LINKED_TOPICS;
use crate::ipc::waiting::{attach, new_waitset, wait};
use crate::ipc::{Domain, IpcError, Services, Woke};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{NodeBuilder, NodeName, ServiceName, SignalHandlingMode, ipc};
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// What one `auv-link` process links.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkStart {
    /// This host's domain.
    pub domain: Domain,
    /// Listen (the loop's host) or connect (the controller's).
    pub side: LinkSide,
    /// Where the two sides meet.
    pub endpoint: Endpoint,
    /// A Zenoh configuration file (JSON5) to start from (TLS, access control).
    pub zenoh_config: Option<PathBuf>,
    /// The run's key file ([`super::link_key`]): listening, the link admits only peers that
    /// prove it, and lets them put only on a controller's topics
    /// ([`super::link_access::listener_acl`]); connecting, it proves it. `None`: neither
    /// (`--insecure-no-auth`).
    pub key: Option<PathBuf>,
}

/// Discovery's period in its fast phase ([`Discovery`]).
const DISCOVERY_PERIOD: Duration = Duration::from_millis(50);
/// How long a connecting link waits, once it lost its only peer, before it gives up.
pub const PEER_LOSS: Duration = Duration::from_secs(3);

/// The Zenoh configuration of `start`: its file (or Zenoh's defaults), a peer, multicast
/// scouting off, listening on or connecting to the endpoint, and the key's authentication and
/// access control ([`super::link_access::authenticate`]).
pub fn zenoh_config(start: &LinkStart) -> Result<zenoh::Config, PipelineError> {
    let usage = |what: String| PipelineError::Usage(what);
    let mut config = match &start.zenoh_config {
        Some(file) => zenoh::Config::from_file(file)
            .map_err(|e| usage(format!("{}: not a Zenoh configuration: {e}", file.display())))?,
        None => zenoh::Config::default(),
    };
    let endpoints = crate::record::to_json(&[start.endpoint.as_str()]);
    let (ours, other) = match start.side {
        LinkSide::Listen => ("listen/endpoints", "connect/endpoints"),
        LinkSide::Connect => ("connect/endpoints", "listen/endpoints"),
    };
    let settings =
        [("mode", "\"peer\""), ("scouting/multicast/enabled", "false"), (ours, endpoints.as_str()), (other, "[]")];
    for (key, value) in settings {
        config.insert_json5(key, value).map_err(|e| usage(format!("Zenoh configuration {key} = {value}: {e}")))?;
    }
    if let Some(key) = &start.key {
        super::link_access::authenticate(&mut config, key, start.side == LinkSide::Listen)?;
    }
    Ok(config)
}

/// How the link ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkReport {
    /// Why it stopped (a stopping signal, its parent gone).
    pub reason: String,
    /// Peers it saw connect.
    pub peers_seen: u64,
}

/// Runs the link until a stopping signal, its parent's exit, or — when connecting — the loss
/// of the far side for [`PEER_LOSS`] (an error: the loop is out of reach).
pub fn run(start: &LinkStart) -> Result<LinkReport, PipelineError> {
    // iceoryx2's own log (the link's warnings, and with IOX2_LOG_LEVEL=Trace what each bridge
    // carried) goes to this process's log too.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    let services = Services::open(&start.domain, "link-topics")?;
    let topic_listeners = topic_listeners(&services)?;
    let topic_notifiers = topic_notifiers(&services)?;
    let config = start.domain.iceoryx_config()?;
    let node = NodeBuilder::new()
        .name(&NodeName::new("link").map_err(|e| IpcError::setup("node name link".into(), e))?)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| IpcError::setup(format!("the link's node in domain {}", start.domain.name()), e))?;
    let session = zenoh::open(zenoh_config(start)?)
        .wait()
        .map_err(|e| PipelineError::Process(format!("cannot open a Zenoh session on {}: {e}", start.endpoint)))?;
    let carrier = ZenohCarrier::open(session.clone())
        .map_err(|e| PipelineError::Process(format!("the link's Zenoh carrier: {e}")))?;
    let tunnel = Tunnel::new(carrier, &config);
    let mut link = Link::new(node, tunnel).with_filter(|name: &ServiceName| LINKED_TOPICS.contains(&name.as_str()));
    if std::env::var_os("IOX2_LOG_LEVEL").is_some() {
        link = link.with_monitoring();
    }
    let far_wake = link.listener().map_err(|e| PipelineError::Process(format!("the link's wake: {e}")))?;
    let wake = WakeRelay::start(&services, far_wake)?;

    let waitset = new_waitset()?;
    let _guards =
        topic_listeners.iter().chain([&wake.listener]).map(|l| attach(&waitset, l)).collect::<Result<Vec<_>, _>>()?;
    let parent = super::ParentWatch::new();
    let mut peers = Peers::new(start.side);
    let mut refusals = RefusalLog::new()?;
    let mut discovery = Discovery::new(crate::clock::now());
    tracing::info!(
        "linking domain {} over Zenoh ({} {}); topics {}",
        start.domain.name(),
        match start.side {
            LinkSide::Listen => "listening on",
            LinkSide::Connect => "connecting to",
        },
        start.endpoint,
        LINKED_TOPICS.join(", ")
    );
    let reason = loop {
        let woke = wait(&waitset, DISCOVERY_PERIOD)?;
        let now = crate::clock::now();
        let (local, far) = drain_wakes(&topic_listeners, &wake.listener)?;
        if local || far {
            discovery.traffic(now);
        }
        if discovery.due(now) {
            discover(|| link.discover());
            discovery.ran(crate::clock::now());
        }
        if let Err(e) = link.propagate() {
            tracing::warn!("carrying samples failed ({e}); trying again");
        }
        if far {
            wake_local_readers(&topic_notifiers);
        }
        if woke == Woke::Terminate {
            break crate::signals::termination().unwrap_or("a stopping signal").to_owned();
        }
        if parent.orphaned() {
            break "its parent is gone".to_owned();
        }
        refusals.report(&session);
        peers.check(&session, &start.endpoint)?;
    };
    refusals.report(&session);
    refusals.summary();
    tracing::info!("exiting after {} peer connection(s): {reason}", peers.seen);
    Ok(LinkReport { reason, peers_seen: peers.seen })
}

/// Clears the pending wake-ups: whether there were any from this domain's topics, and from
/// the far side (traffic, not a timeout).
fn drain_wakes(topics: &[Listener<ipc::Service>], far: &Listener<ipc::Service>) -> Result<(bool, bool), IpcError> {
    let drain = |listener: &Listener<ipc::Service>| {
        let mut woken = false;
        listener
            .try_wait(|_| woken = true)
            .map_err(|e| IpcError::runtime("draining the link's wake-ups".into(), e))
            .map(|_| woken)
    };
    let mut local = false;
    for listener in topics {
        local |= drain(listener)?;
    }
    Ok((local, drain(far)?))
}

/// Wakes every reader of the linked topics here, after samples from the far side were
/// published: the link relays a sample and its notification on separate channels, and a
/// notification that comes first wakes a reader that finds nothing and sleeps on while the
/// sample waits (measured: 12 missed ticks in 150 at the 200 ms tick, a 61 ms p99 round trip).
/// A reader woken with nothing new drains nothing and waits again.
fn wake_local_readers(notifiers: &[iceoryx2::port::notifier::Notifier<ipc::Service>]) {
    for notifier in notifiers {
        let _ = notifier.notify();
    }
}

/// One discovery cycle (`cycle`: the link's), logged at debug level with its duration.
fn discover(cycle: impl FnOnce() -> Result<(), iceoryx2_link::DiscoveryError>) {
    let started = crate::clock::now();
    if let Err(e) = cycle() {
        tracing::warn!("discovery failed ({e}); trying again");
    }
    tracing::debug!("discovery took {:?}", started.elapsed());
}

/// When the link looks for services that came or went. A lookup (`Link::discover`) lists every
/// service of the domain and blocks the samples meanwhile: 10–33 ms here, which every 50 ms
/// cost a realtime loop at the 200 ms tick 17 missed ticks in 150 and a p99 round trip of 88 ms.
/// So it runs every [`DISCOVERY_PERIOD`] only for the first [`DISCOVERY_WARM_UP`] (the bridges
/// open then: our topics exist before the link starts), then once per [`DISCOVERY_SETTLED`] when
/// no sample has moved for [`DISCOVERY_IDLE`] (between a loop's ticks), and at least every
/// [`DISCOVERY_FORCED`] (a lockstep loop is never idle).
#[derive(Debug, Clone, Copy)]
struct Discovery {
    started: Instant,
    last: Option<Instant>,
    traffic: Instant,
}

/// Discovery's fast phase.
const DISCOVERY_WARM_UP: Duration = Duration::from_secs(2);
/// Discovery's period once settled, when idle: our five topics exist before the link starts
/// (it opens them), so after the warm-up a lookup only notices a topic that went away.
const DISCOVERY_SETTLED: Duration = Duration::from_secs(5);
/// Quiet needed before a settled discovery.
const DISCOVERY_IDLE: Duration = Duration::from_millis(20);
/// The longest a busy link goes without a discovery.
const DISCOVERY_FORCED: Duration = Duration::from_secs(30);

impl Discovery {
    fn new(now: Instant) -> Self {
        Self { started: now, last: None, traffic: now }
    }

    /// Samples moved at `now`.
    fn traffic(&mut self, now: Instant) {
        self.traffic = now;
    }

    /// A discovery ended at `now`.
    fn ran(&mut self, now: Instant) {
        self.last = Some(now);
    }

    /// Whether a discovery is due at `now`.
    fn due(&self, now: Instant) -> bool {
        let Some(last) = self.last else { return true };
        let since = now.saturating_duration_since(last);
        if now.saturating_duration_since(self.started) < DISCOVERY_WARM_UP {
            return since >= DISCOVERY_PERIOD;
        }
        let idle = now.saturating_duration_since(self.traffic) >= DISCOVERY_IDLE;
        (idle && since >= DISCOVERY_SETTLED) || since >= DISCOVERY_FORCED
    }
}

/// A listener on each linked topic: a sample sent here wakes the link at once.
fn topic_listeners(services: &Services) -> Result<Vec<Listener<ipc::Service>>, IpcError> {
    Ok(vec![
        services.estimate()?.listener()?,
        services.supervisor()?.listener()?,
        services.command()?.listener()?,
        services.status()?.listener()?,
        services.plan()?.listener()?,
    ])
}

/// A notifier on each linked topic ([`wake_local_readers`]).
fn topic_notifiers(services: &Services) -> Result<Vec<iceoryx2::port::notifier::Notifier<ipc::Service>>, IpcError> {
    Ok(vec![
        services.estimate()?.notifier()?,
        services.supervisor()?.notifier()?,
        services.command()?.notifier()?,
        services.status()?.notifier()?,
        services.plan()?.notifier()?,
    ])
}

/// The far side's wake-ups, turned into events on this domain by a thread.
struct WakeRelay {
    listener: Listener<ipc::Service>,
}

impl WakeRelay {
    fn start(
        services: &Services,
        far: Listener<iceoryx2::service::local_threadsafe::Service>,
    ) -> Result<Self, PipelineError> {
        let name = format!("auv/link/{}/wake", std::process::id());
        let service_name: ServiceName =
            name.as_str().try_into().map_err(|e| IpcError::setup(format!("service name {name}"), e))?;
        let event = services
            .node()
            .service_builder(&service_name)
            .event()
            .open_or_create()
            .map_err(|e| IpcError::setup(format!("opening {name}"), e))?;
        let listener =
            event.listener_builder().create().map_err(|e| IpcError::setup(format!("listener on {name}"), e))?;
        let config = services.node().config().clone();
        std::thread::Builder::new()
            .name("link-wake".into())
            .spawn(move || relay_wakes(&config, &service_name, &far))
            .map_err(|e| PipelineError::Process(format!("cannot start the link's wake thread: {e}")))?;
        Ok(Self { listener })
    }
}

/// The wake thread: each wake of the link's own listener becomes a notification on
/// `service_name` (a node of its own: ports do not cross threads).
fn relay_wakes(
    config: &iceoryx2::config::Config,
    service_name: &ServiceName,
    far: &Listener<iceoryx2::service::local_threadsafe::Service>,
) {
    let notifier = NodeBuilder::new()
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .ok()
        .and_then(|node| {
            let event = node.service_builder(service_name).event().open_or_create().ok()?;
            let notifier = event.notifier_builder().create().ok()?;
            Some((node, event, notifier))
        });
    let Some((_node, _event, notifier)) = notifier else {
        tracing::error!(
            "the link's wake thread cannot notify {service_name}: samples from the far side wait for the next discovery"
        );
        return;
    };
    loop {
        // A timeout (or a signal) wakes nobody: only the far side's traffic does.
        let mut woken = false;
        let _ = far.timed_wait(|_| woken = true, Duration::from_millis(100));
        if woken {
            let _ = notifier.notify();
        }
    }
}

/// The far side's presence, from the Zenoh session's peers.
struct Peers {
    side: LinkSide,
    connected: usize,
    /// Since when a connecting link has had no peer, after it had one.
    alone_since: Option<Instant>,
    last_check: Instant,
    seen: u64,
}

impl Peers {
    fn new(side: LinkSide) -> Self {
        Self { side, connected: 0, alone_since: None, last_check: crate::clock::now(), seen: 0 }
    }

    /// Logs peers that came or went (every 200 ms at most); a connecting link that has been
    /// alone for [`PEER_LOSS`] after it had a peer fails.
    fn check(&mut self, session: &zenoh::Session, endpoint: &Endpoint) -> Result<(), PipelineError> {
        if self.last_check.elapsed() < Duration::from_millis(200) {
            return Ok(());
        }
        self.last_check = crate::clock::now();
        let now = session.info().peers_zid().wait().count();
        if now > self.connected {
            self.seen += (now - self.connected) as u64;
            let links: Vec<String> =
                session.info().links().wait().map(|l| format!("{} from {}", l.zid(), l.dst())).collect();
            tracing::info!("{now} peer(s) linked at {endpoint}: {}", links.join(", "));
            self.alone_since = None;
        } else if now < self.connected {
            tracing::warn!("a peer left the link at {endpoint} ({now} left)");
        }
        if now == 0 && self.seen > 0 && self.side == LinkSide::Connect {
            let since = *self.alone_since.get_or_insert(self.last_check);
            if since.elapsed() >= PEER_LOSS {
                return Err(PipelineError::Process(format!(
                    "lost the far side at {endpoint}: no peer for {} s (the loop ended, or the network dropped)",
                    PEER_LOSS.as_secs()
                )));
            }
        }
        self.connected = now;
        Ok(())
    }
}

/// The link's account of what Zenoh refused ([`super::link_refusals`]): each refused connection
/// with its address, and the first message denied to each peer on each topic with the peer's
/// address and user (the rest counted, and the counts logged at the end).
struct RefusalLog {
    /// Each linked topic's channel keys without the fingerprint, and what they carry.
    channels: Vec<(String, String)>,
    /// Messages denied per (peer, what it tried, on what).
    denied: std::collections::BTreeMap<(String, String, String), u64>,
}

impl RefusalLog {
    fn new() -> Result<Self, PipelineError> {
        let mut channels = Vec::new();
        for topic in LINKED_TOPICS {
            let [samples, events] = super::link_access::channel_keys(topic)?;
            for (key, what) in [(samples, "samples"), (events, "notifications")] {
                channels.push((key.trim_end_matches('*').to_owned(), format!("{topic} ({what})")));
            }
        }
        Ok(Self { channels, denied: std::collections::BTreeMap::new() })
    }

    /// The topic a key expression is a channel of, or the key itself.
    fn topic(&self, key: &str) -> String {
        self.channels
            .iter()
            .find(|(prefix, _)| key.starts_with(prefix))
            .map_or_else(|| key.to_owned(), |(_, t)| t.clone())
    }

    /// Where the peer `zid` is connected from, and as whom.
    fn peer(session: &zenoh::Session, zid: &str) -> String {
        let link = session.info().links().wait().find(|l| l.zid().to_string() == zid);
        match link {
            Some(l) => format!("peer {zid} at {}", l.dst()),
            None => format!("peer {zid} (gone)"),
        }
    }

    fn report(&mut self, session: &zenoh::Session) {
        for refusal in super::link_refusals::take() {
            match refusal {
                super::link_refusals::Refusal::Handshake { peer, reason } => tracing::warn!(
                    "refused a peer at {}: {} (Zenoh: {reason})",
                    peer.as_deref().unwrap_or("an address Zenoh did not say"),
                    super::link_refusals::Refusal::why(&reason)
                ),
                super::link_refusals::Refusal::Denied { zid, action, key } => {
                    let topic = self.topic(&key);
                    let count = self.denied.entry((zid.clone(), action.clone(), topic.clone())).or_insert(0);
                    *count += 1;
                    if *count == 1 {
                        tracing::warn!(
                            "refused {action} on {topic} from {}: a far controller may publish only {} (later ones counted)",
                            Self::peer(session, &zid),
                            super::link_access::CONTROLLER_TOPICS.join(" and ")
                        );
                    }
                }
            }
        }
    }

    fn summary(&self) {
        for ((zid, action, topic), count) in &self.denied {
            tracing::warn!("refused {count} × {action} on {topic} from peer {zid}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discovery_is_fast_at_first_then_waits_for_quiet_but_not_forever() {
        let t0 = crate::clock::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut d = Discovery::new(t0);
        assert!(d.due(t0), "at once");
        d.ran(t0);
        assert!(!d.due(ms(40)) && d.due(ms(50)), "every 50 ms while warming up, traffic or not");
        d.traffic(ms(60));
        d.ran(ms(60));
        assert!(d.due(ms(110)));
        // Settled: a busy link waits for 20 ms of quiet, 5 s after the last.
        d.ran(ms(3000));
        d.traffic(ms(7990));
        assert!(!d.due(ms(8000)), "traffic 10 ms ago");
        assert!(d.due(ms(8010)), "20 ms of quiet, 5 s after the last");
        d.ran(ms(8010));
        d.traffic(ms(8500));
        assert!(!d.due(ms(8520)), "quiet, but less than 5 s since the last");
        // Never quiet (lockstep): forced after 30 s.
        for t in (9000..38_010).step_by(10) {
            d.traffic(ms(t));
            assert!(!d.due(ms(t)), "at {t} ms");
        }
        d.traffic(ms(38_010));
        assert!(d.due(ms(38_010)), "30 s since the last");
    }
}
