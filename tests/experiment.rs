//! `launch/experiment.sh` end to end: a tiny grid of real runs through launch/run.sh
//! completes and writes its results; run again it does nothing; stopped with SIGINT
//! mid-cell and run again it equals a grid never stopped; two shards together are
//! the grid; `--dry-run` lists each cell's state; bad input is refused (exit 2)
//! before anything starts.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(300);
const EXIT_BAD_INPUT: i32 = 2;
const EXIT_STOPPED: i32 = 130;
const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";
/// Population 10, and what must shrink with it (the elites, NS-RL's k); a quick DDPG
/// step; no worker is killed, so a stall of a loaded machine must not pass for a
/// death (the grids compared must run alike).
const SETS: &[&str] = &["ga.population=10", "ga.elites=2", "rl.k=3", "ddpg.steps_per_improvement=20", "ddpg.batch_size=32", STEADY_PEER_TIMEOUT];
const ENVS: &str = "ant-maze,ant-push";

/// A grid's folder (`--out`) in a temporary folder that also holds what the
/// commands print (`LOG` for stderr, `LOG.out` for stdout).
struct GridDir {
    tmp: tempfile::TempDir,
}

impl GridDir {
    fn new() -> GridDir {
        GridDir { tmp: tempfile::tempdir().unwrap() }
    }

    fn out(&self) -> PathBuf {
        self.tmp.path().join("grid")
    }

    fn cell(&self, name: &str) -> PathBuf {
        self.out().join("runs").join(name)
    }

    fn archive(&self, name: &str) -> String {
        std::fs::read_to_string(self.cell(name).join("archive.csv")).unwrap_or_else(|e| panic!("{name}: {e}"))
    }

    /// experiment.sh ARGS --out GRID, with the tiny settings, recording nothing.
    fn command(&self, args: &[&str]) -> Command {
        let mut cmd = launch("experiment.sh");
        cmd.args(args).args(set_flags(SETS)).arg("--no-record").arg("--out").arg(self.out()).stdin(Stdio::null());
        cmd
    }

    fn spawn(&self, args: &[&str], log: &str) -> Started {
        let err = std::fs::File::create(self.tmp.path().join(log)).unwrap();
        let out = std::fs::File::create(self.tmp.path().join(format!("{log}.out"))).unwrap();
        self.command(args).stdout(out).stderr(err).start()
    }

    fn log(&self, log: &str) -> String {
        std::fs::read_to_string(self.tmp.path().join(log)).unwrap_or_default()
    }

    /// Runs to the end: the exit code and stderr.
    fn run(&self, args: &[&str], log: &str) -> (Option<i32>, String) {
        let out = wait_with_timeout(self.spawn(args, log), TIMEOUT);
        (out.status.code(), self.log(log))
    }

    /// `--dry-run`'s listing, which must succeed.
    fn dry_run(&self, args: &[&str]) -> String {
        let out = self.command(args).arg("--dry-run").output().unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        String::from_utf8(out.stdout).unwrap()
    }
}

/// The line of a dry run's listing that names `cell`.
fn state_of<'a>(listing: &'a str, cell: &str) -> &'a str {
    listing.lines().find(|l| l.split_whitespace().nth(1) == Some(cell)).unwrap_or_else(|| panic!("no {cell} in {listing}"))
}

/// `grid` with more flags.
fn with<'a>(grid: &[&'a str], more: &[&'a str]) -> Vec<&'a str> {
    [grid, more].concat()
}

fn results_json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap()
}

/// The 2 x 2 grid of the first test, in the grid's order.
const CELLS: [&str; 4] = ["ant-maze-ns-ga-paper-s1", "ant-maze-ns-rl-paper-s1", "ant-push-ns-ga-paper-s1", "ant-push-ns-rl-paper-s1"];

