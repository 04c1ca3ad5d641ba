//! The helpers' own promises: what a test starts does not outlive a failing test.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(10);

/// `sh` putting a `sleep` in the background and writing its pid into `pid_file`.
fn script_with_a_background_child(pid_file: &Path, then: &str) -> Command {
    let mut sh = Command::new("sh");
    sh.arg("-c").arg(format!("sleep 600 & echo $! > {}.tmp && mv {0}.tmp {0}; {then}", pid_file.display()));
    sh
}

fn background_pid(pid_file: &Path) -> i32 {
    wait_for_text(pid_file, "\n", TIMEOUT).trim().parse().unwrap()
}

fn wait_gone(pid: i32) -> bool {
    let start = Instant::now();
    while process_runs(pid) {
        if start.elapsed() > TIMEOUT {
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    true
}

#[test]
fn a_test_that_panics_leaves_none_of_its_processes_running() {
    let dir = tempfile::tempdir().unwrap();
    let pid_file = dir.path().join("sleep.pid");
    let failed = std::panic::catch_unwind(|| {
        // The script itself ends within seconds, so a guard that did not kill would be
        // seen by the check below, not hang on the script.
        let _script = script_with_a_background_child(&pid_file, "sleep 3").start();
        background_pid(&pid_file);
        panic!("an assertion of the test fails while its processes run");
    });
    assert!(failed.is_err());
    let pid = background_pid(&pid_file);
    assert!(wait_gone(pid), "the background child {pid} of a panicked test's script still runs");
}

#[test]
fn a_script_waited_for_keeps_what_it_left_running_for_the_test_to_see() {
    let dir = tempfile::tempdir().unwrap();
    let pid_file = dir.path().join("sleep.pid");
    let out = script_with_a_background_child(&pid_file, "exit 0").start().wait_with_output().unwrap();
    assert!(out.status.success());
    let pid = background_pid(&pid_file);
    // What a test checks of a script's cleanup (pgrep after run.sh ends) must still see it.
    assert!(process_runs(pid), "the script's leftover {pid} was killed before the test could look");
    signal(pid, libc::SIGKILL);
    assert!(wait_gone(pid));
}
