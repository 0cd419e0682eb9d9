//! The same tests over every bus backend (as python-can runs one suite over each interface):
//! the in-process hub always; python-can's UDP multicast where the host routes multicast; a
//! SocketCAN interface where `BSG_HIL_VCAN` names one (inside `tools/vcan-vm`). A backend that
//! is not available here is skipped with the reason printed.

use std::time::{Duration, Instant};

use bsg_hil::bus::{inproc, Bus, BusSpec, Frame};

/// Two endpoints of one bus.
type Pair = (Box<dyn Bus>, Box<dyn Bus>);

/// Two endpoints of one bus, or why there are none here.
fn endpoints(name: &str) -> Result<Pair, String> {
    endpoints_fd(name).map(|(p, _)| p)
}

/// [`endpoints`], and whether the bus carries CAN FD frames (a SocketCAN interface only with
/// its MTU 72: `tools/vcan-vm`'s vcans have it).
fn endpoints_fd(name: &str) -> Result<(Pair, bool), String> {
    match name {
        "inproc" => {
            let mut h = inproc::hub(2, 256, None);
            let b = h.pop().unwrap();
            let a = h.pop().unwrap();
            Ok(((Box::new(a), Box::new(b)), true))
        }
        "udp" => {
            // A port of its own per test process: parallel runs do not hear each other.
            let port = 40000 + (std::process::id() % 20000) as u16;
            let spec: BusSpec = format!("udp:239.74.163.2:{port}").parse().unwrap();
            let a = spec
                .open()
                .map_err(|e| format!("udp multicast unavailable here: {e}"))?;
            let b = spec
                .open()
                .map_err(|e| format!("udp multicast unavailable here: {e}"))?;
            Ok(((a, b), true))
        }
        "socketcan" => {
            let iface = std::env::var("BSG_HIL_VCAN")
                .map_err(|_| "BSG_HIL_VCAN not set (run in tools/vcan-vm)".to_string())?;
            let spec = BusSpec::SocketCan(iface.clone());
            let a = spec.open().map_err(|e| format!("{iface}: {e}"))?;
            let b = spec.open().map_err(|e| format!("{iface}: {e}"))?;
            let fd = bsg_hil::bus::socketcan::mtu(&iface)
                .is_some_and(|m| m >= bsg_hil::bus::socketcan::CANFD_MTU);
            // tools/vcan-vm gives its vcans CAN FD's MTU: there the FD frames must not be skipped.
            if std::env::var_os("BSG_HIL_IN_VM").is_some() {
                assert!(fd, "{iface}: tools/vcan-vm sets mtu 72 on its vcans");
            }
            Ok(((a, b), fd))
        }
        _ => unreachable!(),
    }
}

/// Classic frames of every length and both ID kinds; with `fd` CAN FD ones too: short ones as
/// a DBC declares them (`VFrameFormat`), long ones, with and without the bit-rate switch.
fn frames(fd: bool) -> Vec<Frame> {
    let mut v = vec![
        Frame::new(0x000, false, &[]),
        Frame::new(0x7FF, false, &[0xFF; 8]),
        Frame::new(0x1FFF_FFFF, true, &[1, 2, 3]),
        Frame::new(0x0C00_0001, true, &[]),
    ];
    for n in 0..=8u8 {
        let data: Vec<u8> = (0..n).map(|k| k.wrapping_mul(37) ^ n).collect();
        v.push(Frame::new(0x100 + u32::from(n), false, &data));
    }
    if fd {
        v.extend([
            Frame::new(0x200, false, &[0xA5; 8]).fd(true),
            Frame::new(0x201, false, &[]).fd(true).brs(true),
            Frame::new(0x202, false, &[3; 12]),
            Frame::new(0x1800_0203, true, &[0x5A; 64]).brs(true),
        ]);
        let data: Vec<u8> = (0..48u8).collect();
        v.push(Frame::new(0x204, false, &data).brs(true));
    }
    v
}

/// Receives until `n` frames arrived or a second passed.
fn collect(bus: &mut dyn Bus, n: usize) -> Vec<Frame> {
    let until = Instant::now() + Duration::from_secs(1);
    let mut got = Vec::new();
    while got.len() < n && Instant::now() < until {
        match bus.try_recv().unwrap() {
            Some(f) => got.push(f),
            None => std::thread::sleep(Duration::from_micros(200)),
        }
    }
    got
}

