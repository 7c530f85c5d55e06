//! Correspondence by learned dense features behind [`Correspondence`]: an ONNX model that maps an
//! image to one feature vector per cell (the reference uses DIFT, a diffusion model's features,
//! which match an object to another instance of its kind), run by ONNX Runtime.
//!
//!   inputs:  image    float32 [1, 3, H, W]  RGB 0..255
//!   outputs: features float32 [1, C, h, w]  one C-vector per cell, stride H / h
//!
//! Each annotated point takes the feature of its reference image at its place (bilinear); on a
//! new frame its candidate places are the cells whose features are most similar (cosine, local
//! maxima reaching `min_similarity`), each refined to a fraction of a cell by a parabola
//! through the neighbours. The points of a rigid body take the candidates that agree with the
//! body's reference layout ([`crate::consistent`]: a drawer front's left and right points look
//! alike, its layout does not); a point on no body, or of a body no layout explains, goes to
//! its most similar place if that match is distinct (Lowe's ratio against the best match away
//! from it). Each placed point is then carried by the local affine transform of its
//! neighbourhood's matches ([`OnnxCorrespondence::refine`]): one cell's match on a plain
//! surface is a few pixels off, the transform of some fifty is not.
//! The tests run a model of the same signature that `scripts/models/make_test_features.py`
//! writes (`services/tracker/models/test_features.onnx`, a fixed random convolution).

use std::path::PathBuf;

use opencv::calib3d;
use opencv::core::{Mat, Point2f, Vector};
use opencv::prelude::*;
use ort::value::TensorRef;

use crate::consistent::{self, Candidate};
use crate::onnx::{Model, load, onnx_error};
use crate::tracking::{
    Correspondence, Support, VisionError, apply_affine, parabola_peak as peak_offset,
};

/// Places kept per point for [`consistent::choose`]: a symmetric body's point has its own
/// place and its twin's among its best few.
const CANDIDATES: usize = 4;
/// The reference's features within this of a point carry it ([`OnnxCorrespondence::refine`]),
/// pixels: about fifty samples, most of them on a body the size of a loaf.
const NEIGHBOURHOOD_PX: f32 = 16.0;
const SAMPLE_SPACING_PX: f32 = 4.0;
/// How far from the point's own match its neighbours' matches are looked for, pixels.
const SEARCH_PX: f32 = 40.0;
/// Neighbours that must agree on the local transform.
const MIN_NEIGHBOURS: usize = 12;
const NEIGHBOUR_RANSAC_PX: f64 = 3.0;

/// Settings (`[tracker.onnx_features]`).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnnxFeatureParams {
    pub model: PathBuf,
    /// Least cosine similarity that places a point.
    #[serde(default = "default_min_similarity")]
    pub min_similarity: f32,
    /// Lowe's ratio: the best match's feature distance below this share of the best one
    /// farther than two cells from it (a point that matches anywhere is not placed).
    #[serde(default = "default_ratio")]
    pub ratio: f32,
    #[serde(default = "default_threads")]
    pub threads: usize,
}

fn default_min_similarity() -> f32 {
    0.6
}
fn default_threads() -> usize {
    1
}
fn default_ratio() -> f32 {
    0.8
}

/// A feature map: `c` channels over `h` x `w` cells, each cell's vector of unit length.
struct Features {
    c: usize,
    h: usize,
    w: usize,
    /// Pixels per cell.
    stride: f32,
    /// Cell-major: the vector of cell (i, j) at `(i * w + j) * c`.
    data: Vec<f32>,
}

impl Features {
    /// The pixel of cell (i, j) moved by (di, dj) of a cell (a sub-cell peak's offset).
    fn pixel(&self, i: usize, j: usize, di: f32, dj: f32) -> [f32; 2] {
        [
            (j as f32 + dj + 0.5) * self.stride - 0.5,
            (i as f32 + di + 0.5) * self.stride - 0.5,
        ]
    }

    /// The cell nearest pixel coordinate `x` along either axis (may lie off the map).
    fn nearest_cell(&self, x: f32) -> isize {
        ((x + 0.5) / self.stride - 0.5).round() as isize
    }

    fn cell(&self, i: usize, j: usize) -> &[f32] {
        let at = (i * self.w + j) * self.c;
        &self.data[at..at + self.c]
    }

