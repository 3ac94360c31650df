//! `auv-link`: carries a loop's topics between this host's iceoryx2 domain and another host's
//! over Zenoh (iceoryx2's link; cargo feature `link`).
#![forbid(unsafe_code)]
// Input a user gets wrong and I/O end in a named error, never a panic (clippy.toml lets
// tests unwrap); an `expect` left states an invariant the code itself keeps.
#![deny(clippy::unwrap_used, clippy::expect_used)]

use auvmpc::cli::{exit_with, init_process_with};
use auvmpc::ipc::Domain;
use auvmpc::pipeline::PipelineError;
use auvmpc::pipeline::link::{LinkStart, run};
use auvmpc::pipeline::linking::{Endpoint, LinkSide};
use clap::{ArgGroup, Parser};
use std::path::PathBuf;
use std::process::ExitCode;

/// The link of a loop across two hosts: relays auv/estimate, auv/supervisor, auv/command,
/// auv/status and auv/plan, both ways, between this host's domain and the domain of the
/// `auv-link` at the other end of a Zenoh session. Started by `auvctl run --link-listen` on
/// the loop's host (--listen) and by `auvctl join` on the controller's (--connect); it runs
/// until SIGTERM or SIGINT, its parent's exit, or (--connect) the loss of the other end for 3 s.
///
/// Security: with --key, the listening link admits only peers that prove the run's key
/// (Zenoh's user/password authentication, challenge and response) and lets them publish only a
/// controller's topics (auv/command, auv/status; Zenoh access control); a refused peer is
/// logged with its address. It does not encrypt: across a network, add TLS (--zenoh-config;
/// see the README, "Controllers on another host"). --insecure-no-auth admits every peer.
#[derive(Debug, Parser)]
#[command(name = "auv-link", version, about, long_about)]
#[command(group(ArgGroup::new("side").required(true).args(["listen", "connect"])))]
#[command(group(ArgGroup::new("auth").required(true).args(["key", "insecure_no_auth"])))]
struct Args {
    /// This host's domain name (the run's `config/iceoryx2.toml` gives it).
    #[arg(long, value_name = "NAME")]
    domain: String,
    /// The domain's root directory.
    #[arg(long, value_name = "DIR")]
    domain_root: PathBuf,
    /// Wait for the other end at ENDPOINT (e.g. tcp/127.0.0.1:7447).
    #[arg(long, value_name = "ENDPOINT", value_parser = Endpoint::parse)]
    listen: Option<Endpoint>,
    /// Connect to the other end at ENDPOINT.
    #[arg(long, value_name = "ENDPOINT", value_parser = Endpoint::parse)]
    connect: Option<Endpoint>,
    /// A Zenoh configuration file (JSON5) to start from: TLS, access control, … (mode,
    /// multicast scouting and the endpoints are set by auv-link).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// The run's key file (`link.key`, mode 0600): listening, admit only peers that prove it;
    /// connecting, prove it. A path, not the key: command lines are every user's to read.
    #[arg(long, value_name = "FILE")]
    key: Option<PathBuf>,
    /// Admit (listening) every peer that reaches the endpoint, or connect without a key.
    #[arg(long)]
    insecure_no_auth: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    // Zenoh's refusals of peers (authentication, access control) become warnings naming them.
    let result = init_process_with(auvmpc::pipeline::link_refusals::layer()).and_then(|()| {
        let domain = Domain::with_root(&args.domain, args.domain_root.clone()).map_err(PipelineError::from)?;
        let (side, endpoint) = match (args.listen.clone(), args.connect.clone()) {
            (Some(e), _) => (LinkSide::Listen, e),
            (None, Some(e)) => (LinkSide::Connect, e),
            (None, None) => unreachable!("clap requires --listen or --connect"),
        };
        let start =
            LinkStart { domain, side, endpoint, zenoh_config: args.zenoh_config.clone(), key: args.key.clone() };
        run(&start).map(drop)
    });
    exit_with("auv-link", result)
}
