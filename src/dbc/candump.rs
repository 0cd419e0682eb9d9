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

/// Parses one line in any of the three formats. Blank lines and `#` comments give `Ok(None)`.
pub fn parse_line(line: &str) -> Result<Option<Line>, ParseError> {
    let l = line.trim();
    if l.is_empty() || l.starts_with("//") {
        return Ok(None);
    }
    let toks: Vec<&str> = l.split_whitespace().collect();
    // Log format: (ts) iface frame
    if let Some(ts) = toks[0].strip_prefix('(').and_then(|t| t.strip_suffix(')')) {
        let t = ts.parse::<f64>().map_err(|_| ParseError(line.into()))?;
        let frame_tok = toks
            .get(2)
            .or(toks.get(1))
            .ok_or_else(|| ParseError(line.into()))?;
        return Ok(Some(Line {
            t_s: Some(t),
            iface: (toks.len() > 2).then(|| toks[1].to_string()),
            frame: parse_compact(frame_tok)?,
        }));
    }
    if toks.len() == 1 {
        return Ok(Some(Line {
            t_s: None,
            iface: None,
            frame: parse_compact(toks[0])?,
        }));
    }
    // Screen format: iface ID [n] b0 b1 ...
    if toks.len() >= 3 {
        let lenpos = toks
            .iter()
            .position(|t| t.starts_with('[') && t.ends_with(']'));
        if let Some(p) = lenpos.filter(|&p| p >= 1) {
            let (id, extended) = parse_id(toks[p - 1]).ok_or_else(|| ParseError(line.into()))?;
            let n: usize = toks[p][1..toks[p].len() - 1]
                .parse()
                .map_err(|_| ParseError(line.into()))?;
            let bytes: Option<Vec<u8>> = toks[p + 1..]
                .iter()
                .map(|b| u8::from_str_radix(b, 16).ok())
                .collect();
            let bytes = bytes
                .filter(|b| b.len() == n && n <= 64)
                .ok_or_else(|| ParseError(line.into()))?;
            return Ok(Some(Line {
                t_s: None,
                iface: (p >= 2).then(|| toks[p - 2].to_string()),
                frame: Frame::new(id, extended, &bytes),
            }));
        }
    }
    // "iface ID#DATA"
    if toks.len() == 2 {
        return Ok(Some(Line {
            t_s: None,
            iface: Some(toks[0].to_string()),
            frame: parse_compact(toks[1])?,
        }));
    }
    Err(ParseError(line.into()))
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
