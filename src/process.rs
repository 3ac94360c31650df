//! What this host says about a process of a loop that the supervisor did not start (a
//! controller joined from outside, e.g. `scripts/py_controller.py`): whether it still runs
//! and what it is written in. Read from Linux's `/proc`, so only for processes on this host.

use std::fs;

/// Whether process `pid` exists and has not exited: a zombie (exited, not yet reaped by its
/// parent) counts as exited.
pub fn is_running(pid: u32) -> bool {
    if pid == 0 {
        return false;
    }
    let Ok(stat) = fs::read_to_string(format!("/proc/{pid}/stat")) else { return false };
    // "pid (comm) S …": the state follows the last ')' (comm may hold spaces and parentheses).
    let state = stat.rsplit_once(')').and_then(|(_, rest)| rest.trim_start().chars().next());
    !matches!(state, None | Some('Z' | 'X' | 'x'))
}

/// This host's name (`/proc/sys/kernel/hostname`; `?` if it cannot be read).
pub fn host_name() -> String {
    fs::read_to_string("/proc/sys/kernel/hostname").map_or_else(|_| "?".into(), |h| h.trim().to_owned())
}

/// The language a controller process runs in, from its command name (`/proc/<pid>/comm`):
/// `rust` for `auv-controller`, `python` for a Python interpreter, else the command name
/// itself; `?` if the process is gone or not on this host.
pub fn language(pid: u32) -> String {
    let Ok(comm) = fs::read_to_string(format!("/proc/{pid}/comm")) else { return "?".into() };
    language_of_command(comm.trim())
}

/// [`language`] for a command name.
pub fn language_of_command(comm: &str) -> String {
    match comm {
        "auv-controller" => "rust".into(),
        c if c.starts_with("python") => "python".into(),
        "" => "?".into(),
        c => c.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_runs_and_a_reaped_one_does_not() {
        assert!(is_running(std::process::id()));
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        // Exited but not reaped: a zombie, which no longer runs.
        while fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z")) {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert!(!is_running(pid), "a zombie counts as exited");
        child.wait().unwrap();
        assert!(!is_running(pid));
        assert!(!is_running(0));
    }

    #[test]
    fn languages_are_named_from_the_command() {
        assert_eq!(language_of_command("auv-controller"), "rust");
        assert_eq!(language_of_command("python3.11"), "python");
        assert_eq!(language_of_command("julia"), "julia");
        assert_eq!(language_of_command(""), "?");
        assert_eq!(language(0), "?");
    }
}