    /// The unit feature at pixel (x, y), bilinear between cell centres.
    fn at_pixel(&self, x: f32, y: f32) -> Option<Vec<f32>> {
        let (u, v) = ((x + 0.5) / self.stride - 0.5, (y + 0.5) / self.stride - 0.5);
        if u < 0.0 || v < 0.0 || u > (self.w - 1) as f32 || v > (self.h - 1) as f32 {
            return None;
        }
        let (j0, i0) = (u.floor() as usize, v.floor() as usize);
        let (j1, i1) = ((j0 + 1).min(self.w - 1), (i0 + 1).min(self.h - 1));
        let (fu, fv) = (u - j0 as f32, v - i0 as f32);
        let mut f = vec![0.0f32; self.c];
        for (i, j, wt) in [
            (i0, j0, (1.0 - fu) * (1.0 - fv)),
            (i0, j1, fu * (1.0 - fv)),
            (i1, j0, (1.0 - fu) * fv),
            (i1, j1, fu * fv),
        ] {
            for (d, s) in f.iter_mut().zip(self.cell(i, j)) {
                *d += wt * s;
            }
        }
        normalise(&mut f).then_some(f)
    }
}

fn normalise(v: &mut [f32]) -> bool {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n < 1e-12 {
        return false;
    }
    v.iter_mut().for_each(|x| *x /= n);
    true
}

pub struct OnnxCorrespondence {
    model: Model,
    min_similarity: f32,
    ratio: f32,
    /// Per view, each annotated point's unit feature in the reference (None: off the map).
    references: Vec<Vec<Option<Vec<f32>>>>,
    /// Per view, each annotated point's pixel in the reference.
    points: Vec<Vec<[f32; 2]>>,
    /// Each point's rigid body ([`Correspondence::set_bodies`]).
    bodies: Vec<Option<usize>>,
    /// Per view and point, the reference's features around the point (pixel, unit feature):
    /// their matches carry it by their local transform ([`Self::refine`]).
    neighbours: Vec<Vec<Vec<([f32; 2], Vec<f32>)>>>,
    image: Vec<f32>,
    similarity: Vec<f32>,
}

impl OnnxCorrespondence {
    /// `references`: per view, the reference image (gray) and its annotated points.
    pub fn new(
        params: &OnnxFeatureParams,
        references: &[(Mat, Vec<[f32; 2]>)],
    ) -> Result<OnnxCorrespondence, VisionError> {
        let model = load(
            &params.model,
            params.threads,
            "a dense-feature model (image -> features)",
            &["image"],
            &["features"],
        )?;
        let mut c = OnnxCorrespondence {
            model,
            min_similarity: params.min_similarity,
            ratio: params.ratio,
            references: Vec::new(),
            points: Vec::new(),
            bodies: Vec::new(),
            neighbours: Vec::new(),
            image: Vec::new(),
            similarity: Vec::new(),
        };
        for (gray, points) in references {
            let f = c.features(gray)?;
            c.references
                .push(points.iter().map(|p| f.at_pixel(p[0], p[1])).collect());
            c.points.push(points.clone());
            c.neighbours
                .push(points.iter().map(|p| neighbourhood(&f, *p)).collect());
        }
        Ok(c)
    }

    /// The model's features of `gray` (given as three equal channels), each cell normalised.
    fn features(&mut self, gray: &Mat) -> Result<Features, VisionError> {
        let (w, h) = (gray.cols() as usize, gray.rows() as usize);
        self.image.resize(3 * w * h, 0.0);
        let bytes = gray.data_bytes()?;
        for c in 0..3 {
            for (d, s) in self.image[c * w * h..(c + 1) * w * h].iter_mut().zip(bytes) {
                *d = f32::from(*s);
            }
        }
        let (session, path) = (&mut self.model.session, &self.model.path);
        let image = TensorRef::from_array_view(([1usize, 3, h, w], &self.image[..]))
            .map_err(|e| onnx_error(path, e))?;
        let outputs = session
            .run(ort::inputs!["image" => image])
            .map_err(|e| onnx_error(path, e))?;
        let (shape, data) = outputs["features"]
            .try_extract_tensor::<f32>()
            .map_err(|e| onnx_error(path, e))?;
        if shape.len() != 4 || shape[0] != 1 || shape[2] <= 0 || shape[3] <= 0 {
            return Err(onnx_error(path, format!("features of shape {shape:?}")));
        }
        let (c, fh, fw) = (shape[1] as usize, shape[2] as usize, shape[3] as usize);
        if h % fh != 0 || w % fw != 0 || h / fh != w / fw {
            return Err(onnx_error(
                path,
                format!("features {fh}x{fw} are no whole stride of the {h}x{w} image"),
            ));
        }
        // Channel-major in, cell-major out, each cell normalised.
        let mut cells = vec![0.0f32; c * fh * fw];
        for k in 0..c {
            for cell in 0..fh * fw {
                cells[cell * c + k] = data[k * fh * fw + cell];
            }
        }
        for v in cells.chunks_mut(c) {
            normalise(v);
        }
        Ok(Features {
            c,
            h: fh,
            w: fw,
            stride: (h / fh) as f32,
            data: cells,
        })
    }
}

