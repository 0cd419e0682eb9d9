//! The bus: one small trait (send, non-blocking receive), as python-can's `BusABC`, and its
//! backends, chosen by name as python-can chooses interfaces:
//!
//! | spec | backend | what it is |
//! |---|---|---|
//! | `socketcan:IF` or plain `IF` (`vcan0`, `can0`) | [`socketcan`] | a raw CAN socket on a Linux interface |
//! | `udp:GROUP:PORT` (`udp` alone: `239.74.163.2:43113`) | [`udp`] | python-can's `udp_multicast` interface, wire-compatible (msgpack over IPv4 multicast) |
//! | `inproc` | [`inproc`] | endpoints of a hub inside one process (the offline sim, tests) |
//!
//! What the UDP transport does not prove: there is no kernel CAN stack (no socket queues,
//! ENOBUFS, error frames or bus-off), no arbitration and no bit timing; datagrams can be lost or
//! reordered under load. It lets the processes and python-can scripts talk on hosts without
//! kernel CAN (macOS, WSL, containers); behaviour on a real CAN stack is proved on SocketCAN.

pub mod inproc;
pub mod socketcan;
pub mod udp;

use std::time::Duration;

/// A CAN (FD) frame: ID, format, length and up to 64 data bytes, by value (no allocation).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// Identifier without flags.
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Sent as a CAN FD frame. Any frame of more than 8 bytes is one; one of up to 8 bytes is
    /// one when its message is declared so (`VFrameFormat` `StandardCAN_FD`/`ExtendedCAN_FD`),
    /// since an FD receiver may take only FD frames for it (AUTOSAR CanIf drops a classic
    /// frame where it expects an FD PDU).
    pub fd: bool,
    /// A CAN FD frame's bit-rate switch (its data phase at the data bit rate); false on a
    /// classic frame.
    pub brs: bool,
    /// Data length in bytes.
    pub len: u8,
    /// Payload (bytes past `len` are zero).
    pub data: [u8; 64],
}

impl Frame {
    /// A frame from a payload slice (at most 64 bytes are taken): CAN FD if it has more than 8
    /// bytes, classic otherwise ([`Frame::fd`] to make a short one FD).
    pub fn new(id: u32, extended: bool, payload: &[u8]) -> Frame {
        let n = payload.len().min(64);
        let mut data = [0u8; 64];
        data[..n].copy_from_slice(&payload[..n]);
        Frame {
            id,
            extended,
            fd: n > 8,
            brs: false,
            len: n as u8,
            data,
        }
    }

    /// The same frame as a CAN FD frame (`true`), or as a classic one where its length allows.
    pub fn fd(mut self, fd: bool) -> Frame {
        self.fd = fd || self.len > 8;
        self.brs &= self.fd;
        self
    }

    /// The same frame with the bit-rate switch set or cleared (a classic frame has none).
    pub fn brs(mut self, brs: bool) -> Frame {
        self.brs = brs && self.fd;
        self
    }

    /// The payload.
    pub fn payload(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", crate::dbc::candump::format_frame(self))
    }
}

/// A send failure.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The transmit queue is full (SocketCAN ENOBUFS): the frame was not sent.
    #[error("transmit queue full")]
    QueueFull,
    /// The interface is down or gone.
    #[error("interface down: {0}")]
    Down(String),
    /// Anything else from the OS.
    #[error("bus I/O: {0}")]
    Io(String),
    /// The bus spec is not one this build knows, or cannot be opened here.
    #[error("{0}")]
    Spec(String),
}

