//! Runs across hosts, on one machine: the joiner is another iceoryx2 domain of the
//! run (its own root and prefix, in its own `XDG_RUNTIME_DIR`, as a second host has),
//! bridged to the run's over Zenoh on loopback TCP (`launch/run.sh --listen`,
//! `launch/join.sh`).

use std::net::{Shutdown, TcpListener, TcpStream};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::common::*;

const RUN_TIMEOUT: Duration = Duration::from_secs(240);
const GENERATIONS: &str = "4";
const SEED: &str = "5";

/// A loopback port no one listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Small and exact: every test run is this one (NS-GA unless `sets` says `--algo`
/// first), with its sims where it says.
fn run_args<'a>(sims: &'a str, sets: &'a [&'a str]) -> Vec<&'a str> {
    let (algo, sets) = match sets {
        ["--algo", algo, rest @ ..] => (*algo, rest),
        _ => ("ns-ga", sets),
    };
    let mut args = vec!["ant-maze", "--algo", algo, "--sims", sims, "--generations", GENERATIONS, "--seed", SEED, "--no-record"];
    for set in sets {
        args.extend(["--set", set]);
    }
    args
}

/// `launch/join.sh` as another host runs it: its own runtime dir (so its own user
/// root), its own directory of the run.
fn join(endpoint: &str, token: &Path, host: &Path, sims: &str) -> Command {
    join_with(endpoint, token, host, sims, "0")
}

fn join_with(endpoint: &str, token: &Path, host: &Path, sims: &str, learners: &str) -> Command {
    let runtime = host.join("runtime");
    std::fs::create_dir_all(&runtime).unwrap();
    std::fs::set_permissions(&runtime, std::fs::Permissions::from_mode(0o700)).unwrap();
    let mut cmd = launch("join.sh");
    cmd.args([endpoint, "--sims", sims, "--learners", learners, "--token"]).arg(token).arg("--dir").arg(host.join("run"));
    cmd.env(RUNTIME_DIR_VAR, &runtime).stdin(Stdio::null());
    cmd
}

