//! In-process bus: a hub of endpoints inside one process, each frame sent by one endpoint
//! received by every other (no echo to the sender, as a CAN socket by default), in send order.
//!
//! Lock-free and allocation-free after construction: each ordered pair of endpoints has its own
//! single-producer single-consumer ring (rtrb), so endpoints may live on different threads. A
//! full ring toward a receiver loses the frame for that receiver and the send reports
//! [`BusError::QueueFull`], as SocketCAN's ENOBUFS. With a [`SimClock`] the hub delays delivery
//! by a fixed latency in simulated time (the offline sim's `bus.latency_s`).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use super::{Bus, BusError, Frame};
use crate::rt::clock::{now_ns, Clock, SimClock};

/// A frame in flight: due time, hub-wide send sequence (orders frames due at the same time).
type InFlight = (i64, u64, Frame);

/// One endpoint of a hub.
pub struct InprocBus {
    tx: Vec<rtrb::Producer<InFlight>>,
    rx: Vec<rtrb::Consumer<InFlight>>,
    seq: Arc<AtomicU64>,
    clock: Option<SimClock>,
    latency_ns: i64,
}

/// `n` connected endpoints, `capacity` frames in flight per ordered pair. With `timing`, frames
/// are stamped on that clock and delivered `latency_ns` later; without, at once.
pub fn hub(n: usize, capacity: usize, timing: Option<(SimClock, i64)>) -> Vec<InprocBus> {
    let mut tx: Vec<Vec<rtrb::Producer<InFlight>>> = (0..n).map(|_| Vec::new()).collect();
    let mut rx: Vec<Vec<rtrb::Consumer<InFlight>>> = (0..n).map(|_| Vec::new()).collect();
    let seq = Arc::new(AtomicU64::new(0));
    for (from, tx_from) in tx.iter_mut().enumerate() {
        for (to, rx_to) in rx.iter_mut().enumerate() {
            if from != to {
                let (mut p, mut c) = rtrb::RingBuffer::new(capacity.max(1));
                prefault(&mut p, &mut c);
                tx_from.push(p);
                rx_to.push(c);
            }
        }
    }
    let (clock, latency_ns) = match timing {
        Some((c, l)) => (Some(c), l.max(0)),
        None => (None, 0),
    };
    tx.into_iter()
        .zip(rx)
        .map(|(tx, rx)| InprocBus {
            tx,
            rx,
            seq: seq.clone(),
            clock: clock.clone(),
            latency_ns,
        })
        .collect()
}

/// Writes every slot of a new ring once and empties it again, so its pages are mapped before
/// the first cycle: a ring is allocated, not touched, and the first pass of frames through it
/// would otherwise take a page fault every 4 KiB inside the loop (what `mlockall` and a
/// prefaulted heap avoid in a real-time process).
fn prefault(p: &mut rtrb::Producer<InFlight>, c: &mut rtrb::Consumer<InFlight>) {
    let blank = (0, 0, Frame::new(0, false, &[]));
    while p.push(blank).is_ok() {}
    while c.pop().is_ok() {}
}

impl InprocBus {
    fn now(&self) -> i64 {
        self.clock.as_ref().map_or_else(now_ns, |c| c.now_ns())
    }
}

impl Bus for InprocBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let due = self.now() + self.latency_ns;
        let seq = self.seq.fetch_add(1, Ordering::Relaxed);
        let mut full = false;
        for p in &mut self.tx {
            full |= p.push((due, seq, *frame)).is_err();
        }
        if full {
            Err(BusError::QueueFull)
        } else {
            Ok(())
        }
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        let now = self.now();
        if let [c] = &mut self.rx[..] {
            // One other endpoint (the offline sim's two nodes): its ring is already in order.
            let due = c
                .peek()
                .is_ok_and(|&(due, _, _)| self.clock.is_none() || due <= now);
            return Ok(due.then(|| c.pop().ok().map(|(_, _, f)| f)).flatten());
        }
        let mut best: Option<(usize, (i64, u64))> = None;
        for (i, c) in self.rx.iter().enumerate() {
            if let Ok(&(due, seq, _)) = c.peek() {
                let key = (due, seq);
                if (self.clock.is_none() || due <= now) && best.is_none_or(|(_, k)| key < k) {
                    best = Some((i, key));
                }
            }
        }
        Ok(best.and_then(|(i, _)| self.rx[i].pop().ok().map(|(_, _, f)| f)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delivers_to_the_others_in_order_after_latency_and_reports_full() {
        let clock = SimClock::new(0);
        let mut h = hub(3, 2, Some((clock.clone(), 1_000)));
        h[0].send(&Frame::new(1, false, &[1])).unwrap();
        clock.advance_ns(10);
        h[2].send(&Frame::new(2, false, &[2])).unwrap();
        h[0].send(&Frame::new(3, false, &[3])).unwrap();
        assert!(matches!(
            h[0].send(&Frame::new(4, false, &[4])),
            Err(BusError::QueueFull)
        ));
        assert!(
            h[1].try_recv().unwrap().is_none(),
            "latency not yet elapsed"
        );
        clock.advance_ns(1_000);
        let ids: Vec<u32> = std::iter::from_fn(|| h[1].try_recv().unwrap().map(|f| f.id)).collect();
        assert_eq!(ids, [1, 2, 3], "send order across senders");
        let ids: Vec<u32> = std::iter::from_fn(|| h[2].try_recv().unwrap().map(|f| f.id)).collect();
        assert_eq!(ids, [1, 3]);
        let ids: Vec<u32> = std::iter::from_fn(|| h[0].try_recv().unwrap().map(|f| f.id)).collect();
        assert_eq!(ids, [2], "no echo to the sender");
    }

    /// Two endpoints (one peer each, the offline sim's case): the same delivery, after the
    /// latency, in order, both ways, without a clock at once.
    #[test]
    fn two_endpoints_deliver_after_latency_in_order() {
        let clock = SimClock::new(0);
        let mut h = hub(2, 4, Some((clock.clone(), 500)));
        h[0].send(&Frame::new(1, false, &[1])).unwrap();
        clock.advance_ns(100);
        h[0].send(&Frame::new(2, false, &[2])).unwrap();
        h[1].send(&Frame::new(9, false, &[9])).unwrap();
        clock.advance_ns(399);
        assert!(
            h[1].try_recv().unwrap().is_none(),
            "1 ns before the latency"
        );
        clock.advance_ns(1);
        assert_eq!(h[1].try_recv().unwrap().map(|f| f.id), Some(1));
        assert!(
            h[1].try_recv().unwrap().is_none(),
            "the second is 100 ns younger"
        );
        clock.advance_ns(100);
        assert_eq!(h[1].try_recv().unwrap().map(|f| f.id), Some(2));
        assert_eq!(h[0].try_recv().unwrap().map(|f| f.id), Some(9));
        assert!(h[0].try_recv().unwrap().is_none() && h[1].try_recv().unwrap().is_none());
        let mut untimed = hub(2, 4, None);
        untimed[1].send(&Frame::new(7, false, &[7])).unwrap();
        assert_eq!(untimed[0].try_recv().unwrap().map(|f| f.id), Some(7));
    }
}
