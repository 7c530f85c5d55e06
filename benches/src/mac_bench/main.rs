//! `mac-bench`: what the control frames' MAC costs per frame (`pp_runtime::auth`), signing and
//! verifying a `TargetCommand` and a `SafetyVerdict`, beside the peer every frame pays anyway:
//! copying it (a publish writes the frame into shared memory). Each operation is timed alone
//! with the monotonic clock, `--frames` times; the table gives the median, p99 and max.
//!
//!   cargo run --release -p pp_benches --bin mac-bench

use std::hint::black_box;

use clap::Parser;
use hdrhistogram::Histogram;
use pp_runtime::auth::{KEY_LEN, Key, Signed};
use pp_runtime::monotonic_ns;
use shared_types::{CycleStamps, Pose, SafetyVerdict, TargetCommand};

#[derive(Parser)]
struct Args {
    /// Frames timed per operation.
    #[arg(long, default_value_t = 200_000)]
    frames: u64,
}

fn command(seq: u64) -> TargetCommand {
    TargetCommand {
        seq,
        epoch: 1,
        cycle_id: seq,
        stamps: CycleStamps::default(),
        pose: Pose::IDENTITY,
        gripper_close: 0,
        flags: 0,
        mac: [0; 16],
    }
}

fn verdict(seq: u64) -> SafetyVerdict {
    SafetyVerdict {
        seq,
        epoch: 1,
        t_ns: seq,
        cycle_id: seq,
        state: 0,
        reason: 0,
        source: 0,
        _reserved: 0,
        mac: [0; 16],
    }
}

/// Times `op` on `frames` fresh frames; nanoseconds per call.
fn time<T: Signed + Copy>(
    frames: u64,
    make: impl Fn(u64) -> T,
    mut op: impl FnMut(&mut T),
) -> Histogram<u64> {
    let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).expect("histogram");
    for i in 0..frames {
        let mut f = make(i);
        let t0 = monotonic_ns();
        op(&mut f);
        let dt = monotonic_ns() - t0;
        black_box(&f);
        h.record(dt.max(1)).expect("in range");
    }
    h
}

fn row(what: &str, h: &Histogram<u64>) {
    println!(
        "{what:<28} {:>9.2} {:>9.2} {:>9.2}",
        h.value_at_quantile(0.5) as f64 / 1e3,
        h.value_at_quantile(0.99) as f64 / 1e3,
        h.max() as f64 / 1e3
    );
}

fn main() {
    let args = Args::parse();
    let key = Key::from_bytes([7; KEY_LEN]);
    println!(
        "frames {} per row (us)         median       p99       max",
        args.frames
    );
    let copy = time(args.frames, command, |f| {
        let out = black_box(*f);
        black_box(&out);
    });
    row("TargetCommand copy (peer)", &copy);
    row(
        "TargetCommand sign",
        &time(args.frames, command, |f| key.sign(f)),
    );
    let signed = |i| {
        let mut c = command(i);
        key.sign(&mut c);
        c
    };
    row(
        "TargetCommand verify",
        &time(args.frames, signed, |f| assert!(key.verify(f))),
    );
    row(
        "SafetyVerdict sign",
        &time(args.frames, verdict, |f| key.sign(f)),
    );
    let signed = |i| {
        let mut v = verdict(i);
        key.sign(&mut v);
        v
    };
    row(
        "SafetyVerdict verify",
        &time(args.frames, signed, |f| assert!(key.verify(f))),
    );
}
