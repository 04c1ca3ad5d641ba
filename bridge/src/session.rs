//! The Zenoh session of a bridge and what a joiner must present. Nothing listens
//! unless the run was started with `--listen`; a listening bridge accepts only peers
//! that give the run's token (Zenoh's user/password authentication, the token as the
//! password of user [`JOIN_USER`]); multicast scouting and gossip are off, so a
//! bridge meets only the endpoints it was given. On a `tls/` endpoint the link is TLS as
//! well: the listening bridge shows a certificate, and a joiner checks it against the
//! CA it was given (and that it names the host it connects to) before it sends the token.

use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use shared::cli::{bad_input, OrBadInput};
use zenoh::{Config, Session, Wait};

/// The run's join token, in its run directory, readable by its owner only.
pub const TOKEN_FILE: &str = "join-token";
/// Zenoh's user/password dictionary of a listening bridge (owner only).
const USERS_FILE: &str = "join-users";
/// The user name every joiner authenticates as; the token is the secret.
pub const JOIN_USER: &str = "nsrl";
/// How long a joiner tries to reach the run before it gives up.
pub const CONNECT_TIMEOUT_MS: u64 = 10_000;
/// Hex digits of a token: 128 random bits.
const TOKEN_HEX: usize = 32;

fn insert(config: &mut Config, key: &str, json5: &str) -> anyhow::Result<()> {
    config.insert_json5(key, json5).map_err(|e| anyhow::anyhow!("zenoh config {key} = {json5}: {e}"))
}

/// A peer that meets only the endpoints it is given.
fn base_config() -> anyhow::Result<Config> {
    let mut config = Config::default();
    insert(&mut config, "mode", r#""peer""#)?;
    insert(&mut config, "scouting/multicast/enabled", "false")?;
    insert(&mut config, "scouting/gossip/enabled", "false")?;
    Ok(config)
}

/// The run's token: made (owner-only) on the first `--listen`, the same afterwards,
/// so a resumed run takes the joiners it had.
pub fn token_of_run(run_dir: &Path) -> anyhow::Result<String> {
    let path = run_dir.join(TOKEN_FILE);
    if !path.exists() {
        let token: String = (0..TOKEN_HEX / 8).map(|_| format!("{:08x}", rand::random::<u32>())).collect();
        write_private(&path, format!("{token}\n").as_bytes())?;
    }
    read_token(&path)
}

/// A token file as `--token` gives it: one line of hex digits, not readable by others.
pub fn read_token(path: &Path) -> anyhow::Result<String> {
    owner_only(path, "the token")?;
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read the token {}", path.display())).or_bad_input()?;
    let token = text.trim();
    if token.len() != TOKEN_HEX || !token.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(bad_input(format!("{} does not hold a join token ({TOKEN_HEX} hex digits)", path.display())));
    }
    Ok(token.to_string())
}

/// A secret's file (`what` names it in the error): there, and readable by its owner only.
fn owner_only(path: &Path, what: &str) -> anyhow::Result<()> {
    let meta = std::fs::metadata(path).with_context(|| format!("cannot read {what} {}", path.display())).or_bad_input()?;
    if meta.permissions().mode() & 0o077 != 0 {
        return Err(bad_input(format!("{} is readable by others (mode {:o}): chmod 600 it", path.display(), meta.permissions().mode() & 0o777)));
    }
    Ok(())
}

/// Whether a Zenoh endpoint is TLS's.
fn is_tls(endpoint: &str) -> bool {
    endpoint.starts_with("tls/")
}

