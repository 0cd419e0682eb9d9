//! Message authentication in the manner of AUTOSAR SecOC: a truncated AES-128-CMAC over the
//! data ID, the payload and a 64-bit freshness value, of which only the low bits travel in the
//! frame. What E2E cannot do: tell a well-formed frame of an attacker from the sender's, and a
//! replayed genuine frame from a new one.
//!
//! - **Authenticator**: CMAC(key, data ID (2 bytes, big endian) ‖ payload with the MAC field
//!   zeroed ‖ freshness value (8 bytes, big endian)), its first `mac_bits` bits in the frame
//!   (RFC 4493 CMAC; NIST SP 800-38B allows truncation to 64 bits and, with a limit on failed
//!   verifications, shorter; 24 bits is the classic-CAN choice).
//! - **Freshness** (time-based): the sender's clock in ms, strictly increasing per frame, in
//!   64 bits; the frame carries the low `freshness_bits`. The receiver rebuilds the full value as
//!   the one with those low bits nearest its own clock, accepts it only within `window` ms of its
//!   clock, newer than the last it accepted, and with a MAC that verifies; a replayed frame is
//!   either not newer or rebuilds to another value than its MAC was made with. A restarted sender
//!   needs no synchronisation: the clock has moved on.
//! - **Keys** come from a file of 32 hex digits that only its owner may read; the key is never
//!   printed (its `Debug` says `Key(..)`), and no report or config dump holds it.
//!
//! Pure and allocation-free per frame: [`Authenticator::sign`] and [`FreshnessRx::verify`] take
//! the frame bytes and return; the AES key schedule is computed once.

use std::path::{Path, PathBuf};

use aes::Aes128;
use cmac::{Cmac, Mac};

/// A key that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// Unreadable.
    #[error("{file}: cannot read the key: {err}")]
    Io {
        /// File.
        file: PathBuf,
        /// OS error.
        err: std::io::Error,
    },
    /// Readable by group or others.
    #[error("{file}: the key file is readable by others (mode {mode:o}); chmod 600 it")]
    Permissions {
        /// File.
        file: PathBuf,
        /// Its mode bits.
        mode: u32,
    },
    /// Not 32 hex digits.
    #[error("{file}: a key file holds 32 hex digits (AES-128), nothing else")]
    Format {
        /// File.
        file: PathBuf,
    },
}

/// An AES-128 key. Its `Debug` does not show it.
#[derive(Clone)]
pub struct Key([u8; 16]);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Key(..)")
    }
}

impl Key {
    /// A key from its bytes (tests, test vectors).
    pub fn from_bytes(b: [u8; 16]) -> Self {
        Key(b)
    }

    /// Loads a key file: 32 hex digits (surrounding whitespace allowed), owner-only access.
    pub fn load(file: &Path) -> Result<Key, KeyError> {
        use std::os::unix::fs::PermissionsExt;
        let io = |err| KeyError::Io {
            file: file.to_path_buf(),
            err,
        };
        let meta = std::fs::metadata(file).map_err(io)?;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(KeyError::Permissions {
                file: file.to_path_buf(),
                mode,
            });
        }
        if meta.len() > 256 {
            return Err(KeyError::Format {
                file: file.to_path_buf(),
            });
        }
        let text = std::fs::read_to_string(file).map_err(io)?;
        Self::parse_hex(text.trim()).ok_or_else(|| KeyError::Format {
            file: file.to_path_buf(),
        })
    }

    fn parse_hex(s: &str) -> Option<Key> {
        if s.len() != 32 || !s.bytes().all(|c| c.is_ascii_hexdigit()) {
            return None;
        }
        let mut k = [0u8; 16];
        for (i, b) in k.iter_mut().enumerate() {
            *b = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(Key(k))
    }
}

/// The full 128-bit AES-CMAC of `msg` (RFC 4493).
pub fn cmac(key: &Key, msg: &[u8]) -> [u8; 16] {
    let mut m = <Cmac<Aes128> as Mac>::new_from_slice(&key.0).expect("a 16-byte key");
    m.update(msg);
    m.finalize().into_bytes().into()
}

