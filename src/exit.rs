//! The exit codes of every auvmpc command, in one table (the README's "Exit codes" repeats it):
//!
//! | code | meaning |
//! |---|---|
//! | 0 | finished: the command did what was asked (a loop ran every tick) |
//! | 1 | any other failure (an I/O error, a bug); the message says what |
//! | 2 | usage, configuration or a refused request: nothing was written or changed |
//! | 3 | the loop stopped because no command came (no controller, or all dead) for `--max-misses` consecutive ticks; `auvctl replay`: a replayed command differs from the recording |
//! | 4 | a process of the loop died, or the vehicle's state became non-finite ("plant state diverged at tick k") |
//! | 130 | interrupted by SIGINT, SIGTERM or SIGHUP; every completed tick is on disk |
//!
//! Errors know their code (an `exit()` method on each error type); `cli::exit_of` finds it in
//! an error's chain, once, in each binary's `main`.

use std::error::Error;

/// An exit code of the table above.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// 0.
    Finished,
    /// 1.
    Failed,
    /// 2.
    Usage,
    /// 3.
    NoCommand,
    /// 3, from `auvctl replay`: a replayed command differs from the recorded one.
    Differs,
    /// 4.
    Died,
    /// 130.
    Interrupted,
}

impl Exit {
    /// The process exit code.
    pub fn code(self) -> u8 {
        match self {
            Exit::Finished => 0,
            Exit::Failed => 1,
            Exit::Usage => 2,
            Exit::NoCommand | Exit::Differs => 3,
            Exit::Died => 4,
            Exit::Interrupted => 130,
        }
    }
}

impl From<Exit> for std::process::ExitCode {
    fn from(exit: Exit) -> Self {
        std::process::ExitCode::from(exit.code())
    }
}

/// An error and its causes as one line: `outer: cause: root cause`. A cause whose text the
/// message already ends with (an error that prints its own source, as `path: why` does) is
/// not repeated.
pub fn error_chain(error: &(dyn Error + 'static)) -> String {
    let mut message = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let text = cause.to_string();
        if !message.ends_with(&text) {
            message.push_str(": ");
            message.push_str(&text);
        }
        source = cause.source();
    }
    message
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `path: why`, with `why` as its source too (as the file errors print themselves).
    #[derive(Debug)]
    struct Wrapped(&'static str, Box<dyn Error + 'static>);

    impl std::fmt::Display for Wrapped {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "{}: {}", self.0, self.1)
        }
    }

    impl Error for Wrapped {
        fn source(&self) -> Option<&(dyn Error + 'static)> {
            Some(self.1.as_ref())
        }
    }

    #[test]
    fn a_chain_names_every_cause_once() {
        let io = || Box::new(std::io::Error::from(std::io::ErrorKind::NotFound));
        let why = io().to_string();
        assert_eq!(error_chain(&Wrapped("run.log", io())), format!("run.log: {why}"));
        let twice = Wrapped("replaying", Box::new(Wrapped("run.log", io())));
        assert_eq!(error_chain(&twice), format!("replaying: run.log: {why}"));
    }
}
