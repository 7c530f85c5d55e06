//! A small mutation fuzzer for the parsers of what users bring (configuration, calibration,
//! annotation, NPZ): seeds from `tests/fuzz/corpus/<parser>/`, each input one to four
//! mutations of a seed (bit flips, interesting bytes, inserted, deleted, repeated or spliced
//! ranges, numbers replaced by extreme ones, truncation). The property: the parser returns, Ok
//! or Err, and never panics; a panicking input is written to `target/fuzz-crashes/` and the
//! test fails naming it. Not coverage-guided (cargo-fuzz needs a nightly toolchain and
//! sanitizers CI does not have); deterministic for a seed, so a failure reproduces.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

/// The corpus of `parser`: every file of `tests/fuzz/corpus/<parser>/`.
pub fn corpus(parser: &str) -> Vec<Vec<u8>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(parser);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("corpus entry").path())
        .collect();
    files.sort();
    let seeds: Vec<Vec<u8>> = files
        .iter()
        .map(|f| std::fs::read(f).expect("seed"))
        .collect();
    assert!(!seeds.is_empty(), "{}: no seeds", dir.display());
    seeds
}

/// Inputs per parser: `PP_FUZZ_ITERATIONS`, else `default`.
pub fn iterations(default: u64) -> u64 {
    std::env::var("PP_FUZZ_ITERATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Feeds `iterations` mutated inputs to `parse`; returns how many it accepted (Ok).
pub fn fuzz(
    name: &str,
    seeds: &[Vec<u8>],
    iterations: u64,
    mut parse: impl FnMut(&[u8]) -> bool,
) -> u64 {
    let mut rng = XorShift(0x9e37_79b9_7f4a_7c15 ^ name.len() as u64);
    let mut accepted = 0;
    let mut input = Vec::new();
    for i in 0..iterations {
        input.clear();
        input.extend_from_slice(&seeds[rng.below(seeds.len())]);
        for _ in 0..1 + rng.below(4) {
            mutate(&mut input, seeds, &mut rng);
        }
        match catch_unwind(AssertUnwindSafe(|| parse(&input))) {
            Ok(true) => accepted += 1,
            Ok(false) => {}
            Err(_) => {
                let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/fuzz-crashes");
                let _ = std::fs::create_dir_all(&dir);
                let path = dir.join(format!("{name}-{i}.bin"));
                let _ = std::fs::write(&path, &input);
                panic!(
                    "{name}: input {i} panicked the parser; it is in {}",
                    path.display()
                );
            }
        }
    }
    eprintln!("fuzz {name}: {iterations} inputs, {accepted} accepted, none panicked");
    accepted
}

/// The fuzzer's random numbers: xorshift64, deterministic for a seed.
pub struct XorShift(pub u64);

impl XorShift {
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

const INTERESTING: &[u8] = b"\x00\xff\x7f\x80-+.,:;\"'{}[]()=\n\\0123456789eE";
const NUMBERS: &[&str] = &[
    "0",
    "-1",
    "1e309",
    "-1e309",
    "NaN",
    "inf",
    "18446744073709551615",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "1e-320",
    "99999999999999999999999",
    "0.0",
];

fn mutate(b: &mut Vec<u8>, seeds: &[Vec<u8>], rng: &mut XorShift) {
    let len = b.len();
    match rng.below(9) {
        0 if len > 0 => {
            let i = rng.below(len);
            b[i] ^= 1 << rng.below(8);
        }
        1 if len > 0 => {
            let i = rng.below(len);
            b[i] = INTERESTING[rng.below(INTERESTING.len())];
        }
        2 => {
            let i = rng.below(len + 1);
            b.insert(i, INTERESTING[rng.below(INTERESTING.len())]);
        }
        3 if len > 0 => {
            let i = rng.below(len);
            let n = 1 + rng.below((len - i).min(64));
            b.drain(i..i + n);
        }
        4 if len > 0 => {
            let i = rng.below(len);
            let n = 1 + rng.below((len - i).min(64));
            let copy: Vec<u8> = b[i..i + n].to_vec();
            let at = rng.below(len + 1);
            b.splice(at..at, copy);
        }
        5 => {
            let other = &seeds[rng.below(seeds.len())];
            if !other.is_empty() {
                let i = rng.below(other.len());
                let n = 1 + rng.below((other.len() - i).min(256));
                let at = rng.below(len + 1);
                let end = (at + rng.below(64)).min(len);
                b.splice(at..end, other[i..i + n].iter().copied());
            }
        }
        6 => {
            // A run of digits becomes an extreme number.
            // The first digit at or after a random place, wrapping round.
            let from = rng.below(len);
            if let Some(start) = (0..len)
                .map(|k| (from + k) % len)
                .find(|&k| b[k].is_ascii_digit())
            {
                let end = (start..len)
                    .find(|&k| !b[k].is_ascii_digit() && b[k] != b'.')
                    .unwrap_or(len);
                let n = NUMBERS[rng.below(NUMBERS.len())].as_bytes();
                b.splice(start..end, n.iter().copied());
            }
        }
        7 if len > 0 => b.truncate(rng.below(len)),
        _ if len > 0 => {
            // A little-endian length or count field of binary formats: extreme values.
            let i = rng.below(len);
            let v = [0u8, 0xff][rng.below(2)];
            for k in i..(i + 1 + rng.below(8)).min(len) {
                b[k] = v;
            }
        }
        _ => b.push(INTERESTING[rng.below(INTERESTING.len())]),
    }
}

/// Values a word of a frame takes that its consumer must survive: the ends of the integers,
/// NaN, the infinities, -0, huge and tiny floats.
const EXTREME_WORDS: &[u64] = &[
    0,
    1,
    u64::MAX,
    u64::MAX - 1,
    i64::MAX as u64,
    1 << 63,
    u32::MAX as u64,
    0x7ff8_0000_0000_0000, // NaN
    0x7ff0_0000_0000_0000, // +inf
    0xfff0_0000_0000_0000, // -inf
    0x8000_0000_0000_0000, // -0.0
    0x7fef_ffff_ffff_ffff, // f64::MAX
    0x0000_0000_0000_0001, // the smallest subnormal
    0x3ff0_0000_0000_0000, // 1.0
    0xbff0_0000_0000_0000, // -1.0
];

/// The bytes of a plain-data frame.
pub fn frame_bytes<T: shared_types::PlainData>(frame: &mut T) -> &mut [u8] {
    // SAFETY: PlainData is repr(C) without padding, every bit pattern of it a value: its
    // bytes may be written with anything.
    unsafe {
        std::slice::from_raw_parts_mut((frame as *mut T).cast::<u8>(), std::mem::size_of::<T>())
    }
}

/// A frame as a faulty or hostile writer leaves it: one in eight all random bytes; the others
/// `frame` with one to four of its 8-byte words set to extreme values, bits flipped or bytes
/// made random. What the frame's consumer must refuse or survive, never panic on.
pub fn mutate_frame<T: shared_types::PlainData>(frame: &mut T, rng: &mut XorShift) {
    let bytes = frame_bytes(frame);
    let len = bytes.len();
    if rng.below(8) == 0 {
        for chunk in bytes.chunks_mut(8) {
            let r = rng.next().to_le_bytes();
            chunk.copy_from_slice(&r[..chunk.len()]);
        }
        return;
    }
    for _ in 0..1 + rng.below(4) {
        match rng.below(3) {
            0 if len >= 8 => {
                let at = rng.below(len / 8) * 8;
                let w = EXTREME_WORDS[rng.below(EXTREME_WORDS.len())];
                bytes[at..at + 8].copy_from_slice(&w.to_le_bytes());
            }
            1 => {
                let at = rng.below(len);
                bytes[at] ^= 1 << rng.below(8);
            }
            _ => {
                let at = rng.below(len);
                bytes[at] = rng.next() as u8;
            }
        }
    }
}
