//! Correspondence by learned dense features behind [`Correspondence`]: an ONNX model that maps an
//! image to one feature vector per cell (the reference uses DIFT, a diffusion model's features,
//! which match an object to another instance of its kind), run by ONNX Runtime.
//!
//!   inputs:  image    float32 [1, 3, H, W]  RGB 0..255
//!   outputs: features float32 [1, C, h, w]  one C-vector per cell, stride H / h
//!
//! Each annotated point takes the feature of its reference image at its place (bilinear); on a
//! new frame it goes to the cell whose feature is most similar (cosine), refined to a fraction
//! of a cell by a parabola through the neighbours, if the similarity reaches `min_similarity`
//! and the match is distinct (Lowe's ratio against the best match away from it).
//! The tests run a model of the same signature that `scripts/models/make_test_features.py`
//! writes (`services/tracker/models/test_features.onnx`, a fixed random convolution).

use std::path::PathBuf;

use opencv::core::Mat;
use opencv::prelude::*;
use ort::value::TensorRef;

use crate::onnx::{Model, load, onnx_error};
use crate::tracking::{Correspondence, Support, VisionError, parabola_peak as peak};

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
            image: Vec::new(),
            similarity: Vec::new(),
        };
        for (gray, points) in references {
            let f = c.features(gray)?;
            c.references
                .push(points.iter().map(|p| f.at_pixel(p[0], p[1])).collect());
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

impl Correspondence for OnnxCorrespondence {
    /// Each point by its own feature vector: `support` does not apply.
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
        let refs = &self.references[view];
        let mut out = vec![None; refs.len()];
        self.similarity.resize(f.h * f.w, 0.0);
        for (p, r) in out.iter_mut().zip(refs) {
            let Some(r) = r else { continue };
            let (mut best, mut at) = (f32::MIN, 0usize);
            for cell in 0..f.h * f.w {
                let s: f32 = if masked(cell) {
                    -1.0
                } else {
                    f.data[cell * f.c..(cell + 1) * f.c]
                        .iter()
                        .zip(r)
                        .map(|(a, b)| a * b)
                        .sum()
                };
                self.similarity[cell] = s;
                if s > best {
                    (best, at) = (s, cell);
                }
            }
            if best < self.min_similarity {
                continue;
            }
            let (i, j) = (at / f.w, at % f.w);
            let second = (0..f.h * f.w)
                .filter(|&cell| {
                    let (a, b) = (cell / f.w, cell % f.w);
                    a.abs_diff(i) > 2 || b.abs_diff(j) > 2
                })
                .map(|cell| self.similarity[cell])
                .fold(f32::MIN, f32::max);
            // Distances of unit vectors from their cosines.
            let distance = |cos: f32| (2.0 - 2.0 * cos).max(0.0).sqrt();
            if distance(best) >= self.ratio * distance(second) {
                continue;
            }
            let s = |i: usize, j: usize| self.similarity[i * f.w + j];
            let dx = if j > 0 && j + 1 < f.w {
                peak(s(i, j - 1), best, s(i, j + 1))
            } else {
                0.0
            };
            let dy = if i > 0 && i + 1 < f.h {
                peak(s(i - 1, j), best, s(i + 1, j))
            } else {
                0.0
            };
            *p = Some([
                (j as f32 + dx + 0.5) * f.stride - 0.5,
                (i as f32 + dy + 0.5) * f.stride - 0.5,
            ]);
        }
        Ok(out)
    }

    fn name(&self) -> &'static str {
        "onnx-features"
    }
}
