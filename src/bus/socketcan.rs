//! SocketCAN backend of [`Bus`]: a raw CAN socket on an interface (vcan0, can0), non-blocking.
//!
//! ENOBUFS (the transmit queue is full: a vcan's default txqueuelen of 10 under a burst) is
//! reported as [`BusError::QueueFull`]; ENETDOWN/ENODEV/ENXIO as [`BusError::Down`]. Neither
//! is fatal here: the node counts them and the process decides when a fault has persisted.
//! Frames the kernel dropped from this socket's full receive queue (the socket's `sk_drops`,
//! read with `SO_MEMINFO` with the status) are [`BusStatus::rx_dropped`].
//!
//! The socket takes CAN FD frames (`CAN_RAW_FD_FRAMES`) as well as classic ones, so a node can
//! send an FD message (its [`Frame::fd`], from the DBC) and receive both. An FD frame needs an
//! interface that carries them (MTU 72: a CAN FD controller with `fd on`, or a vcan with
//! `mtu 72`); on a classic one its send is refused with an error that says so.

use std::io;
use std::os::fd::AsRawFd;

use socketcan::id::FdFlags;
use socketcan::{
    CanAnyFrame, CanFdFrame, CanFdSocket, CanFrame, EmbeddedFrame, ExtendedId, Id, Socket,
    SocketOptions, StandardId,
};

use super::{Bus, BusError, BusStatus, Frame};

/// A raw CAN socket.
pub struct SocketCanBus {
    sock: CanFdSocket,
    iface: String,
    /// The interface's MTU is CAN FD's (72): it carries FD frames. None: the MTU could not be
    /// read (no sysfs), and the kernel decides on each send.
    fd_capable: Option<bool>,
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
        let sock = CanFdSocket::open(iface).map_err(|e| classify(iface, e))?;
        sock.set_nonblocking(true).map_err(|e| classify(iface, e))?;
        // The controller's error frames (bus-off, error passive, no ACK, ...) are counted.
        sock.set_error_filter_accept_all()
            .map_err(|e| classify(iface, e))?;
        Ok(SocketCanBus {
            sock,
            iface: iface.to_string(),
            fd_capable: mtu(iface).map(|m| m >= CANFD_MTU),
            recorder: false,
            status: BusStatus::default(),
        })
    }

    /// The interface name.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// The socket.
    pub fn socket(&self) -> &CanFdSocket {
        &self.sock
    }

    /// Whether the interface carries CAN FD frames (its MTU is 72); None if its MTU could not
    /// be read.
    pub fn fd_capable(&self) -> Option<bool> {
        self.fd_capable
    }
}

/// CAN FD's MTU (`struct canfd_frame`), against classic CAN's 16.
pub const CANFD_MTU: u32 = 72;

/// The MTU of `iface` from sysfs (None if it cannot be read).
pub fn mtu(iface: &str) -> Option<u32> {
    std::fs::read_to_string(
        std::path::Path::new("/sys/class/net")
            .join(iface)
            .join("mtu"),
    )
    .ok()?
    .trim()
    .parse()
    .ok()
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

/// Converts any socketcan frame to ours: classic or FD (error and remote frames give None).
pub fn from_any(f: &CanAnyFrame) -> Option<Frame> {
    match f {
        CanAnyFrame::Normal(d) => {
            let (id, ext) = split_id(d.id());
            Some(Frame::new(id, ext, d.data()))
        }
        CanAnyFrame::Fd(d) => {
            let (id, ext) = split_id(d.id());
            Some(Frame::new(id, ext, d.data()).fd(true).brs(d.is_brs()))
        }
        _ => None,
    }
}

fn split_id(id: Id) -> (u32, bool) {
    match id {
        Id::Standard(s) => (u32::from(s.as_raw()), false),
        Id::Extended(e) => (e.as_raw(), true),
    }
}

fn our_id(f: &Frame) -> Option<Id> {
    if f.extended {
        ExtendedId::new(f.id).map(Id::Extended)
    } else {
        StandardId::new(u16::try_from(f.id).ok()?).map(Id::Standard)
    }
}

/// Converts our frame to a classic socketcan one (None: it is CAN FD, or does not fit).
pub fn to_socketcan(f: &Frame) -> Option<CanFrame> {
    if f.fd || f.len > 8 {
        return None;
    }
    CanFrame::new(our_id(f)?, f.payload())
}

/// Converts our frame to what the socket sends: classic, or CAN FD (its length padded to the
/// next FD length by the kernel's rules, as a controller pads it).
pub fn to_any(f: &Frame) -> Option<CanAnyFrame> {
    if !f.fd && f.len <= 8 {
        return to_socketcan(f).map(CanAnyFrame::from);
    }
    let flags = if f.brs {
        FdFlags::BRS
    } else {
        FdFlags::empty()
    };
    CanFdFrame::with_flags(our_id(f)?, f.payload(), flags).map(CanAnyFrame::Fd)
}

impl Bus for SocketCanBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        if frame.fd && self.fd_capable == Some(false) {
            return Err(BusError::Io(format!(
                "{}: frame {:#x} is CAN FD and this interface carries classic CAN only (MTU \
                 16): a CAN FD controller needs `ip link set {} type can bitrate B dbitrate D fd \
                 on`, a vcan `ip link set {} mtu 72`",
                self.iface, frame.id, self.iface, self.iface
            )));
        }
        let f = to_any(frame)
            .ok_or_else(|| BusError::Io(format!("frame {frame:?} is no valid CAN frame")))?;
        self.sock
            .write_frame(&f)
            .map_err(|e| classify(&self.iface, e))
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        loop {
            match self.sock.read_frame() {
                Ok(CanAnyFrame::Error(e)) => {
                    self.status.count(e.error_bits(), e.data());
                    continue;
                }
                Ok(f) => match from_any(&f) {
                    Some(fr) => return Ok(Some(fr)),
                    None => continue, // remote frames: skip
                },
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(classify(&self.iface, e)),
            }
        }
    }

    fn carries_fd(&self) -> bool {
        // Unknown: not refused here (the kernel refuses an FD frame a classic interface cannot
        // carry, counted as a send error).
        self.fd_capable != Some(false)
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
                Ok((CanAnyFrame::Error(e), _)) => self.status.count(e.error_bits(), e.data()),
                Ok((f, ts)) => {
                    if let Some(fr) = from_any(&f) {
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
