//! Appearance templates: a square grey patch kept for a tracked point, and the zero-mean
//! normalised cross-correlation (OpenCV's `TM_CCOEFF_NORMED`) of it with the image, at one place
//! or searched for around one. Computed here rather than by `matchTemplate`: for patches this
//! small, OpenCV's per-call overhead (header checks, a result Mat, a DFT size decision) costs
//! more than the sums, and a frame makes hundreds of these calls. No allocation.

use opencv::core::{Mat, Point2f, Rect};
use opencv::prelude::*;

use crate::tracking::{VisionError, parabola_peak};

/// The farthest a patch is searched for, pixels from where it is expected.
pub const MAX_RADIUS: i32 = 64;
/// Candidate places in one row of a search.
const ROW: usize = 2 * MAX_RADIUS as usize + 1;

/// A `S` x `S` grey patch (`S` at most 16), with the sums its correlation needs.
#[derive(Debug, Clone, Copy)]
pub struct Patch<const S: usize> {
    pixels: [[u8; S]; S],
    sum: u32,
    sum_sq: u64,
}

impl<const S: usize> Default for Patch<S> {
    fn default() -> Self {
        Patch {
            pixels: [[0; S]; S],
            sum: 0,
            sum_sq: 0,
        }
    }
}

/// Where the `S` x `S` patch centred on `p` lies in `gray`, or None where it would cross the
/// border.
pub fn window<const S: usize>(gray: &Mat, p: Point2f) -> Option<Rect> {
    let s = S as i32;
    let r = Rect::new(p.x.round() as i32 - s / 2, p.y.round() as i32 - s / 2, s, s);
    (r.x >= 0 && r.y >= 0 && r.x + s <= gray.cols() && r.y + s <= gray.rows()).then_some(r)
}

/// The bytes of an 8-bit one-channel image, and the bytes from one row to the next.
fn image(gray: &Mat) -> Result<(&[u8], usize), VisionError> {
    if gray.typ() != opencv::core::CV_8UC1 {
        return Err(VisionError::OpenCv(opencv::Error::new(
            opencv::core::StsBadArg,
            format!(
                "appearance patches need an 8-bit grey image, got type {}",
                gray.typ()
            ),
        )));
    }
    Ok((gray.data_bytes()?, gray.step1(0)?))
}

impl<const S: usize> Patch<S> {
    const AREA: f64 = {
        assert!(S <= 16, "the sums of a wider patch overflow a u32");
        (S * S) as f64
    };

    /// The patch of `gray` (8-bit, one channel) centred on `p`, or None near the border.
    pub fn at(gray: &Mat, p: Point2f) -> Result<Option<Patch<S>>, VisionError> {
        let Some(r) = window::<S>(gray, p) else {
            return Ok(None);
        };
        let mut patch = Patch::default();
        for (row, out) in patch.pixels.iter_mut().enumerate() {
            let line = gray.at_row::<u8>(r.y + row as i32)?;
            out.copy_from_slice(&line[r.x as usize..r.x as usize + S]);
        }
        for &v in patch.pixels.iter().flatten() {
            patch.sum += u32::from(v);
            patch.sum_sq += u64::from(u32::from(v) * u32::from(v));
        }
        Ok(Some(patch))
    }

    /// The correlation of the window with top-left corner (x, y) of the 8-bit image `data` (rows
    /// `step` bytes apart; the window inside it) with this patch, from the window's sums and the
    /// cross sum.
    fn score(&self, data: &[u8], step: usize, x: usize, y: usize) -> f32 {
        let (mut sa, mut saa, mut sab) = (0u32, 0u32, 0u32);
        for (row, t) in self.pixels.iter().enumerate() {
            let at = (y + row) * step + x;
            for (&a, &b) in data[at..at + S].iter().zip(t) {
                let (a, b) = (u32::from(a), u32::from(b));
                sa += a;
                saa += a * a;
                sab += a * b;
            }
        }
        self.correlation(sa, saa, sab)
    }