/// The files of a TLS link, `(flag, file)` as the command line gave them: every one on a
/// `tls/` endpoint, none on another; each a readable file (made absolute, as Zenoh opens
/// them later). `private` marks a private key, which must be its owner's only.
fn tls_files(endpoint: &str, given: &[(&str, Option<&Path>, bool)]) -> anyhow::Result<Vec<PathBuf>> {
    if !is_tls(endpoint) {
        if let Some((flag, ..)) = given.iter().find(|(_, file, _)| file.is_some()) {
            return Err(bad_input(format!("{flag} is for tls/ endpoints, and {endpoint} is not one")));
        }
        return Ok(Vec::new());
    }
    let missing: Vec<&str> = given.iter().filter(|(_, file, _)| file.is_none()).map(|(flag, ..)| *flag).collect();
    if !missing.is_empty() {
        return Err(bad_input(format!("a tls/ endpoint needs {}", missing.join(" and "))));
    }
    given
        .iter()
        .map(|&(flag, file, private)| {
            let file = file.expect("checked above");
            if private {
                owner_only(file, flag)?;
            }
            std::fs::File::open(file).and_then(|_| file.canonicalize()).with_context(|| format!("cannot read {flag} {}", file.display())).or_bad_input()
        })
        .collect()
}

/// What a listening bridge shows on a `tls/` endpoint: its certificate chain (PEM,
/// naming the host joiners connect to) and its private key (PEM, owner-only).
pub struct Identity {
    certificate: PathBuf,
    private_key: PathBuf,
}

impl Identity {
    /// The identity `endpoint` needs from the files given: None on a `tcp/` endpoint.
    pub fn for_endpoint(endpoint: &str, certificate: Option<&Path>, private_key: Option<&Path>) -> anyhow::Result<Option<Identity>> {
        Ok(match tls_files(endpoint, &[("--tls-cert", certificate, false), ("--tls-key", private_key, true)])?.as_slice() {
            [certificate, private_key] => Some(Identity { certificate: certificate.clone(), private_key: private_key.clone() }),
            _ => None,
        })
    }
}

/// The CA (PEM) a joiner checks the run's certificate against on a `tls/` endpoint.
pub struct TrustedCa(PathBuf);

impl TrustedCa {
    /// The CA `endpoint` needs from the file given: None on a `tcp/` endpoint.
    pub fn for_endpoint(endpoint: &str, ca: Option<&Path>) -> anyhow::Result<Option<TrustedCa>> {
        Ok(tls_files(endpoint, &[("--tls-ca", ca, false)])?.pop().map(TrustedCa))
    }
}

fn write_private(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    // An existing file keeps its mode: make sure it is the owner's only.
    file.set_permissions(std::fs::Permissions::from_mode(0o600))?;
    file.write_all(bytes).with_context(|| format!("cannot write {}", path.display()))
}