/// Where the authentication sits in a frame: the truncated freshness value and MAC as raw bit
/// fields (Intel, LSB first from `*_start`), both inside the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Data ID (which message this is, in the MAC).
    pub data_id: u16,
    /// First bit of the truncated freshness value.
    pub freshness_start: u32,
    /// Its width, 1..=32.
    pub freshness_bits: u32,
    /// First bit of the truncated MAC (byte aligned).
    pub mac_start: u32,
    /// Its width, 8..=64, whole bytes.
    pub mac_bits: u32,
    /// Bytes also zeroed in the MAC input, (first, count): the E2E checksum's, computed after
    /// the MAC.
    pub zero_bytes: Option<(usize, usize)>,
    /// How far, in ms, a frame's freshness may be from the receiver's clock (latency, stalls,
    /// the sender running ahead): ≥ 1 and below half of 2^`freshness_bits`.
    pub window: u64,
}

impl Layout {
    /// Checks the layout against a frame of `len` bytes. The reason if it does not fit.
    pub fn check(&self, len: usize) -> Result<(), String> {
        let bits = 8 * len as u32;
        if !(1..=32).contains(&self.freshness_bits) {
            return Err(format!(
                "freshness of {} bits: 1 to 32",
                self.freshness_bits
            ));
        }
        if self.mac_bits % 8 != 0 || !(8..=64).contains(&self.mac_bits) || self.mac_start % 8 != 0 {
            return Err(format!(
                "a MAC of {} bits at bit {}: whole bytes, 8 to 64 bits, byte aligned",
                self.mac_bits, self.mac_start
            ));
        }
        if self.freshness_start + self.freshness_bits > bits
            || self.mac_start + self.mac_bits > bits
        {
            return Err(format!(
                "freshness or MAC past the end of the {len}-byte frame"
            ));
        }
        let (f0, f1) = (
            self.freshness_start,
            self.freshness_start + self.freshness_bits,
        );
        let (m0, m1) = (self.mac_start, self.mac_start + self.mac_bits);
        if f0 < m1 && m0 < f1 {
            return Err("freshness and MAC overlap".into());
        }
        if let Some((z0, zn)) = self.zero_bytes {
            for z in z0..z0 + zn {
                if z >= len
                    || self.mac_bytes().contains(&z)
                    || (f0 / 8..f1.div_ceil(8)).contains(&(z as u32))
                {
                    return Err(format!(
                        "the E2E checksum byte {z} overlaps the freshness or the MAC"
                    ));
                }
            }
        }
        if self.window == 0 || self.window >= 1u64 << (self.freshness_bits - 1) {
            return Err(format!(
                "window {} ms must be in 1..{} (half of 2^freshness bits)",
                self.window,
                1u64 << (self.freshness_bits - 1)
            ));
        }
        Ok(())
    }

    fn mac_bytes(&self) -> std::ops::Range<usize> {
        let a = (self.mac_start / 8) as usize;
        a..a + (self.mac_bits / 8) as usize
    }

    fn set_freshness(&self, data: &mut [u8], fv: u64) {
        for i in 0..self.freshness_bits {
            let b = self.freshness_start + i;
            let (byte, bit) = ((b / 8) as usize, b % 8);
            if fv >> i & 1 == 1 {
                data[byte] |= 1 << bit;
            } else {
                data[byte] &= !(1 << bit);
            }
        }
    }

    fn freshness(&self, data: &[u8]) -> u64 {
        (0..self.freshness_bits).fold(0, |v, i| {
            let b = self.freshness_start + i;
            v | (u64::from(data[(b / 8) as usize] >> (b % 8) & 1) << i)
        })
    }
}

/// Computes and checks authenticators of one message with one key.
#[derive(Clone)]
pub struct Authenticator {
    key: Key,
    layout: Layout,
}

impl std::fmt::Debug for Authenticator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Authenticator({:?}, {:?})", self.layout, self.key)
    }
}