#[test]
fn a_grid_runs_each_cell_once_and_two_shards_make_the_same_grid() {
    let _serial = serial();
    let grid = ["--envs", ENVS, "--algos", "ns-rl,ns-ga", "--seeds", "1", "--generations", "2"];
    let whole = GridDir::new();
    let (code, log) = whole.run(&with(&grid, &["--parallel", "2"]), "first.log");
    assert_eq!(code, Some(0), "{log}");
    // --parallel 2: the cores are shared out, a sim each at least.
    let cores = std::thread::available_parallelism().unwrap().get();
    let sims = (cores / 2).clamp(1, shared::transport::TransportConfig::default().max_sims);
    let sims = if sims == 1 { "1 sim".to_string() } else { format!("{sims} sims") };
    for cell in CELLS {
        assert!(log.contains(&format!("start {cell} (new, {sims};")), "{log}");
        assert!(log.contains(&format!("end {cell}: budget spent (2 generations), ")), "{log}");
        assert_eq!(generations_in(&metrics_of(&whole.cell(cell))), [0, 1], "{cell}");
        let cfg = shared::config::RunConfig::load(&whole.cell(cell)).unwrap();
        assert_eq!((cfg.ga.population, cfg.rl.k, cfg.run.generations, cfg.run.seed), (10, 3, 2, 1), "{cell}");
        assert!(!whole.cell(cell).join("recording.mcap").exists(), "--no-record reaches run.sh");
    }
    assert!(log.contains("[4/4 finished] end ") && log.contains("episodes/s so far"), "the count and an ETA: {log}");
    let json = results_json(&whole.out());
    let dirs: Vec<&str> = json["runs"].as_array().unwrap().iter().map(|r| r["dir"].as_str().unwrap()).collect();
    let want: Vec<String> = CELLS.iter().map(|c| whole.cell(c).to_str().unwrap().to_string()).collect();
    assert_eq!(dirs.len(), 4, "{json}");
    assert!(want.iter().all(|w| dirs.contains(&w.as_str())), "{dirs:?}");
    for env in ["ant-maze", "ant-push"] {
        let figure = whole.out().join(format!("episodes_to_goal_{env}.png"));
        assert!(std::fs::read(&figure).unwrap().starts_with(PNG_MAGIC), "{}", figure.display());
    }
    assert!(whole.out().join("results.md").is_file());

    // Again: nothing runs.
    let (code, log) = whole.run(&grid, "again.log");
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains("nothing to run: 4 of 4 cells finished") && !log.contains(" start "), "{log}");
    let listing = whole.dry_run(&grid);
    for cell in CELLS {
        assert!(state_of(&listing, cell).ends_with("budget spent (2 generations)"), "{listing}");
    }
    assert!(listing.contains("4 finished, 0 running, 0 refused, 0 to run"), "{listing}");

    // Two shards at once, each in its own folder, as two machines would.
    let shards = [GridDir::new(), GridDir::new()];
    let children: Vec<Started> = shards.iter().zip(["0/2", "1/2"]).map(|(s, shard)| s.spawn(&with(&grid, &["--shard", shard, "--sims", "1"]), "shard.log")).collect();
    for (child, shard) in children.into_iter().zip(&shards) {
        let out = wait_with_timeout(child, TIMEOUT);
        assert_eq!(out.status.code(), Some(0), "{}", shard.log("shard.log"));
    }
    for (i, cell) in CELLS.iter().enumerate() {
        // Cell i is shard i mod 2's, and only its.
        let (mine, other) = (&shards[i % 2], &shards[1 - i % 2]);
        assert!(!other.cell(cell).exists(), "{cell} ran in both shards");
        assert_eq!(mine.archive(cell), whole.archive(cell), "{cell}: the shard's archive is not the whole grid's");
    }
    let union = tempfile::tempdir().unwrap();
    let out = launch("results.sh").arg(shards[0].out().join("runs")).arg(shards[1].out().join("runs")).arg("--out").arg(union.path()).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(results_json(union.path())["runs"].as_array().unwrap().len(), 4);
    // A grid's folder on demand: its cells, its results beside them.
    std::fs::remove_file(shards[1].out().join("results.json")).unwrap();
    let out = launch("results.sh").arg(shards[1].out()).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(results_json(&shards[1].out())["runs"].as_array().unwrap().len(), 2);
}

