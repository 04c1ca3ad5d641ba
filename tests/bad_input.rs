//! Bad input as a user meets it, one table row per case: a command line (after the
//! files its set-up makes) that must exit with its code (2: bad input) and say its
//! fragment on stderr, before anything starts. Real release binaries; run.sh rows
//! run `launch/run.sh` with NSRL_SKIP_SETUP=1.
//!
//! To add a case, add a row to [`ROWS`]: `row(what, command, code, says)`, with
//! `.after(setup)` for the files it needs (a `fn(&Path)` given the row's fresh
//! directory, written `{dir}` in the command) and `.creates_nothing_at(path)` where
//! the refusal must come before anything is written.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::common::{bin, launch, stderr, wait_with_timeout, Start};

struct Row {
    what: &'static str,
    /// Makes the files the command needs in the row's directory.
    setup: fn(&Path),
    /// The program and its arguments, split on spaces; `{dir}` is the row's
    /// directory. The program is a release binary's name or `run.sh`.
    command: &'static str,
    code: i32,
    /// A fragment stderr must hold ("" for rows that succeed).
    says: &'static str,
    /// A path (with `{dir}`) that must not exist afterwards.
    untouched: Option<&'static str>,
}

const fn row(what: &'static str, command: &'static str, code: i32, says: &'static str) -> Row {
    Row { what, setup: nothing, command, code, says, untouched: None }
}

impl Row {
    const fn after(self, setup: fn(&Path)) -> Row {
        Row { setup, ..self }
    }

    const fn creates_nothing_at(self, path: &'static str) -> Row {
        Row { untouched: Some(path), ..self }
    }
}

const INIT: &str = "evolver init --run-dir {dir}/run --env ant-maze";

/// `evolver init` with one `--set`.
macro_rules! init_set {
    ($set:literal) => {
        concat!("evolver init --run-dir {dir}/run --env ant-maze --set ", $set)
    };
}

