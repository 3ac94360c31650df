//! Who sent a sample, and which senders a loop takes samples from.
//!
//! iceoryx2 stamps every sample's header with its publisher's id, a `UniqueSystemId`: the
//! creating process's pid, the creation time and a counter, packed into a `u128`
//! (iceoryx2-bb-posix 0.10, `unique_system_id.rs`). The pid is the one of the outermost PID
//! namespace its `/proc` shows (the first entry of `NSpid` in `/proc/self/status`). A process
//! of the same user can open a publisher on any service of a live loop, but iceoryx2 stamps its
//! own pid on what it sends: a receiver that knows which process plays each role can tell a
//! second publisher's samples from the real ones, drop them and say so ([`Foreign`]). Which
//! process plays which role is registered by the supervisor, who started (or admitted) them,
//! in every `auv/supervisor` sample ([`super::Supervisor::plant_pid`] …), and the supervisor's
//! own pid is in the plan ([`crate::plan::RunPlan::orders_from`]).
//!
//! This does not stand against a process that writes into the loop's shared memory directly
//! (anything of the same user can): it is the check that a second iceoryx2 publisher, as
//! iceoryx2 builds it, is noticed and not obeyed.

use super::Supervisor;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2_bb_posix::unique_system_id::UniqueSystemId;

/// The pid of the process that created the publisher `id`, as iceoryx2 recorded it.
pub fn sender_pid(id: UniquePublisherId) -> u32 {
    UniqueSystemId::from(id.value()).pid().value() as u32
}

/// The pid of process `pid` (as this process sees it) as iceoryx2 records it in the ids that
/// process creates: the first entry of its `NSpid` line, which differs from `pid` only when
/// this process runs in a PID namespace of its own beneath the one its `/proc` shows. `pid`
/// itself if that line cannot be read (the process has ended: its samples can no longer come).
pub fn iceoryx_pid(pid: u32) -> u32 {
    let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) else { return pid };
    status
        .lines()
        .find_map(|l| l.strip_prefix("NSpid:"))
        .and_then(|pids| pids.split_whitespace().next())
        .and_then(|first| first.parse().ok())
        .unwrap_or(pid)
}

/// This process's pid as iceoryx2 records it.
pub fn own_pid() -> u32 {
    iceoryx_pid(std::process::id())
}

/// How many distinct foreign senders a receiver names ([`Foreign::senders`]).
pub const NAMED_SENDERS: usize = 4;

/// Samples a receiver dropped because they came from a process other than the one registered
/// for their role: their count, and the first [`NAMED_SENDERS`] senders' pids (fixed storage:
/// a receiver's hot loop allocates nothing).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Foreign {
    /// Samples dropped.
    pub count: u64,
    senders: [u32; NAMED_SENDERS],
    named: usize,
}

impl Foreign {
    /// Counts a dropped sample from `pid`; true the first time `pid` is seen (then the receiver
    /// logs it, once per sender, however many it sends).
    pub fn note(&mut self, pid: u32) -> bool {
        self.count += 1;
        if self.senders[..self.named].contains(&pid) {
            return false;
        }
        if self.named < NAMED_SENDERS {
            self.senders[self.named] = pid;
            self.named += 1;
            return true;
        }
        false
    }

    /// The first senders' pids, in the order they were seen.
    pub fn senders(&self) -> &[u32] {
        &self.senders[..self.named]
    }
}

/// What one receiver takes: orders from the plan's [`crate::plan::RunPlan::orders_from`] only,
/// every other role's samples from the process the latest of those orders registers for it.
/// Counts what it drops, and logs each foreign sender once.
#[derive(Debug, Clone)]
pub struct Trust {
    orders_from: u32,
    registry: Supervisor,
    /// Samples dropped as another process's than the one registered for their role (a second
    /// publisher on the loop's services).
    pub foreign: Foreign,
    /// Commands dropped because their controller id is not registered (yet: a standby's first
    /// commands can come before the order that registers it).
    pub unregistered: u64,
}

impl Trust {
    /// Trusts orders from `orders_from` only, and nobody else until the first of them (a
    /// process that joins late finds the latest as the topic's history).
    pub fn new(orders_from: u32) -> Self {
        let registry = Supervisor { registry: 1, ..Supervisor::default() };
        Self { orders_from, registry, foreign: Foreign::default(), unregistered: 0 }
    }

    /// Whether a sample from `from` is the one sender of the orders (on a joined controller's
    /// host, the link, which relays the estimates too).
    pub fn orders_sender(&mut self, from: u32, topic: &'static str) -> bool {
        from == self.orders_from || self.drop_foreign(from, topic, "the link", self.orders_from)
    }