    /// The correlation from a window's sum, sum of squares and cross sum with this patch.
    fn correlation(&self, sa: u32, saa: u32, sab: u32) -> f32 {
        // 255^2 * 16^2 < 2^24: the sums of a patch up to 16 wide are exact in a u32.
        let (sa, sb) = (f64::from(sa), f64::from(self.sum));
        let cov = f64::from(sab) - sa * sb / Self::AREA;
        let va = f64::from(saa) - sa * sa / Self::AREA;
        let vb = self.sum_sq as f64 - sb * sb / Self::AREA;
        if va <= 1e-9 || vb <= 1e-9 {
            // A flat patch correlates with nothing (OpenCV gives 1 for two flat ones; a flat
            // patch is no feature to follow).
            return 0.0;
        }
        (cov / (va * vb).sqrt()) as f32
    }

    /// The correlation with the patch of `gray` centred on `p`; -1 where it crosses the border.
    pub fn ncc(&self, gray: &Mat, p: Point2f) -> Result<f32, VisionError> {
        match window::<S>(gray, p) {
            Some(r) => {
                let (data, step) = image(gray)?;
                Ok(self.score(data, step, r.x as usize, r.y as usize))
            }
            None => Ok(-1.0),
        }
    }

    /// The best place of this patch within `radius` pixels (at most `MAX_RADIUS`) of `around`
    /// (each axis), sub-pixel by a parabola through the peak, with its correlation.
    pub fn search(
        &self,
        gray: &Mat,
        around: Point2f,
        radius: i32,
    ) -> Result<Option<(Point2f, f32)>, VisionError> {
        let s = S as i32;
        let radius = radius.min(MAX_RADIUS);
        let (cx, cy) = (
            around.x.round() as i32 - s / 2,
            around.y.round() as i32 - s / 2,
        );
        let (x0, y0) = ((cx - radius).max(0), (cy - radius).max(0));
        let (x1, y1) = (
            (cx + radius).min(gray.cols() - s),
            (cy + radius).min(gray.rows() - s),
        );
        if x1 < x0 || y1 < y0 {
            return Ok(None);
        }
        let (data, step) = image(gray)?;
        let score = |x: i32, y: i32| self.score(data, step, x as usize, y as usize);
        // A row of candidate places at a time, each sum accumulated for all of them at once:
        // the innermost loop runs along contiguous pixels, which vectorises.
        let n = (x1 - x0 + 1) as usize;
        let (mut best, mut at) = (f32::MIN, (x0, y0));
        for y in y0..=y1 {
            let (mut sa, mut saa, mut sab) = ([0u32; ROW], [0u32; ROW], [0u32; ROW]);
            for (row, t) in self.pixels.iter().enumerate() {
                let line = (y as usize + row) * step + x0 as usize;
                for (col, &b) in t.iter().enumerate() {
                    let b = u32::from(b);
                    let pixels = &data[line + col..line + col + n];
                    for (((a, sa), saa), sab) in
                        pixels.iter().zip(&mut sa).zip(&mut saa).zip(&mut sab)
                    {
                        let a = u32::from(*a);
                        *sa += a;
                        *saa += a * a;
                        *sab += a * b;
                    }
                }
            }
            for k in 0..n {
                let v = self.correlation(sa[k], saa[k], sab[k]);
                if v > best {
                    (best, at) = (v, (x0 + k as i32, y));
                }
            }
        }
        let (x, y) = at;
        let dx = if x > x0 && x < x1 {
            parabola_peak(score(x - 1, y), best, score(x + 1, y))
        } else {
            0.0
        };
        let dy = if y > y0 && y < y1 {
            parabola_peak(score(x, y - 1), best, score(x, y + 1))
        } else {
            0.0
        };
        let half = (s / 2) as f32;
        Ok(Some((
            Point2f::new(x as f32 + half + dx, y as f32 + half + dy),
            best,
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{CV_8UC1, Scalar};
    use opencv::imgproc;

    fn noise() -> Mat {
        let mut a = Mat::new_rows_cols_with_default(60, 60, CV_8UC1, Scalar::all(0.0)).unwrap();
        opencv::core::randu(&mut a, &Scalar::all(0.0), &Scalar::all(255.0)).unwrap();
        a
    }

    fn opencv_ncc(image: &Mat, at: Rect, template: &impl opencv::core::ToInputArray) -> f32 {
        let mut score = Mat::default();
        let roi = Mat::roi(image, at).unwrap();
        imgproc::match_template_def(&roi, template, &mut score, imgproc::TM_CCOEFF_NORMED).unwrap();
        *score.at_2d::<f32>(0, 0).unwrap()
    }

    #[test]
    fn the_correlation_is_opencvs() {
        let a = noise();
        let mut b = Mat::default();
        opencv::core::add_weighted_def(&a, 0.7, &a, 0.0, 20.0, &mut b).unwrap();
        let p = Point2f::new(20.0, 22.0);
        let t = Patch::<15>::at(&a, p).unwrap().unwrap();
        let templ = Mat::roi(&a, window::<15>(&a, p).unwrap()).unwrap();
        for (other, q) in [(&b, p), (&a, Point2f::new(27.0, 31.0))] {
            let want = opencv_ncc(other, window::<15>(other, q).unwrap(), &templ);
            let got = t.ncc(other, q).unwrap();
            assert!((got - want).abs() < 1e-4, "{got} against OpenCV's {want}");
        }
        let eleven = Patch::<11>::at(&a, p).unwrap().unwrap();
        assert!((eleven.ncc(&b, p).unwrap() - 1.0).abs() < 1e-4);
    }

    #[test]
    fn the_search_finds_opencvs_best_place() {
        let a = noise();
        let mut b = Mat::default();
        imgproc::gaussian_blur_def(&a, &mut b, opencv::core::Size::new(5, 5), 1.5).unwrap();
        let t = Patch::<15>::at(&b, Point2f::new(30.0, 28.0))
            .unwrap()
            .unwrap();
        let mut other = Mat::default();
        opencv::core::add_weighted_def(&b, 0.8, &noise(), 0.2, 0.0, &mut other).unwrap();
        // OpenCV over the same candidates: top-left corners 23-7 ..= 23+7 by 21-7 ..= 21+7.
        let area = Rect::new(16, 14, 15 + 14, 15 + 14);
        let mut score = Mat::default();
        let templ = Mat::roi(&b, window::<15>(&b, Point2f::new(30.0, 28.0)).unwrap()).unwrap();
        imgproc::match_template_def(
            &Mat::roi(&other, area).unwrap(),
            &templ,
            &mut score,
            imgproc::TM_CCOEFF_NORMED,
        )
        .unwrap();
        let (mut best, mut at) = (0.0, opencv::core::Point::default());
        opencv::core::min_max_loc(
            &score,
            None,
            Some(&mut best),
            None,
            Some(&mut at),
            &opencv::core::no_array(),
        )
        .unwrap();
        let (q, got) = t
            .search(&other, Point2f::new(30.0, 28.0), 7)
            .unwrap()
            .unwrap();
        assert!((f64::from(got) - best).abs() < 1e-4, "{got} against {best}");
        let want = Point2f::new((area.x + at.x + 7) as f32, (area.y + at.y + 7) as f32);
        assert!(
            (q.x - want.x).abs() <= 0.5 && (q.y - want.y).abs() <= 0.5,
            "{q:?} against {want:?}"
        );
    }

    #[test]
    fn a_patch_is_found_where_it_moved() {
        let a = noise();
        let mut moved = Mat::default();
        // The image shifted 5 right and 3 down.
        let m = Mat::from_slice_2d(&[[1.0f64, 0.0, 5.0], [0.0, 1.0, 3.0]]).unwrap();
        imgproc::warp_affine_def(&a, &mut moved, &m, a.size().unwrap()).unwrap();
        let t = Patch::<15>::at(&a, Point2f::new(25.0, 25.0))
            .unwrap()
            .unwrap();
        let (q, score) = t
            .search(&moved, Point2f::new(25.0, 25.0), 8)
            .unwrap()
            .unwrap();
        assert!(score > 0.99, "{score}");
        assert!(
            (q.x - 30.0).abs() < 0.1 && (q.y - 28.0).abs() < 0.1,
            "{q:?}"
        );
        // Out of reach: the best within 2 px is no match.
        let (_, far) = t
            .search(&moved, Point2f::new(25.0, 25.0), 2)
            .unwrap()
            .unwrap();
        assert!(far < 0.5, "{far}");
        // Near the border the patch is not there to compare.
        assert_eq!(t.ncc(&a, Point2f::new(3.0, 30.0)).unwrap(), -1.0);
        assert!(
            Patch::<15>::at(&a, Point2f::new(58.0, 30.0))
                .unwrap()
                .is_none()
        );
    }
}
