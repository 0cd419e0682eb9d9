//! python-can's `udp_multicast` interface, wire-compatible: each frame is one UDP datagram to an
//! IPv4 multicast group, packed as python-can packs it (`can/interfaces/udp_multicast/utils.py`:
//! a msgpack map of `timestamp`, `arbitration_id`, `is_extended_id`, `is_remote_frame`,
//! `is_error_frame`, `channel`, `dlc`, `data` (bin), `is_fd`, `bitrate_switch`,
//! `error_state_indicator`).
//!
//! Sockets: one bound to the group's port with `SO_REUSEADDR`/`SO_REUSEPORT` and joined to the
//! group (as python-can's, so any number of processes and python-can buses share a group), and
//! one for sending from an ephemeral port: multicast loopback hands every datagram back to the
//! host, and this endpoint drops its own by their source address, so a node never receives what
//! it sent (a CAN socket's default). python-can's own bus does receive its own frames.
//!
//! No allocation per frame: packing goes into a fixed buffer, unpacking reads the datagram in
//! place. A datagram that is not a frame (not msgpack, a remote or error frame, a missing key)
//! is skipped and counted ([`UdpBus::malformed`]).

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Duration;

use super::{unix_now_s, Bus, BusError, Frame};

/// One endpoint on a multicast group.
pub struct UdpBus {
    rx: UdpSocket,
    tx: UdpSocket,
    own: SocketAddr,
    buf: [u8; 2048],
    out: [u8; 256],
    name: String,
    /// Datagrams that were not a data frame.
    pub malformed: u64,
    blocking: bool,
}

fn io_err(what: &str, e: std::io::Error) -> BusError {
    match e.raw_os_error() {
        Some(libc::ENOBUFS) | Some(libc::EAGAIN) => BusError::QueueFull,
        Some(libc::ENETDOWN) | Some(libc::ENETUNREACH) | Some(libc::ENODEV) => {
            BusError::Down(format!("{what}: {e}"))
        }
        _ => BusError::Io(format!("{what}: {e}")),
    }
}

impl UdpBus {
    /// Joins `group` on `port`, non-blocking.
    pub fn open(group: Ipv4Addr, port: u16) -> Result<Self, BusError> {
        use socket2::{Domain, Protocol, Socket, Type};
        let name = format!("udp:{group}:{port}");
        let e = |what: &str, err: std::io::Error| {
            BusError::Spec(format!(
                "{name}: {what}: {err} (does this host have a route for multicast? `ip route`)"
            ))
        };
        let s = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP))
            .map_err(|x| e("socket", x))?;
        s.set_reuse_address(true)
            .map_err(|x| e("SO_REUSEADDR", x))?;
        s.set_reuse_port(true).map_err(|x| e("SO_REUSEPORT", x))?;
        s.bind(&SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, port)).into())
            .map_err(|x| e("bind", x))?;
        s.join_multicast_v4(&group, &Ipv4Addr::UNSPECIFIED)
            .map_err(|x| e("join the group", x))?;
        let on: libc::c_int = 1;
        // SAFETY: setsockopt with a valid fd and a c_int option value.
        let r = unsafe {
            libc::setsockopt(
                s.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_TIMESTAMPNS,
                (&on as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            )
        };
        if r != 0 {
            return Err(e("SO_TIMESTAMPNS", std::io::Error::last_os_error()));
        }
        let rx: UdpSocket = s.into();
        rx.set_nonblocking(true).map_err(|x| e("non-blocking", x))?;
        let tx = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).map_err(|x| e("send socket", x))?;
        tx.set_multicast_ttl_v4(1).map_err(|x| e("TTL", x))?;
        tx.set_multicast_loop_v4(true)
            .map_err(|x| e("loopback", x))?;
        tx.connect((group, port))
            .map_err(|x| e("route to the group", x))?;
        tx.set_nonblocking(true).map_err(|x| e("non-blocking", x))?;
        let own = tx.local_addr().map_err(|x| e("local address", x))?;
        Ok(UdpBus {
            rx,
            tx,
            own,
            buf: [0; 2048],
            out: [0; 256],
            name,
            malformed: 0,
            blocking: false,
        })
    }

    /// Receives one datagram into `buf`: (length, source, kernel timestamp).
    fn recv_raw(&mut self) -> std::io::Result<(usize, SocketAddr, Option<f64>)> {
        // SAFETY: recvmsg into our buffer with a control buffer large enough for one timespec;
        // the kernel writes at most the lengths given. Every pointer outlives the call.
        unsafe {
            let mut iov = libc::iovec {
                iov_base: self.buf.as_mut_ptr().cast(),
                iov_len: self.buf.len(),
            };
            let mut addr: libc::sockaddr_in = std::mem::zeroed();
            let mut cmsg = [0u64; 8];
            let mut msg: libc::msghdr = std::mem::zeroed();
            msg.msg_name = (&mut addr as *mut libc::sockaddr_in).cast();
            msg.msg_namelen = std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t;
            msg.msg_iov = &mut iov;
            msg.msg_iovlen = 1;
            msg.msg_control = cmsg.as_mut_ptr().cast();
            msg.msg_controllen = std::mem::size_of_val(&cmsg);
            let n = libc::recvmsg(self.rx.as_raw_fd(), &mut msg, 0);
            if n < 0 {
                return Err(std::io::Error::last_os_error());
            }
            let mut ts = None;
            let mut c = libc::CMSG_FIRSTHDR(&msg);
            while !c.is_null() {
                if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SO_TIMESTAMPNS {
                    let t: libc::timespec = std::ptr::read_unaligned(libc::CMSG_DATA(c).cast());
                    ts = Some(t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9);
                }
                c = libc::CMSG_NXTHDR(&msg, c);
            }
            let src = SocketAddr::V4(SocketAddrV4::new(
                Ipv4Addr::from(u32::from_be(addr.sin_addr.s_addr)),
                u16::from_be(addr.sin_port),
            ));
            Ok((n as usize, src, ts))
        }
    }

    /// The next datagram that is a frame from another endpoint.
    fn next_frame(&mut self) -> Result<Option<(f64, Frame)>, BusError> {
        loop {
            match self.recv_raw() {
                Ok((n, src, ts)) => {
                    if src == self.own {
                        continue;
                    }
                    match unpack(&self.buf[..n]) {
                        Some(f) => return Ok(Some((ts.unwrap_or_else(unix_now_s), f))),
                        None => self.malformed += 1,
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(None),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => return Ok(None),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(io_err(&self.name, e)),
            }
        }
    }
}

impl Bus for UdpBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let n = pack(frame, unix_now_s(), &mut self.out)
            .ok_or_else(|| BusError::Io(format!("{}: frame {frame:?} too long", self.name)))?;
        match self.tx.send(&self.out[..n]) {
            Ok(sent) if sent == n => Ok(()),
            Ok(_) => Err(BusError::Io(format!("{}: short datagram", self.name))),
            Err(e) => Err(io_err(&self.name, e)),
        }
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        Ok(self.next_frame()?.map(|(_, f)| f))
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<(f64, Frame)>, BusError> {
        if !self.blocking {
            self.rx
                .set_nonblocking(false)
                .map_err(|e| io_err(&self.name, e))?;
            self.blocking = true;
        }
        self.rx
            .set_read_timeout(Some(timeout.max(Duration::from_micros(1))))
            .map_err(|e| io_err(&self.name, e))?;
        self.next_frame()
    }
}