fn exchange(name: &str) {
    let ((mut a, mut b), fd) = match endpoints_fd(name) {
        Ok(x) => x,
        Err(why) => {
            eprintln!("skipped {name}: {why}");
            return;
        }
    };
    if !fd {
        eprintln!("{name}: the interface carries classic CAN only (MTU 16): CAN FD frames skipped");
    }
    // Drain whatever an earlier run left.
    while b.try_recv().unwrap().is_some() {}
    while a.try_recv().unwrap().is_some() {}
    let sent = frames(fd);
    for f in &sent {
        a.send(f).unwrap();
    }
    let got = collect(b.as_mut(), sent.len());
    assert_eq!(
        got, sent,
        "{name}: every frame, in order, IDs, flags (FD, bit-rate switch) and data intact"
    );
    std::thread::sleep(Duration::from_millis(20));
    assert!(
        a.try_recv().unwrap().is_none(),
        "{name}: no echo to the sender"
    );
    // The other way, and the recorder's blocking receive with a timestamp.
    let f = Frame::new(0x321, false, &[9, 8, 7]);
    b.send(&f).unwrap();
    let t0 = bsg_hil::bus::unix_now_s();
    let (t, g) = a
        .recv_timeout(Duration::from_millis(500))
        .unwrap()
        .expect("received");
    assert_eq!(g, f);
    assert!(
        (t - t0).abs() < 1.0,
        "{name}: receive time {t} near now {t0}"
    );
    assert!(a.recv_timeout(Duration::from_millis(20)).unwrap().is_none());
}

#[test]
fn inproc() {
    exchange("inproc");
}

#[test]
fn udp_multicast() {
    exchange("udp");
}

#[test]
fn socketcan() {
    exchange("socketcan");
}

/// A CAN FD frame on a classic controller (`BSG_HIL_CAN`: QEMU's SJA1000 in `tools/vcan-vm`,
/// MTU 16): refused before the driver sees it, with the reason and the cure; classic frames
/// still go.
#[test]
fn socketcan_refuses_fd_frames_on_a_classic_controller() {
    let Some(iface) = std::env::var("BSG_HIL_CAN")
        .ok()
        .and_then(|v| v.split_whitespace().next().map(str::to_string))
    else {
        eprintln!("skipped: BSG_HIL_CAN not set (run in tools/vcan-vm)");
        return;
    };
    let mut bus = bsg_hil::bus::socketcan::SocketCanBus::open(&iface).unwrap();
    assert_eq!(
        bus.fd_capable(),
        Some(false),
        "{iface}: an SJA1000 carries no CAN FD"
    );
    let e = bus
        .send(&Frame::new(0x120, false, &[1; 8]).fd(true))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("is CAN FD") && e.contains("classic CAN only") && e.contains("fd on"),
        "{e}"
    );
    let e = bus.send(&Frame::new(0x121, false, &[1; 16])).unwrap_err();
    assert!(e.to_string().contains("classic CAN only"), "{e}");
    bus.send(&Frame::new(0x122, false, &[1; 8])).unwrap();
}

/// A reader that falls behind: the kernel drops what its full receive queue cannot take, and the
/// status says how many (`SO_MEMINFO`'s `sk_drops`). On a vcan nothing else is lost, so every
/// frame sent is either read or counted dropped.
#[test]
fn socketcan_counts_receive_queue_drops() {
    let (mut reader, mut writer) = match endpoints("socketcan") {
        Ok(p) => p,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    assert_eq!(reader.status().rx_dropped, 0);
    let sent = 5000u64;
    let mut k = 0u64;
    let until = Instant::now() + Duration::from_secs(60);
    while k < sent && Instant::now() < until {
        let f = Frame::new(0x123, false, &k.to_le_bytes());
        match writer.send(&f) {
            Ok(()) => k += 1,
            Err(_) => std::thread::sleep(Duration::from_micros(200)), // its own queue full
        }
    }
    assert_eq!(k, sent, "the writer could not send");
    std::thread::sleep(Duration::from_millis(50));
    let mut read = 0u64;
    while reader.try_recv().unwrap().is_some() {
        read += 1;
    }
    let dropped = reader.status().rx_dropped;
    assert!(dropped > 0, "a queue of {read} frames took all {sent}");
    assert_eq!(read + dropped, sent, "read {read}, dropped {dropped}");
}