/// The message over which the MAC is computed, in a fixed buffer: data ID, payload (at most
/// 64 bytes) with the MAC field zeroed, freshness.
fn mac_input(layout: &Layout, data: &[u8], fv: u64, buf: &mut [u8; 74]) -> usize {
    buf[..2].copy_from_slice(&layout.data_id.to_be_bytes());
    buf[2..2 + data.len()].copy_from_slice(data);
    for i in layout.mac_bytes() {
        buf[2 + i] = 0;
    }
    if let Some((z0, zn)) = layout.zero_bytes {
        buf[2 + z0..2 + z0 + zn].fill(0);
    }
    buf[2 + data.len()..10 + data.len()].copy_from_slice(&fv.to_be_bytes());
    10 + data.len()
}

impl Authenticator {
    /// For a checked layout.
    pub fn new(key: Key, layout: Layout) -> Self {
        Authenticator { key, layout }
    }

    /// The layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    fn mac(&self, data: &[u8], fv: u64) -> [u8; 16] {
        let mut buf = [0u8; 74];
        let n = mac_input(&self.layout, data, fv, &mut buf);
        cmac(&self.key, &buf[..n])
    }

    /// Writes the truncated freshness value of `fv` and the truncated MAC into `data` (the
    /// payload otherwise final, E2E checksum aside: compute that after, over the MAC too).
    pub fn sign(&self, data: &mut [u8], fv: u64) {
        self.layout.set_freshness(data, fv);
        let mac = self.mac(data, fv);
        let r = self.layout.mac_bytes();
        let n = r.len();
        data[r].copy_from_slice(&mac[..n]);
    }

    /// Whether `data` carries the right MAC for the full freshness value `fv` (constant time in
    /// the comparison).
    pub fn verify_with(&self, data: &[u8], fv: u64) -> bool {
        let mac = self.mac(data, fv);
        let r = self.layout.mac_bytes();
        let n = r.len();
        let got = &data[r];
        got.iter().zip(&mac[..n]).fold(0u8, |d, (a, b)| d | (a ^ b)) == 0
    }
}

/// The shared clock in whole ms at node time `t_s`, given its reading at t = 0: the time base of
/// the freshness, the same at sender and receiver.
pub fn clock_ms(origin_ms: f64, t_s: f64) -> u64 {
    (origin_ms + t_s * 1e3).max(0.0) as u64
}

/// Why an authenticated frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuthReject {
    /// Its freshness is not within the window of the receiver's clock, or not newer than the
    /// last accepted (a replay).
    Stale,
    /// The MAC does not verify.
    BadMac,
}

/// The sender's freshness: time-based, the sender's clock in ms on the clock both ends share
/// (CLOCK_MONOTONIC on one host, the simulated clock offline), strictly increasing per frame.
/// A sender that restarts starts where the clock is, above every value it used before, so no
/// synchronisation message is needed; the price is one frame per ms at most per message.
#[derive(Debug, Clone, Default)]
pub struct FreshnessTx {
    last: Option<u64>,
}

impl FreshnessTx {
    /// The freshness value for a frame sent at `now_ms`.
    pub fn next(&mut self, now_ms: u64) -> u64 {
        let fv = match self.last {
            Some(l) if l >= now_ms => l + 1,
            _ => now_ms,
        };
        self.last = Some(fv);
        fv
    }
}

/// The receiver's freshness: the last value it accepted.
#[derive(Debug, Clone, Default)]
pub struct FreshnessRx {
    last: Option<u64>,
}

impl FreshnessRx {
    /// The last accepted full freshness value.
    pub fn last(&self) -> Option<u64> {
        self.last
    }

    /// The full value a frame's truncated freshness stands for: the one with those low bits
    /// nearest to the receiver's clock `now_ms`.
    pub fn rebuild(layout: &Layout, truncated: u64, now_ms: u64) -> u64 {
        let m = 1i128 << layout.freshness_bits;
        let now = i128::from(now_ms);
        let below = now - (now - i128::from(truncated)).rem_euclid(m);
        let fv = if below < 0 || now - below > m / 2 {
            below + m
        } else {
            below
        };
        fv as u64
    }

