//! The companion side's MAVLink link: the `--connect` address forms, a connection read on its
//! own thread into a channel (so the control loop waits with a timeout and notices a silent
//! link), our own sequence numbers, and link statistics (messages lost by the senders'
//! sequence numbers, round-trip time by TIMESYNC).

use std::collections::HashMap;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::{MavConnection, MavHeader};

use crate::{FlightError, MavMessage};

/// Turns a `--connect` address into rust-mavlink's form: `udpin:HOST:PORT` (listen, answer
/// whoever sends), `udpout:HOST:PORT` (send to), `tcp:HOST:PORT` (connect to) and
/// `serial:DEVICE:BAUD`.
pub fn mavlink_address(s: &str) -> Result<String, FlightError> {
    let bad = |why: &str| FlightError::invalid("--connect", format!("{s:?}: {why} (expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD)"));
    let (scheme, rest) = s.split_once(':').ok_or_else(|| bad("no scheme"))?;
    let (host, port) = rest.rsplit_once(':').ok_or_else(|| bad("no port or baud rate"))?;
    if host.is_empty() {
        return Err(bad("no host or device"));
    }
    match scheme {
        "udpin" | "udpout" | "tcp" => {
            port.parse::<u16>().ok().filter(|p| *p > 0).ok_or_else(|| bad("the port must be 1-65535"))?;
            Ok(match scheme {
                "tcp" => format!("tcpout:{host}:{port}"),
                _ => s.to_string(),
            })
        }
        "serial" => {
            port.parse::<u32>().ok().filter(|b| (1200..=4_000_000).contains(b)).ok_or_else(|| bad("the baud rate must be 1200-4000000"))?;
            Ok(s.to_string())
        }
        _ => Err(bad("unknown scheme")),
    }
}

/// A received message with the wall time it arrived.
pub type Received = (MavHeader, MavMessage, Instant);

/// Link statistics.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LinkStats {
    /// Messages received.
    pub received: u64,
    /// Messages the senders' sequence numbers say were lost on the way.
    pub lost: u64,
    /// Messages sent.
    pub sent: u64,
    /// The last TIMESYNC round trip, in ms.
    pub rtt_ms: Option<f64>,
}

/// An open MAVLink link.
pub struct Link {
    conn: Arc<mavlink::Connection<MavMessage>>,
    rx: Receiver<Received>,
    header: MavHeader,
    seq: AtomicU8,
    last_seq: HashMap<(u32, u8), u8>,
    /// Statistics so far.
    pub stats: LinkStats,
    started: Instant,
    reader_error: Arc<Mutex<Option<String>>>,
}

impl Link {
    /// Opens `address` (a `--connect` form) as system `sysid`, component `compid`.
    pub fn open(address: &str, sysid: u8, compid: u8) -> Result<Link, FlightError> {
        let addr = mavlink_address(address)?;
        let mut conn = mavlink::connect::<MavMessage>(&addr).map_err(|e| FlightError::Link(format!("{address}: {e}")))?;
        conn.set_protocol_version(mavlink::MavlinkVersion::V2);
        let conn = Arc::new(conn);
        let (tx, rx) = channel();
        let reader = conn.clone();
        let reader_error = Arc::new(Mutex::new(None));
        let err = reader_error.clone();
        std::thread::Builder::new()
            .name("mavlink-reader".into())
            .spawn(move || {
                loop {
                    match reader.recv() {
                        Ok((h, m)) => {
                            if tx.send((h, m, Instant::now())).is_err() {
                                return;
                            }
                        }
                        // A frame of a message this dialect lacks, or a bad CRC: skip it.
                        Err(mavlink::error::MessageReadError::Parse(_)) => continue,
                        Err(e) => {
                            *err.lock().unwrap_or_else(|p| p.into_inner()) = Some(e.to_string());
                            return;
                        }
                    }
                }
            })
            .map_err(|e| FlightError::Link(format!("reader thread: {e}")))?;
        let header = MavHeader { system_id: sysid as u32, component_id: compid, sequence: 0 };
        Ok(Link { conn, rx, header, seq: AtomicU8::new(0), last_seq: HashMap::new(), stats: LinkStats::default(), started: Instant::now(), reader_error })
    }

    /// Sends one message.
    pub fn send(&mut self, msg: &MavMessage) -> Result<(), FlightError> {
        let header = MavHeader { sequence: self.seq.fetch_add(1, Ordering::Relaxed), ..self.header };
        self.stats.sent += 1;
        match self.conn.send(&header, msg) {
            Ok(_) => Ok(()),
            // A UDP listener with no peer yet has nowhere to send: not an error.
            Err(mavlink::error::MessageWriteError::Io(e)) if e.kind() == std::io::ErrorKind::NotConnected => Ok(()),
            Err(e) => Err(FlightError::Link(format!("send: {e}"))),
        }
    }

    /// The next message, waiting at most `timeout`; `Ok(None)` on timeout.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, FlightError> {
        match self.rx.recv_timeout(timeout) {
            Ok(r) => {
                self.count(&r.0);
                if let MavMessage::TIMESYNC(t) = &r.1
                    && t.tc1 != 0
                    && t.ts1 > 0
                {
                    let now = self.started.elapsed().as_nanos() as i64;
                    self.stats.rtt_ms = Some((now - t.ts1) as f64 / 1e6);
                }
                Ok(Some(r))
            }
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => {
                let why = self.reader_error.lock().unwrap_or_else(|p| p.into_inner()).clone().unwrap_or_else(|| "closed".into());
                Err(FlightError::Link(why))
            }
        }
    }

    /// A TIMESYNC request stamped with our clock (the reply gives the round trip).
    pub fn timesync(&mut self) -> Result<(), FlightError> {
        let ts1 = self.started.elapsed().as_nanos() as i64;
        self.send(&MavMessage::TIMESYNC(mavlink::dialects::common::TIMESYNC_DATA { tc1: 0, ts1 }))
    }

    fn count(&mut self, h: &MavHeader) {
        self.stats.received += 1;
        let key = (h.system_id, h.component_id);
        if let Some(prev) = self.last_seq.insert(key, h.sequence) {
            let gap = h.sequence.wrapping_sub(prev).wrapping_sub(1);
            // A large gap is a restarted sender, not 200 lost messages.
            if gap < 128 {
                self.stats.lost += gap as u64;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn connect_addresses_are_checked_and_translated() {
        assert_eq!(mavlink_address("udpin:0.0.0.0:14540").unwrap(), "udpin:0.0.0.0:14540");
        assert_eq!(mavlink_address("udpout:127.0.0.1:14540").unwrap(), "udpout:127.0.0.1:14540");
        assert_eq!(mavlink_address("tcp:10.0.0.2:5760").unwrap(), "tcpout:10.0.0.2:5760");
        assert_eq!(mavlink_address("serial:/dev/ttyACM0:921600").unwrap(), "serial:/dev/ttyACM0:921600");
        for bad in ["udp:1.2.3.4:5", "udpin:0.0.0.0", "udpin:0.0.0.0:0", "tcp::5760", "serial:/dev/ttyS0:12", "14540"] {
            let e = mavlink_address(bad).unwrap_err().to_string();
            assert!(e.starts_with("--connect:"), "{bad}: {e}");
        }
    }
}
