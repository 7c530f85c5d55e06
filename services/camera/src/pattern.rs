//! A synthetic test pattern: a per-view colour gradient with a bar that moves one step per
//! frame, so a viewer (or a test) sees that frames advance. Built once at start-up; each capture
//! is one copy of the base image plus the bar.

use shared_types::method::{IMAGE_BYTES, IMAGE_CHANNELS, IMAGE_HEIGHT, IMAGE_WIDTH};

use crate::backend::{CameraBackend, CaptureError, Shot, view_of};

const BAR_WIDTH_PX: usize = 16;

pub struct TestPattern {
    base: [Vec<u8>; 2],
    frame: [u64; 2],
}

impl TestPattern {
    pub fn new() -> Self {
        let make = |view: usize| {
            let mut img = vec![0u8; IMAGE_BYTES];
            for y in 0..IMAGE_HEIGHT {
                for x in 0..IMAGE_WIDTH {
                    let i = (y * IMAGE_WIDTH + x) * IMAGE_CHANNELS;
                    img[i] = (x * 255 / IMAGE_WIDTH) as u8;
                    img[i + 1] = (y * 255 / IMAGE_HEIGHT) as u8;
                    img[i + 2] = if view == 0 { 64 } else { 192 };
                }
            }
            img
        };
        TestPattern {
            base: [make(0), make(1)],
            frame: [0, 0],
        }
    }

    /// Column where the bar of frame `n` starts.
    pub fn bar_x(n: u64) -> usize {
        (n as usize * 8) % (IMAGE_WIDTH - BAR_WIDTH_PX)
    }
}

impl Default for TestPattern {
    fn default() -> Self {
        Self::new()
    }
}

impl CameraBackend for TestPattern {
    fn capture(&mut self, view: usize, out: &mut [u8]) -> Result<Shot, CaptureError> {
        let frame = view_of(&mut self.frame, view, out)?;
        let t_capture_ns = pp_runtime::monotonic_ns();
        out.copy_from_slice(&self.base[view]);
        let x0 = Self::bar_x(*frame);
        for y in 0..IMAGE_HEIGHT {
            let row = y * IMAGE_WIDTH * IMAGE_CHANNELS;
            out[row + x0 * IMAGE_CHANNELS..row + (x0 + BAR_WIDTH_PX) * IMAGE_CHANNELS].fill(255);
        }
        *frame += 1;
        Ok(Shot {
            t_capture_ns,
            flags: 0,
        })
    }

    fn name(&self) -> &'static str {
        "pattern"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bar_moves_between_frames() {
        let mut p = TestPattern::new();
        let mut a = vec![0u8; IMAGE_BYTES];
        let mut b = vec![0u8; IMAGE_BYTES];
        p.capture(0, &mut a).unwrap();
        p.capture(0, &mut b).unwrap();
        assert_ne!(a, b);
        let x = TestPattern::bar_x(1);
        assert_eq!(&b[x * 3..x * 3 + 3], &[255, 255, 255]);
        assert!(p.capture(2, &mut a).is_err());
    }
}
