//! Who may use the link, in Zenoh's own terms (cargo feature `link`): the per-run credential
//! as Zenoh's user/password authentication, and on the listening side an access-control list
//! that lets a peer of the controller role publish only the topics a controller owns.
//!
//! Why user/password and not TLS with client certificates: the secret is one short line that
//! `auvctl join --link-key` reads from a file, and Zenoh proves it by challenge and response
//! (the listener sends a random 64-bit nonce, the peer answers HMAC-SHA3-256(nonce, password);
//! `zenoh-transport`'s `auth/usrpwd.rs`), so the secret never crosses the connection and an
//! answer is of no use for another connection. That is enough on loopback, where no other
//! user can read or alter a connection. It does not encrypt, and only the listener checks the
//! peer, not the peer the listener: across a network, traffic is readable and a connection can
//! be taken over by whoever is on its path, so there TLS (`--link-config`) is needed as well
//! (README, "Controllers on another host").
//!
//! The carrier (`iceoryx2-integrations-zenoh-link-carrier` 0.10, `keys.rs`) puts the frames of
//! each iceoryx2 service on `iox2/v1/channel/<service hash>/<descriptor fingerprint>`, where the
//! hash is iceoryx2's of the service's name and messaging pattern; its offers are liveliness
//! tokens and queryables under `iox2/v1/offer/…`. A controller's topics are `auv/command` and
//! `auv/status`, each a publish-subscribe and an event service: those four channels are all a
//! far controller may put on. The supervisor's, the plant's and the estimator's
//! (`auv/supervisor`, `auv/estimate`, `auv/plan`) it may only read.

use super::PipelineError;
use super::link_key::{LinkKey, ROLE_CONTROLLER};
use crate::ipc::services::{COMMAND, STATUS};
use iceoryx2::prelude::{ServiceName, ipc};
use iceoryx2::service::Service;
use iceoryx2::service::messaging_pattern::MessagingPattern;
use iceoryx2::service::service_hash::ServiceHash;
use serde_json::json;
use std::path::Path;

/// The topics a far controller publishes.
pub const CONTROLLER_TOPICS: [&str; 2] = [COMMAND, STATUS];

/// The carrier's key expression of the frames of `topic`'s service of `pattern`, whatever the
/// descriptor's fingerprint.
pub fn channel_key(topic: &str, pattern: MessagingPattern) -> Result<String, PipelineError> {
    let name = ServiceName::new(topic).map_err(|e| PipelineError::Process(format!("service name {topic}: {e:?}")))?;
    let hash = ServiceHash::new::<<ipc::Service as Service>::ServiceNameHasher>(&name, pattern);
    Ok(format!("iox2/v1/channel/{}/*", hash.as_str()))
}

/// Both channels (samples, notifications) of `topic`.
pub fn channel_keys(topic: &str) -> Result<[String; 2], PipelineError> {
    Ok([channel_key(topic, MessagingPattern::PublishSubscribe)?, channel_key(topic, MessagingPattern::Event)?])
}

/// Every Zenoh message kind an ACL rule can name.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// The listening side's `access_control`: deny by default; a peer authenticated as
/// [`ROLE_CONTROLLER`] receives everything (it reads the estimates, the supervisor's orders and
/// the plan), may take part in the carrier's discovery (its subscriptions, offers and their
/// queries under `iox2/v1/**`), and may put only on the channels of [`CONTROLLER_TOPICS`].
pub fn listener_acl() -> Result<serde_json::Value, PipelineError> {
    let mut own = Vec::new();
    for topic in CONTROLLER_TOPICS {
        own.extend(channel_keys(topic)?);
    }
    let discovery: Vec<&str> = ALL_MESSAGES.iter().copied().filter(|m| !matches!(*m, "put" | "delete")).collect();
    Ok(json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [
            { "id": "to-the-far-side", "flows": ["egress"], "messages": ALL_MESSAGES,
              "key_exprs": ["**"], "permission": "allow" },
            { "id": "carrier-discovery", "flows": ["ingress"], "messages": discovery,
              "key_exprs": ["iox2/v1/**"], "permission": "allow" },
            { "id": "controller-topics", "flows": ["ingress"], "messages": ["put"],
              "key_exprs": own, "permission": "allow" },
        ],
        "subjects": [{ "id": "far-controller", "usernames": [ROLE_CONTROLLER] }],
        "policies": [{ "id": "far-controller",
                       "rules": ["to-the-far-side", "carrier-discovery", "controller-topics"],
                       "subjects": ["far-controller"] }],
    }))
}

/// What the credential sets in a Zenoh configuration: on the listening side the key file as
/// the user/password dictionary and [`listener_acl`]; on the connecting side the role and the
/// secret as its user and password. Replaces whatever the configuration had there (the
/// `--link-config` file's own authentication and access control are used only with
/// `--link-insecure-no-auth`), and says so in the log.
pub fn authenticate(config: &mut zenoh::Config, key_file: &Path, listen: bool) -> Result<(), PipelineError> {
    let key = LinkKey::read(key_file, "--key")?;
    let set_before = |setting: &str| config.get_json(setting).is_ok_and(|v| v != "null" && v != "false");
    if ["transport/auth/usrpwd/user", "transport/auth/usrpwd/dictionary_file"].into_iter().any(set_before) {
        tracing::warn!("the Zenoh configuration's user/password authentication is replaced by the link's key");
    }
    if listen && set_before("access_control/enabled") {
        tracing::warn!(
            "the Zenoh configuration's access_control is replaced by the link's (a far controller's topics)"
        );
    }
    let usrpwd = if listen {
        json!({ "user": null, "password": null, "dictionary_file": key_file.display().to_string() })
    } else {
        json!({ "user": key.role(), "password": key.secret(), "dictionary_file": null })
    };
    let set = |config: &mut zenoh::Config, setting: &str, value: &serde_json::Value| {
        config
            .insert_json5(setting, &value.to_string())
            .map_err(|e| PipelineError::Usage(format!("Zenoh configuration {setting}: {e}")))
    };
    set(config, "transport/auth/usrpwd", &usrpwd)?;
    if listen {
        set(config, "access_control", &listener_acl()?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_far_controller_may_put_on_its_two_topics_only() {
        let acl = listener_acl().unwrap();
        let own = acl["rules"][2]["key_exprs"].as_array().unwrap();
        assert_eq!(own.len(), 4, "command and status, samples and notifications");
        let mut forbidden = Vec::new();
        for topic in [crate::ipc::services::SUPERVISOR, crate::ipc::services::ESTIMATE, crate::ipc::services::PLAN] {
            forbidden.extend(channel_keys(topic).unwrap());
        }
        for key in &forbidden {
            assert!(!own.iter().any(|k| k == key), "{key} is not a controller's");
        }
        let all: std::collections::HashSet<_> =
            own.iter().map(|k| k.as_str().unwrap().to_owned()).chain(forbidden).collect();
        assert_eq!(all.len(), 10, "five topics, two services each, ten channels");
        // The whole configuration is one Zenoh accepts.
        let mut config = zenoh::Config::default();
        config.insert_json5("access_control", &acl.to_string()).unwrap();
    }
}
