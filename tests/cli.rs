//! The `sim-pool` command line as a user meets it: real binaries, real MuJoCo.

use std::process::{Command, Output};

use crate::common::{bin, stderr};

fn sim_pool(args: &[&str]) -> Output {
    Command::new(bin("sim-pool")).args(args).output().expect("run sim-pool")
}

/// Bad input: exit code 2 and exactly one line on stderr that names the problem.
fn assert_bad_input(args: &[&str], must_mention: &[&str]) {
    let out = sim_pool(args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: not one line: {err}");
    for m in must_mention {
        assert!(err.contains(m), "{args:?}: {err:?} does not mention {m:?}");
    }
}

#[test]
fn mjcf_prints_a_model_for_each_env() {
    for env in ["ant-maze", "ant-push", "ant-fall"] {
        let out = sim_pool(&["mjcf", "--env", env]);
        assert!(out.status.success(), "{}", stderr(&out));
        let xml = String::from_utf8(out.stdout).unwrap();
        assert!(xml.starts_with(&format!("<mujoco model=\"{env}\">")), "{env}");
        assert!(xml.contains("integrator=\"RK4\"") && xml.trim_end().ends_with("</mujoco>"));
        assert_eq!(xml.matches("<motor ").count(), 8);
    }
}

#[test]
fn rollout_writes_csv_and_is_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let run = |seed: &str, name: &str| {
        let path = dir.path().join(name);
        let out = sim_pool(&["rollout", "--env", "ant-push", "--seed", seed, "--random", "--out", path.to_str().unwrap()]);
        assert!(out.status.success(), "{}", stderr(&out));
        std::fs::read_to_string(path).unwrap()
    };
    let (a, b, c) = (run("3", "a.csv"), run("3", "b.csv"), run("4", "c.csv"));
    assert_eq!(a, b);
    assert_ne!(a, c);
    let lines: Vec<&str> = a.lines().collect();
    assert_eq!(lines.len(), 502);
    assert_eq!(lines[0].split(',').count(), 39);
    assert!(lines[501].starts_with("500,") && lines[501].ends_with(",,,,,,,,"));
}

#[test]
fn rollout_with_policy_file() {
    let dir = tempfile::tempdir().unwrap();
    // A policy of all zeros outputs 30 * tanh(0) = 0: every action is 0.
    let policy = dir.path().join("zeros.f32");
    std::fs::write(&policy, vec![0u8; 6664 * 4]).unwrap();
    let csv = dir.path().join("t.csv");
    let out = sim_pool(&["rollout", "--env", "ant-maze", "--seed", "1", "--policy", policy.to_str().unwrap(), "--out", csv.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = std::fs::read_to_string(csv).unwrap();
    let row: Vec<&str> = text.lines().nth(10).unwrap().split(',').collect();
    assert!(row[31..].iter().all(|a| a.parse::<f32>().unwrap() == 0.0), "{row:?}");
}

#[test]
fn bad_input_gets_one_line_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.csv");
    let out = out.to_str().unwrap();
    assert_bad_input(&["mjcf", "--env", "ant-swim"], &["ant-swim", "ant-maze, ant-push, ant-fall"]);
    assert_bad_input(&["rollout", "--env", "ant-maze", "--seed", "x", "--random", "--out", out], &["--seed", "x"]);
    assert_bad_input(&["rollout", "--env", "ant-maze", "--seed", "1", "--out", out], &["--random", "--policy"]);
    assert_bad_input(&["rollout", "--env", "ant-maze", "--seed", "1", "--policy", "/nonexistent/p.f32", "--out", out], &["/nonexistent/p.f32"]);
    let bad = dir.path().join("bad.f32");
    std::fs::write(&bad, b"not a policy").unwrap();
    assert_bad_input(&["rollout", "--env", "ant-maze", "--seed", "1", "--policy", bad.to_str().unwrap(), "--out", out], &["bad.f32", "26656"]);
    assert_bad_input(&["rollout", "--env", "ant-maze", "--seed", "1", "--random", "--out", "/nonexistent/dir/t.csv"], &["/nonexistent/dir/t.csv"]);
    assert_bad_input(&["bench", "--seconds", "0"], &["--seconds", "positive"]);
    assert_bad_input(&["frobnicate"], &["frobnicate"]);
}

#[test]
fn help_lists_commands() {
    let out = sim_pool(&["--help"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for cmd in ["mjcf", "rollout", "bench", "scene"] {
        assert!(text.contains(cmd), "{text}");
    }
}
