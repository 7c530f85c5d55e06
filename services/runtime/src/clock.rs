//! The one clock of the runtime: `CLOCK_MONOTONIC`, shared by every process of the host, so that
//! stamps taken in different services can be subtracted.

use std::sync::OnceLock;

use shared_types::{Epoch, MonoNs};

/// Now, in `CLOCK_MONOTONIC` nanoseconds. No allocation, no system call beyond the vDSO.
pub fn monotonic_ns() -> MonoNs {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec; CLOCK_MONOTONIC is always available on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// This process's [`Epoch`]: the monotonic time of the first call, which [`crate::start`] makes
/// before anything is published. Each restart of a service gets a larger one.
pub fn process_epoch() -> Epoch {
    static EPOCH: OnceLock<Epoch> = OnceLock::new();
    *EPOCH.get_or_init(monotonic_ns)
}

/// Sleeps until the monotonic time `t_ns` (at once if it has passed): an absolute
/// `clock_nanosleep`, so the wake-up does not drift by the time it took to get here.
pub fn sleep_until_ns(t_ns: MonoNs) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: a valid timespec; EINTR (a signal) only ends the sleep early, which the loop
    // repeats.
    while monotonic_ns() < t_ns {
        unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
    }
}

/// Nanoseconds from `earlier` to `later`, zero when `earlier` is unset (0) or later.
pub fn elapsed_ns(earlier: MonoNs, later: MonoNs) -> u64 {
    if earlier == 0 {
        0
    } else {
        later.saturating_sub(earlier)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_never_goes_back() {
        let mut last = monotonic_ns();
        for _ in 0..1000 {
            let now = monotonic_ns();
            assert!(now >= last);
            last = now;
        }
        assert_eq!(elapsed_ns(0, last), 0);
        assert_eq!(elapsed_ns(last, last + 5), 5);
    }
}
