//! The bus: one small trait (send, non-blocking receive), as python-can's `BusABC`, and the
//! in-process backend the offline simulator uses. SocketCAN backends implement the same trait.

pub mod socketcan;

use std::collections::VecDeque;

/// A CAN (FD) frame: ID, length and up to 64 data bytes, by value (no allocation).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// Identifier without flags.
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Data length in bytes.
    pub len: u8,
    /// Payload (bytes past `len` are zero).
    pub data: [u8; 64],
}

impl Frame {
    /// A frame from a payload slice (at most 64 bytes are taken).
    pub fn new(id: u32, extended: bool, payload: &[u8]) -> Frame {
        let n = payload.len().min(64);
        let mut data = [0u8; 64];
        data[..n].copy_from_slice(&payload[..n]);
        Frame {
            id,
            extended,
            len: n as u8,
            data,
        }
    }

    /// The payload.
    pub fn payload(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }
}

impl std::fmt::Debug for Frame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", crate::dbc::candump::format_frame(self))
    }
}

/// A send failure.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The transmit queue is full (SocketCAN ENOBUFS): the frame was not sent.
    #[error("transmit queue full")]
    QueueFull,
    /// The interface is down or gone.
    #[error("interface down: {0}")]
    Down(String),
    /// Anything else from the OS.
    #[error("bus I/O: {0}")]
    Io(String),
}

/// One CAN interface as a node sees it.
pub trait Bus {
    /// Queues a frame for transmission without blocking.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError>;
    /// Takes one received frame if there is one, without blocking.
    fn try_recv(&mut self) -> Result<Option<Frame>, BusError>;
}

/// An in-process bus segment: every frame sent by one end is received by the other after a fixed
/// latency in ticks of the owner's clock. Capacity is fixed at construction (no allocation while
/// running); a full queue is reported like SocketCAN's ENOBUFS.
#[derive(Debug)]
pub struct InProcessLink {
    queues: [VecDeque<(u64, Frame)>; 2],
    capacity: usize,
    latency_ticks: u64,
    now: u64,
}

/// One end of an [`InProcessLink`].
pub struct LinkEnd<'a> {
    link: &'a mut InProcessLink,
    side: usize,
}

impl InProcessLink {
    /// A link with `capacity` frames in flight per direction and a latency in ticks.
    pub fn new(capacity: usize, latency_ticks: u64) -> Self {
        InProcessLink {
            queues: [
                VecDeque::with_capacity(capacity),
                VecDeque::with_capacity(capacity),
            ],
            capacity,
            latency_ticks,
            now: 0,
        }
    }

    /// Sets the clock (ticks) that latency is measured in.
    pub fn set_now(&mut self, tick: u64) {
        self.now = tick;
    }

    /// End 0 or 1.
    pub fn end(&mut self, side: usize) -> LinkEnd<'_> {
        LinkEnd {
            link: self,
            side: side & 1,
        }
    }
}

impl Bus for LinkEnd<'_> {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let q = &mut self.link.queues[1 - self.side];
        if q.len() >= self.link.capacity {
            return Err(BusError::QueueFull);
        }
        q.push_back((self.link.now + self.link.latency_ticks, *frame));
        Ok(())
    }

    fn try_recv(&mut self) -> Result<Option<Frame>, BusError> {
        let now = self.link.now;
        let q = &mut self.link.queues[self.side];
        match q.front() {
            Some(&(due, _)) if due <= now => Ok(q.pop_front().map(|(_, f)| f)),
            _ => Ok(None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_delivers_in_order_after_latency_and_reports_full() {
        let mut l = InProcessLink::new(2, 1);
        l.end(0).send(&Frame::new(1, false, &[1])).unwrap();
        l.end(0).send(&Frame::new(2, false, &[2])).unwrap();
        assert!(matches!(
            l.end(0).send(&Frame::new(3, false, &[3])),
            Err(BusError::QueueFull)
        ));
        assert!(
            l.end(1).try_recv().unwrap().is_none(),
            "latency not yet elapsed"
        );
        l.set_now(1);
        assert_eq!(l.end(1).try_recv().unwrap().unwrap().id, 1);
        assert_eq!(l.end(1).try_recv().unwrap().unwrap().id, 2);
        assert!(l.end(1).try_recv().unwrap().is_none());
        assert!(
            l.end(0).try_recv().unwrap().is_none(),
            "no echo to the sender"
        );
    }
}
