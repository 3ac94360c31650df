//! A child process of `auvctl run`: spawned with its output appended to a log, reaped as soon
//! as it exits (a zombie still looks alive to iceoryx2 and to `ps`), and killed and reaped if
//! it is still running when dropped, so that no process outlives the supervisor's run. A child
//! serving loops (`--serve`, [`super::serve`]) is given each loop's plan on its stdin and
//! answers on its stdout.

use super::PipelineError;
use crate::record::file_error;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::fs;
use std::io::{BufRead, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// A child process.
pub(crate) struct ChildProcess {
    name: &'static str,
    child: Child,
    log: PathBuf,
    exit: Option<ExitStatus>,
    serving: Option<Serving>,
}

/// The pipes of a child serving loops.
struct Serving {
    /// Takes the plan of each loop (closed: no more loops).
    plans: Option<ChildStdin>,
    /// Its answers, line by line, read by a thread (which ends when the child's stdout closes).
    answers: mpsc::Receiver<String>,
    /// It answered [`super::serve::DONE`] to the loop it was given last.
    done: bool,
}

impl ChildProcess {
    /// Starts `bin_dir/name` with `args`, its output appended to `logs/<name>.log`.
    pub(crate) fn spawn(
        name: &'static str,
        bin_dir: &Path,
        args: &[String],
        logs: &Path,
    ) -> Result<Self, PipelineError> {
        Self::spawn_logged(name, bin_dir, args, &logs.join(format!("{name}.log")))
    }

    /// Starts `name` with stdout and stderr appended to `log`.
    pub(crate) fn spawn_logged(
        name: &'static str,
        bin_dir: &Path,
        args: &[String],
        log: &Path,
    ) -> Result<Self, PipelineError> {
        let child = start(name, bin_dir, args, log, false)?;
        Ok(Self { name, child, log: log.to_path_buf(), exit: None, serving: None })
    }

    /// Starts `name` with `args` and `--serve`, its stderr appended to `log` until its first
    /// loop ([`Self::serve`]) points it elsewhere.
    pub(crate) fn spawn_serving(
        name: &'static str,
        bin_dir: &Path,
        args: &[String],
        log: &Path,
    ) -> Result<Self, PipelineError> {
        let child = start(name, bin_dir, &[args, &["--serve".to_owned()]].concat(), log, true)?;
        // Owned first, so that a failure below kills and reaps it (Drop).
        let mut this = Self { name, child, log: log.to_path_buf(), exit: None, serving: None };
        let (plans, stdout) = (this.child.stdin.take(), this.child.stdout.take());
        let (send, answers) = mpsc::channel();
        if let Some(stdout) = stdout {
            let reader = std::thread::Builder::new().name(format!("{name} answers")).spawn(move || {
                for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
                    if send.send(line).is_err() {
                        break;
                    }
                }
            });
            reader.map_err(|e| PipelineError::Process(format!("cannot read the answers of {name}: {e}")))?;
        }
        this.serving = Some(Serving { plans, answers, done: false });
        Ok(this)
    }

    /// Gives a serving child its next loop, whose plan is `plan` and whose log (the child
    /// points its stderr there) `log`.
    pub(crate) fn serve(&mut self, plan: &Path, log: &Path) -> Result<(), PipelineError> {
        let name = self.name;
        let fail = |e: std::io::Error| PipelineError::Process(format!("cannot give {name} its next loop: {e}"));
        let serving = self.serving.as_mut().ok_or_else(|| fail(std::io::ErrorKind::Unsupported.into()))?;
        let plans = serving.plans.as_mut().ok_or_else(|| fail(std::io::ErrorKind::BrokenPipe.into()))?;
        let line =
            plan.to_str().filter(|p| !p.contains('\n')).ok_or_else(|| fail(std::io::ErrorKind::InvalidInput.into()))?;
        writeln!(plans, "{line}").and_then(|()| plans.flush()).map_err(fail)?;
        serving.done = false;
        self.log = log.to_path_buf();
        Ok(())
    }

    /// Waits up to `grace` for a serving child to answer that its loop is done; a child that
    /// does not (or that serves no loops) is then stopped as [`Self::finish`] stops it.
    /// Returns the exit status, or success for a child that answered and serves on.
    pub(crate) fn end_loop(&mut self, grace: Duration) -> ExitStatus {
        if let Some(serving) = self.serving.as_mut() {
            serving.done = serving.answers.recv_timeout(grace).is_ok_and(|a| a == super::serve::DONE);
            if serving.done && self.poll().is_none() {
                return ExitStatus::default();
            }
        }
        self.finish(grace)
    }

    /// Whether it serves loops, answered its last and still runs: it can take another.
    pub(crate) fn can_serve(&mut self) -> bool {
        self.serving.as_ref().is_some_and(|s| s.done && s.plans.is_some()) && self.poll().is_none()
    }

    /// Tells a serving child there are no more loops (it exits 0) and waits up to `grace`
    /// for it, then stops it as [`Self::finish`] does.
    pub(crate) fn close(&mut self, grace: Duration) -> ExitStatus {
        if let Some(serving) = self.serving.as_mut()
            && let Some(mut plans) = serving.plans.take()
        {
            // Said, so that the pipe's end alone means the supervisor is gone. A child that
            // cannot read it any more is stopped below.
            let _ = writeln!(plans, "{}", super::serve::END).and_then(|()| plans.flush());
        }
        self.finish(grace)
    }

    /// The program's name (`auv-plant`, …).
    pub(crate) fn name(&self) -> &'static str {
        self.name
    }

    /// Its log file.
    pub(crate) fn log(&self) -> &Path {
        &self.log
    }

    pub(crate) fn pid(&self) -> Pid {
        Pid::from_raw(i32::try_from(self.child.id()).unwrap_or(i32::MAX))
    }

    /// The exit status if the process has exited (reaping it).
    pub(crate) fn poll(&mut self) -> Option<ExitStatus> {
        if self.exit.is_none() {
            self.exit = self.child.try_wait().ok().flatten();
        }
        self.exit
    }

    /// Waits up to `grace` for the process to exit, then sends SIGTERM, then SIGKILL.
    pub(crate) fn finish(&mut self, grace: Duration) -> ExitStatus {
        self.escalate(&[None, Some(Signal::SIGTERM), Some(Signal::SIGKILL)], grace)
    }

    /// Sends SIGTERM at once, waits up to `grace`, then SIGKILL: for a process that does not
    /// end by itself (the link).
    pub(crate) fn terminate(&mut self, grace: Duration) -> ExitStatus {
        self.escalate(&[Some(Signal::SIGTERM), Some(Signal::SIGKILL)], grace)
    }

    /// Sends each of `signals` in turn (`None`: nothing), waiting up to `grace` after each for
    /// the process to exit; reaps it.
    fn escalate(&mut self, signals: &[Option<Signal>], grace: Duration) -> ExitStatus {
        for signal in signals {
            if self.poll().is_none()
                && let Some(signal) = signal
            {
                let _ = kill(self.pid(), *signal);
            }
            let until = crate::clock::now() + grace;
            while crate::clock::now() < until {
                if let Some(status) = self.poll() {
                    return status;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        let status = self.child.wait().unwrap_or_else(|_| ExitStatus::default());
        self.exit = Some(status);
        status
    }

    /// How it ended, for messages: [`describe_exit`], with the error line it printed (its
    /// last `<name>: …` line) if it exited with an error.
    pub(crate) fn describe_end(&self, status: ExitStatus) -> String {
        let how = describe_exit(status);
        let Some(code) = status.code() else { return how };
        let text = fs::read_to_string(&self.log).unwrap_or_default();
        if code == 0 {
            // It exited of its own accord: its log says why.
            return match text.lines().rev().find_map(|l| l.split_once("exiting ").map(|(_, why)| why)) {
                Some(why) => format!("{how} (exiting {why})"),
                None => how,
            };
        }
        let prefix = format!("{}: ", self.name);
        match text.lines().rev().find_map(|l| l.strip_prefix(&prefix)) {
            // The line ends in its own "(exit N)", which `how` already says.
            Some(message) => format!("{how} ({})", message.rsplit_once(" (exit ").map_or(message, |(m, _)| m)),
            None => how,
        }
    }

    /// The last lines of its log (for messages about a process that failed to start).
    pub(crate) fn log_tail(&self) -> String {
        let text = fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        if lines.is_empty() {
            return "it logged nothing".to_owned();
        }
        lines[lines.len().saturating_sub(5)..].join(" | ")
    }
}

/// Starts `bin_dir/name` with `args` and its stderr appended to `log`; its stdin and stdout are
/// pipes if `piped`, else nothing and `log`.
fn start(name: &str, bin_dir: &Path, args: &[String], log: &Path, piped: bool) -> Result<Child, PipelineError> {
    let program = bin_dir.join(name);
    let file = fs::OpenOptions::new().create(true).append(true).open(log).map_err(file_error(log))?;
    let mut command = Command::new(&program);
    command.args(args);
    if piped {
        command.stdin(Stdio::piped()).stdout(Stdio::piped());
    } else {
        command.stdin(Stdio::null()).stdout(file.try_clone().map_err(file_error(log))?);
    }
    command.stderr(file).spawn().map_err(|e| PipelineError::Process(format!("cannot start {}: {e}", program.display())))
}

impl Drop for ChildProcess {
    fn drop(&mut self) {
        if self.poll().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// How a process ended, for messages: `exited with code 1`, `was killed by SIGKILL`.
pub fn describe_exit(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exited with code {code}"),
        (None, Some(signal)) => format!("was killed by {}", crate::signals::name(signal)),
        (None, None) => format!("ended ({status})"),
    }
}