#[test]
fn a_grid_stopped_mid_cell_and_run_again_equals_one_never_stopped() {
    let _serial = serial();
    const GENERATIONS: usize = 3;
    let grid = ["--envs", ENVS, "--algos", "ns-ga", "--seeds", "2", "--generations", "3", "--sims", "1"];
    let [first, second] = ["ant-maze-ns-ga-paper-s2", "ant-push-ns-ga-paper-s2"];
    let twin = GridDir::new();
    let (code, log) = twin.run(&grid, "twin.log");
    assert_eq!(code, Some(0), "{log}");

    let stopped = GridDir::new();
    let experiment = stopped.spawn(&grid, "first.log");
    wait_metrics(&stopped.cell(first), "a generation", TIMEOUT, |m| !m.is_empty());
    // Held still while the test looks and stops it: the cell is mid-run.
    let evolver = evolver_pid(&stopped.cell(first));
    signal(evolver, libc::SIGSTOP);
    assert!(metrics_of(&stopped.cell(first)).len() < GENERATIONS, "the cell ended before the test could stop it");

    // A running cell: the dry run says whose, and a second experiment on it leaves it be.
    let listing = stopped.dry_run(&grid);
    assert!(state_of(&listing, first).ends_with(&format!("running (experiment pid {})", experiment.id())), "{listing}");
    assert!(state_of(&listing, second).ends_with("to do"), "{listing}");
    let (code, log) = stopped.run(&["--envs", "ant-maze", "--algos", "ns-ga", "--seeds", "2", "--generations", "3", "--sims", "1"], "second.log");
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains("nothing to run: 0 of 1 cells finished; 1 running elsewhere"), "{log}");

    kill(&experiment, libc::SIGINT);
    wait_for_text(&stopped.tmp.path().join("first.log"), "SIGINT: stopping 1 running cell(s)", TIMEOUT);
    signal(evolver, libc::SIGCONT);
    let out = wait_with_timeout(experiment, TIMEOUT);
    let log = stopped.log("first.log");
    assert_eq!(out.status.code(), Some(EXIT_STOPPED), "{log}");
    assert!(log.contains(&format!("stopped {first}: stopped at generation")) && !log.contains(&format!("start {second}")), "{log}");
    let listing = stopped.dry_run(&grid);
    let at: usize = state_of(&listing, first).rsplit(' ').next().unwrap().parse().unwrap_or_else(|_| panic!("{listing}"));
    assert!((1..GENERATIONS).contains(&at), "{listing}");
    assert!(state_of(&listing, second).ends_with("to do"), "{listing}");

    let (code, log) = stopped.run(&grid, "again.log");
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains(&format!("start {first} (resumed at generation {at}, ")) && log.contains(&format!("start {second} (new, ")), "{log}");
    for cell in [first, second] {
        assert_eq!(stopped.archive(cell), twin.archive(cell), "{cell}: stopped and resumed, its archive is not the twin's");
        assert_eq!(generations_in(&metrics_of(&stopped.cell(cell))), [0, 1, 2], "{cell}");
    }

    // A grid whose cells spent a smaller budget, run again with the twin's, takes
    // them on from their last checkpoint to the twin's archives.
    let short = GridDir::new();
    let one = ["--envs", "ant-maze", "--algos", "ns-ga", "--seeds", "2", "--sims", "1"];
    let (code, log) = short.run(&with(&one, &["--generations", "2"]), "short.log");
    assert_eq!(code, Some(0), "{log}");
    let (code, log) = short.run(&with(&one, &["--generations", "3"]), "longer.log");
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains(&format!("start {first} (resumed at generation 2, ")), "{log}");
    assert_eq!(short.archive(first), twin.archive(first), "{first}: taken on to 3 generations, its archive is not the twin's");
    assert_eq!(generations_in(&metrics_of(&short.cell(first))), [0, 1, 2]);
}

