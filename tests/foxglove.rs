//! `launch/replay.sh RUN_DIR --foxglove OUT.mcap` on a tiny NS-RL run of Ant-Push that
//! `launch/run.sh` made: the scene file, read back by tests/foxglove_check.py with the
//! Python `mcap` library and Foxglove's published protobuf schemas, holds one maze
//! scene whose boxes are the MJCF's, one path per episode of the run (the recorded
//! torso positions, coloured by origin), and for each generation's best episode every
//! ant body's pose at each step equal to MuJoCo's forward kinematics (its Python
//! bindings) of the recorded qpos. Bad input to the script is refused on one line.

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use crate::common::*;
use serde_json::Value;

const TIMEOUT: Duration = Duration::from_secs(300);
const EXIT_BAD_INPUT: i32 = 2;
const GENERATIONS: u64 = 2;
/// A tiny NS-RL run with a learner that does a little: k = 2 improved per generation.
const SETS: &[&str] = &[
    "ga.population=4",
    "ga.elites=1",
    "rl.k=2",
    "ddpg.steps_per_improvement=20",
    "ddpg.batch_size=32",
    STEADY_PEER_TIMEOUT,
    "transport.heartbeat_ms=100",
];
/// The scene's poses are MuJoCo's forward kinematics of the same qpos, computed by
/// the same library version: they agree to rounding.
const FK_TOLERANCE: f64 = 1e-9;
const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

fn replay_sh(args: &[&str]) -> Output {
    launch("replay.sh").args(args).output().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn assert_refused(out: &Output, says: &str) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains(says), "{err}");
}

