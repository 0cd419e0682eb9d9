//! candump formats: `123#DEADBEEF` (compact; 8 hex digits for an extended ID; `123##<flags><data>`
//! for CAN FD), the log format `(1700000000.123456) vcan0 123#DEADBEEF` that `candump -l` writes
//! and `canplayer` reads, and candump's default screen format `vcan0  123   [4]  DE AD BE EF`.

use crate::bus::Frame;

/// A line that is not a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("not a CAN frame: {0}")]
pub struct ParseError(pub String);

fn hex_bytes(s: &str) -> Option<Vec<u8>> {
    let s: String = s.chars().filter(|c| *c != '.').collect();
    if s.len() % 2 != 0 || s.len() > 128 {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

fn parse_id(s: &str) -> Option<(u32, bool)> {
    if s.is_empty() || s.len() > 8 || !s.chars().all(|c| c.is_ascii_hexdigit()) {
        return None;
    }
    let id = u32::from_str_radix(s, 16).ok()?;
    let extended = s.len() == 8 || id > 0x7FF;
    (id <= 0x1FFF_FFFF).then_some((id, extended))
}

/// Parses `ID#DATA` (or `ID##FDATA` for CAN FD). Remote frames (`ID#R`) are refused.
pub fn parse_compact(s: &str) -> Result<Frame, ParseError> {
    let err = || ParseError(s.to_string());
    let (id, rest) = s.split_once('#').ok_or_else(err)?;
    let (id, extended) = parse_id(id).ok_or_else(err)?;
    let (data, fd, brs) = if let Some(fd) = rest.strip_prefix('#') {
        // One hex digit of FD flags (bit 0 the bit-rate switch, bit 1 ESI), then data.
        let mut it = fd.chars();
        let flags = it.next().and_then(|c| c.to_digit(16)).ok_or_else(err)?;
        let data = hex_bytes(it.as_str()).ok_or_else(err)?;
        if data.len() > 64 {
            return Err(ParseError(format!("{s}: more than 64 bytes")));
        }
        (data, true, flags & 1 != 0)
    } else {
        if rest.starts_with(['R', 'r']) {
            return Err(ParseError(format!("{s}: remote frames carry no data")));
        }
        let b = hex_bytes(rest).ok_or_else(err)?;
        if b.len() > 8 {
            return Err(ParseError(format!(
                "{s}: more than 8 bytes needs CAN FD (ID##<flags><data>)"
            )));
        }
        (b, false, false)
    };
    Ok(Frame::new(id, extended, &data).fd(fd).brs(brs))
}

/// A parsed line: the frame and, for log lines, its timestamp and interface.
#[derive(Debug, Clone)]
pub struct Line {
    /// Timestamp (log format only).
    pub t_s: Option<f64>,
    /// Interface name if present.
    pub iface: Option<String>,
    /// The frame.
    pub frame: Frame,
}

/// Parses one line in any of the three formats: the log format (`(ts) iface ID#DATA`,
/// `candump -l`), the compact one (`[iface] ID#DATA`), and the screen one (`iface ID [n] b0 b1 ...`),
/// also with candump's timestamps in front (`-ta`, `-tz`, `-td`: `(1700000000.123456)`, kept as
/// the time; `-tA`: `(2024-01-01 10:00:00.123456)`, read as no time). Blank lines and `//`
/// comments give `Ok(None)`.
pub fn parse_line(line: &str) -> Result<Option<Line>, ParseError> {
    let l = line.trim();
    if l.is_empty() || l.starts_with("//") {
        return Ok(None);
    }
    let bad = || ParseError(line.into());
    // A timestamp in parentheses first: a number, or candump -tA's date and time.
    let (t_s, rest) = match l.strip_prefix('(') {
        Some(r) => {
            let (inside, rest) = r.split_once(')').ok_or_else(bad)?;
            let inside = inside.trim();
            // Whether the time is usable is the reader's to judge (a replay names the line).
            let t = match inside.parse::<f64>() {
                Ok(t) => Some(t),
                _ if inside.contains('-') && inside.contains(':') => None,
                _ => return Err(bad()),
            };
            (t, rest)
        }
        None => (None, l),
    };
    let mut toks: Vec<&str> = rest.split_whitespace().collect();
    // Screen format: [iface [RX|TX flags...]] ID [n] b0 b1 ... (`-x` puts the direction and
    // flags between the interface and the ID).
    let lenpos = toks
        .iter()
        .position(|t| t.len() > 2 && t.starts_with('[') && t.ends_with(']'));
    if let Some(p) = lenpos.filter(|&p| p >= 1) {
        let (id, extended) = parse_id(toks[p - 1]).ok_or_else(bad)?;
        let n: usize = toks[p][1..toks[p].len() - 1].parse().map_err(|_| bad())?;
        let bytes: Option<Vec<u8>> = toks[p + 1..]
            .iter()
            .map(|b| u8::from_str_radix(b, 16).ok())
            .collect();
        let bytes = bytes.filter(|b| b.len() == n && n <= 64).ok_or_else(bad)?;
        return Ok(Some(Line {
            t_s,
            iface: (p >= 2).then(|| toks[0].to_string()),
            frame: Frame::new(id, extended, &bytes),
        }));
    }
    // `candump -l -x` ends a log line with the direction: R (received) or T (sent).
    if toks.len() == 3 && matches!(toks[2], "R" | "T") {
        toks.pop();
    }
    // Compact, with the interface in front or not: "[iface] ID#DATA".
    match toks.as_slice() {
        [frame] => Ok(Some(Line {
            t_s,
            iface: None,
            frame: parse_compact(frame)?,
        })),
        [iface, frame] => Ok(Some(Line {
            t_s,
            iface: Some(iface.to_string()),
            frame: parse_compact(frame)?,
        })),
        _ => Err(bad()),
    }
}

/// `123#DEADBEEF` (3 hex digits standard, 8 extended; `##0` prefix for frames over 8 bytes).
pub fn format_frame(f: &Frame) -> String {
    let mut s = if f.extended {
        format!("{:08X}", f.id)
    } else {
        format!("{:03X}", f.id)
    };
    s.push('#');
    if f.fd {
        // candump's FD flags digit: bit 0 the bit-rate switch.
        s.push_str(if f.brs { "#1" } else { "#0" });
    }
    for b in f.payload() {
        s.push_str(&format!("{b:02X}"));
    }
    s
}

/// A `candump -l` log line.
pub fn format_log_line(t_s: f64, iface: &str, f: &Frame) -> String {
    format!("({t_s:.6}) {iface} {}", format_frame(f))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// candump's screen format with each of its timestamp options (`-ta`, `-tz`, `-td`, `-tA`),
    /// as candump 2023.03 prints them: the frame, the interface, and the time where it is one.
    #[test]
    fn parses_the_screen_format_with_candumps_timestamps() {
        let data = [0xFB, 0x2E, 0, 0, 0, 0, 0, 0];
        for (line, t) in [
            (
                " (1700000000.123456)  can0  0CF00B28   [8]  FB 2E 00 00 00 00 00 00",
                Some(1_700_000_000.123456),
            ),
            (
                " (000.001000)  can0  110   [8]  FB 2E 00 00 00 00 00 00",
                Some(0.001),
            ),
            (
                " (2024-01-01 10:00:00.123456)  can0  110   [8]  FB 2E 00 00 00 00 00 00",
                None,
            ),
            ("  can0  110   [8]  FB 2E 00 00 00 00 00 00", None),
            // -x: direction and flags between the interface and the ID.
            (
                " (1.25)  can0  RX - -  110   [8]  FB 2E 00 00 00 00 00 00",
                Some(1.25),
            ),
        ] {
            let l = parse_line(line).unwrap().unwrap();
            assert_eq!(l.t_s, t, "{line}");
            assert_eq!(l.iface.as_deref(), Some("can0"), "{line}");
            assert_eq!(l.frame.payload(), &data[..], "{line}");
        }
        // candump -l -x: the direction after the frame.
        let l = parse_line("(1.5) can0 110#FB2E000000000000 R")
            .unwrap()
            .unwrap();
        assert_eq!((l.t_s, l.frame.payload()), (Some(1.5), &data[..]));
        let l = parse_line(" (1.5)  can0  0CF00B28   [8]  FB 2E 00 00 00 00 00 00").unwrap();
        assert!(l.unwrap().frame.extended);
        for bad in [
            "(1.5 can0 110#00",
            "(x) can0 110#00",
            " (1.5)  can0  110   [8]  FB 2E",
            "(1.5) a b 110#00",
        ] {
            assert!(parse_line(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn parses_all_three_formats() {
        let f = parse_compact("123#DEADBEEF").unwrap();
        assert_eq!(
            (f.id, f.extended, f.payload()),
            (0x123, false, &[0xDE, 0xAD, 0xBE, 0xEF][..])
        );
        let f = parse_compact("18FEF100#01").unwrap();
        assert!(f.extended && f.id == 0x18FE_F100);
        let l = parse_line("(1700000000.123456) vcan0 110#0102")
            .unwrap()
            .unwrap();
        assert_eq!(l.t_s, Some(1_700_000_000.123456));
        assert_eq!(l.iface.as_deref(), Some("vcan0"));
        let l = parse_line("  vcan0  110   [2]  01 02").unwrap().unwrap();
        assert_eq!(l.frame.payload(), &[1, 2]);
        assert_eq!(format_frame(&l.frame), "110#0102");
        assert!(parse_line("").unwrap().is_none());
        for bad in [
            "123",
            "123#ABC",
            "XYZ#00",
            "123#R",
            "123#00112233445566778899",
            "(x) vcan0 1#00",
            "vcan0 110 [3] 01 02",
        ] {
            assert!(parse_line(bad).is_err(), "{bad}");
        }
        let fd = parse_compact("123##0".to_string().as_str().to_owned().as_str()).unwrap();
        assert_eq!(fd.len, 0);
    }
}