const ROWS: &[Row] = &[
    // --set values each field refuses, with the range it takes.
    row("inf threshold", init_set!("run.success_threshold=inf"), 2, "error: run.success_threshold = inf is out of range: (0, 1000]")
        .creates_nothing_at("{dir}/run"),
    row("no generations", init_set!("run.generations=0"), 2, "run.generations = 0 is out of range: 1..=1000000"),
    row("no DDPG steps", init_set!("ddpg.steps_per_improvement=0"), 2, "ddpg.steps_per_improvement = 0 is out of range: 1..=1000000"),
    row("DDPG steps past u32", init_set!("ddpg.steps_per_improvement=4294967296"), 2, "ddpg.steps_per_improvement = 4294967296 is out of range"),
    row("no heartbeat", init_set!("transport.heartbeat_ms=0"), 2, "transport.heartbeat_ms = 0 is out of range: 10..=10000"),
    row("no job deadline", init_set!("transport.job_deadline_ms=0"), 2, "transport.job_deadline_ms = 0 is out of range: 1000..=3600000"),
    row("huge novelty k", init_set!("novelty.k=1e12"), 2, "novelty.k = 1000000000000 is out of range: 1..=1000"),
    row("huge population", init_set!("ga.population=1e8"), 2, "error: ga.population = 100000000 is out of range: 2..=10000"),
    row("huge slab buffer", init_set!("transport.slab_buffer=1e6"), 2, "transport.slab_buffer = 1000000 is out of range: 1..=256"),
    row("sigma past f32", init_set!("ga.mutation.sigma=1e39"), 2, "ga.mutation.sigma = 1e39 is out of range: [0, 10]"),
    row("huge batch", init_set!("ddpg.batch_size=1e11"), 2, "ddpg.batch_size = 100000000000 is out of range: 1..=65536"),
    row("target clip past f32", init_set!("ddpg.target_action_clip=1e39"), 2, "ddpg.target_action_clip = 1e39 is out of range"),
    row("a None field is settable", init_set!("ddpg.target_action_clip=30"), 0, ""),
    row("population not a number", init_set!("ga.population=lots"), 2, "ga.population = lots is not a number"),
    row("unknown key", init_set!("ga.populaton=8"), 2, "unknown key \"populaton\""),
    // Keys a flag sets.
    row("preset relabelled", init_set!("run.preset=authors-code"), 2, "--set run.preset: not settable, choose it with --preset"),
    row("run id by --set", init_set!("run.run_id=0000abcd"), 2, "choose it with --run-id"),
    // Rules between fields.
    row("elites = population", init_set!("ga.elites=50"), 2, "ga.elites = 50 must be less than ga.population = 50"),
    row("k > population", init_set!("rl.k=51"), 2, "rl.k = 51 cannot exceed ga.population = 50"),
    row("timeout within two heartbeats", init_set!("transport.peer_timeout_ms=400"), 2, "must exceed two heartbeats"),
    row("nsrl+ for NS-ES", concat!("evolver init --run-dir {dir}/run --env ant-maze", " --algo ns-es --preset nsrl+"), 2, "run.preset = \"nsrl+\" improves NS-RL")
        .creates_nothing_at("{dir}/run"),
    row("hindsight share past 1", init_set!("ddpg.hindsight=1.5"), 2, "ddpg.hindsight = 1.5 is out of range: [0, 1]"),
    row("negative actor anchor", init_set!("ddpg.actor_anchor=-1"), 2, "ddpg.actor_anchor = -1 is out of range: [0, 1000]"),
    row("negative AWAC temperature", init_set!("ddpg.awac_temperature=-1"), 2, "ddpg.awac_temperature = -1 is out of range: [0, 100]"),
    row("anchor with AWAC", "evolver init --run-dir {dir}/run --env ant-maze --set ddpg.actor_anchor=1 --set ddpg.awac_temperature=1", 2, "the anchor shapes DDPG's actor loss, which AWAC replaces")
        .creates_nothing_at("{dir}/run"),
    row("no initial genes", init_set!("ga.init_std=0"), 2, "ga.init_std = 0 is out of range"),
    row("blind to position", init_set!("ga.init_position_scale=0"), 2, "ga.init_position_scale = 0 is out of range"),
    row("position weights above the rest", init_set!("ga.init_position_scale=2"), 2, "ga.init_position_scale = 2 is out of range"),
    row("a lineage that never sees its episodes", init_set!("ga.lineage_weight=1"), 2, "ga.lineage_weight = 1 must be below 1"),
    row("GA settings for NS-ES", "evolver init --run-dir {dir}/run --env ant-maze --algo ns-es --set ga.init_std=0.2", 2, "[ga] holds settings of ns-ga and ns-rl only, and this run is ns-es")
        .creates_nothing_at("{dir}/run"),
    row("GA settings for NS-LC", "evolver init --run-dir {dir}/run --env ant-maze --algo ns-lc --set ga.population=4", 2, "[ga] holds settings of ns-ga and ns-rl only, and this run is ns-lc")
        .creates_nothing_at("{dir}/run"),
    row("unknown goal rule", init_set!("rl.goals=nearest"), 2, "rl.goals"),
    row("unknown improve rule", init_set!("rl.improve=random"), 2, "rl.improve"),
    row("no outward step", init_set!("rl.outward_step=0"), 2, "rl.outward_step = 0 is out of range"),
    // init's flags.
    row("more sims than room", concat!("evolver init --run-dir {dir}/run --env ant-maze", " --sims 1000"), 2, "--sims 1000 is more than the run has room for: transport.max_sims = 32")
        .creates_nothing_at("{dir}/run"),
    row("bad run id", concat!("evolver init --run-dir {dir}/run --env ant-maze", " --run-id xyz"), 2, "--run-id: run id \"xyz\" is not 8 hex digits"),
    row("generations past u32", concat!("evolver init --run-dir {dir}/run --env ant-maze", " --generations 4294967296"), 2, "1 to 4294967295"),
    row("seed past TOML's i64", concat!("evolver init --run-dir {dir}/run --env ant-maze", " --seed 18446744073709551615"), 2, "run.seed = 18446744073709551615 is out of range"),
    row("a second init", INIT, 2, "already holds a run").after(initialised),
    // A config.toml edited by hand gets the same checks in every process.
    row("edited config: evolver", "evolver run --run-dir {dir}/run", 2, "config.toml: ga.population = 100000000 is out of range").after(huge_population),
    row("edited config: sim", "sim-pool serve --sim-id 0 --run-dir {dir}/run", 2, "ga.population = 100000000 is out of range").after(huge_population),
    row("edited config: learner", "learner serve --device cpu --run-dir {dir}/run", 2, "ga.population = 100000000 is out of range").after(huge_population),
    row("edited config: recorder", "recorder --run-dir {dir}/run", 2, "ga.population = 100000000 is out of range").after(huge_population),
    row("config that does not parse", "evolver run --run-dir {dir}/run", 2, "config.toml line ").after(unparsable_config),
    row("run id edited by hand", "sim-pool serve --run-dir {dir}/run", 2, "iceoryx2.toml has prefix").after(edited_run_id),
    // Run directories that are not one.
    row("no run dir: evolver", "evolver run --run-dir {dir}/none", 2, "is {dir}/none a run directory?"),
    row("no run dir: sim", "sim-pool serve --run-dir {dir}/none", 2, "a run directory?"),
    row("no run dir: learner", "learner serve --device cpu --run-dir {dir}/none", 2, "a run directory?"),
    row("no run dir: cleanup", "evolver cleanup --run-dir {dir}/none", 2, "a run directory?"),
    row("sim id past room", "sim-pool serve --sim-id 32 --run-dir {dir}/run", 2, "--sim-id 32 is out of range: 0..=31").after(initialised),
    // Policy files.
    row("NaN policy", "sim-pool rollout --env ant-maze --seed 1 --policy {dir}/p.f32 --out {dir}/t.csv", 2, "weight 17 of 6664 is NaN")
        .after(nan_policy)
        .creates_nothing_at("{dir}/t.csv"),
    row("policy of the wrong size", "sim-pool rollout --env ant-maze --seed 1 --policy {dir}/p.f32 --out {dir}/t.csv", 2, "26656 bytes expected, got 400")
        .after(short_policy),
    row("no policy file", "sim-pool rollout --env ant-maze --seed 1 --policy {dir}/p.f32 --out {dir}/t.csv", 2, "cannot read policy file"),
    // launch/run.sh.
    row("run.sh: more sims than room", "run.sh ant-maze --sims 1000 --run-dir {dir}/run", 2, "transport.max_sims = 32").creates_nothing_at("{dir}/run"),
    row("run.sh: bad --set", "run.sh ant-maze --set ga.population=1e8 --run-dir {dir}/run", 2, "ga.population = 100000000 is out of range")
        .creates_nothing_at("{dir}/run"),
    row("run.sh: preset by --set", "run.sh ant-maze --set run.preset=authors-code --run-dir {dir}/run", 2, "--preset"),
    row("run.sh: no sims", "run.sh ant-maze --sims 0 --run-dir {dir}/run", 2, "--sims must be a whole number >= 1"),
    row("run.sh: resume with more sims than room", "run.sh --resume {dir}/run --sims 33", 2, "--sims 33 is more than the run has room for: transport.max_sims = 32")
        .after(resumable)
        .creates_nothing_at("{dir}/run/logs"),
    row("run.sh: resume nothing", "run.sh --resume {dir}/none", 2, "is not a run directory"),
    row("run.sh: bad --listen", "run.sh ant-maze --listen 7447 --run-dir {dir}/run", 2, "--listen takes a Zenoh endpoint like tcp/0.0.0.0:7447")
        .creates_nothing_at("{dir}/run"),
    row("run.sh: remote learners without --listen", "run.sh ant-maze --remote-learners 1 --run-dir {dir}/run", 2, "--remote-learners needs --listen")
        .creates_nothing_at("{dir}/run"),
    row("run.sh: remote learners for NS-GA", "run.sh ant-maze --algo ns-ga --listen tcp/127.0.0.1:1 --remote-learners 1 --run-dir {dir}/run", 2, "only NS-RL has learners")
        .creates_nothing_at("{dir}/run"),
    row("run.sh: remote learners beyond the room", "run.sh ant-maze --listen tcp/127.0.0.1:1 --learners 1 --remote-learners 40 --run-dir {dir}/run", 2, "--learners 1 and --remote-learners 40 are more than the run has room for: transport.max_learners = 8")
        .creates_nothing_at("{dir}/run"),
    row("run.sh: TLS without its key", "run.sh ant-maze --listen tls/127.0.0.1:1 --tls-cert {dir}/c.pem --run-dir {dir}/run", 2, "--listen tls/127.0.0.1:1 needs --tls-cert FILE and --tls-key FILE")
        .creates_nothing_at("{dir}/run"),
    row("run.sh: TLS files on TCP", "run.sh ant-maze --listen tcp/127.0.0.1:1 --tls-key {dir}/k.pem --run-dir {dir}/run", 2, "--tls-key is for --listen tls/HOST:PORT")
        .creates_nothing_at("{dir}/run"),
    // Joining a run of another machine.
    row("join.sh: TLS without a CA", "join.sh tls/127.0.0.1:1 --sims 1", 2, "a tls/ ENDPOINT needs --tls-ca FILE"),
    row("bridge: TLS key open to others", "bridge listen --run-dir {dir}/none --endpoint tls/127.0.0.1:1 --tls-cert {dir}/p.f32 --tls-key {dir}/p.f32", 2, "readable by others")
        .after(short_policy),
    row("bridge: no CA file", "bridge join --endpoint tls/127.0.0.1:1 --tls-ca {dir}/ca.pem --token {dir}/t --run-dir {dir}/j --sims 1", 2, "cannot read --tls-ca"),
    row("join.sh: bad endpoint", "join.sh localhost --sims 1", 2, "ENDPOINT must look like tcp/HOST:PORT"),
    row("join.sh: no token", "join.sh tcp/127.0.0.1:1 --sims 1 --token {dir}/none", 2, "no token file"),
    row("bridge: nothing to join with", "bridge join --endpoint tcp/127.0.0.1:1 --token {dir}/t --run-dir {dir}/j", 2, "at least one sim or learner"),
    row("bridge: token open to others", "bridge join --endpoint tcp/127.0.0.1:1 --token {dir}/p.f32 --run-dir {dir}/j --sims 1", 2, "readable by others")
        .after(short_policy),
    // Files another tool or a crash left (item 3, 8): a clear line, never an abort.
    row("not an MCAP file", "replay --check {dir}/bad.mcap", 2, "not an MCAP file").after(garbage_mcap),
    row("a record claiming 2^62 bytes", "replay --check {dir}/big.mcap", 0, "the last 73 bytes (an unfinished chunk or index) are lost").after(oversized_mcap),
    // Run directories on a shared machine (item 7).
    row("run dir writable by others", "evolver init --env ant-maze --run-dir {dir}/open", 2, "is writable by other users (mode 777)").after(open_dir),
    row("run dir of another user", "evolver init --env ant-maze --run-dir {dir}/theirs", 2, "belongs to uid 65534, not to this user").after(others_dir),
    // Runs that cannot start as asked.
    row("no iceoryx2.toml", "sim-pool serve --run-dir {dir}/run", 2, "iceoryx2.toml does not exist").after(without_iceoryx_config),
    row("a second start of a run", "evolver run --run-dir {dir}/run", 2, "has already run (checkpoint.json exists); continue it with --resume").after(resumable),
    row("a corrupt checkpoint", "evolver run --resume --run-dir {dir}/run", 2, "checkpoint.json is corrupt").after(resumable),
    // A runtime failure is exit 1, not 2 (item 8).
    row("a full disk", "sim-pool rollout --env ant-maze --seed 1 --random --out /dev/full", 1, "No space left on device"),
];

