//! Time across hosts. Each host stamps with its own `CLOCK_MONOTONIC`, which counts from its
//! own boot: two hosts' stamps differ by an offset of hours. A gateway asks each peer for its
//! clock (NTP's exchange: `t1` sent here, `t2` received there, `t3` answered there, `t4`
//! received here), and takes the offset of the sample of least round trip among the newest
//! few: a reply delayed on the way (a busy core, a queue on the link) has a long round trip and
//! a skewed offset, and is passed over. The true offset lies within half that round trip of
//! the estimate, which is its uncertainty. Frames from the peer have their stamps moved onto
//! this host's clock by the estimate ([`crate::translate`]).

use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};

/// One request and its answer, each stamp on its own host's clock, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockSample {
    pub t1: u64,
    pub t2: u64,
    pub t3: u64,
    pub t4: u64,
}

impl ClockSample {
    /// The peer's clock minus this host's, by this exchange.
    pub fn offset_ns(&self) -> i64 {
        let (t1, t2, t3, t4) = (
            self.t1 as i128,
            self.t2 as i128,
            self.t3 as i128,
            self.t4 as i128,
        );
        (((t2 - t1) + (t3 - t4)) / 2) as i64
    }

    /// The time on the wire, both ways (the peer's own time to answer left out).
    pub fn round_trip_ns(&self) -> u64 {
        let here = self.t4.saturating_sub(self.t1);
        let there = self.t3.saturating_sub(self.t2);
        here.saturating_sub(there)
    }
}

/// An estimate of a peer's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Offset {
    /// The peer's clock minus this host's.
    pub offset_ns: i64,
    /// Half the round trip of the sample it came from: the true offset is within it.
    pub uncertainty_ns: u64,
}

/// The newest `window` samples of one peer; the estimate is the one of least round trip.
#[derive(Debug)]
pub struct ClockFilter {
    samples: Vec<ClockSample>,
    next: usize,
    window: usize,
}

impl ClockFilter {
    pub fn new(window: usize) -> ClockFilter {
        ClockFilter {
            samples: Vec::with_capacity(window.max(1)),
            next: 0,
            window: window.max(1),
        }
    }

    /// Takes a sample (no allocation once the window is full); an answer stamped before its
    /// request on the same host is refused.
    pub fn push(&mut self, s: ClockSample) -> bool {
        if s.t4 < s.t1 || s.t3 < s.t2 {
            return false;
        }
        if self.samples.len() < self.window {
            self.samples.push(s);
        } else {
            self.samples[self.next] = s;
        }
        self.next = (self.next + 1) % self.window;
        true
    }

    pub fn estimate(&self) -> Option<Offset> {
        self.samples
            .iter()
            .min_by_key(|s| s.round_trip_ns())
            .map(|s| Offset {
                offset_ns: s.offset_ns(),
                uncertainty_ns: s.round_trip_ns() / 2,
            })
    }
}

/// A peer's clock as the gateway's threads share it: the clock thread writes, the thread
/// that publishes the peer's frames reads. Plain atomics, no lock on the frame path.
#[derive(Debug, Default)]
pub struct PeerClock {
    offset_ns: AtomicI64,
    uncertainty_ns: AtomicU64,
    /// This host's time of the peer's last answer; 0: never.
    answered_ns: AtomicU64,
    samples: AtomicU64,
}

impl PeerClock {
    pub fn set(&self, o: Offset, now_ns: u64) {
        self.offset_ns.store(o.offset_ns, Ordering::Relaxed);
        self.uncertainty_ns
            .store(o.uncertainty_ns, Ordering::Relaxed);
        self.samples.fetch_add(1, Ordering::Relaxed);
        // Last, with release: a reader that sees the answer sees its offset.
        self.answered_ns.store(now_ns, Ordering::Release);
    }

    /// The offset, where the peer answered within `timeout_ns` of `now_ns`; `None` before its
    /// first answer and while it is silent (the link is down: its frames are not of now).
    pub fn offset_if_live(&self, now_ns: u64, timeout_ns: u64) -> Option<i64> {
        let answered = self.answered_ns.load(Ordering::Acquire);
        (answered != 0 && now_ns.saturating_sub(answered) <= timeout_ns)
            .then(|| self.offset_ns.load(Ordering::Relaxed))
    }

    pub fn estimate(&self) -> Option<Offset> {
        (self.answered_ns.load(Ordering::Acquire) != 0).then(|| Offset {
            offset_ns: self.offset_ns.load(Ordering::Relaxed),
            uncertainty_ns: self.uncertainty_ns.load(Ordering::Relaxed),
        })
    }

    pub fn samples(&self) -> u64 {
        self.samples.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An exchange with a peer whose clock is `offset` ahead, `out` and `back` on the wire.
    fn exchange(t1: u64, offset: i64, out: u64, back: u64, think: u64) -> ClockSample {
        let t2 = (t1 + out) as i64 + offset;
        let t3 = t2 + think as i64;
        let t4 = (t3 - offset) as u64 + back;
        ClockSample {
            t1,
            t2: t2 as u64,
            t3: t3 as u64,
            t4,
        }
    }

    #[test]
    fn a_symmetric_exchange_gives_the_offset_exactly() {
        let s = exchange(1_000_000, 3_600_000_000_000, 200_000, 200_000, 50_000);
        assert_eq!(s.offset_ns(), 3_600_000_000_000);
        assert_eq!(s.round_trip_ns(), 400_000);
        let behind = exchange(5_000_000_000_000, -4_000_000_000_000, 100, 100, 0);
        assert_eq!(behind.offset_ns(), -4_000_000_000_000);
    }

    #[test]
    fn the_least_delayed_sample_wins_and_bounds_the_error() {
        let truth = 1_234_567_890i64;
        let mut f = ClockFilter::new(4);
        // A reply held up 5 ms on the way back skews its own offset by 2.5 ms.
        f.push(exchange(10_000, truth, 100_000, 5_000_000, 10_000));
        let skewed = f.estimate().unwrap();
        assert!((skewed.offset_ns - truth).unsigned_abs() > 2_000_000);
        assert!((skewed.offset_ns - truth).unsigned_abs() <= skewed.uncertainty_ns);
        f.push(exchange(20_000_000, truth, 90_000, 110_000, 10_000));
        let good = f.estimate().unwrap();
        assert!(
            (good.offset_ns - truth).unsigned_abs() <= 10_000,
            "{good:?}"
        );
        assert_eq!(good.uncertainty_ns, 100_000);
        // The good sample ages out of a window of 4 after four newer ones.
        for i in 0..4 {
            f.push(exchange(
                30_000_000 + i * 1_000_000,
                truth,
                1_000_000,
                1_000_000,
                0,
            ));
        }
        assert_eq!(f.estimate().unwrap().uncertainty_ns, 1_000_000);
    }

    #[test]
    fn an_answer_before_its_request_is_refused() {
        let mut f = ClockFilter::new(2);
        assert!(!f.push(ClockSample {
            t1: 10,
            t2: 5,
            t3: 6,
            t4: 9
        }));
        assert_eq!(f.estimate(), None);
    }

    #[test]
    fn a_silent_peer_has_no_offset_to_translate_by() {
        let c = PeerClock::default();
        assert_eq!(c.offset_if_live(1_000, 500), None, "never answered");
        c.set(
            Offset {
                offset_ns: -7,
                uncertainty_ns: 1,
            },
            1_000,
        );
        assert_eq!(c.offset_if_live(1_400, 500), Some(-7));
        assert_eq!(c.offset_if_live(1_600, 500), None, "silent too long");
    }
}
