//! The policy's input (DESIGN 6, the reference's `act`): a token per point, each the point's
//! normalised 10-step xyz history flattened `[x, y, z]` per step (oldest first), and one gripper
//! token, the 10 normalised gripper values tiled 3 times (`[g0..g9, g0..g9, g0..g9]`). The
//! history is padded at the start by repeating the first observation.
//!
//! Fixed capacity: 9 robot + up to 16 object points, history in a ring; building the tokens
//! neither allocates nor frees.

use shared_types::method::{HISTORY_LEN, MAX_OBJECT_POINTS, ROBOT_POINTS};

use crate::normalize::NormStats;

/// Most points per observation.
pub const MAX_POINTS: usize = ROBOT_POINTS + MAX_OBJECT_POINTS;

/// Floats per token: 10 steps x 3.
pub const TOKEN_LEN: usize = HISTORY_LEN * 3;

#[derive(Debug, Clone, Copy)]
struct Step {
    points: [[f64; 3]; MAX_POINTS],
    gripper: f64,
}

pub struct ObservationBuilder {
    stats: NormStats,
    object_points: usize,
    history: [Step; HISTORY_LEN],
    /// Observations pushed since reset.
    len: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ObservationError {
    #[error("{0} object points: at most {MAX_OBJECT_POINTS}")]
    TooManyObjectPoints(usize),
    #[error("expected {expected} object points, found {found}")]
    WrongObjectCount { expected: usize, found: usize },
    #[error("output holds {found} floats, the tokens need {needed}")]
    OutputSize { needed: usize, found: usize },
    #[error("no observation yet")]
    Empty,
}

impl ObservationBuilder {
    pub fn new(stats: NormStats, object_points: usize) -> Result<Self, ObservationError> {
        if object_points > MAX_OBJECT_POINTS {
            return Err(ObservationError::TooManyObjectPoints(object_points));
        }
        let empty = Step {
            points: [[0.0; 3]; MAX_POINTS],
            gripper: 0.0,
        };
        Ok(ObservationBuilder {
            stats,
            object_points,
            history: [empty; HISTORY_LEN],
            len: 0,
        })
    }

    /// Tokens: points + 1 (the gripper).
    pub fn tokens(&self) -> usize {
        ROBOT_POINTS + self.object_points + 1
    }

    /// Floats of the whole input, `tokens() * TOKEN_LEN`.
    pub fn input_len(&self) -> usize {
        self.tokens() * TOKEN_LEN
    }

    pub fn reset(&mut self) {
        self.len = 0;
    }

    /// Adds this cycle's points (base frame, metres) and gripper state (-1 open, 1 closed).
    pub fn push(
        &mut self,
        robot: &[[f64; 3]; ROBOT_POINTS],
        objects: &[[f64; 3]],
        gripper: f64,
    ) -> Result<(), ObservationError> {
        if objects.len() != self.object_points {
            return Err(ObservationError::WrongObjectCount {
                expected: self.object_points,
                found: objects.len(),
            });
        }
        let slot = self.len % HISTORY_LEN;
        let step = &mut self.history[slot];
        for (dst, src) in step.points.iter_mut().zip(robot.iter().chain(objects)) {
            *dst = self.stats.normalise(src);
        }
        step.gripper = self.stats.normalise_gripper(gripper);
        if self.len == 0 {
            // Pad the history with the first observation (DESIGN 6).
            let first = *step;
            for s in self.history.iter_mut() {
                *s = first;
            }
        }
        self.len += 1;
        Ok(())
    }

    /// Writes the tokens, row-major `(tokens, 30)`, into `out`.
    pub fn build(&self, out: &mut [f32]) -> Result<(), ObservationError> {
        if self.len == 0 {
            return Err(ObservationError::Empty);
        }
        let needed = self.input_len();
        if out.len() < needed {
            return Err(ObservationError::OutputSize {
                needed,
                found: out.len(),
            });
        }
        let points = ROBOT_POINTS + self.object_points;
        // Oldest of the last HISTORY_LEN observations first.
        let oldest = if self.len >= HISTORY_LEN {
            self.len % HISTORY_LEN
        } else {
            0
        };
        for k in 0..HISTORY_LEN {
            // Before the history is full, the padded slots repeat the first observation.
            let slot = if self.len >= HISTORY_LEN {
                (oldest + k) % HISTORY_LEN
            } else {
                k.saturating_sub(HISTORY_LEN - self.len)
            };
            let step = &self.history[slot];
            for p in 0..points {
                let base = p * TOKEN_LEN + k * 3;
                for a in 0..3 {
                    out[base + a] = step.points[p][a] as f32;
                }
            }
            let g = points * TOKEN_LEN;
            for rep in 0..3 {
                out[g + rep * HISTORY_LEN + k] = step.gripper as f32;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats() -> NormStats {
        NormStats::from_points(&[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]).unwrap()
    }

    #[test]
    fn tokens_hold_the_padded_history_oldest_first_and_the_tiled_gripper() {
        let mut b = ObservationBuilder::new(stats(), 2).unwrap();
        assert_eq!(b.tokens(), 12);
        let mut out = vec![0f32; b.input_len()];
        assert_eq!(b.build(&mut out), Err(ObservationError::Empty));
        for t in 0..3 {
            let v = 0.1 * (t + 1) as f64;
            b.push(
                &[[v, 0.0, 0.0]; ROBOT_POINTS],
                &[[0.0, v, 0.0], [0.0, 0.0, v]],
                if t == 2 { 1.0 } else { -1.0 },
            )
            .unwrap();
        }
        b.build(&mut out).unwrap();
        let n = |x: f64| (x / (1.0 + 1e-5)) as f32;
        // Robot point 0, x over the 10 steps: padded with step 0 (0.1), then 0.1, 0.2, 0.3.
        let xs: Vec<f32> = (0..10).map(|k| out[k * 3]).collect();
        assert_eq!(xs[..8], [n(0.1); 8]);
        assert_eq!((xs[8], xs[9]), (n(0.2), n(0.3)));
        // Object point 1 (token 10), z of the newest step.
        assert_eq!(out[10 * TOKEN_LEN + 9 * 3 + 2], n(0.3));
        // Gripper token (11): 10 values, tiled 3 times; newest is closed (1 -> 3/4).
        let g = &out[11 * TOKEN_LEN..12 * TOKEN_LEN];
        let closed = (3.0 / (4.0 + 1e-5)) as f32;
        let open = (1.0 / (4.0 + 1e-5)) as f32;
        for rep in 0..3 {
            assert_eq!(g[rep * 10 + 9], closed);
            assert_eq!(g[rep * 10], open);
        }
    }

    #[test]
    fn after_ten_steps_the_window_slides() {
        let mut b = ObservationBuilder::new(stats(), 0).unwrap();
        for t in 0..13 {
            b.push(&[[t as f64 / 100.0, 0.0, 0.0]; ROBOT_POINTS], &[], -1.0)
                .unwrap();
        }
        let mut out = vec![0f32; b.input_len()];
        b.build(&mut out).unwrap();
        let n = |x: f64| (x / (1.0 + 1e-5)) as f32;
        assert_eq!(out[0], n(0.03));
        assert_eq!(out[9 * 3], n(0.12));
        assert!(matches!(
            b.push(&[[0.0; 3]; ROBOT_POINTS], &[[0.0; 3]], 0.0),
            Err(ObservationError::WrongObjectCount { .. })
        ));
        assert!(ObservationBuilder::new(stats(), 17).is_err());
    }
}