/// Packs a frame as python-can's `pack_message` does; returns the length, None if it does not
/// fit `out`.
pub fn pack(f: &Frame, timestamp_s: f64, out: &mut [u8]) -> Option<usize> {
    use rmp::encode::*;
    let total = out.len();
    let mut w: &mut [u8] = out;
    let fd = f.fd || f.len > 8;
    (|| -> Result<(), Box<dyn std::error::Error>> {
        write_map_len(&mut w, 11)?;
        write_str(&mut w, "timestamp")?;
        write_f64(&mut w, timestamp_s)?;
        write_str(&mut w, "arbitration_id")?;
        write_uint(&mut w, u64::from(f.id))?;
        write_str(&mut w, "is_extended_id")?;
        write_bool(&mut w, f.extended)?;
        write_str(&mut w, "is_remote_frame")?;
        write_bool(&mut w, false)?;
        write_str(&mut w, "is_error_frame")?;
        write_bool(&mut w, false)?;
        write_str(&mut w, "channel")?;
        write_nil(&mut w)?;
        write_str(&mut w, "dlc")?;
        write_uint(&mut w, u64::from(f.len))?;
        write_str(&mut w, "data")?;
        write_bin(&mut w, f.payload())?;
        write_str(&mut w, "is_fd")?;
        write_bool(&mut w, fd)?;
        write_str(&mut w, "bitrate_switch")?;
        write_bool(&mut w, fd && f.brs)?;
        write_str(&mut w, "error_state_indicator")?;
        write_bool(&mut w, false)?;
        Ok(())
    })()
    .ok()?;
    Some(total - w.len())
}