/// The run's token as a joiner keeps it: a copy, owner-only.
fn token_copy(run: &ShRun, to: &Path) -> PathBuf {
    let original = run.path().join("join-token");
    for _ in 0..200 {
        if std::fs::metadata(&original).is_ok_and(|m| m.len() > 0) {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let copy = to.join("join-token");
    std::fs::copy(&original, &copy).unwrap_or_else(|e| panic!("{}: {e}; run.sh said: {}", original.display(), run.log("run.log")));
    std::fs::set_permissions(&copy, std::fs::Permissions::from_mode(0o600)).unwrap();
    copy
}

/// NS-RL, small and exact: k = 3 improvements of 20 DDPG steps a generation.
const NS_RL: &[&str] = &["--algo", "ns-rl", "ga.population=8", "ga.elites=2", "rl.k=3", STEADY_PEER_TIMEOUT, "transport.heartbeat_ms=100", "ddpg.steps_per_improvement=20", "ddpg.batch_size=32"];

/// Runs a joiner to its end, then waits for the listening run: both succeed.
fn join_until_done(mut joiner: Command, run: Started, remote: &ShRun) {
    let joined = wait_with_timeout(joiner.stdout(Stdio::null()).stderr(Stdio::piped()).start(), RUN_TIMEOUT);
    let run = wait_with_timeout(run, Duration::from_secs(30));
    assert!(run.status.success(), "run: {}", remote.log("run.log"));
    assert!(joined.status.success(), "join: {}", stderr(&joined));
}

fn assert_same_archive(bridged: &ShRun, reference: &Reference) {
    assert_eq!(read(&bridged.path().join("archive.csv")), reference.archive, "the archive differs from the reference run's");
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// What a local run ended with: what a bridged run of the same seed must equal.
#[derive(Clone)]
struct Reference {
    archive: String,
    metrics: Vec<serde_json::Value>,
}

/// The local run of launch/run.sh `args`, run once per argument list: the tests that
/// compare with the same run share it (they take `serial()` in turn, so none waits
/// on another's).
fn reference(args: &[&str]) -> Reference {
    static RUNS: Mutex<BTreeMap<Vec<String>, Reference>> = Mutex::new(BTreeMap::new());
    let key: Vec<String> = args.iter().map(|a| a.to_string()).collect();
    if let Some(done) = RUNS.lock().unwrap().get(&key) {
        return done.clone();
    }
    let run = ShRun::new();
    let (code, log) = run.run(args, "run.log", RUN_TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    let done = Reference { archive: read(&run.path().join("archive.csv")), metrics: run.metrics() };
    RUNS.lock().unwrap().insert(key, done.clone());
    done
}

/// The NS-GA run every NS-GA test but the longer one compares with: the archive does
/// not depend on the sims' number or the transport's timings.
fn ns_ga_reference() -> Reference {
    reference(&run_args("2", &steady()))
}

/// The NS-RL run with a local learner the bridged learners' runs must equal.
fn ns_rl_reference() -> Reference {
    reference(&[run_args("2", NS_RL), vec!["--learners", "1"]].concat())
}

/// A run that listens, started with launch/run.sh `args` and `--listen`, beside the
/// local run it must equal; a joining host's folder and its copy of the token.
struct Bridged {
    reference: Reference,
    remote: ShRun,
    run: Started,
    endpoint: String,
    host: tempfile::TempDir,
    token: PathBuf,
}

fn bridged(reference: Reference, args: &[&str]) -> Bridged {
    bridged_at(reference, args, &format!("tcp/127.0.0.1:{}", free_port()))
}

/// [`bridged`] listening on `endpoint`.
fn bridged_at(reference: Reference, args: &[&str], endpoint: &str) -> Bridged {
    let remote = ShRun::new();
    let endpoint = endpoint.to_string();
    let args = [args, &["--listen", endpoint.as_str()]].concat();
    let run = remote.spawn(&args, "run.log");
    let host = tempfile::tempdir().unwrap();
    let token = token_copy(&remote, host.path());
    Bridged { reference, remote, run, endpoint, host, token }
}

/// Every sim remote: the run (no sim of its own) and a joined host with two give the
/// archive a local two-sim run of the same seed gives, with exact counts; a joiner
/// without the run's token is refused and changes nothing.
#[test]
fn remote_sims_give_the_archive_of_local_ones_and_a_wrong_token_is_refused() {
    let _serial = serial();
    let Bridged { reference: local, remote, run, endpoint, host, token } = bridged(ns_ga_reference(), &run_args("0", &steady()));

    // A wrong token: refused at the door, the run goes on waiting for sims.
    let wrong = host.path().join("wrong-token");
    std::fs::write(&wrong, "0123456789abcdef0123456789abcdef\n").unwrap();
    std::fs::set_permissions(&wrong, std::fs::Permissions::from_mode(0o600)).unwrap();
    let refused: Output = join(&endpoint, &wrong, &host.path().join("intruder"), "1").output().unwrap();
    assert_eq!(refused.status.code(), Some(1), "{}", stderr(&refused));
    assert!(stderr(&refused).contains("could not join"), "{}", stderr(&refused));
    assert!(remote.metrics().is_empty(), "nothing ran without sims");

    join_until_done(join(&endpoint, &token, host.path(), "2"), run, &remote);
    assert_same_archive(&remote, &local);
    let (m_remote, m_local) = (remote.metrics(), &local.metrics);
    assert_eq!(m_remote.len(), 4);
    for key in ["episodes", "env_steps", "best_goal_distance", "lost_slabs", "reissued_jobs"] {
        assert_eq!(m_remote[3][key], m_local[3][key], "{key}");
    }
    assert_eq!(m_remote[3]["episodes"], 4 * 8);
    // The sims were the joined host's, with ids the run handed out; its log is tracing's.
    let joined_logs = host.path().join("run/logs");
    for sim in ["sim-0", "sim-1"] {
        let log = read(&joined_logs.join(format!("{sim}.log")));
        assert!(log.contains("joined run") && log.contains(" INFO "), "{sim}: {log}");
    }
    // Slabs crossed once each: the run's bridge received every episode.
    let report: serde_json::Value =
        serde_json::from_str(read(&remote.path().join("logs/bridge.log")).lines().rev().find(|l| l.starts_with('{')).expect("bridge report")).unwrap();
    assert_eq!(report["lanes"]["slabs"]["received"], 32, "{report}");
    assert_eq!(report["lanes"]["slabs"]["refused"], 0, "{report}");
    // Each side cleaned its own domain's shared memory (the run's and the joined one's).
    let run_files = format!("nsrl_{}", remote.config().run.run_id);
    let left = shm_with_prefix(&run_files);
    assert!(left.is_empty(), "{left:?}");
}

/// A CA and what it signs for the run's host: `ca.pem`, `cert.pem` (naming
/// `localhost`) and `key.pem` (mode 600) in `dir`.
struct Pki {
    ca: PathBuf,
    cert: PathBuf,
    key: PathBuf,
}

fn pki(dir: &Path) -> Pki {
    std::fs::create_dir_all(dir).unwrap();
    let ca_key = rcgen::KeyPair::generate().unwrap();
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca_params.distinguished_name.push(rcgen::DnType::CommonName, "nsrl test CA");
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let host_key = rcgen::KeyPair::generate().unwrap();
    let host = rcgen::CertificateParams::new(vec!["localhost".to_string()]).unwrap().signed_by(&host_key, &ca, &ca_key).unwrap();
    let pki = Pki { ca: dir.join("ca.pem"), cert: dir.join("cert.pem"), key: dir.join("key.pem") };
    std::fs::write(&pki.ca, ca.pem()).unwrap();
    std::fs::write(&pki.cert, host.pem()).unwrap();
    std::fs::write(&pki.key, host_key.serialize_pem()).unwrap();
    std::fs::set_permissions(&pki.key, std::fs::Permissions::from_mode(0o600)).unwrap();
    pki
}

/// Every sim remote over a TLS link: the archive of a local run, as over TCP; a joiner
/// that trusts another CA (a man in the middle's view of the run) is refused before it
/// gives the token, and the run goes on.
#[test]
fn remote_sims_over_tls_give_the_archive_of_local_ones_and_another_ca_is_refused() {
    let _serial = serial();
    let certs = tempfile::tempdir().unwrap();
    let run_pki = pki(&certs.path().join("run"));
    let other_pki = pki(&certs.path().join("other"));
    let (cert, key) = (run_pki.cert.to_str().unwrap(), run_pki.key.to_str().unwrap());
    let endpoint = format!("tls/localhost:{}", free_port());
    let sets = steady();
    let args = [run_args("0", &sets), vec!["--tls-cert", cert, "--tls-key", key]].concat();
    let Bridged { reference: local, remote, run, endpoint, host, token } = bridged_at(ns_ga_reference(), &args, &endpoint);

    let mut untrusting = join(&endpoint, &token, &host.path().join("other"), "1");
    let refused: Output = untrusting.arg("--tls-ca").arg(&other_pki.ca).output().unwrap();
    assert_eq!(refused.status.code(), Some(1), "{}", stderr(&refused));
    assert!(stderr(&refused).contains("could not join"), "{}", stderr(&refused));
    assert!(remote.metrics().is_empty(), "nothing ran without sims");

    let mut joiner = join(&endpoint, &token, host.path(), "2");
    joiner.arg("--tls-ca").arg(&run_pki.ca);
    join_until_done(joiner, run, &remote);
    assert_same_archive(&remote, &local);
    let m = remote.metrics();
    assert_eq!(m.len(), 4);
    assert_eq!(m[3]["episodes"], 4 * 8);
    // A slab the bridge's subscriber missed under load (safe overflow) is a lost slab
    // whose job is issued again: the archive and the counts stay exact (seen once, with
    // the test suite and two background runs on the 2 cores).
    let (lost, reissued) = (m[3]["lost_slabs"].as_u64().unwrap(), m[3]["reissued_jobs"].as_u64().unwrap());
    assert!(lost <= reissued, "{lost} slabs lost, {reissued} jobs issued again: {:?}", m[3]);
    let said = remote.log("run.log");
    assert!(said.lines().any(|l| l.contains("launch/join.sh tls/") && l.contains("--tls-ca CA.pem")), "the join command names the CA: {said}");
    let bridge_log = read(&remote.path().join("logs/bridge.log"));
    assert!(bridge_log.contains(&format!("listens on {endpoint}")), "{bridge_log}");
}

/// The pid of the bridge launch/join.sh started on `host`.
fn joined_bridge_pid(host: &Path) -> i32 {
    let dir = host.join("run");
    for _ in 0..400 {
        for entry in std::fs::read_dir("/proc").unwrap().flatten() {
            let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else { continue };
            let cmdline = std::fs::read(entry.path().join("cmdline")).unwrap_or_default();
            let args: Vec<String> = cmdline.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
            if args.first().is_some_and(|a| a.ends_with("/bridge")) && args.get(1).is_some_and(|a| a == "join") && args.iter().any(|a| Path::new(a) == dir) {
                return pid;
            }
        }
        std::thread::sleep(Duration::from_millis(25));
    }
    panic!("no bridge joined from {}", host.display());
}

/// kill -9 of a joined host's bridge mid-run: its sim is a dead member, its jobs go
/// to the run's own sim, and the run ends with the archive and counts of an
/// undisturbed one.
#[test]
fn a_joined_bridge_killed_mid_run_loses_its_sims_and_nothing_else() {
    let _serial = serial();
    // Quick to notice the lost host, slow enough that a busy machine's stall is not one.
    let sets = ["ga.population=8", "ga.elites=2", "transport.peer_timeout_ms=3000", "transport.heartbeat_ms=100"];
    let Bridged { reference: undisturbed, remote, run, endpoint, host, token } = bridged(ns_ga_reference(), &run_args("1", &sets));
    let joined = join(&endpoint, &token, host.path(), "1").stdout(Stdio::null()).stderr(Stdio::piped()).start();
    let bridge = joined_bridge_pid(host.path());
    remote.wait_metrics("generation 1", RUN_TIMEOUT, |m| !m.is_empty());
    // SAFETY: kill(2) of the bridge process found above.
    assert_eq!(unsafe { libc::kill(bridge, libc::SIGKILL) }, 0);

    let run = wait_with_timeout(run, RUN_TIMEOUT);
    assert!(run.status.success(), "run: {}", remote.log("run.log"));
    // The joined sim leaves on its own once the run is silent for the peer timeout.
    let joined = wait_with_timeout(joined, Duration::from_secs(60));
    assert!(joined.status.code().is_some(), "join.sh: {}", stderr(&joined));

    assert_same_archive(&remote, &undisturbed);
    let m = remote.metrics();
    assert_eq!(m.len(), 4);
    assert_eq!(m[3]["episodes"], 4 * 8, "{:?}", m[3]);
    assert_eq!(m[3]["sims"], 1, "the joined sim was dropped: {:?}", m[3]);
    let evolver = remote.process_log("evolver.log");
    assert!(evolver.contains("sim 1 attached") && evolver.contains("sim 1 left"), "{evolver}");
}

/// NS-RL with its learner on the joined host and its sims on the run's: the first
/// generation waits for the learner (--remote-learners), which then sees every
/// episode through the bridge, so the run equals a local one with learner 0 (the
/// joined learner gets id 0 from the run: the same critic seed).
#[test]
fn a_learner_behind_the_bridge_gives_the_archive_of_a_local_one() {
    let _serial = serial();
    let Bridged { reference: local, remote, run, endpoint, host, token } = bridged(ns_rl_reference(), &[run_args("2", NS_RL), vec!["--learners", "0", "--remote-learners", "1"]].concat());
    let said = wait_for_text(&remote.parent().join("run.log"), "launch/join.sh", Duration::from_secs(30));
    assert!(said.lines().any(|l| l.contains("launch/join.sh") && l.ends_with("--learners 1")), "the join command names the learners: {said}");

    join_until_done(join_with(&endpoint, &token, host.path(), "0", "1"), run, &remote);
    assert_same_archive(&remote, &local);
    let (m_remote, m_local) = (remote.metrics(), &local.metrics);
    assert_eq!(m_remote.len(), 4);
    for g in 0..4 {
        for key in ["episodes", "env_steps", "best_goal_distance", "k_novelty_before", "k_novelty_after", "replaced", "critic_loss", "replay_size", "lost_slabs", "reissued_jobs"] {
            assert_eq!(m_remote[g][key], m_local[g][key], "generation {g}: {key}");
        }
        assert_eq!(m_remote[g]["learners"], 1, "generation {g}");
    }
    assert_eq!(m_remote[3]["episodes"], 4 * (8 + 3));
    // The learner was the joined host's and lost nothing on the way.
    let learner = read(&host.path().join("run/logs/learner-0.log"));
    let summary: serde_json::Value = serde_json::from_str(learner.lines().rev().find(|l| l.starts_with('{')).unwrap_or_else(|| panic!("learner summary: {learner}"))).unwrap();
    for key in ["lost_slabs", "missing_episodes", "bad_slabs", "bad_jobs"] {
        assert_eq!(summary[key], 0, "{key}: {summary}");
    }
    assert_eq!(summary["jobs_done"], 4 * 3, "{summary}");
}

/// The network between a joined host and the run's: a TCP relay from a loopback port
/// of its own to the run's. [`Network::cut`] breaks every connection through it and
/// refuses new ones (as a lost link does) until [`Network::restore`].
struct Network {
    port: u16,
    down: Arc<AtomicBool>,
    open: Arc<Mutex<Vec<TcpStream>>>,
}

impl Network {
    fn to(run_port: u16) -> Network {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let (down, open) = (Arc::new(AtomicBool::new(false)), Arc::new(Mutex::new(Vec::new())));
        let (down_in, open_in) = (down.clone(), open.clone());
        std::thread::spawn(move || {
            for joiner in listener.incoming().flatten() {
                let Ok(run) = TcpStream::connect(("127.0.0.1", run_port)) else { continue };
                if down_in.load(Ordering::SeqCst) {
                    continue; // both dropped: the connection closes at once
                }
                let mut open = open_in.lock().unwrap();
                for (from, to) in [(&joiner, &run), (&run, &joiner)] {
                    let (mut from, mut to) = (from.try_clone().unwrap(), to.try_clone().unwrap());
                    std::thread::spawn(move || {
                        let _ = std::io::copy(&mut from, &mut to);
                        let _ = to.shutdown(Shutdown::Both);
                    });
                }
                open.extend([joiner, run]);
            }
        });
        Network { port, down, open }
    }

    fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.port)
    }

    fn cut(&self) {
        self.down.store(true, Ordering::SeqCst);
        for stream in self.open.lock().unwrap().drain(..) {
            let _ = stream.shutdown(Shutdown::Both);
        }
    }

    fn restore(&self) {
        self.down.store(false, Ordering::SeqCst);
    }
}

/// A joined host that loses the network for longer than the peer timeout (but less
/// than `transport.evolver_grace_ms`): the run drops its sim and re-issues its jobs to
/// its own; the joined sim waits, heartbeating; when the network is back Zenoh
/// reconnects and the sim is taken back. The run ends with the archive and counts
/// of an undisturbed one.
#[test]
fn a_joined_host_that_loses_the_network_comes_back() {
    let _serial = serial();
    let sets = ["ga.population=8", "ga.elites=2", "transport.peer_timeout_ms=3000", "transport.heartbeat_ms=100"];
    let longer = ["--generations", "12"];
    let args = [run_args("1", &sets), longer.to_vec()].concat();
    let Bridged { reference: undisturbed, remote, run, endpoint, host, token } = bridged(reference(&args), &args);
    let run_port: u16 = endpoint.rsplit(':').next().unwrap().parse().unwrap();
    let network = Network::to(run_port);
    let joined = join(&network.endpoint(), &token, host.path(), "1").stdout(Stdio::null()).stderr(Stdio::piped()).start();
    remote.wait_metrics("generation 1", RUN_TIMEOUT, |m| m.len() >= 2 && m.last().unwrap()["sims"] == 2);

    network.cut();
    let evolver_log = remote.path().join("logs/evolver.log");
    wait_for_text(&evolver_log, "sim 1 left", Duration::from_secs(30));
    let sim_log = host.path().join("run/logs/sim-1.log");
    wait_for_text(&sim_log, "waiting up to", Duration::from_secs(30));
    network.restore();
    wait_for_text(&sim_log, "the evolver is back", Duration::from_secs(60));

    let run = wait_with_timeout(run, RUN_TIMEOUT);
    assert!(run.status.success(), "run: {}", remote.log("run.log"));
    let joined = wait_with_timeout(joined, Duration::from_secs(60));
    assert!(joined.status.success(), "join.sh: {}", stderr(&joined));

    assert_same_archive(&remote, &undisturbed);
    let m = remote.metrics();
    assert_eq!(m.len(), 12);
    assert_eq!(m[11]["episodes"], 12 * 8, "{:?}", m[11]);
    let evolver = remote.process_log("evolver.log");
    assert_eq!(evolver.matches("sim 1 attached").count(), 2, "attached, lost, attached again: {evolver}");
}

/// Two joined hosts, one with every sim and one with the learner: the learner's
/// slabs come from the other joined host, relayed by the run's bridge (a Zenoh
/// router), and the run equals a local one.
#[test]
fn a_joined_learner_learns_from_another_joined_hosts_sims() {
    let _serial = serial();
    let Bridged { reference: local, remote, run, endpoint, host, token } = bridged(ns_rl_reference(), &[run_args("0", NS_RL), vec!["--learners", "0", "--remote-learners", "1"]].concat());
    let learner_host = tempfile::tempdir().unwrap();
    let learner = join_with(&endpoint, &token, learner_host.path(), "0", "1").stdout(Stdio::null()).stderr(Stdio::piped()).start();
    let sims = wait_with_timeout(join(&endpoint, &token, host.path(), "2").stdout(Stdio::null()).stderr(Stdio::piped()).start(), RUN_TIMEOUT);
    let run = wait_with_timeout(run, Duration::from_secs(30));
    assert!(run.status.success(), "run: {}", remote.log("run.log"));
    assert!(sims.status.success(), "sims' join: {}", stderr(&sims));
    let learner = wait_with_timeout(learner, Duration::from_secs(30));
    assert!(learner.status.success(), "learner's join: {}", stderr(&learner));

    let log = read(&learner_host.path().join("run/logs/learner-0.log"));
    let summary: serde_json::Value = serde_json::from_str(log.lines().rev().find(|l| l.starts_with('{')).unwrap_or_else(|| panic!("learner summary: {log}"))).unwrap();
    assert_eq!(summary["missing_episodes"], 0, "{summary}");
    assert_eq!(summary["slabs"], 4 * (8 + 3), "every episode reached the learner once: {summary}");
    assert_same_archive(&remote, &local);
    let (m_remote, m_local) = (remote.metrics(), &local.metrics);
    for key in ["episodes", "env_steps", "k_novelty_after", "critic_loss", "replay_size"] {
        assert_eq!(m_remote[3][key], m_local[3][key], "{key}");
    }
}

/// A learner that joins an NS-RL run already going from another host warms its
/// replay from the run's recording, copied by its bridge, and takes the rest live:
/// it ends holding every episode the run's own learner holds, none missing.
#[test]
fn a_learner_joining_a_running_run_from_another_host_warms_up_from_the_recording() {
    let _serial = serial();
    let remote = ShRun::new();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut args = vec!["ant-maze", "--algo", "ns-rl", "--sims", "2", "--learners", "1", "--generations", "8", "--seed", SEED, "--listen", endpoint.as_str()];
    for set in &NS_RL[2..] {
        args.extend(["--set", set]);
    }
    let run = remote.spawn(&args, "run.log");
    let host = tempfile::tempdir().unwrap();
    let token = token_copy(&remote, host.path());
    // Late enough that the recorder has ended chunks with the first generations' slabs.
    remote.wait_metrics("generation 2", RUN_TIMEOUT, |m| m.len() >= 3);
    let joined = join_with(&endpoint, &token, host.path(), "0", "1").stdout(Stdio::null()).stderr(Stdio::piped()).start();
    let run = wait_with_timeout(run, RUN_TIMEOUT);
    assert!(run.status.success(), "run: {}", remote.log("run.log"));
    let joined = wait_with_timeout(joined, Duration::from_secs(60));
    assert!(joined.status.success(), "join: {}", stderr(&joined));

    let summary = |log: &str| -> serde_json::Value {
        serde_json::from_str(log.lines().rev().find(|l| l.starts_with('{')).unwrap_or_else(|| panic!("learner summary: {log}"))).unwrap()
    };
    let joined_log = read(&host.path().join("run/logs/learner-1.log"));
    assert!(joined_log.contains("warmed the replay from 1 recording(s)"), "{joined_log}");
    let (own, joined) = (summary(&remote.process_log("learner-0.log")), summary(&joined_log));
    assert_eq!(joined["missing_episodes"], 0, "{joined}");
    assert!(joined["already_recorded"].as_u64().unwrap() + joined["slabs"].as_u64().unwrap() > 0, "{joined}");
    for key in ["transitions", "replay"] {
        assert_eq!(joined[key], own[key], "{key}: joined {joined}, the run's own {own}");
    }
    assert!(remote.metrics().last().unwrap()["learners"] == 2, "the joined learner was attached at the end: {:?}", remote.metrics().last());
}
