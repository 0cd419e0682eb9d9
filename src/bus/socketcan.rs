//! SocketCAN backend of [`Bus`]: a raw CAN socket on an interface (vcan0, can0), non-blocking.
//!
//! ENOBUFS (the transmit queue is full: a vcan's default txqueuelen of 10 under a burst) is
//! reported as [`BusError::QueueFull`]; ENETDOWN/ENODEV/ENXIO as [`BusError::Down`]. Neither
//! is fatal here: the node counts them and the process decides when a fault has persisted.
//! Frames the kernel dropped from this socket's full receive queue (the socket's `sk_drops`,
//! read with `SO_MEMINFO` with the status) are [`BusStatus::rx_dropped`].

use std::io;
use std::os::fd::AsRawFd;

use socketcan::{
    CanFrame, CanSocket, EmbeddedFrame, ExtendedId, Socket, SocketOptions, StandardId,
};

use super::{Bus, BusError, BusStatus, Frame};

/// A raw CAN socket.
pub struct SocketCanBus {
    sock: CanSocket,
    iface: String,
    recorder: bool,
    status: BusStatus,
}

/// Whether `iface` is a virtual CAN interface (vcan, vxcan): it has no hardware device behind it
/// in sysfs and its link kind (rtnetlink, as `ip -details link show` prints it) is `vcan` or
/// `vxcan`. Anything else counts as physical, the safe answer (frames may reach real hardware):
/// an interface that cannot be looked up, one without a sysfs device that is not a vcan (an
/// slcan USB-serial adapter such as a CANable or Lawicel, whose netdev has no parent device), or
/// a machine without `ip` to ask. Called at start-up only.
pub fn is_virtual(iface: &str) -> bool {
    let dir = std::path::Path::new("/sys/class/net").join(iface);
    dir.exists()
        && !dir.join("device").exists()
        && link_kind(iface).is_some_and(|k| k == "vcan" || k == "vxcan")
}