/// One CAN interface as a node sees it.
pub trait Bus {
    /// Queues a frame for transmission without blocking.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError>;
    /// Takes one received frame if there is one, without blocking.
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError>;
    /// Waits up to `timeout` for a frame and returns it with its receive time (UNIX seconds;
    /// the kernel's timestamp where the backend has one). For recorders, off the real-time path;
    /// a bus is used either this way or through [`Bus::try_recv`].
    /// The controller's error reports so far.
    fn status(&self) -> BusStatus {
        BusStatus::default()
    }
    /// Whether the bus carries CAN FD frames (a SocketCAN interface only with an MTU of 72).
    fn carries_fd(&self) -> bool {
        true
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<(f64, Frame)>, BusError> {
        let until = std::time::Instant::now() + timeout;
        loop {
            if let Some(f) = self.try_recv()? {
                return Ok(Some((unix_now_s(), f)));
            }
            if std::time::Instant::now() >= until {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }
}

/// A controller's error reports, counted (SocketCAN error frames; zero on buses without them).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BusStatus {
    /// Error frames received.
    pub error_frames: u64,
    /// Bus-off events.
    pub bus_off: u64,
    /// Error-passive reports (receive or transmit).
    pub error_passive: u64,
    /// Error-warning reports.
    pub error_warning: u64,
    /// No acknowledgement on transmission.
    pub no_ack: u64,
    /// Other controller problems (overflows).
    pub controller: u64,
    /// Protocol violations and bus errors.
    pub protocol: u64,
    /// Controller restarts after bus-off (`restart-ms`).
    pub restarted: u64,
    /// Frames the kernel dropped because this socket's receive queue was full (the reader fell
    /// behind: a stall, a flood): lost to this node only, never seen by its monitor.
    #[serde(default)]
    pub rx_dropped: u64,
}

impl BusStatus {
    /// Counts one SocketCAN error frame from its class bits (linux/can/error.h) and data.
    pub fn count(&mut self, class: u32, data: &[u8]) {
        self.error_frames += 1;
        if class & 0x040 != 0 {
            self.bus_off += 1;
        }
        if class & 0x020 != 0 {
            self.no_ack += 1;
        }
        if class & 0x100 != 0 {
            self.restarted += 1;
        }
        if class & (0x008 | 0x080 | 0x010 | 0x002 | 0x001) != 0 {
            self.protocol += 1;
        }
        if class & 0x004 != 0 {
            let d1 = data.get(1).copied().unwrap_or(0);
            if d1 & (0x10 | 0x20) != 0 {
                self.error_passive += 1;
            }
            if d1 & (0x04 | 0x08) != 0 {
                self.error_warning += 1;
            }
            if d1 & (0x01 | 0x02) != 0 {
                self.controller += 1;
            }
        }
    }
}

impl<B: Bus + ?Sized> Bus for Box<B> {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        (**self).try_recv()
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<(f64, Frame)>, BusError> {
        (**self).recv_timeout(timeout)
    }
    fn status(&self) -> BusStatus {
        (**self).status()
    }
    fn carries_fd(&self) -> bool {
        (**self).carries_fd()
    }
}

/// Wall-clock time, UNIX seconds (the time base of candump logs).
pub fn unix_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// A bus chosen by name (`--iface`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusSpec {
    /// A SocketCAN interface.
    SocketCan(String),
    /// python-can's `udp_multicast` on an IPv4 group and port.
    Udp {
        /// Multicast group.
        group: std::net::Ipv4Addr,
        /// Port.
        port: u16,
    },
    /// An in-process hub (tests, the offline sim); no meaning between processes.
    Inproc,
}

/// python-can's default IPv4 group of `udp_multicast`.
pub const UDP_DEFAULT_GROUP: std::net::Ipv4Addr = std::net::Ipv4Addr::new(239, 74, 163, 2);
/// python-can's default port of `udp_multicast`.
pub const UDP_DEFAULT_PORT: u16 = 43113;

impl std::str::FromStr for BusSpec {
    type Err = BusError;
    fn from_str(s: &str) -> Result<Self, BusError> {
        let bad = |why: &str| {
            BusError::Spec(format!(
                "bus `{s}`: {why}; expected socketcan:IF (or a plain interface name like vcan0), \
                 udp:GROUP:PORT (IPv4 multicast, e.g. udp:239.74.163.2:43113) or inproc"
            ))
        };
        if s == "inproc" {
            return Ok(BusSpec::Inproc);
        }
        if let Some(rest) = s.strip_prefix("socketcan:") {
            return valid_iface(rest)
                .then(|| BusSpec::SocketCan(rest.to_string()))
                .ok_or_else(|| bad("not an interface name"));
        }
        if s == "udp" || s.starts_with("udp:") {
            let mut it = s.splitn(3, ':').skip(1);
            let group = match it.next() {
                None | Some("") => UDP_DEFAULT_GROUP,
                Some(g) => g
                    .parse::<std::net::Ipv4Addr>()
                    .map_err(|_| bad("the group is not an IPv4 address"))?,
            };
            if !group.is_multicast() {
                return Err(bad("the group is not a multicast address (224.0.0.0/4)"));
            }
            let port = match it.next() {
                None => UDP_DEFAULT_PORT,
                Some(p) => p
                    .parse::<u16>()
                    .ok()
                    .filter(|&p| p > 0)
                    .ok_or_else(|| bad("the port is not in 1..65535"))?,
            };
            return Ok(BusSpec::Udp { group, port });
        }
        if valid_iface(s) {
            return Ok(BusSpec::SocketCan(s.to_string()));
        }
        Err(bad("unknown bus"))
    }
}

/// A Linux interface name: 1..15 characters, no `/`, `:` or whitespace.
fn valid_iface(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 15
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

impl std::fmt::Display for BusSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BusSpec::SocketCan(i) => write!(f, "socketcan:{i}"),
            BusSpec::Udp { group, port } => write!(f, "udp:{group}:{port}"),
            BusSpec::Inproc => f.write_str("inproc"),
        }
    }
}

