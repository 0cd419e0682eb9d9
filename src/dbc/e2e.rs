//! End-to-end protection in the style of AUTOSAR E2E profile 1: a 4-bit alive counter and a
//! CRC-8 SAE J1850 (polynomial 0x1D, initial value 0xFF, final XOR 0xFF) computed over the
//! message's data ID (low byte, then high byte) and every payload byte except the CRC byte.
//!
//! It detects loss, repetition, delay, insertion, corruption and masquerade by accident; it is no
//! defence against an attacker who knows the scheme (that would be SecOC's truncated CMAC).

use super::MessageDef;

/// CRC-8 SAE J1850 lookup table (poly 0x1D).
const TABLE: [u8; 256] = {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u8;
        let mut k = 0;
        while k < 8 {
            c = if c & 0x80 != 0 {
                (c << 1) ^ 0x1D
            } else {
                c << 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

/// Feeds bytes into a running CRC register (no final XOR).
#[inline]
pub fn crc8_update(mut crc: u8, bytes: &[u8]) -> u8 {
    for &b in bytes {
        crc = TABLE[(crc ^ b) as usize];
    }
    crc
}

/// CRC-8 SAE J1850 of a byte string: init 0xFF, final XOR 0xFF.
pub fn crc8_sae_j1850(bytes: &[u8]) -> u8 {
    crc8_update(0xFF, bytes) ^ 0xFF
}

/// The E2E CRC of a frame: over data ID (LE) and the payload without the CRC byte.
pub fn frame_crc(data_id: u16, payload: &[u8], crc_byte: usize) -> u8 {
    let mut c = crc8_update(0xFF, &data_id.to_le_bytes());
    c = crc8_update(c, &payload[..crc_byte.min(payload.len())]);
    if crc_byte + 1 < payload.len() {
        c = crc8_update(c, &payload[crc_byte + 1..]);
    }
    c ^ 0xFF
}

/// Byte index of a message's CRC signal (it is byte-aligned by validation).
pub fn crc_byte(m: &MessageDef) -> Option<usize> {
    m.crc.map(|i| {
        let s = &m.signals[i];
        // Intel: start bit is the LSB (bit 0 of the byte); Motorola: the MSB (bit 7).
        (s.start_bit / 8) as usize
    })
}

/// Counter advance from `last` to `now`, modulo 16 (0 = repeat, 1 = next, k = k − 1 lost).
#[inline]
pub fn counter_delta(last: u8, now: u8) -> u8 {
    now.wrapping_sub(last) & 0x0F
}

/// Fills the counter and CRC of an encoded frame in place. `counter` is taken modulo 16.
pub fn protect(m: &MessageDef, payload: &mut [u8], counter: u8) {
    let (Some(ci), Some(data_id), Some(cb)) = (m.counter, m.e2e_data_id, crc_byte(m)) else {
        return;
    };
    super::codec::insert_raw(&m.signals[ci], u64::from(counter & 0x0F), payload, m.size);
    let crc = frame_crc(data_id, &payload[..m.size], cb);
    payload[cb] = crc;
}

/// Checks the CRC of a received frame.
pub fn crc_ok(m: &MessageDef, payload: &[u8]) -> bool {
    match (m.e2e_data_id, crc_byte(m)) {
        (Some(id), Some(cb)) if payload.len() >= m.size => {
            frame_crc(id, &payload[..m.size], cb) == payload[cb]
        }
        (None, _) => true,
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc8_sae_j1850_published_check_values() {
        // The catalogue check value of CRC-8/SAE-J1850 over "123456789".
        assert_eq!(crc8_sae_j1850(b"123456789"), 0x4B);
        // AUTOSAR SWS CRC Library, Crc_CalculateCRC8 examples.
        for (data, crc) in [
            (&[0x00, 0x00, 0x00, 0x00][..], 0x59),
            (&[0xF2, 0x01, 0x83][..], 0x37),
            (&[0x0F, 0xAA, 0x00, 0x55][..], 0x79),
            (&[0x00, 0xFF, 0x55, 0x11][..], 0xB8),
            (
                &[0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF][..],
                0xCB,
            ),
            (&[0x92, 0x6B, 0x55][..], 0x8C),
            (&[0xFF, 0xFF, 0xFF, 0xFF][..], 0x74),
        ] {
            assert_eq!(crc8_sae_j1850(data), crc, "{data:02X?}");
        }
    }

    #[test]
    fn crc_skips_its_own_byte_and_covers_the_data_id() {
        let p = [0x11, 0x22, 0x00, 0x44];
        let expect = crc8_sae_j1850(&[0x34, 0x12, 0x11, 0x22, 0x44]);
        assert_eq!(frame_crc(0x1234, &p, 2), expect);
        // The CRC byte's content does not matter; the data ID does.
        assert_eq!(frame_crc(0x1234, &[0x11, 0x22, 0xAB, 0x44], 2), expect);
        assert_ne!(frame_crc(0x1235, &p, 2), expect);
    }

    #[test]
    fn counter_wraps_15_to_0() {
        assert_eq!(counter_delta(15, 0), 1);
        assert_eq!(counter_delta(3, 4), 1);
        assert_eq!(counter_delta(7, 7), 0);
        assert_eq!(counter_delta(14, 1), 3);
        assert_eq!(counter_delta(0, 15), 15);
    }
}
