//! Procedural object textures that a point tracker can follow: tileable multi-octave value noise
//! (blobs from about 3 to 12 pixels at the cameras' distance) with sparse specks, one seed per
//! object so that no two surfaces share a pattern (MuJoCo's built-in random marks repeat from
//! texture to texture and are finer than a pixel here, which leaves features ambiguous and
//! flickering). Deterministic: the same seed gives the same PNG bytes.

use mujoco_rs::renderer::png;

/// Side of every generated texture, texels.
pub const SIZE: usize = 256;

fn hash(seed: u64, a: u64, b: u64, c: u64) -> f64 {
    // SplitMix64 over the combined inputs: cheap, well mixed, stable across platforms.
    let mut z = seed
        ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ c.wrapping_mul(0x1656_67B1_9E37_79F9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

/// Tileable value noise in [-1, 1] at texel (x, y) with lattice cell `cell` texels.
fn value_noise(seed: u64, octave: u64, x: usize, y: usize, cell: usize) -> f64 {
    let period = (SIZE / cell) as u64;
    let (gx, gy) = (x / cell, y / cell);
    let (fx, fy) = (
        (x % cell) as f64 / cell as f64,
        (y % cell) as f64 / cell as f64,
    );
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(fx), s(fy));
    let v = |i: u64, j: u64| hash(seed, octave, i % period, j % period);
    let (i, j) = (gx as u64, gy as u64);
    let top = v(i, j) * (1.0 - sx) + v(i + 1, j) * sx;
    let bottom = v(i, j + 1) * (1.0 - sx) + v(i + 1, j + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// An RGB8 texture: `base` colour (0..1) modulated by noise of relative `contrast`.
pub fn noise_rgb(seed: u64, base: [f64; 3], contrast: f64) -> Vec<u8> {
    let octaves = [(64usize, 0.45), (32, 0.3), (16, 0.25)];
    let mut rgb = Vec::with_capacity(SIZE * SIZE * 3);
    for y in 0..SIZE {
        for x in 0..SIZE {
            let mut n: f64 = octaves
                .iter()
                .enumerate()
                .map(|(o, &(cell, amp))| amp * value_noise(seed, o as u64, x, y, cell))
                .sum();
            // Sparse dark specks, 4x4 texels, on about 3 % of cells.
            let speck = hash(seed, 99, (x / 4) as u64, (y / 4) as u64);
            if speck > 0.94 {
                n -= 0.8;
            }
            let k = (1.0 + contrast * n).clamp(0.05, 1.6);
            for c in base {
                rgb.push(((c * k).clamp(0.0, 1.0) * 255.0).round() as u8);
            }
        }
    }
    rgb
}

/// The PNG file of [`noise_rgb`].
pub fn noise_png(seed: u64, base: [f64; 3], contrast: f64) -> Vec<u8> {
    let rgb = noise_rgb(seed, base, contrast);
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, SIZE as u32, SIZE as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().expect("in-memory PNG header");
        w.write_image_data(&rgb).expect("in-memory PNG data");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_texture_other_seed_another() {
        let a = noise_rgb(1, [0.8, 0.6, 0.3], 0.5);
        assert_eq!(a, noise_rgb(1, [0.8, 0.6, 0.3], 0.5));
        let b = noise_rgb(2, [0.8, 0.6, 0.3], 0.5);
        let differ = a.iter().zip(&b).filter(|(x, y)| x != y).count();
        assert!(differ > a.len() / 2, "seeds give different patterns");
        // Contrast enough for features: a spread of grey levels.
        let (lo, hi) = a
            .iter()
            .fold((255u8, 0u8), |(l, h), &v| (l.min(v), h.max(v)));
        assert!(hi - lo > 100, "levels {lo}..{hi}");
    }
}
