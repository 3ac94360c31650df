//! Zenoh's refusals of peers, made visible (cargo feature `link`): a tracing layer in
//! `auv-link` that catches them and a report that names the peer in the link's log.
//!
//! Zenoh 1.10 says little about a refused peer, and never where it came from: a failed
//! handshake (no key, a wrong one) is one debug line without the address
//! (`zenoh-transport`'s `establishment/accept.rs`, e.g. "UsrPwd extension - Recv OpenSyn.
//! Invalid password."), and a message its access control drops is a trace line with the peer's
//! Zenoh id (`access_control.rs`, "… is unauthorized to put on KEY"). So this layer watches
//! those two modules at trace level, whatever `RUST_LOG` says, and writes nothing itself:
//! - a handshake's trace lines ("Establishment Accept InitSyn: SRC => DST. …") name the
//!   connection, and the failure follows in the same task's poll, on the same thread — so each
//!   thread remembers the connection of its last handshake step, and a failure is attributed
//!   to it;
//! - a denial keeps the peer's id, its key expression and what it tried; the link maps the id
//!   to the peer's address (the session's links) and the key to our topic.
//!
//! The link drains them ([`take`]) as it runs and logs each refused connection, and the first
//! denial of each peer and topic (the rest are counted, and the counts logged as it exits).

use std::cell::RefCell;
use std::sync::{Mutex, PoisonError};
use tracing::field::{Field, Visit};
use tracing_subscriber::Layer;
use tracing_subscriber::filter::{LevelFilter, Targets};

/// Zenoh's module that accepts connections (the handshake and its authentication).
const ACCEPT: &str = "zenoh_transport::unicast::establishment::accept";
/// Zenoh's access control.
const ACL: &str = "zenoh::net::routing::interceptor::access_control";

/// What Zenoh refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// A connection ended in its handshake: `peer` (its locator, when known) gave no key, a
    /// wrong one, or broke the protocol (`reason`, Zenoh's words).
    Handshake {
        /// The peer's locator, `tcp/127.0.0.1:40123`.
        peer: Option<String>,
        /// Zenoh's message.
        reason: String,
    },
    /// The access control dropped a message of the admitted peer `zid`.
    Denied {
        /// The peer's Zenoh id.
        zid: String,
        /// What it tried: `put`, `declare_subscriber`, … .
        action: String,
        /// On which key expression.
        key: String,
    },
}

impl Refusal {
    /// Why a handshake failed, in our words (Zenoh's after them).
    pub fn why(reason: &str) -> &'static str {
        if reason.contains("UsrPwd") && reason.contains("Expected extension") {
            "it gave no key"
        } else if reason.contains("Invalid password") {
            "its key is not this run's"
        } else if reason.contains("Invalid user") {
            "its user is no role of this link"
        } else {
            "its handshake failed"
        }
    }
}

static REFUSALS: Mutex<Vec<Refusal>> = Mutex::new(Vec::new());

thread_local! {
    /// The connection of this thread's last handshake step.
    static HANDSHAKE: RefCell<Option<String>> = const { RefCell::new(None) };
    /// The key expression whose permissions this thread is computing ahead of any message.
    static CACHING: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// The refusals caught since the last call.
pub fn take() -> Vec<Refusal> {
    std::mem::take(&mut *REFUSALS.lock().unwrap_or_else(PoisonError::into_inner))
}

/// The layer, for `auvmpc::cli::init_process_with` (spelled out here: the pipeline sits below
/// the command line and does not import from it).
pub fn layer() -> Option<Box<dyn Layer<tracing_subscriber::Registry> + Send + Sync>> {
    let targets = Targets::new().with_target(ACCEPT, LevelFilter::TRACE).with_target(ACL, LevelFilter::TRACE);
    Some(Box::new(Catcher.with_filter(targets)))
}

struct Catcher;

/// An event's message, formatted.
struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

impl<S: tracing::Subscriber> Layer<S> for Catcher {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        let meta = event.metadata();
        let mut message = Message(String::new());
        event.record(&mut message);
        let refusal = if meta.target() == ACCEPT {
            accept_event(&message.0, *meta.level() <= tracing::Level::DEBUG)
        } else {
            denial(&message.0)
        };
        if let Some(refusal) = refusal {
            REFUSALS.lock().unwrap_or_else(PoisonError::into_inner).push(refusal);
        }
    }
}