#[test]
fn a_run_s_foxglove_scene_has_its_maze_every_path_and_the_best_ants_kinematics() {
    let _serial = serial();
    let python = venv_python();
    let run = ShRun::new();
    let mut args = vec!["ant-push", "--algo", "ns-rl", "--seed", "5", "--generations", "2", "--sims", "1", "--learners", "1"];
    args.extend(set_flags(SETS));
    let (code, log) = run.run(&args, "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    let metrics = run.metrics();
    assert_eq!(metrics.len() as u64, GENERATIONS, "{metrics:?}");
    let episodes = metrics.last().unwrap()["episodes"].as_u64().unwrap();

    let out_dir = tempfile::tempdir().unwrap();
    let scene = out_dir.path().join("scene.mcap");
    let preview = out_dir.path().join("preview.png");
    let out = replay_sh(&[run.path_str(), "--foxglove", s(&scene), "--preview", s(&preview)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<Value> = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let summary = &lines[0];
    // The block's poses come from running each best episode again: it matched the recording bit for bit.
    assert_eq!(summary["resimulated"], GENERATIONS, "{summary}");
    assert_eq!((summary["resim_mismatches"].as_u64(), summary["resim_max_obs_diff"].as_f64()), (Some(0), Some(0.0)), "{summary}");
    // The preview draws the last generation's paths (metrics.jsonl counts episodes cumulatively).
    let last_generation = episodes - metrics[metrics.len() - 2]["episodes"].as_u64().unwrap();
    assert_eq!(lines[1]["paths"].as_u64(), Some(last_generation), "{}", lines[1]);
    assert!(std::fs::read(&preview).unwrap().starts_with(PNG_MAGIC));

    // What the check reads the scene against, by other means than the exporter.
    let export = out_dir.path().join("export");
    let out = Command::new(bin("replay")).arg(run.path().join("recording.mcap")).arg("--export").arg(&export).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let mjcf = out_dir.path().join("ant-push.xml");
    let out = Command::new(bin("sim-pool")).args(["mjcf", "--env", "ant-push"]).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    std::fs::write(&mjcf, &out.stdout).unwrap();
    let report_dir = out_dir.path().join("report");
    let out = Command::new(bin("replay")).arg(run.path()).args(["--report", "--out"]).arg(&report_dir).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let report: Value = serde_json::from_str(&std::fs::read_to_string(report_dir.join("report.json")).unwrap()).unwrap();

    let out = Command::new(&python)
        .arg(repo_root().join("tests/foxglove_check.py"))
        .args(["--scene", s(&scene), "--slabs", s(&export), "--mjcf", s(&mjcf)])
        .arg("--metrics")
        .arg(run.path().join("metrics.jsonl"))
        .arg("--layout")
        .arg(repo_root().join("docs/foxglove-layout.json"))
        .output()
        .unwrap();
    assert!(out.status.success(), "foxglove_check.py: {}", stderr(&out));
    let check: Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();

    // Foxglove's own schemas, registered in the file; both decodings agree.
    for (topic, schema) in [("/maze", "foxglove.SceneUpdate"), ("/ant", "foxglove.SceneUpdate"), ("/paths", "foxglove.SceneUpdate"), ("/tf", "foxglove.FrameTransforms")] {
        assert_eq!(check["channels"][topic], serde_json::json!([schema, "protobuf", "protobuf"]), "{topic}: {check}");
    }
    assert_eq!(check["channels"]["/nsrl/generations"][2], "json", "{check}");
    assert_eq!(check["decode_disagreements"], 0, "{check}");

    // One maze scene: every geom of the MJCF outside the ant, as it is there, and the goal.
    assert_eq!((check["maze_messages"].as_u64(), check["ant_messages"].as_u64()), (Some(1), Some(1)), "{check}");
    assert_eq!(check["geom_problems"], serde_json::json!([]), "{check}");
    let maze: Vec<&str> = check["maze_entities"].as_array().unwrap().iter().map(|e| e.as_str().unwrap()).collect();
    assert!(maze.contains(&"goal") && maze.contains(&"block_2_2") && maze.contains(&"floor"), "{maze:?}");
    assert_eq!(check["ant_entities"], 13, "{check}");

    // One path per episode of the run, each its recorded torso positions, coloured by origin.
    assert_eq!(check["slabs"].as_u64(), Some(episodes), "a steady run records each job once: {check}");
    assert_eq!(check["paths"].as_u64(), Some(episodes), "{check}");
    assert_eq!(summary["episodes"].as_u64(), Some(episodes), "{summary}");
    for key in ["path_point_mismatches", "paths_at_wrong_time", "paths_of_wrong_origin"] {
        assert_eq!(check[key], 0, "{key}: {check}");
    }
    let by_origin = &check["paths_by_origin"];
    assert_eq!(by_origin["population"], report["population_episodes"], "{check} {report}");
    assert_eq!(by_origin["improved"], report["improved_episodes"], "{check} {report}");
    assert!(report["improved_episodes"].as_u64().unwrap() > 0, "the learner improved no policy: {report}");
    let colours = &check["colours_by_origin"];
    assert_eq!((colours["population"].as_array().unwrap().len(), colours["improved"].as_array().unwrap().len()), (1, 1), "{check}");
    assert_ne!(colours["population"], colours["improved"], "{check}");

    // Each generation's best episode: the ant's bodies at every step are MuJoCo's
    // forward kinematics of the recorded qpos; the block starts where the model has it.
    let best = check["best"].as_array().unwrap();
    assert_eq!(best.len() as u64, GENERATIONS, "{check}");
    for b in best {
        assert_eq!(b["marked_best"], serde_json::json!([b["job_id"]]), "the scene marks another best: {b}");
    }
    assert_eq!(check["fk_steps_missing"], 0, "{check}");
    assert_eq!(check["fk_steps_checked"].as_u64(), Some(GENERATIONS * 501), "{check}");
    assert!(check["fk_max_error"].as_f64().unwrap() <= FK_TOLERANCE, "{check}");
    assert_eq!((check["bodies"].as_u64(), check["ant_bodies"].as_u64()), (Some(14), Some(13)), "{check}");
    assert!(check["block_start_error"].as_f64().unwrap() <= FK_TOLERANCE, "{check}");

    // The summaries are metrics.jsonl's lines, for the layout's Plot panels.
    assert_eq!(check["summaries"].as_u64(), Some(GENERATIONS), "{check}");
    assert_eq!((check["summaries_equal_metrics"].as_bool(), check["summaries_at_wrong_time"].as_u64()), (Some(true), Some(0)), "{check}");
    assert_eq!(check["layout_topics_missing"], serde_json::json!([]), "{check}");

    // Bad input: one line, exit 2, nothing written.
    let missing = out_dir.path().join("no-such-run");
    assert_refused(&replay_sh(&[s(&missing), "--foxglove", s(&scene)]), "no recording at");
    assert_refused(&replay_sh(&[run.path_str(), "--foxglove"]), "--foxglove needs the scene file");
    let nowhere = out_dir.path().join("no-such-dir").join("scene.mcap");
    assert_refused(&replay_sh(&[run.path_str(), "--foxglove", s(&nowhere)]), "no directory");
    assert_refused(&replay_sh(&[run.path_str(), "--foxglove", s(out_dir.path())]), "is a directory");
    let empty = tempfile::tempdir().unwrap();
    assert_refused(&replay_sh(&[s(empty.path()), "--foxglove", s(&scene)]), "holds no recording");
}
