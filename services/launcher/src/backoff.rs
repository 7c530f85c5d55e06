//! Restart back-off: the first restart after `initial`, each next one after twice the last, up
//! to `max`; a child that stayed up for `reset_after` starts over at `initial` (like systemd's
//! `RestartSec=` with `RestartSteps=` / `RestartMaxDelaySec=`).

use std::time::Duration;

#[derive(Debug, Clone)]
pub struct Backoff {
    initial: Duration,
    max: Duration,
    reset_after: Duration,
    next: Duration,
}

impl Backoff {
    pub fn new(initial: Duration, max: Duration, reset_after: Duration) -> Self {
        Backoff {
            initial,
            max,
            reset_after,
            next: initial,
        }
    }

    /// The delay before restarting a child that ran for `uptime`.
    pub fn delay_after(&mut self, uptime: Duration) -> Duration {
        if uptime >= self.reset_after {
            self.next = self.initial;
        }
        let d = self.next;
        self.next = (self.next * 2).min(self.max);
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubles_up_to_the_maximum_and_resets_after_a_long_run() {
        let ms = Duration::from_millis;
        let mut b = Backoff::new(ms(100), ms(500), ms(10_000));
        let d: Vec<_> = (0..5).map(|_| b.delay_after(ms(50)).as_millis()).collect();
        assert_eq!(d, [100, 200, 400, 500, 500]);
        assert_eq!(b.delay_after(ms(20_000)), ms(100));
    }
}
