//! The payloads of the benchmark: two blobs and two frames of the wire contract. Each carries a
//! sequence number and the send stamp in its first 16 bytes, so that the byte-stream peers can
//! read them without knowing the type.

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use shared_types::{KeypointFrame, PlainData, StereoFrame};

#[repr(C)]
#[derive(Debug, ZeroCopySend)]
#[type_name("pointpolicy-bench::Blob64")]
pub struct Blob64 {
    pub seq: u64,
    pub t_send_ns: u64,
    pub data: [u8; 48],
}

#[repr(C)]
#[derive(Debug, ZeroCopySend)]
#[type_name("pointpolicy-bench::Blob4k")]
pub struct Blob4k {
    pub seq: u64,
    pub t_send_ns: u64,
    pub data: [u8; 4080],
}

// SAFETY: repr(C), two u64 then bytes: no padding, every bit pattern valid.
unsafe impl PlainData for Blob64 {}
// SAFETY: as above.
unsafe impl PlainData for Blob4k {}

/// A payload whose first 16 bytes are (seq, t_send_ns).
pub trait Stamped: PlainData {
    const NAME: &'static str;
    fn set_stamp(&mut self, seq: u64, t_send_ns: u64);
    fn stamp(&self) -> (u64, u64);
}

impl Stamped for Blob64 {
    const NAME: &'static str = "64 B";
    fn set_stamp(&mut self, seq: u64, t: u64) {
        (self.seq, self.t_send_ns) = (seq, t);
    }
    fn stamp(&self) -> (u64, u64) {
        (self.seq, self.t_send_ns)
    }
}

impl Stamped for Blob4k {
    const NAME: &'static str = "4 KiB";
    fn set_stamp(&mut self, seq: u64, t: u64) {
        (self.seq, self.t_send_ns) = (seq, t);
    }
    fn stamp(&self) -> (u64, u64) {
        (self.seq, self.t_send_ns)
    }
}

// KeypointFrame starts with cycle_id, frame_seq; StereoFrame with frame_seq, cycle_id. The
// benchmark uses the first two u64 of each, as the byte-stream peers do.
impl Stamped for KeypointFrame {
    const NAME: &'static str = "KeypointFrame";
    fn set_stamp(&mut self, seq: u64, t: u64) {
        (self.cycle_id, self.frame_seq) = (seq, t);
    }
    fn stamp(&self) -> (u64, u64) {
        (self.cycle_id, self.frame_seq)
    }
}

impl Stamped for StereoFrame {
    const NAME: &'static str = "StereoFrame";
    fn set_stamp(&mut self, seq: u64, t: u64) {
        (self.header.frame_seq, self.header.cycle_id) = (seq, t);
    }
    fn stamp(&self) -> (u64, u64) {
        (self.header.frame_seq, self.header.cycle_id)
    }
}

/// Reads (seq, t_send_ns) from the first 16 bytes of a byte-stream message.
pub fn stamp_of(bytes: &[u8]) -> (u64, u64) {
    let seq = u64::from_ne_bytes(bytes[0..8].try_into().expect("16-byte header"));
    let t = u64::from_ne_bytes(bytes[8..16].try_into().expect("16-byte header"));
    (seq, t)
}

pub fn write_stamp(bytes: &mut [u8], seq: u64, t: u64) {
    bytes[0..8].copy_from_slice(&seq.to_ne_bytes());
    bytes[8..16].copy_from_slice(&t.to_ne_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blobs_have_the_advertised_sizes_and_stamps_sit_first() {
        assert_eq!(size_of::<Blob64>(), 64);
        assert_eq!(size_of::<Blob4k>(), 4096);
        assert_eq!(core::mem::offset_of!(StereoFrame, header), 0);
        let mut b = [0u8; 64];
        write_stamp(&mut b, 7, 99);
        assert_eq!(stamp_of(&b), (7, 99));
    }
}
