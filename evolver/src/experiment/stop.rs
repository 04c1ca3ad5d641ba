//! Stop requests of the experiment process: SIGINT, SIGTERM and SIGHUP are recorded
//! (the runner passes them on to the cells' run.sh, which checkpoint and end), never
//! acted on in the handler. SIGHUP stays ignored when it was on entry (nohup): the
//! grid was asked to outlive its terminal.

use std::sync::atomic::{AtomicI32, Ordering};

/// The last stop signal received; 0 for none.
static REQUESTED: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(signal: libc::c_int) {
    REQUESTED.store(signal, Ordering::Relaxed);
}

/// Installs the handlers. A handled signal is back to its default action in every
/// process this one starts, so each run.sh can trap it.
pub fn install() {
    // SAFETY: sigaction with a handler that only stores to an atomic.
    unsafe {
        for signal in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
            let mut current: libc::sigaction = std::mem::zeroed();
            if signal == libc::SIGHUP && libc::sigaction(signal, std::ptr::null(), &mut current) == 0 && current.sa_sigaction == libc::SIG_IGN {
                continue;
            }
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut());
        }
    }
}

/// The stop signal received, if any.
pub fn requested() -> Option<i32> {
    match REQUESTED.load(Ordering::Relaxed) {
        0 => None,
        signal => Some(signal),
    }
}

/// Sends `signal` to process `pid` (a child of this process that has not been waited for).
pub fn send(pid: u32, signal: i32) -> std::io::Result<()> {
    let pid = libc::pid_t::try_from(pid).map_err(|_| std::io::Error::other("pid out of range"))?;
    // SAFETY: plain kill(2).
    if unsafe { libc::kill(pid, signal) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}