/// The rtnetlink link kind of `iface` (`vcan`, `vxcan`, `can`, ...) from `ip -details -json link
/// show`, or None if it has none or cannot be asked.
pub fn link_kind(iface: &str) -> Option<String> {
    let out = std::process::Command::new("ip")
        .args(["-details", "-json", "link", "show", "dev", iface])
        .stderr(std::process::Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    v.get(0)?
        .get("linkinfo")?
        .get("info_kind")?
        .as_str()
        .map(str::to_string)
}

impl SocketCanBus {
    /// Opens `iface` non-blocking.
    pub fn open(iface: &str) -> Result<Self, BusError> {
        let sock = CanSocket::open(iface).map_err(|e| classify(iface, e))?;
        sock.set_nonblocking(true).map_err(|e| classify(iface, e))?;
        // The controller's error frames (bus-off, error passive, no ACK, ...) are counted.
        sock.set_error_filter_accept_all()
            .map_err(|e| classify(iface, e))?;
        Ok(SocketCanBus {
            sock,
            iface: iface.to_string(),
            recorder: false,
            status: BusStatus::default(),
        })
    }

    /// The interface name.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// The socket.
    pub fn socket(&self) -> &CanSocket {
        &self.sock
    }
}

/// `SO_MEMINFO` (asm-generic/socket.h; not in the libc crate for every target) and the index
/// of `sk_drops` in what it returns (linux/sock_diag.h `SK_MEMINFO_DROPS`).
const SO_MEMINFO: libc::c_int = 55;
const SK_MEMINFO_DROPS: usize = 8;

/// The frames the kernel has dropped from the socket's receive queue so far; None where the
/// kernel does not say.
fn socket_drops(fd: std::os::fd::RawFd) -> Option<u64> {
    let mut info = [0u32; 16];
    let mut len = std::mem::size_of_val(&info) as libc::socklen_t;
    // SAFETY: `info` is a writable buffer of `len` bytes; the kernel writes at most `len`.
    let r = unsafe {
        libc::getsockopt(
            fd,
            libc::SOL_SOCKET,
            SO_MEMINFO,
            info.as_mut_ptr().cast(),
            &mut len,
        )
    };
    let have = len as usize / std::mem::size_of::<u32>();
    (r == 0 && have > SK_MEMINFO_DROPS).then(|| u64::from(info[SK_MEMINFO_DROPS]))
}

fn classify(iface: &str, e: io::Error) -> BusError {
    match e.raw_os_error() {
        Some(libc::ENOBUFS) => BusError::QueueFull,
        Some(libc::ENETDOWN) | Some(libc::ENODEV) | Some(libc::ENXIO) => {
            BusError::Down(format!("{iface}: {e}"))
        }
        _ => BusError::Io(format!("{iface}: {e}")),
    }
}

/// Converts a socketcan frame to ours (error and remote frames give None).
pub fn from_socketcan(f: &CanFrame) -> Option<Frame> {
    match f {
        CanFrame::Data(d) => {
            let (id, ext) = match d.id() {
                socketcan::Id::Standard(s) => (u32::from(s.as_raw()), false),
                socketcan::Id::Extended(e) => (e.as_raw(), true),
            };
            Some(Frame::new(id, ext, d.data()))
        }
        _ => None,
    }
}

/// Converts our frame to a socketcan one (classic CAN: at most 8 bytes).
pub fn to_socketcan(f: &Frame) -> Option<CanFrame> {
    if f.len > 8 {
        return None;
    }
    if f.extended {
        CanFrame::new(ExtendedId::new(f.id)?, f.payload())
    } else {
        CanFrame::new(StandardId::new(u16::try_from(f.id).ok()?)?, f.payload())
    }
}

impl Bus for SocketCanBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let f = to_socketcan(frame)
            .ok_or_else(|| BusError::Io(format!("frame {frame:?} does not fit classic CAN")))?;
        self.sock
            .write_frame(&f)
            .map_err(|e| classify(&self.iface, e))
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        loop {
            match self.sock.read_frame() {
                Ok(CanFrame::Error(e)) => {
                    self.status.count(e.error_bits(), e.data());
                    continue;
                }
                Ok(f) => match from_socketcan(&f) {
                    Some(fr) => return Ok(Some(fr)),
                    None => continue, // remote frames: skip
                },
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(classify(&self.iface, e)),
            }
        }
    }

    /// The error frames counted so far and the kernel's drops from the receive queue now (one
    /// `getsockopt` a call: a node reads it once a cycle).
    fn status(&self) -> BusStatus {
        let mut s = self.status;
        if let Some(d) = socket_drops(self.sock.as_raw_fd()) {
            s.rx_dropped = d;
        }
        s
    }

    /// Blocking with a timeout and the kernel's receive timestamps (set up on the first call).
    fn recv_timeout(
        &mut self,
        timeout: std::time::Duration,
    ) -> Result<Option<(f64, Frame)>, BusError> {
        let e = |x: io::Error| classify(&self.iface, x);
        if !self.recorder {
            self.sock.set_nonblocking(false).map_err(e)?;
            self.sock.set_recv_timestamp(true).map_err(e)?;
            self.recorder = true;
        }
        self.sock
            .set_read_timeout(timeout.max(std::time::Duration::from_micros(1)))
            .map_err(e)?;
        loop {
            match self.sock.read_frame_with_timestamp() {
                Ok((CanFrame::Error(e), _)) => self.status.count(e.error_bits(), e.data()),
                Ok((f, ts)) => {
                    if let Some(fr) = from_socketcan(&f) {
                        let t = ts
                            .duration_since(std::time::UNIX_EPOCH)
                            .map_or(0.0, |d| d.as_secs_f64());
                        return Ok(Some((t, fr)));
                    }
                }
                Err(x)
                    if matches!(
                        x.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(None)
                }
                Err(x) if x.kind() == io::ErrorKind::Interrupted => continue,
                Err(x) => return Err(classify(&self.iface, x)),
            }
        }
    }
}