impl OnnxCorrespondence {
    /// Up to [`CANDIDATES`] places for one point: the local maxima of its similarity map that
    /// reach `min_similarity`, most similar first, each to a fraction of a cell. Also whether
    /// the best is distinct (Lowe's ratio against the best similarity away from it).
    fn candidates(&self, f: &Features, out: &mut Vec<Candidate>) -> bool {
        out.clear();
        let s = |i: usize, j: usize| self.similarity[i * f.w + j];
        for i in 0..f.h {
            for j in 0..f.w {
                let v = s(i, j);
                if v < self.min_similarity {
                    continue;
                }
                let neighbours = (i.saturating_sub(1)..(i + 2).min(f.h))
                    .flat_map(|a| (j.saturating_sub(1)..(j + 2).min(f.w)).map(move |b| (a, b)));
                // A plateau keeps its first cell only.
                let peak = neighbours
                    .filter(|&(a, b)| (a, b) != (i, j))
                    .all(|(a, b)| s(a, b) < v || (s(a, b) == v && (a, b) > (i, j)));
                if !peak {
                    continue;
                }
                let dx = if j > 0 && j + 1 < f.w {
                    peak_offset(s(i, j - 1), v, s(i, j + 1))
                } else {
                    0.0
                };
                let dy = if i > 0 && i + 1 < f.h {
                    peak_offset(s(i - 1, j), v, s(i + 1, j))
                } else {
                    0.0
                };
                out.push(Candidate {
                    at: f.pixel(i, j, dy, dx),
                    similarity: v,
                });
            }
        }
        out.sort_by(|a, b| b.similarity.total_cmp(&a.similarity));
        let Some(best) = out.first().copied() else {
            return false;
        };
        out.truncate(CANDIDATES);
        // The best similarity more than two cells from the best place.
        let (bj, bi) = (
            f.nearest_cell(best.at[0]) as usize,
            f.nearest_cell(best.at[1]) as usize,
        );
        let second = (0..f.h * f.w)
            .filter(|&cell| {
                let (a, b) = (cell / f.w, cell % f.w);
                a.abs_diff(bi) > 2 || b.abs_diff(bj) > 2
            })
            .map(|cell| self.similarity[cell])
            .fold(f32::MIN, f32::max);
        // Distances of unit vectors from their cosines.
        let distance = |cos: f32| (2.0 - 2.0 * cos).max(0.0).sqrt();
        distance(best.similarity) < self.ratio * distance(second)
    }
}

/// The reference's cells around `p`: those within [`NEIGHBOURHOOD_PX`] of it, every one at a
/// stride of [`SAMPLE_SPACING_PX`] or more, about that far apart for a finer one (the same
/// number of samples whatever the model's stride), with their centres.
fn neighbourhood(f: &Features, p: [f32; 2]) -> Vec<([f32; 2], Vec<f32>)> {
    let step = ((SAMPLE_SPACING_PX / f.stride).round() as usize).max(1);
    let mut out = Vec::new();
    for i in (0..f.h).step_by(step) {
        for j in (0..f.w).step_by(step) {
            let at = f.pixel(i, j, 0.0, 0.0);
            if (at[0] - p[0]).hypot(at[1] - p[1]) <= NEIGHBOURHOOD_PX {
                out.push((at, f.cell(i, j).to_vec()));
            }
        }
    }
    out
}