#[test]
fn dry_runs_list_each_cells_state_and_bad_input_is_refused_before_anything_starts() {
    let g = GridDir::new();
    let grid = ["--envs", "ant-push,ant-maze", "--algos", "ns-rl,ns-ga", "--seeds", "2,1", "--generations", "2"];
    let listing = g.dry_run(&grid);
    let names: Vec<&str> = listing.lines().skip(1).filter_map(|l| l.split_whitespace().nth(1)).take(8).collect();
    let mut want: Vec<String> = Vec::new();
    for seed in [1, 2] {
        for cell in CELLS {
            want.push(cell.replace("-s1", &format!("-s{seed}")));
        }
    }
    assert_eq!(names, want, "cells in the grid's order: {listing}");
    assert!(listing.contains("0 finished, 0 running, 0 refused, 8 to run"), "{listing}");
    assert!(!g.out().exists(), "a dry run writes nothing");
    let shard = g.dry_run(&with(&grid, &["--shard", "1/3"]));
    let numbers: Vec<&str> = shard.lines().filter_map(|l| l.trim_start().strip_prefix('#')?.split_whitespace().next()).collect();
    assert_eq!(numbers, ["1", "4", "7"], "{shard}");

    // Bad input: exit 2, one line, nothing made.
    let base = "--envs ant-maze --algos ns-ga --seeds 1";
    for (args, says) in [
        ("--envs ant-swim --algos ns-ga --seeds 1", "unknown env \"ant-swim\""),
        ("--envs ant-maze --algos ns-xx --seeds 1", "unknown algorithm"),
        ("--envs ant-maze --algos ns-ga --presets authors --seeds 1", "unknown preset"),
        ("--envs ant-maze --algos ns-ga --seeds 1,x", "--seeds"),
        ("--envs ant-maze --algos ns-ga --seeds 1,1", "--seeds: 1 is given twice"),
        ("--envs ant-maze,ant-maze --algos ns-ga --seeds 1", "--envs: ant-maze is given twice"),
        (&format!("{base} --shard 2/2"), "0 <= I < N"),
        (&format!("{base} --shard 1"), "I/N"),
        (&format!("{base} --parallel 0"), "--parallel"),
        (&format!("{base} --sims 0"), "--sims"),
        (&format!("{base} --sims 1000"), "more than a run has room for"),
        (&format!("{base} --generations 0"), "--generations"),
        (&format!("{base} --set ga.populaton=10"), "unknown key \"populaton\""),
        (&format!("{base} --set es.sigma=0.1"), "no cell of the grid is ns-es"),
        ("--algos ns-ga --seeds 1", "--envs"),
    ] {
        let out = g.command(&args.split_whitespace().collect::<Vec<_>>()).output().unwrap();
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{args}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args}: {err}");
        assert!(err.contains(says), "{args}: {err}");
        assert!(!g.out().exists(), "{args}: refused, yet {} was made", g.out().display());
    }

    // Cells `evolver init` made: with the grid's settings (a run stopped while it
    // started), and with others, which the grid refuses to mix in.
    let init = |cell: &str, generations: &str| {
        let mut cmd = Command::new(bin("evolver"));
        cmd.args(["init", "--run-dir"]).arg(g.cell(cell)).args(["--env", &cell[..8], "--algo", &cell[9..14], "--seed", "1", "--generations", generations]);
        cmd.args(set_flags(SETS));
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
    };
    init(CELLS[0], "2");
    let listing = g.dry_run(&grid);
    assert!(state_of(&listing, CELLS[0]).ends_with("to do (initialised, never started)"), "{listing}");
    init(CELLS[1], "5");
    let out = g.command(&with(&grid, &["--dry-run"])).output().unwrap();
    assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{}", stderr(&out));
    let listing = String::from_utf8(out.stdout).unwrap();
    assert!(state_of(&listing, CELLS[1]).contains("run.generations = 5 (the grid's: 2)"), "{listing}");
    let out = g.command(&grid).output().unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains(&format!("cell {}: refused: ", CELLS[1])) && err.contains("run.generations = 5 (the grid's: 2)") && err.contains("nothing was started"), "{err}");
    assert!(!g.cell(CELLS[2]).exists() && !g.cell(CELLS[0]).join("checkpoint.json").exists(), "a refused grid started a cell");
}
