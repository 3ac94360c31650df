//! A process of the loop serving one loop after another (`--serve`; `auvctl exp` starts its
//! processes so, [`super::warm`]). Its node stays open in the experiment worker's domain, so
//! that a loop costs its ticks and not the start of three processes: opening a node and its
//! topics is most of that cost (DESIGN §1; README, "Pipeline performance").
//!
//! The protocol, on the process's standard streams: the supervisor writes one line per loop,
//! the path of the loop's `plan.toml`; the process points its stderr at the loop's log
//! (`<run>/logs/<log name>`, as a process of one loop has it), runs the loop, and answers
//! [`DONE`] on stdout. After the last loop the supervisor writes [`END`] and closes the pipe:
//! the process exits 0; input that ends without [`END`] means the supervisor is gone (killed),
//! and the process says so (its parent may not yet be its reaper when the pipe closes, so the
//! parent's pid alone cannot tell). A loop that fails ends the process
//! with the loop's error (and so its exit code), as it ends a process of one loop; a stopping
//! signal ends it after the loop it stopped; a plan of another domain is refused (exit 2).

use super::PipelineError;
use crate::ipc::{Domain, Services};
use crate::plan::RunPlan;
use crate::record::file_error;
use std::io::{BufRead, Write};
use std::path::Path;

/// What a serving process answers after each loop.
pub const DONE: &str = "done";

/// The line after the last plan: there are no more loops.
pub const END: &str = "end";

/// Serves loops read from stdin as node `node`, logging each into `logs/<log_name>` of its
/// run directory; `body` runs one loop on the open node and the role's ports, which `open`
/// makes once.
pub fn serve<P>(
    node: &str,
    log_name: &str,
    open: impl Fn(&Services) -> Result<P, PipelineError>,
    mut body: impl FnMut(&RunPlan, &Services, &P) -> Result<(), PipelineError>,
) -> Result<(), PipelineError> {
    // The ports first: they go before the node.
    let mut services: Option<(Domain, P, Services)> = None;
    let mut line = String::new();
    let mut served = 0_u64;
    let parent = super::ParentWatch::new();
    loop {
        line.clear();
        let read =
            std::io::stdin().lock().read_line(&mut line).map_err(file_error("standard input (the plan to run)"))?;
        if read == 0 {
            tracing::info!(
                "exiting after {served} loops: its parent (auvctl) is gone (its input ended without `{END}`)"
            );
            return Ok(());
        }
        if line.trim_end() == END {
            tracing::info!("exiting after {served} loops: the supervisor has no more");
            return Ok(());
        }
        let plan = RunPlan::read(Path::new(line.trim_end_matches('\n')))?;
        log_into(&plan.run_dir.join("logs").join(log_name))?;
        crate::record::reserve::hold(&super::run_dir::reserve_path(&plan.run_dir, log_name));
        if let Some(by) = crate::signals::termination() {
            // Stopped between two loops: this one was never started.
            tracing::info!("exiting before loop {}: {by}", served + 1);
            return Ok(());
        }
        let (domain, services, ports) = match &services {
            Some((domain, ports, services)) => (domain, services, ports),
            None => {
                let node = Services::open(&plan.domain, node)?;
                let ports = open(&node)?;
                let (domain, ports, services) = services.insert((plan.domain.clone(), ports, node));
                (&*domain, &*services, &*ports)
            }
        };
        if plan.domain != *domain {
            return Err(PipelineError::Usage(format!(
                "the plan {} is of domain {}, not of this process's domain {}: a serving process keeps its node",
                line.trim_end(),
                plan.domain.name(),
                domain.name()
            )));
        }
        body(&plan, services, ports)?;
        served += 1;
        if parent.orphaned() {
            // The loop ended because the supervisor is gone: nobody to answer.
            tracing::info!("exiting after {served} loops: its parent (auvctl) is gone");
            return Ok(());
        }
        let mut out = std::io::stdout().lock();
        writeln!(out, "{DONE}").and_then(|()| out.flush()).map_err(file_error("standard output (the answer)"))?;
        if let Some(by) = crate::signals::termination() {
            tracing::info!("exiting after {served} loops: {by}");
            return Ok(());
        }
    }
}

/// Points stderr (the `tracing` log, and the error line a failing process prints) at `log`,
/// appending.
fn log_into(log: &Path) -> Result<(), PipelineError> {
    let file = std::fs::OpenOptions::new().create(true).append(true).open(log).map_err(file_error(log))?;
    nix::unistd::dup2_stderr(&file).map_err(|e| file_error(log)(std::io::Error::from(e)))?;
    Ok(())
}
