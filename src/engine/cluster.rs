//! A cluster's connections, made with a deadline, and the loss of a peer during the run.
//!
//! Timely's own set-up retries a missing peer forever, and a peer lost mid-run makes its
//! communication threads panic ("timely communication error: …"), the workers after them
//! ("MergeQueue poisoned"). Here the sockets are made by thermoflow (timely's handshake: the
//! process with the higher index connects and sends its index) within `--join-timeout`, and a
//! panic hook turns the first communication failure into one line naming the lost process,
//! and an exit with [`PEER_LOST_EXIT`]. What the process had put in place stays (every file is
//! renamed into place whole); the next run on the directory finds it by its lineage and removes
//! the temporary files of the lost run.
use crate::error::{Error, Result};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};
use timely::communication::allocator::zero_copy::initialize::initialize_networking_from_sockets;
use timely::communication::allocator::ProcessBuilder;
use timely::communication::{AllocatorBuilder, Hooks};

/// The exit code of a process whose peer did not join or was lost.
pub const PEER_LOST_EXIT: u8 = 6;

/// Scans whose partitions this process has put in place, for the message on a loss.
static SCANS_WRITTEN: AtomicUsize = AtomicUsize::new(0);
/// Set once a loss has been reported: the panics that follow it are not news.
static LOST: AtomicBool = AtomicBool::new(false);

/// Counts a scan whose partition is in place.
pub(crate) fn scan_written() {
    SCANS_WRITTEN.fetch_add(1, Ordering::Relaxed);
}

/// Timely's allocators for this process of a cluster: the sockets to every other process
/// made within `timeout`, and the hook that reports a lost peer installed.
pub(crate) fn allocators(
    addresses: &[String],
    me: usize,
    workers: usize,
    timeout: Duration,
) -> Result<(Vec<AllocatorBuilder>, Box<dyn std::any::Any + Send>)> {
    let sockets = connect(addresses, me, timeout)?;
    install_loss_hook(addresses.to_vec(), me);
    let hooks = Hooks::default();
    let local = ProcessBuilder::new_typed_vector(workers, hooks.refill.clone(), hooks.spill.clone());
    let (builders, guard) = initialize_networking_from_sockets(local, sockets, me, workers, hooks)
        .map_err(|e| Error::Internal(format!("cluster communication: {e}")))?;
    Ok((builders.into_iter().map(AllocatorBuilder::Tcp).collect(), Box::new(guard)))
}

fn resolve(address: &str) -> Option<SocketAddr> {
    address.to_socket_addrs().ok()?.next()
}

/// One socket per other process (None at `me`): to each lower index this process connects
/// and sends its index (a big-endian u64, timely's handshake); from each higher one it
/// accepts. Fails naming the first process that has not joined by the deadline.
fn connect(addresses: &[String], me: usize, timeout: Duration) -> Result<Vec<Option<TcpStream>>> {
    let deadline = Instant::now() + timeout;
    let peer = |process: usize, cause: String| Error::Peer { process, address: addresses[process].clone(), cause };
    let n = addresses.len();
    // Listen first, so that higher processes can connect while this one connects to lower ones.
    let listener = if me + 1 < n {
        let l = TcpListener::bind(&addresses[me]).map_err(|e| peer(me, format!("cannot listen (this process): {e}")))?;
        l.set_nonblocking(true).map_err(|e| peer(me, format!("cannot listen (this process): {e}")))?;
        Some(l)
    } else {
        None
    };
    let mut sockets: Vec<Option<TcpStream>> = (0..n).map(|_| None).collect();
    for (process, slot) in sockets.iter_mut().enumerate().take(me) {
        let addr = resolve(&addresses[process]).ok_or_else(|| peer(process, "is not an address this machine resolves".into()))?;
        let stream = loop {
            match TcpStream::connect_timeout(&addr, Duration::from_secs(1)) {
                Ok(s) => break s,
                Err(e) if Instant::now() >= deadline => {
                    return Err(peer(process, format!("did not join within {:.0} s ({e})", timeout.as_secs_f64())));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(100)),
            }
        };
        let mut s = stream;
        s.set_nodelay(true)
            .and_then(|_| s.write_all(&(me as u64).to_be_bytes()))
            .map_err(|e| peer(process, format!("lost while joining: {e}")))?;
        *slot = Some(s);
    }
    if let Some(listener) = listener {
        while let Some(missing) = (me + 1..n).find(|&p| sockets[p].is_none()) {
            match listener.accept() {
                Ok((mut s, _)) => {
                    // A connection that does not say who it is within a second is not a peer.
                    let mut id = [0u8; 8];
                    let told = s
                        .set_nonblocking(false)
                        .and_then(|_| s.set_read_timeout(Some(Duration::from_secs(1))))
                        .and_then(|_| s.read_exact(&mut id))
                        .and_then(|_| s.set_read_timeout(None))
                        .and_then(|_| s.set_nodelay(true));
                    let index = u64::from_be_bytes(id) as usize;
                    if told.is_ok() && (me + 1..n).contains(&index) && sockets[index].is_none() {
                        sockets[index] = Some(s);
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if Instant::now() >= deadline {
                        return Err(peer(missing, format!("did not join within {:.0} s", timeout.as_secs_f64())));
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => return Err(peer(me, format!("cannot accept connections (this process): {e}"))),
            }
        }
    }
    Ok(sockets)
}

/// The panic hook of a cluster process: the first failure of a communication thread
/// (`timely:recv-N` / `timely:send-N`, N the other process) prints one line and ends the
/// process with [`PEER_LOST_EXIT`]; panics elsewhere go to the hook that was there before.
fn install_loss_hook(addresses: Vec<String>, me: usize) {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        let thread = std::thread::current();
        let peer = thread
            .name()
            .and_then(|n| n.strip_prefix("timely:recv-").or_else(|| n.strip_prefix("timely:send-")))
            .and_then(|i| i.parse::<usize>().ok())
            .filter(|p| *p < addresses.len());
        match peer {
            Some(p) if message.starts_with("timely communication error") => {
                if !LOST.swap(true, Ordering::SeqCst) {
                    let cause = message.rsplit(": ").next().unwrap_or(message);
                    let written = SCANS_WRITTEN.load(Ordering::Relaxed);
                    eprintln!(
                        "error: process {p} ({}) was lost ({cause}); process {me} had put {written} scans in place, which stay; \
                         rerun the same command to finish",
                        addresses[p]
                    );
                }
                std::process::exit(PEER_LOST_EXIT as i32);
            }
            _ if LOST.load(Ordering::SeqCst) => {}
            _ => previous(info),
        }
    }));
}
