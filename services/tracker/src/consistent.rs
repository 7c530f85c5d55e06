//! Choosing, for the points of one rigid body, one of each point's candidate places so that
//! the chosen places agree with the reference's layout: a 2D affine map of the reference
//! pixels that keeps their orientation (no mirror image), found by RANSAC over triples of
//! candidates and scored by the similarity of the candidates it explains.
//!
//! A point matched on its own goes to its most similar place, and on an object with a mirror
//! symmetry the best place is as often the mirror point's (a drawer front's left and right
//! points look alike). Another instance of the kind may be longer or flatter, so the map is
//! affine, not a similarity; it is orientation-preserving because a mirror image of a body is
//! never what a camera sees of it. Each chosen point keeps its own candidate's pixel: the map
//! only picks among candidates, it does not move them (a 3D body is only roughly affine in an
//! image).

use nalgebra::{Matrix2, Vector2};

/// A place one point may go to on a new frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub at: [f32; 2],
    /// Cosine similarity of its feature to the point's reference feature.
    pub similarity: f32,
}

/// How far a candidate may lie from where the map puts its point and still be explained by
/// it, pixels: the affine map approximates a 3D body's view (bodies are 40-150 px across).
pub const INLIER_PX: f32 = 10.0;
/// The most a map may scale the reference (an instance seen larger or smaller), either way.
const MAX_SCALE: f32 = 3.0;
/// The most a map may stretch one direction against the other (an instance longer or flatter,
/// seen from a slightly other side).
const MAX_STRETCH: f32 = 4.0;
/// A reference triple spans a map only where its triangle is this far from a line (the sine of
/// its smallest angle, roughly): three points in a row fix no affine map.
const MIN_SPREAD: f32 = 0.1;

/// The candidate index chosen for each point of a body (`None`: no candidate agrees), where a
/// map explains at least `min_inliers` of them; `None` where no map does.
///
/// `reference[i]` is point i's pixel in the reference, `candidates[i]` its places on the new
/// frame (any order).
pub fn choose(
    reference: &[[f32; 2]],
    candidates: &[Vec<Candidate>],
    min_inliers: usize,
) -> Option<Vec<Option<usize>>> {
    let n = reference.len();
    debug_assert_eq!(candidates.len(), n);
    let r = |i: usize| Vector2::new(reference[i][0], reference[i][1]);
    let q = |i: usize, k: usize| Vector2::new(candidates[i][k].at[0], candidates[i][k].at[1]);
    let mut best: Option<(usize, f32, Vec<Option<usize>>)> = None;
    let mut chosen = vec![None; n];
    for a in 0..n {
        for b in a + 1..n {
            for c in b + 1..n {
                let (ab, ac) = (r(b) - r(a), r(c) - r(a));
                let from = Matrix2::from_columns(&[ab, ac]);
                if from.determinant().abs() < MIN_SPREAD * ab.norm() * ac.norm() {
                    continue;
                }
                let Some(inverse) = from.try_inverse() else {
                    continue;
                };
                for ka in 0..candidates[a].len() {
                    for kb in 0..candidates[b].len() {
                        for kc in 0..candidates[c].len() {
                            let to =
                                Matrix2::from_columns(&[q(b, kb) - q(a, ka), q(c, kc) - q(a, ka)]);
                            let map = to * inverse;
                            if !plausible(&map) {
                                continue;
                            }
                            let (count, score) =
                                explain(&map, r(a), q(a, ka), reference, candidates, &mut chosen);
                            let better = best.as_ref().is_none_or(|(bc, bs, _)| {
                                count > *bc || (count == *bc && score > *bs)
                            });
                            if better {
                                best = Some((count, score, chosen.clone()));
                            }
                        }
                    }
                }
            }
        }
    }
    best.filter(|(count, _, _)| *count >= min_inliers.max(3))
        .map(|(_, _, chosen)| chosen)
}

/// An orientation-preserving map within the scale and stretch a view of another instance has.
fn plausible(map: &Matrix2<f32>) -> bool {
    let det = map.determinant();
    if det <= 0.0 {
        return false;
    }
    let scale = det.sqrt();
    if !(1.0 / MAX_SCALE..=MAX_SCALE).contains(&scale) {
        return false;
    }
    let s = map.singular_values();
    let (hi, lo) = (s.max(), s.min());
    lo > 0.0 && hi / lo <= MAX_STRETCH
}

