//! `plant.json`: how the plant's run went — ticks, misses, switches, and how it ended. The
//! plant writes it at its end; the supervisor, `auvctl report` and the experiment read it.

/// How a plant run went (also written to `plant.json` in the run directory).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PlantReport {
    /// Ticks simulated and recorded.
    pub ticks: u64,
    /// Ticks without a valid active command in time (τ held), `lost` ones included.
    pub misses: u64,
    /// Realtime: ticks whose slot and deadline passed before the plant could publish the
    /// state (the plant itself was paused or starved); τ was held over them.
    #[serde(default)]
    pub lost: u64,
    /// Commands rejected (non-finite, wrong layout version, future tick).
    pub rejected: u64,
    /// Commands of the active controller that arrived after their tick's deadline.
    pub late: u64,
    /// Ticks whose active controller had no command in time and a standby's was applied.
    pub covered: u64,
    /// Samples dropped because another process than the one registered for their role sent
    /// them (a second publisher on the loop's services: a forged order, command or state).
    #[serde(default)]
    pub foreign_samples: u64,
    /// The first pids that sent them.
    #[serde(default)]
    pub foreign_senders: Vec<u32>,
    /// Commands dropped because their controller id was not registered (a rogue's made-up
    /// id, or a standby's first command before the order that registered it).
    #[serde(default)]
    pub unregistered_commands: u64,
    /// True if a stopping signal, a supervisor STOP or the parent's exit ended the run early.
    pub interrupted: bool,
    /// How the run ended.
    #[serde(default)]
    pub outcome: PlantOutcome,
    /// x after the last recorded tick (at t = ticks·Ts); non-finite values (a diverged
    /// plant) are `null`.
    #[serde(with = "crate::floats")]
    pub final_state: [f64; 6],
    /// Every switch of the applied controller.
    pub swaps: Vec<SwapRecord>,
}

/// How the plant's run ended (`plant.json`'s `outcome`, `{"kind": …}`).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PlantOutcome {
    /// Every tick ran.
    #[default]
    Finished,
    /// A stopping signal, the supervisor's STOP or the parent's exit ended it early.
    Stopped {
        /// What stopped it (`SIGTERM`, `the supervisor's STOP`, …).
        by: String,
    },
    /// No valid command came for `max_misses` consecutive ticks.
    NoCommand {
        /// The active controller.
        controller: u32,
        /// Consecutive ticks without a command.
        ticks: u64,
        /// The last of them.
        tick: u64,
        /// No estimate came for those ticks either: the estimator stopped first, and the
        /// controller had nothing to answer.
        #[serde(default)]
        estimator_silent: bool,
    },
    /// The vehicle's state became non-finite.
    Diverged(crate::model::Diverged),
}

impl PlantOutcome {
    /// One line for logs and messages.
    pub fn describe(&self) -> String {
        match self {
            PlantOutcome::Finished => "finished".into(),
            PlantOutcome::Stopped { by } => format!("stopped by {by}"),
            PlantOutcome::NoCommand { controller, ticks, tick, estimator_silent } => {
                no_command_text(*controller, *ticks, *tick, *estimator_silent)
            }
            PlantOutcome::Diverged(d) => d.to_string(),
        }
    }
}

/// Why a loop stopped for want of commands, naming the first stage that stopped: the
/// estimator when its estimates stopped too (the controller then had nothing to answer).
pub fn no_command_text(controller: u32, ticks: u64, tick: u64, estimator_silent: bool) -> String {
    if estimator_silent {
        format!(
            "no estimate from the estimator for {ticks} consecutive ticks (last at tick {tick}), so controller {controller} had nothing to answer"
        )
    } else {
        format!("no command from controller {controller} for {ticks} consecutive ticks (last at tick {tick})")
    }
}

/// One switch of the applied controller (also in `plant.json` under `swaps`).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SwapRecord {
    /// The first tick whose command came from `to`.
    pub tick: u64,
    /// The controller applied before.
    pub from: u32,
    /// The controller applied from `tick` on.
    pub to: u32,
    /// `manual` (a supervisor order), `failover` (the active one missed or died) or
    /// `fallback` (the active one kept falling back; see `mpc.failover_after_fallbacks`).
    pub reason: String,
    /// Wall clock when the plant applied it (ns since the Unix epoch).
    pub time_ns: u64,
}
