//! A classic CAN wire as the fault gateway emulates it (`tools/bsghil_tools/wire.py`, the same
//! model): each frame takes its worst-case bits ([`crate::dbc::frame_bits_worst_case`]) at the
//! bit rate; when the wire goes idle every frame pending then arbitrates and the lowest
//! identifier wins; each sending node has a queue of `tx_queue_len` frames sent in order, and a
//! frame offered to a full queue is refused (ENOBUFS). Floods are sources on the wire: a frame
//! every `bits / (bitrate · load)` s between their start and end, back to back when behind.
//!
//! Pure: time passed in (seconds), [`Wire::advance`] returns the frames whose last bit is sent.

use std::collections::VecDeque;

/// Arbitration key: lower wins (a standard frame beats an extended one with its 11-bit base).
fn priority(id: u32, extended: bool) -> (u32, u8, u32) {
    if extended {
        (id >> 18, 1, id & 0x3FFFF)
    } else {
        (id, 0, 0)
    }
}

/// Worst-case bits of a classic data frame of `dlc` bytes.
pub fn frame_bits(dlc: u8, extended: bool) -> u32 {
    crate::dbc::frame_bits_worst_case(extended, u32::from(dlc.min(8)))
}

/// A flood source.
#[derive(Debug, Clone)]
pub struct Flood {
    /// Identifier.
    pub id: u32,
    /// Bits per frame.
    pub bits: u32,
    /// Period at its load.
    pub period_s: f64,
    /// Next frame due.
    pub next_s: f64,
    /// End.
    pub end_s: f64,
    /// Frames it put on the wire.
    pub sent: u64,
}

struct Queued<T> {
    arrival_s: f64,
    key: (u32, u8, u32),
    bits: u32,
    payload: T,
}

/// The wire, carrying payloads of type `T`.
pub struct Wire<T> {
    bitrate: f64,
    tx_queue_len: usize,
    free_s: f64,
    queues: Vec<VecDeque<Queued<T>>>,
    /// Flood sources.
    pub floods: Vec<Flood>,
    /// Frames refused by a full queue.
    pub refused: u64,
    /// Longest wait from offer to the start of transmission.
    pub max_wait_s: f64,
}

impl<T> Wire<T> {
    /// A wire at `bitrate` with `nodes` sending nodes.
    pub fn new(bitrate: f64, tx_queue_len: usize, nodes: usize) -> Self {
        Wire {
            bitrate,
            tx_queue_len,
            free_s: f64::NEG_INFINITY,
            queues: (0..nodes).map(|_| VecDeque::new()).collect(),
            floods: Vec::new(),
            refused: 0,
            max_wait_s: 0.0,
        }
    }

    /// The bit rate.
    pub fn bitrate(&self) -> f64 {
        self.bitrate
    }

    /// Adds a flood of `id`, `dlc` bytes, at `load` of the bit rate over [start, end).
    pub fn add_flood(&mut self, id: u32, dlc: u8, load: f64, start_s: f64, end_s: f64) -> usize {
        let bits = frame_bits(dlc, false);
        self.floods.push(Flood {
            id,
            bits,
            period_s: f64::from(bits) / (self.bitrate * load),
            next_s: start_s,
            end_s,
            sent: 0,
        });
        self.floods.len() - 1
    }

    /// A frame from `node` ready at `t_s`; false: the node's queue is full (refused).
    pub fn offer(
        &mut self,
        t_s: f64,
        node: usize,
        id: u32,
        extended: bool,
        dlc: u8,
        payload: T,
    ) -> bool {
        if node >= self.queues.len() {
            self.queues.resize_with(node + 1, VecDeque::new);
        }
        let q = &mut self.queues[node];
        if q.len() >= self.tx_queue_len {
            self.refused += 1;
            return false;
        }
        q.push_back(Queued {
            arrival_s: t_s,
            key: priority(id, extended),
            bits: frame_bits(dlc, extended),
            payload,
        });
        true
    }

    fn next_event(&self) -> Option<f64> {
        let q = self
            .queues
            .iter()
            .filter_map(|q| q.front().map(|f| f.arrival_s));
        let f = self
            .floods
            .iter()
            .filter(|f| f.next_s < f.end_s)
            .map(|f| f.next_s);
        q.chain(f).reduce(f64::min)
    }

    /// Every arbitration up to `now_s`; pushes `(end of frame, payload)` to `out`.
    pub fn advance(&mut self, now_s: f64, out: &mut Vec<(f64, T)>) {
        loop {
            let t = self.free_s;
            // (key, is flood, which)
            let mut best: Option<((u32, u8, u32), bool, usize)> = None;
            for (n, q) in self.queues.iter().enumerate() {
                if let Some(h) = q.front().filter(|h| h.arrival_s <= t) {
                    let c = (h.key, false, n);
                    if best.is_none_or(|b| c < b) {
                        best = Some(c);
                    }
                }
            }
            for (i, f) in self.floods.iter().enumerate() {
                if f.next_s <= t && f.next_s < f.end_s {
                    let c = (priority(f.id, false), true, i);
                    if best.is_none_or(|b| c < b) {
                        best = Some(c);
                    }
                }
            }
            let Some((_, is_flood, which)) = best else {
                match self.next_event() {
                    Some(n) if n <= now_s => {
                        self.free_s = t.max(n);
                        continue;
                    }
                    _ => return,
                }
            };
            if t > now_s {
                return;
            }
            let dur = if is_flood {
                let f = &mut self.floods[which];
                f.sent += 1;
                f.next_s += f.period_s;
                f64::from(f.bits) / self.bitrate
            } else {
                let Some(q) = self.queues[which].pop_front() else {
                    return;
                };
                self.max_wait_s = self.max_wait_s.max(t - q.arrival_s);
                let dur = f64::from(q.bits) / self.bitrate;
                out.push((t + dur, q.payload));
                dur
            };
            self.free_s = t + dur;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lowest_id_wins_and_frames_take_their_bit_time() {
        let mut w: Wire<u32> = Wire::new(500_000.0, 10, 2);
        // Both ready at 0: 0x100 goes first; 0x200 follows when the wire is free.
        assert!(w.offer(0.0, 0, 0x200, false, 8, 0x200));
        assert!(w.offer(0.0, 1, 0x100, false, 8, 0x100));
        let mut out = Vec::new();
        w.advance(1.0, &mut out);
        let bits = f64::from(frame_bits(8, false));
        assert_eq!(out.iter().map(|o| o.1).collect::<Vec<_>>(), [0x100, 0x200]);
        assert!((out[0].0 - bits / 500e3).abs() < 1e-12);
        assert!((out[1].0 - 2.0 * bits / 500e3).abs() < 1e-12);
    }

    #[test]
    fn a_full_flood_starves_lower_priority_and_a_full_queue_refuses() {
        let mut w: Wire<u32> = Wire::new(500_000.0, 2, 1);
        w.add_flood(0, 8, 1.0, 0.0, 0.01);
        for k in 0..3 {
            let ok = w.offer(0.0, 0, 0x100, false, 8, k);
            assert_eq!(ok, k < 2);
        }
        let mut out = Vec::new();
        w.advance(0.009, &mut out);
        assert!(out.is_empty(), "the flood holds the wire");
        w.advance(0.02, &mut out);
        assert_eq!(out.len(), 2);
        assert!(out[0].0 >= 0.01 && w.refused == 1);
        // 10 ms at 500 kbit/s of 135-bit frames: 37 frames.
        assert_eq!(
            w.floods[0].sent,
            (0.01 * 500e3 / f64::from(frame_bits(8, false))).ceil() as u64
        );
    }
}