/// The points the map explains (count, summed similarity), each with its most similar
/// candidate within [`INLIER_PX`] of where the map puts it, written into `chosen`.
fn explain(
    map: &Matrix2<f32>,
    origin: Vector2<f32>,
    image_of_origin: Vector2<f32>,
    reference: &[[f32; 2]],
    candidates: &[Vec<Candidate>],
    chosen: &mut [Option<usize>],
) -> (usize, f32) {
    let (mut count, mut score) = (0, 0.0);
    for (i, (p, cands)) in reference.iter().zip(candidates).enumerate() {
        let predicted = image_of_origin + map * (Vector2::new(p[0], p[1]) - origin);
        chosen[i] = cands
            .iter()
            .enumerate()
            .filter(|(_, c)| (c.at[0] - predicted.x).hypot(c.at[1] - predicted.y) <= INLIER_PX)
            .max_by(|x, y| x.1.similarity.total_cmp(&y.1.similarity))
            .map(|(k, _)| k);
        if let Some(k) = chosen[i] {
            count += 1;
            score += cands[k].similarity;
        }
    }
    (count, score)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A drawer front's six points, two columns of three.
    fn front() -> Vec<[f32; 2]> {
        vec![
            [100.0, 50.0],
            [200.0, 50.0],
            [100.0, 110.0],
            [200.0, 110.0],
            [100.0, 80.0],
            [200.0, 80.0],
        ]
    }

    /// Each point's true place (the front moved and stretched) and its mirror twin's, the twin
    /// the more similar for `fooled` of them.
    fn mirrored(fooled: usize) -> (Vec<[f32; 2]>, Vec<Vec<Candidate>>) {
        let to = |p: [f32; 2]| [30.0 + 1.2 * p[0], 20.0 + 0.9 * p[1] + 0.1 * p[0]];
        let truth: Vec<[f32; 2]> = front().into_iter().map(to).collect();
        let twin = [1, 0, 3, 2, 5, 4];
        let candidates = (0..6)
            .map(|i| {
                let (own, other) = if i < fooled { (0.8, 0.9) } else { (0.9, 0.8) };
                vec![
                    Candidate {
                        at: truth[twin[i]],
                        similarity: other,
                    },
                    Candidate {
                        at: truth[i],
                        similarity: own,
                    },
                ]
            })
            .collect();
        (truth, candidates)
    }

    #[test]
    fn a_mirror_symmetric_body_takes_its_true_places_where_each_point_alone_would_swap() {
        for fooled in 0..=6 {
            let (_, candidates) = mirrored(fooled);
            let chosen = choose(&front(), &candidates, 4).expect("a map");
            assert_eq!(
                chosen,
                vec![Some(1); 6],
                "{fooled} of 6 points prefer their twin"
            );
        }
    }

    #[test]
    fn a_stray_candidate_is_left_out_and_a_lone_one_fixes_no_body() {
        let (truth, mut candidates) = mirrored(0);
        // Point 4's only place is far from where the rest put it.
        candidates[4] = vec![Candidate {
            at: [truth[4][0] + 40.0, truth[4][1]],
            similarity: 0.95,
        }];
        let chosen = choose(&front(), &candidates, 4).expect("a map");
        assert_eq!(chosen[4], None);
        assert_eq!(chosen.iter().flatten().count(), 5);
        // Two points placed fix no map.
        let few: Vec<Vec<Candidate>> = (0..6)
            .map(|i| {
                if i < 2 {
                    candidates[i].clone()
                } else {
                    Vec::new()
                }
            })
            .collect();
        assert_eq!(choose(&front(), &few, 3), None);
    }

    #[test]
    fn only_a_mirror_image_is_refused() {
        // Every candidate at its twin's place: the body seen in a mirror.
        let (truth, _) = mirrored(0);
        let twin = [1, 0, 3, 2, 5, 4];
        let candidates: Vec<Vec<Candidate>> = (0..6)
            .map(|i| {
                vec![Candidate {
                    at: truth[twin[i]],
                    similarity: 0.9,
                }]
            })
            .collect();
        assert_eq!(choose(&front(), &candidates, 4), None);
    }
}