/// A msgpack value, as much as a packed message holds.
enum Val<'a> {
    Nil,
    Bool(bool),
    Int(i128),
    /// A float (the sender's timestamp; the receive time is the kernel's).
    Float,
    Str(&'a [u8]),
    Bin(&'a [u8]),
}

/// Reads one value from the front of `b`.
fn value<'a>(b: &mut &'a [u8]) -> Option<Val<'a>> {
    use rmp::Marker as M;
    let take = |b: &mut &'a [u8], n: usize| -> Option<&'a [u8]> {
        (b.len() >= n).then(|| {
            let (h, t) = b.split_at(n);
            *b = t;
            h
        })
    };
    let be = |x: &[u8]| x.iter().fold(0u64, |a, &v| (a << 8) | u64::from(v));
    let m = M::from_u8(*b.first()?);
    *b = &b[1..];
    Some(match m {
        M::Null => Val::Nil,
        M::True => Val::Bool(true),
        M::False => Val::Bool(false),
        M::FixPos(v) => Val::Int(i128::from(v)),
        M::FixNeg(v) => Val::Int(i128::from(v)),
        M::U8 => Val::Int(i128::from(be(take(b, 1)?))),
        M::U16 => Val::Int(i128::from(be(take(b, 2)?))),
        M::U32 => Val::Int(i128::from(be(take(b, 4)?))),
        M::U64 => Val::Int(i128::from(be(take(b, 8)?))),
        M::I8 => Val::Int(i128::from(take(b, 1)?[0] as i8)),
        M::I16 => Val::Int(i128::from(be(take(b, 2)?) as u16 as i16)),
        M::I32 => Val::Int(i128::from(be(take(b, 4)?) as u32 as i32)),
        M::I64 => Val::Int(i128::from(be(take(b, 8)?) as i64)),
        M::F32 => {
            take(b, 4)?;
            Val::Float
        }
        M::F64 => {
            take(b, 8)?;
            Val::Float
        }
        M::FixStr(n) => Val::Str(take(b, usize::from(n))?),
        M::Str8 => {
            let n = be(take(b, 1)?) as usize;
            Val::Str(take(b, n)?)
        }
        M::Str16 => {
            let n = be(take(b, 2)?) as usize;
            Val::Str(take(b, n)?)
        }
        M::Bin8 => {
            let n = be(take(b, 1)?) as usize;
            Val::Bin(take(b, n)?)
        }
        M::Bin16 => {
            let n = be(take(b, 2)?) as usize;
            Val::Bin(take(b, n)?)
        }
        _ => return None,
    })
}

/// Unpacks a datagram packed by python-can (or [`pack`]); None if it is not a data frame.
pub fn unpack(mut b: &[u8]) -> Option<Frame> {
    use rmp::Marker as M;
    let n = match M::from_u8(*b.first()?) {
        M::FixMap(n) => {
            b = &b[1..];
            usize::from(n)
        }
        M::Map16 => {
            let n = usize::from(u16::from_be_bytes([*b.get(1)?, *b.get(2)?]));
            b = &b[3..];
            n
        }
        _ => return None,
    };
    let (mut id, mut ext, mut data, mut special) = (None, false, None, false);
    let (mut fd, mut brs) = (false, false);
    for _ in 0..n {
        let Val::Str(key) = value(&mut b)? else {
            return None;
        };
        let v = value(&mut b)?;
        match (key, v) {
            (b"arbitration_id", Val::Int(i)) => id = u32::try_from(i).ok(),
            (b"is_extended_id", Val::Bool(x)) => ext = x,
            (b"is_remote_frame" | b"is_error_frame", Val::Bool(x)) => special |= x,
            (b"is_fd", Val::Bool(x)) => fd = x,
            (b"bitrate_switch", Val::Bool(x)) => brs = x,
            (b"data", Val::Bin(d)) => data = Some(d),
            (b"data", Val::Nil) => data = Some(&[][..]),
            _ => {}
        }
    }
    let (id, data) = (id?, data?);
    let id_ok = if ext { id <= 0x1FFF_FFFF } else { id <= 0x7FF };
    (!special && id_ok && data.len() <= 64).then(|| Frame::new(id, ext, data).fd(fd).brs(brs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_unpack_round_trip_and_refusals() {
        let mut out = [0u8; 256];
        for f in [
            Frame::new(0x100, false, &[1, 2, 3, 4]),
            Frame::new(0x18FF_50E5, true, &[0xFF; 8]),
            Frame::new(0x7FF, false, &[]),
            // CAN FD: a short one as declared, a long one with the bit-rate switch.
            Frame::new(0x101, false, &[9; 8]).fd(true),
            Frame::new(0x102, false, &[7; 64]).brs(true),
        ] {
            let n = pack(&f, 1.5, &mut out).unwrap();
            assert_eq!(unpack(&out[..n]), Some(f));
        }
        assert_eq!(unpack(b"\x01\x02"), None);
        assert_eq!(unpack(&[]), None);
        let n = pack(&Frame::new(0x100, false, &[1]), 0.0, &mut out).unwrap();
        for cut in 0..n {
            assert_eq!(unpack(&out[..cut]), None, "truncated at {cut}");
        }
        assert!(pack(&Frame::new(1, false, &[0; 8]), 0.0, &mut [0u8; 10]).is_none());
    }
}