impl OnnxCorrespondence {
    /// Point `i` of `view`, placed at `near` by its own feature, carried instead by the local
    /// transform of its neighbourhood's matches: each reference sample around it matched within
    /// [`SEARCH_PX`] of `near`, an affine transform fitted to them by RANSAC. One cell's match
    /// is a few pixels off on a plain surface (a drawer front's panel), the transform of some
    /// fifty of them is not. None where too few agree or the transform puts the point away
    /// from `near` (the neighbourhood is mostly off the body).
    fn refine(
        &self,
        f: &Features,
        view: usize,
        i: usize,
        near: [f32; 2],
    ) -> Result<Option<[f32; 2]>, VisionError> {
        let reach = (SEARCH_PX / f.stride).ceil() as isize;
        let (ci, cj) = (f.nearest_cell(near[1]), f.nearest_cell(near[0]));
        let (i0, i1) = (
            (ci - reach).max(0) as usize,
            ((ci + reach).min(f.h as isize - 1)).max(0) as usize,
        );
        let (j0, j1) = (
            (cj - reach).max(0) as usize,
            ((cj + reach).min(f.w as isize - 1)).max(0) as usize,
        );
        let (mut from, mut to) = (Vector::<Point2f>::new(), Vector::<Point2f>::new());
        let sim = |a: usize, b: usize, r: &[f32]| -> f32 {
            f.cell(a, b).iter().zip(r).map(|(x, y)| x * y).sum()
        };
        for (at, r) in &self.neighbours[view][i] {
            let (mut best, mut bi, mut bj) = (f32::MIN, i0, j0);
            for a in i0..=i1 {
                for b in j0..=j1 {
                    let s = sim(a, b, r);
                    if s > best {
                        (best, bi, bj) = (s, a, b);
                    }
                }
            }
            if best < self.min_similarity {
                continue;
            }
            let dx = if bj > j0 && bj < j1 {
                peak_offset(sim(bi, bj - 1, r), best, sim(bi, bj + 1, r))
            } else {
                0.0
            };
            let dy = if bi > i0 && bi < i1 {
                peak_offset(sim(bi - 1, bj, r), best, sim(bi + 1, bj, r))
            } else {
                0.0
            };
            from.push(Point2f::new(at[0], at[1]));
            let [x, y] = f.pixel(bi, bj, dy, dx);
            to.push(Point2f::new(x, y));
        }
        if from.len() < MIN_NEIGHBOURS {
            return Ok(None);
        }
        let mut inliers = Mat::default();
        let m = calib3d::estimate_affine_2d(
            &from,
            &to,
            &mut inliers,
            calib3d::RANSAC,
            NEIGHBOUR_RANSAC_PX,
            2000,
            0.995,
            10,
        )?;
        if m.empty() || (opencv::core::count_non_zero(&inliers)? as usize) < MIN_NEIGHBOURS {
            return Ok(None);
        }
        let [u, v] = apply_affine(&m, self.points[view][i])?;
        Ok(((u - near[0]).hypot(v - near[1]) <= consistent::INLIER_PX).then_some([u, v]))
    }
}

impl Correspondence for OnnxCorrespondence {
    /// Each point by its own feature vector: `support` does not apply. The points of a body
    /// go where a map of its reference layout agrees ([`consistent::choose`]); where none
    /// does, and for points on no body, each to its best place if that place is distinct.
    fn transfer(
        &mut self,
        view: usize,
        gray: &Mat,
        _support: Support,
        mask: &Mat,
    ) -> Result<Vec<Option<[f32; 2]>>, VisionError> {
        let f = self.features(gray)?;
        // A cell whose centre the mask excludes matches nothing.
        let masked = |cell: usize| -> bool {
            if mask.empty() {
                return false;
            }
            let (i, j) = (cell / f.w, cell % f.w);
            let (x, y) = (
                ((j as f32 + 0.5) * f.stride) as i32,
                ((i as f32 + 0.5) * f.stride) as i32,
            );
            x < mask.cols() && y < mask.rows() && mask.at_2d::<u8>(y, x).is_ok_and(|&m| m == 0)
        };
        let n = self.references[view].len();
        let mut candidates = vec![Vec::new(); n];
        let mut distinct = vec![false; n];
        self.similarity.resize(f.h * f.w, 0.0);
        for i in 0..n {
            let Some(r) = &self.references[view][i] else {
                continue;
            };
            for cell in 0..f.h * f.w {
                self.similarity[cell] = if masked(cell) {
                    -1.0
                } else {
                    f.data[cell * f.c..(cell + 1) * f.c]
                        .iter()
                        .zip(r)
                        .map(|(a, b)| a * b)
                        .sum()
                };
            }
            distinct[i] = self.candidates(&f, &mut candidates[i]);
        }
        let mut out: Vec<Option<[f32; 2]>> = (0..n)
            .map(|i| distinct[i].then(|| candidates[i][0].at))
            .collect();
        let bodies = self
            .bodies
            .iter()
            .flatten()
            .map(|&b| b + 1)
            .max()
            .unwrap_or(0);
        for body in 0..bodies {
            let members: Vec<usize> = (0..n)
                .filter(|&i| self.bodies.get(i) == Some(&Some(body)))
                .collect();
            if members.len() < 3 {
                continue;
            }
            let reference: Vec<[f32; 2]> = members.iter().map(|&i| self.points[view][i]).collect();
            let cands: Vec<Vec<Candidate>> =
                members.iter().map(|&i| candidates[i].clone()).collect();
            let need = members.len().div_ceil(2);
            if let Some(chosen) = consistent::choose(&reference, &cands, need) {
                for (&i, k) in members.iter().zip(chosen) {
                    out[i] = k.map(|k| candidates[i][k].at);
                }
            }
        }
        for i in 0..n {
            if let Some(near) = out[i] {
                out[i] = Some(self.refine(&f, view, i, near)?.unwrap_or(near));
            }
        }
        Ok(out)
    }

    fn set_bodies(&mut self, bodies: &[Option<usize>]) {
        self.bodies = bodies.to_vec();
    }

    fn name(&self) -> &'static str {
        "onnx-features"
    }
}