    /// The registry in force (the latest order taken).
    pub fn registry(&self) -> &Supervisor {
        &self.registry
    }

    /// Whether `order`, sent by `from`, is the supervisor's; if so, its registry is in force
    /// from now on. A foreign one is counted and its sender logged.
    pub fn order(&mut self, from: u32, order: &Supervisor) -> bool {
        if from != self.orders_from {
            // The topic by name: `services` depends on this module, not the other way round.
            return self.drop_foreign(from, "auv/supervisor", "the loop's supervisor", self.orders_from);
        }
        if order.layout_version == super::LAYOUT_VERSION {
            self.registry = *order;
        }
        true
    }

    /// Whether a sample on `topic` from `from` is the plant's.
    pub fn plant(&mut self, from: u32, topic: &'static str) -> bool {
        self.registry.is_plant(from) || self.drop_foreign(from, topic, "the plant", self.registry.plant_pid)
    }

    /// Whether a sample on `topic` from `from` is the estimator's.
    pub fn estimator(&mut self, from: u32, topic: &'static str) -> bool {
        self.registry.is_estimator(from) || self.drop_foreign(from, topic, "the estimator", self.registry.estimator_pid)
    }

    /// Whether a sample on `topic` from `from` is controller `id`'s. Unregistered ids are
    /// counted apart ([`Trust::unregistered`]): nothing tells a rogue's from a new standby's.
    pub fn controller(&mut self, id: u32, from: u32, topic: &'static str) -> bool {
        if self.registry.is_controller(id, from) {
            return true;
        }
        match self.registry.controller_pid(id) {
            Some(pid) => self.drop_foreign(from, topic, "its controller", pid),
            None => {
                self.unregistered += 1;
                false
            }
        }
    }

    fn drop_foreign(&mut self, from: u32, topic: &'static str, role: &str, registered: u32) -> bool {
        if self.foreign.note(from) {
            tracing::warn!(
                "dropped a sample on {topic} from pid {from}: not {role} (pid {registered}); a process outside the \
                 loop publishes on its services (further samples of that pid are counted, not logged)"
            );
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_s_pid_is_what_iceoryx2_stamps_on_its_publishers() {
        // A publisher's id of this process decodes to this process's pid.
        let config = crate::ipc::Domain::unique().iceoryx_config().unwrap();
        let node =
            iceoryx2::prelude::NodeBuilder::new().config(&config).create::<iceoryx2::prelude::ipc::Service>().unwrap();
        let service = node
            .service_builder(&"senders-test".try_into().unwrap())
            .publish_subscribe::<u64>()
            .open_or_create()
            .unwrap();
        let publisher = service.publisher_builder().create().unwrap();
        assert_eq!(sender_pid(publisher.id()), own_pid());
    }

    #[test]
    fn only_the_orders_sender_s_registry_counts_and_what_it_registers() {
        let mut trust = Trust::new(100);
        // Before any order nobody's samples count.
        assert!(!trust.plant(200, "auv/plant/state"));
        let mut order = Supervisor {
            layout_version: super::super::LAYOUT_VERSION,
            registry: 1,
            plant_pid: 200,
            estimator_pid: 300,
            ..Supervisor::default()
        };
        order.register_controllers([(1, 400), (2, 500)]);
        // A forged order changes nothing, whatever it registers.
        let forged = Supervisor { registry: 0, ..order };
        assert!(!trust.order(666, &forged));
        assert!(!trust.plant(200, "auv/plant/state"));
        assert!(trust.order(100, &order));
        assert!(trust.plant(200, "auv/plant/state") && !trust.plant(666, "auv/plant/state"));
        assert!(trust.estimator(300, "auv/estimate") && !trust.estimator(200, "auv/estimate"));
        assert!(trust.controller(2, 500, "auv/command"));
        // Controller 1's id from controller 2's process is foreign; an unregistered id is not.
        assert!(!trust.controller(1, 500, "auv/command"));
        assert!(!trust.controller(9, 666, "auv/command"));
        // Dropped: 200 twice before the order, 666's order and state, 200 as the estimator,
        // 500 as controller 1.
        assert_eq!((trust.foreign.count, trust.unregistered), (6, 1));
        assert_eq!(trust.foreign.senders(), &[200, 666, 500]);
    }

    #[test]
    fn foreign_senders_are_named_once_each_and_all_counted() {
        let mut foreign = Foreign::default();
        assert!(foreign.note(7));
        assert!(!foreign.note(7));
        for pid in [8, 9, 10, 11, 12] {
            foreign.note(pid);
        }
        assert_eq!(foreign.count, 7);
        assert_eq!(foreign.senders(), &[7, 8, 9, 10]);
    }
}