/// An event of the handshake: a step (remembered) or, at debug level or above, a failure.
fn accept_event(text: &str, failure_level: bool) -> Option<Refusal> {
    if let Some(step) = text.strip_prefix("Establishment Accept ") {
        // "InitSyn: tcp/127.0.0.1:7447 => tcp/127.0.0.2:40123. Received: …"
        let link = step.split_once(": ").map(|(_, rest)| rest.split(". ").next().unwrap_or(rest));
        let peer = link.and_then(|l| l.split_once(" => ")).map(|(_, dst)| dst.to_owned());
        HANDSHAKE.with(|h| *h.borrow_mut() = peer);
        return None;
    }
    if !failure_level || text.starts_with("New transport link accepted") {
        return None;
    }
    let peer = HANDSHAKE.with(|h| h.borrow_mut().take());
    // Zenoh's errors end with " at <its source file>:<line>.": not the reader's business.
    let reason = text.split(" at /").next().unwrap_or(text).to_owned();
    Some(Refusal::Handshake { peer, reason })
}

/// A denial of the access control: "ZID on SUBJECT is unauthorized to ACTION on KEY" or
/// "Using cached result: ZID is unauthorized to ACTION on KEY".
fn denial(text: &str) -> Option<Refusal> {
    if let Some(rest) = text.split_once("caching permissions for `").map(|(_, rest)| rest) {
        let key = rest.split('`').next().unwrap_or_default().to_owned();
        CACHING.with(|c| *c.borrow_mut() = Some(key));
        return None;
    }
    let (who, what) = text.split_once(" is unauthorized to ")?;
    let (action, key) = what.rsplit_once(" on ")?;
    let cached = who.starts_with("Using cached result: ");
    if !cached && CACHING.with(|c| c.borrow().as_deref() == Some(key)) {
        return None;
    }
    let zid = who.trim_start_matches("Using cached result: ").split(' ').next()?.to_owned();
    Some(Refusal::Denied { zid, action: action.to_owned(), key: key.to_owned() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_handshake_is_the_connection_of_its_last_step() {
        let step = "Establishment Accept OpenSyn: tcp/127.0.0.1:7447 => tcp/127.0.0.2:40123. Received: …";
        assert_eq!(accept_event(step, false), None);
        let failed =
            accept_event("UsrPwd extension - Recv OpenSyn. Invalid password. at /z/usrpwd.rs:424.", true).unwrap();
        let Refusal::Handshake { peer, reason } = &failed else { panic!("{failed:?}") };
        assert_eq!(peer.as_deref(), Some("tcp/127.0.0.2:40123"));
        assert_eq!(reason, "UsrPwd extension - Recv OpenSyn. Invalid password.");
        assert_eq!(Refusal::why(reason), "its key is not this run's");
        assert_eq!(accept_event("New transport link accepted from a to b: …", true), None);
        let unknown = accept_event("UsrPwd extension - Recv InitSyn. Expected extension.", true).unwrap();
        assert_eq!(
            unknown,
            Refusal::Handshake { peer: None, reason: "UsrPwd extension - Recv InitSyn. Expected extension.".into() }
        );
    }

    #[test]
    fn a_denial_names_the_peer_the_action_and_the_key() {
        for text in [
            "a1b2 on far-controller is unauthorized to put on iox2/v1/channel/h/f",
            "Using cached result: a1b2 is unauthorized to put on iox2/v1/channel/h/f",
        ] {
            assert_eq!(
                denial(text),
                Some(Refusal::Denied { zid: "a1b2".into(), action: "put".into(), key: "iox2/v1/channel/h/f".into() })
            );
        }
        assert_eq!(denial("a1b2 on far-controller is authorized to put on k"), None);
        // Decided ahead, when the key was declared: no message.
        assert_eq!(denial("ACL (ingress): caching permissions for `iox2/v1/x` ..."), None);
        assert_eq!(denial("a1b2 on far-controller is unauthorized to Delete (ingress) on iox2/v1/x"), None);
        assert!(denial("Using cached result: a1b2 is unauthorized to Put (ingress) on iox2/v1/x").is_some());
    }
}