    /// Checks a frame received at `now_ms`: its freshness within `window` ms of the clock and
    /// newer than the last accepted, its MAC right. Only then is the value kept.
    pub fn verify(
        &mut self,
        auth: &Authenticator,
        data: &[u8],
        now_ms: u64,
    ) -> Result<u64, AuthReject> {
        let layout = auth.layout();
        let fv = Self::rebuild(layout, layout.freshness(data), now_ms);
        if fv.abs_diff(now_ms) > layout.window || self.last.is_some_and(|l| fv <= l) {
            return Err(AuthReject::Stale);
        }
        if !auth.verify_with(data, fv) {
            return Err(AuthReject::BadMac);
        }
        self.last = Some(fv);
        Ok(fv)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    /// RFC 4493 section 4, all four examples.
    #[test]
    fn rfc_4493_test_vectors() {
        let key = Key::from_bytes(hex("2b7e151628aed2a6abf7158809cf4f3c").try_into().unwrap());
        let m = hex(
            "6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e5130c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710",
        );
        for (len, want) in [
            (0, "bb1d6929e95937287fa37d129b756746"),
            (16, "070a16b46b4d4144f79bdd9dd04a287c"),
            (40, "dfa66747de9ae63030ca32611497c827"),
            (64, "51f0bebf7e3b9d92fc49741779363cfe"),
        ] {
            assert_eq!(cmac(&key, &m[..len]).to_vec(), hex(want), "length {len}");
        }
    }

    fn layout() -> Layout {
        Layout {
            data_id: 0x1100,
            freshness_start: 32,
            freshness_bits: 8,
            mac_start: 40,
            mac_bits: 24,
            zero_bytes: None,
            window: 16,
        }
    }

    fn auth() -> Authenticator {
        Authenticator::new(Key::from_bytes([7; 16]), layout())
    }

    #[test]
    fn signed_frames_verify_and_nothing_else_does() {
        let a = auth();
        let (mut tx, mut rx) = (FreshnessTx::default(), FreshnessRx::default());
        let frame = |tx: &mut FreshnessTx, now: u64| {
            let mut f = [0x12, 0x34, 0x56, 0x78, 0, 0, 0, 0];
            a.sign(&mut f, tx.next(now));
            f
        };
        let f = frame(&mut tx, 1000);
        assert_eq!(f[4], (1000 % 256) as u8);
        assert_eq!(rx.verify(&a, &f, 1001), Ok(1000));
        // The same frame again, at once or later: a replay.
        assert_eq!(rx.verify(&a, &f, 1001), Err(AuthReject::Stale));
        assert_eq!(rx.verify(&a, &f, 1256), Err(AuthReject::BadMac));
        // One payload bit changed: the MAC fails; another key: fails.
        let mut g = frame(&mut tx, 1001);
        g[0] ^= 1;
        assert_eq!(rx.verify(&a, &g, 1002), Err(AuthReject::BadMac));
        let other = Authenticator::new(Key::from_bytes([8; 16]), layout());
        let mut h = [0x12, 0x34, 0x56, 0x78, 0, 0, 0, 0];
        other.sign(&mut h, 1003);
        assert_eq!(rx.verify(&a, &h, 1003), Err(AuthReject::BadMac));
        // Late within the window, across the 8-bit wrap: accepted; beyond it: stale.
        let k = frame(&mut tx, 1020);
        assert_eq!(rx.verify(&a, &k, 1030), Ok(1020));
        let late = frame(&mut tx, 1040);
        assert_eq!(rx.verify(&a, &late, 1040 + 17), Err(AuthReject::Stale));
        // Two frames in one ms: the second takes the next value, still accepted.
        let (x, y) = (frame(&mut tx, 1100), frame(&mut tx, 1100));
        assert_eq!(rx.verify(&a, &x, 1100), Ok(1100));
        assert_eq!(rx.verify(&a, &y, 1100), Ok(1101));
        // A sender restarted: its clock went on, a fresh FreshnessTx is accepted.
        let mut tx2 = FreshnessTx::default();
        let r = frame(&mut tx2, 5000);
        assert_eq!(rx.verify(&a, &r, 5001), Ok(5000));
    }

    #[test]
    fn freshness_rebuilds_to_the_value_nearest_the_clock() {
        let l = layout();
        for (t, now, want) in [
            (0u64, 256u64, 256u64),
            (255, 256, 255),
            (10, 250, 266),
            (130, 0, 130),
            (5, 3, 5),
            (0x34, 0x1_0000_0000, 0x1_0000_0034),
        ] {
            assert_eq!(FreshnessRx::rebuild(&l, t, now), want, "{t} at {now}");
        }
    }

    /// Frames signed by the independent reference (tools/bsghil_tools/secoc.py on the
    /// `cryptography` package's CMAC, OpenSSL); tests/python/test_secoc.py recomputes the same.
    #[test]
    fn frames_match_the_openssl_reference() {
        let a = auth();
        for (payload, fv, want) in [
            ("1234567800000000", 100u64, "1234567864af7f93"),
            ("0102030400000000", 260, "0102030404feb8c1"),
            (
                "ffffffffffffffff",
                0xFFFF_FFFF_FFFF_FF00,
                "ffffffff00855e42",
            ),
        ] {
            let mut f: Vec<u8> = hex(payload);
            a.sign(&mut f, fv);
            assert_eq!(f, hex(want), "{payload} at {fv}");
            assert!(a.verify_with(&f, fv));
        }
    }

    #[test]
    fn layouts_that_do_not_fit_are_refused() {
        let ok = layout();
        assert!(ok.check(8).is_ok());
        assert!(ok.check(6).is_err());
        assert!(Layout { mac_bits: 20, ..ok }.check(8).is_err());
        assert!(Layout {
            mac_start: 36,
            ..ok
        }
        .check(8)
        .is_err());
        assert!(Layout {
            freshness_start: 36,
            ..ok
        }
        .check(8)
        .is_err());
        assert!(Layout { window: 0, ..ok }.check(8).is_err());
        assert!(Layout { window: 128, ..ok }.check(8).is_err());
    }

    #[test]
    fn a_wide_checksum_written_after_the_mac_leaves_it_valid_and_nothing_else_does() {
        // A CRC-16 in bytes 1 and 2, written after signing (the E2E checksum covers the MAC):
        // both of its bytes are out of the MAC's input, and only they.
        let a = Authenticator::new(
            Key::from_bytes([7; 16]),
            Layout {
                zero_bytes: Some((1, 2)),
                ..layout()
            },
        );
        let mut f = [0x12, 0, 0, 0x78, 0, 0, 0, 0];
        a.sign(&mut f, 1000);
        assert!(a.verify_with(&f, 1000));
        for (i, byte) in [(1, 0xA5), (2, 0x5A)] {
            let mut g = f;
            g[i] = byte;
            assert!(a.verify_with(&g, 1000), "checksum byte {i}");
        }
        for i in [0, 3] {
            let mut g = f;
            g[i] ^= 1;
            assert!(!a.verify_with(&g, 1000), "data byte {i}");
        }
        // And the check refuses a checksum that runs into the freshness value.
        let into_fv = Layout {
            zero_bytes: Some((3, 2)),
            ..layout()
        };
        assert!(into_fv.check(8).is_err());
    }

    #[test]
    fn key_files_must_be_private_and_exact() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("bsg-hil-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("k.hex");
        std::fs::write(&f, "2b7e151628aed2a6abf7158809cf4f3c\n").unwrap();
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(matches!(Key::load(&f), Err(KeyError::Permissions { .. })));
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o600)).unwrap();
        let k = Key::load(&f).unwrap();
        assert_eq!(format!("{k:?}"), "Key(..)");
        std::fs::write(&f, "2b7e1516").unwrap();
        assert!(matches!(Key::load(&f), Err(KeyError::Format { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