fn garbage_mcap(dir: &Path) {
    std::fs::write(dir.join("bad.mcap"), b"garbage, not a recording").unwrap();
}

/// The MCAP magic, an empty header record, then a chunk record whose length field
/// claims 2^62 bytes (a reader that believed it would allocate that much), unclosed.
fn oversized_mcap(dir: &Path) {
    let mut bytes = b"\x89MCAP0\r\n".to_vec();
    bytes.push(0x01);
    bytes.extend(8u64.to_le_bytes());
    bytes.extend([0u8; 8]);
    bytes.push(0x06);
    bytes.extend((1u64 << 62).to_le_bytes());
    bytes.extend([0u8; 64]);
    std::fs::write(dir.join("big.mcap"), bytes).unwrap();
}

fn open_dir(dir: &Path) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::create_dir(dir.join("open")).unwrap();
    std::fs::set_permissions(dir.join("open"), std::fs::Permissions::from_mode(0o777)).unwrap();
}

/// A directory of uid 65534 (the tests run as root, as CI does).
fn others_dir(dir: &Path) {
    std::fs::create_dir(dir.join("theirs")).unwrap();
    std::os::unix::fs::chown(dir.join("theirs"), Some(65534), None).unwrap();
}

fn without_iceoryx_config(dir: &Path) {
    initialised(dir);
    std::fs::remove_file(dir.join("run/iceoryx2.toml")).unwrap();
}