impl BusSpec {
    /// Whether frames on it may reach physical hardware (a real CAN controller): anything
    /// SocketCAN that is not a vcan or vxcan ([`socketcan::is_virtual`]).
    pub fn is_physical(&self) -> bool {
        match self {
            BusSpec::SocketCan(i) => !socketcan::is_virtual(i),
            _ => false,
        }
    }

    /// Opens the bus for one node (non-blocking).
    pub fn open(&self) -> Result<Box<dyn Bus + Send>, BusError> {
        Ok(match self {
            BusSpec::SocketCan(i) => Box::new(socketcan::SocketCanBus::open(i)?),
            BusSpec::Udp { group, port } => Box::new(udp::UdpBus::open(*group, *port)?),
            BusSpec::Inproc => {
                return Err(BusError::Spec(
                    "bus `inproc` connects nodes inside one process (the offline sim, tests); \
                     between processes use udp:GROUP:PORT or a SocketCAN interface"
                        .into(),
                ))
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_by_name() {
        let p = |s: &str| s.parse::<BusSpec>();
        assert_eq!(p("vcan0").unwrap(), BusSpec::SocketCan("vcan0".into()));
        assert_eq!(
            p("socketcan:can1").unwrap(),
            BusSpec::SocketCan("can1".into())
        );
        assert_eq!(
            p("udp:239.1.2.3:5000").unwrap(),
            BusSpec::Udp {
                group: std::net::Ipv4Addr::new(239, 1, 2, 3),
                port: 5000
            }
        );
        assert_eq!(
            p("udp").unwrap(),
            BusSpec::Udp {
                group: UDP_DEFAULT_GROUP,
                port: UDP_DEFAULT_PORT
            }
        );
        assert_eq!(p("inproc").unwrap(), BusSpec::Inproc);
        for bad in [
            "",
            "udp:10.0.0.1:5000",
            "udp:239.1.2.3:0",
            "udp:x:1",
            "a/b",
            "socketcan:",
        ] {
            assert!(p(bad).is_err(), "{bad:?} accepted");
        }
        assert_eq!(
            p("udp:239.1.2.3:5000").unwrap().to_string(),
            "udp:239.1.2.3:5000"
        );
        // An interface that cannot be looked up counts as physical (the safe answer); one that
        // exists without a hardware device behind it (as `lo`, as a vcan) is virtual.
        assert!(BusSpec::SocketCan("nosuchcan7".into()).is_physical());
        // No vcan: physical, the safe answer (lo, an slcan adapter, anything whose link kind is
        // not vcan or vxcan).
        assert!(BusSpec::SocketCan("lo".into()).is_physical());
        assert!(!p("udp").unwrap().is_physical());
        assert!(BusSpec::Inproc.open().is_err());
    }
}