/// The session of the run's own bridge: listens on `endpoint`, takes peers that
/// give `token`; on a `tls/` endpoint, showing `identity`.
pub fn listen(run_dir: &Path, endpoint: &str, token: &str, identity: Option<&Identity>) -> anyhow::Result<Session> {
    let users: PathBuf = run_dir.join(USERS_FILE);
    write_private(&users, format!("{JOIN_USER}:{token}\n").as_bytes())?;
    let mut config = base_config()?;
    if let Some(Identity { certificate, private_key }) = identity {
        insert(&mut config, "transport/link/tls/listen_certificate", &serde_json::to_string(certificate)?)?;
        insert(&mut config, "transport/link/tls/listen_private_key", &serde_json::to_string(private_key)?)?;
    }
    // A router relays between the joined hosts (their slabs to each other's learners),
    // which, with gossip off, know only the run's host.
    insert(&mut config, "mode", r#""router""#)?;
    insert(&mut config, "listen/endpoints", &serde_json::to_string(&[endpoint])?)?;
    insert(&mut config, "transport/auth/usrpwd/dictionary_file", &serde_json::to_string(&users)?)?;
    zenoh::open(config).wait().map_err(|e| anyhow::anyhow!("cannot listen on {endpoint}: {e}"))
}

/// Asks the run's bridge the Zenoh query `key` with `payload`: its answer, None when
/// no answer came within `timeout`, or an error saying why the run refused.
pub fn ask(session: &Session, key: &str, payload: Vec<u8>, timeout: Duration) -> anyhow::Result<Option<Vec<u8>>> {
    let replies = session.get(key).payload(payload).timeout(timeout).wait().map_err(|e| anyhow::anyhow!("cannot ask the run ({key}): {e}"))?;
    let Ok(reply) = replies.recv() else { return Ok(None) };
    match reply.result() {
        Ok(sample) => Ok(Some(sample.payload().to_bytes().to_vec())),
        Err(e) => Err(anyhow::anyhow!("the run refused: {}", String::from_utf8_lossy(&e.payload().to_bytes()))),
    }
}

/// The session of a joining host's bridge: connects to `endpoint` with `token`, and
/// fails (rather than retrying for ever) when the run cannot be reached or refuses it.
/// On a `tls/` endpoint, the run's certificate must be signed by `ca` and name the
/// endpoint's host, or the token is never sent.
pub fn join(endpoint: &str, token: &str, ca: Option<&TrustedCa>) -> anyhow::Result<Session> {
    let mut config = base_config()?;
    if let Some(TrustedCa(ca)) = ca {
        insert(&mut config, "transport/link/tls/root_ca_certificate", &serde_json::to_string(ca)?)?;
    }
    // A client of the run's router: it listens on nothing and the router routes all
    // its traffic (to the run's host and to the other joined hosts).
    insert(&mut config, "mode", r#""client""#)?;
    insert(&mut config, "connect/endpoints", &serde_json::to_string(&[endpoint])?)?;
    insert(&mut config, "listen/endpoints", "[]")?;
    insert(&mut config, "connect/timeout_ms", &CONNECT_TIMEOUT_MS.to_string())?;
    insert(&mut config, "connect/exit_on_failure", "true")?;
    insert(&mut config, "transport/auth/usrpwd/user", &serde_json::to_string(JOIN_USER)?)?;
    insert(&mut config, "transport/auth/usrpwd/password", &serde_json::to_string(token)?)?;
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot join the run at {endpoint} (unreachable, or it refused the token): {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_keeps_its_token_and_others_cannot_read_it() {
        let dir = tempfile::tempdir().unwrap();
        let token = token_of_run(dir.path()).unwrap();
        assert_eq!(token.len(), TOKEN_HEX);
        assert_eq!(token_of_run(dir.path()).unwrap(), token);
        let path = dir.path().join(TOKEN_FILE);
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(read_token(&path).unwrap_err().to_string().contains("readable by others"));
        std::fs::write(&path, "not a token\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(shared::cli::is_bad_input(&read_token(&path).unwrap_err()));
    }

    /// A listener's files as the command line gives them.
    fn listener_files(endpoint: &str, cert: Option<&Path>, key: Option<&Path>) -> anyhow::Result<Vec<PathBuf>> {
        tls_files(endpoint, &[("--tls-cert", cert, false), ("--tls-key", key, true)])
    }

    /// Why `listener_files` refuses them: bad input, the one-line reason.
    fn refused(endpoint: &str, cert: Option<&Path>, key: Option<&Path>) -> String {
        let e = listener_files(endpoint, cert, key).unwrap_err();
        assert!(shared::cli::is_bad_input(&e), "{e:#}");
        format!("{e:#}")
    }

    #[test]
    fn a_tls_endpoint_takes_its_files_and_a_tcp_one_none() {
        let dir = tempfile::tempdir().unwrap();
        let (cert, key, none) = (dir.path().join("cert.pem"), dir.path().join("key.pem"), dir.path().join("none.pem"));
        std::fs::write(&cert, "certificate").unwrap();
        write_private(&key, b"key").unwrap();
        let tls = "tls/localhost:7447";

        assert_eq!(listener_files(tls, Some(&cert), Some(&key)).unwrap(), [cert.canonicalize().unwrap(), key.canonicalize().unwrap()]);
        assert!(listener_files("tcp/localhost:7447", None, None).unwrap().is_empty());
        assert!(refused(tls, Some(&cert), None).contains("needs --tls-key"));
        assert!(refused(tls, None, None).contains("needs --tls-cert and --tls-key"));
        assert!(refused("tcp/localhost:7447", Some(&cert), None).contains("--tls-cert is for tls/ endpoints"));
        assert!(refused(tls, Some(&none), Some(&key)).contains("cannot read --tls-cert"));
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o640)).unwrap();
        assert!(refused(tls, Some(&cert), Some(&key)).contains("readable by others"));
    }
}