fn nothing(_: &Path) {}

/// A fresh run directory at `{dir}/run`.
fn initialised(dir: &Path) {
    let out = Command::new(bin("evolver")).args(["init", "--env", "ant-maze", "--run-dir"]).arg(dir.join("run")).output().unwrap();
    assert!(out.status.success(), "init: {}", stderr(&out));
}

/// `{dir}/run` with one line of its config.toml replaced.
fn edit_config(dir: &Path, from: &str, to: &str) {
    initialised(dir);
    let path = dir.join("run/config.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains(from), "no {from:?} in {text}");
    std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
}

fn huge_population(dir: &Path) {
    edit_config(dir, "population = 50", "population = 100000000");
}

fn unparsable_config(dir: &Path) {
    edit_config(dir, "[ga]", "[ga");
}

fn edited_run_id(dir: &Path) {
    initialised(dir);
    let path = dir.join("run/config.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let line = text.lines().find(|l| l.starts_with("run_id = ")).unwrap().to_string();
    let other = if line.contains("\"00000001\"") { "run_id = \"00000002\"" } else { "run_id = \"00000001\"" };
    std::fs::write(&path, text.replacen(&line, other, 1)).unwrap();
}

/// A run that could be resumed: run.sh checks a checkpoint exists before anything else.
fn resumable(dir: &Path) {
    initialised(dir);
    std::fs::write(dir.join("run/checkpoint.json"), "{}").unwrap();
}

fn nan_policy(dir: &Path) {
    let mut weights = vec![0.0f32; 6664];
    weights[17] = f32::NAN;
    std::fs::write(dir.join("p.f32"), weights.iter().flat_map(|w| w.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
}

fn short_policy(dir: &Path) {
    std::fs::write(dir.join("p.f32"), vec![0u8; 400]).unwrap();
}

/// What went wrong with one row, or None.
fn run_row(row: &Row) -> Option<String> {
    let dir = tempfile::tempdir().unwrap();
    let dir_text = dir.path().to_str().unwrap();
    (row.setup)(dir.path());
    let words: Vec<String> = row.command.split(' ').map(|w| w.replace("{dir}", dir_text)).collect();
    let script = words[0].ends_with(".sh");
    let mut cmd = if script { launch(&words[0]) } else { Command::new(bin(&words[0])) };
    cmd.args(&words[1..]).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    let out = wait_with_timeout(cmd.start(), Duration::from_secs(60));
    let err = stderr(&out);
    let says = row.says.replace("{dir}", dir_text);
    let mut wrong = Vec::new();
    if out.status.code() != Some(row.code) {
        wrong.push(format!("exit {:?}, expected {}", out.status.code(), row.code));
    }
    if !err.contains(&says) {
        wrong.push(format!("stderr does not say {says:?}"));
    }
    // A binary's refusal is one line; run.sh may first report the stale runs it swept.
    if row.code == 2 && !script && err.trim_end().lines().count() != 1 {
        wrong.push("stderr is not one line".to_string());
    }
    if let Some(path) = row.untouched.map(|p| p.replace("{dir}", dir_text)) {
        if Path::new(&path).exists() {
            wrong.push(format!("{path} was made"));
        }
    }
    (!wrong.is_empty()).then(|| format!("{}: `{}`: {}; stderr: {}", row.what, row.command, wrong.join(", "), err.trim_end()))
}

#[test]
fn every_row_exits_with_its_code_and_says_why() {
    let _serial = crate::common::serial();
    let failures: Vec<String> = ROWS.iter().filter_map(run_row).collect();
    assert!(failures.is_empty(), "{} of {} rows failed:\n{}", failures.len(), ROWS.len(), failures.join("\n"));
}

#[test]
fn a_none_field_set_from_the_command_line_reaches_config_toml() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin("evolver"))
        .args(["init", "--env", "ant-maze", "--set", "ddpg.target_action_clip=30", "--run-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let text = std::fs::read_to_string(dir.path().join("config.toml")).unwrap();
    assert!(text.contains("target_action_clip = 30.0"), "{text}");
}
