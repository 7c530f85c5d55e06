//! Temporal ensembling of action chunks (ACT, Zhao et al. 2023; DESIGN 6): at step t, every
//! chunk that covers t (made at steps t-19..t) votes for its prediction of t with weight
//! `exp(-0.01 i)`, i = 0 the oldest, normalised. Only the robot points are ensembled.
//!
//! Fixed capacity (the chunk length), storage allocated once: a step neither allocates nor
//! frees.

use shared_types::method::{CHUNK_LEN, ROBOT_POINTS};

/// Robot points per future step of one chunk.
pub type Chunk = [[[f64; 3]; ROBOT_POINTS]; CHUNK_LEN];

/// The weight decay of ACT's ensembling.
pub const ENSEMBLE_K: f64 = 0.01;

pub struct TemporalEnsembler {
    /// Ring of the last CHUNK_LEN chunks; slot `s % CHUNK_LEN` holds the chunk made at step s.
    chunks: Box<[Chunk; CHUNK_LEN]>,
    /// Chunks pushed so far (the next step's index).
    steps: u64,
    weights: [f64; CHUNK_LEN],
}

impl TemporalEnsembler {
    pub fn new() -> Self {
        TemporalEnsembler {
            chunks: Box::new([[[[0.0; 3]; ROBOT_POINTS]; CHUNK_LEN]; CHUNK_LEN]),
            steps: 0,
            weights: std::array::from_fn(|i| (-ENSEMBLE_K * i as f64).exp()),
        }
    }

    /// Forgets every chunk (new episode).
    pub fn reset(&mut self) {
        self.steps = 0;
    }

    /// Stores the chunk predicted at this step and returns the ensembled robot points for it.
    pub fn step(&mut self, chunk: &Chunk) -> [[f64; 3]; ROBOT_POINTS] {
        let t = self.steps;
        self.chunks[(t % CHUNK_LEN as u64) as usize] = *chunk;
        self.steps += 1;
        let covering = (t + 1).min(CHUNK_LEN as u64) as usize;
        let mut out = [[0.0; 3]; ROBOT_POINTS];
        let mut total = 0.0;
        // Oldest first: the chunk made at t - (covering - 1) has i = 0.
        for i in 0..covering {
            let age = (covering - 1 - i) as u64; // steps since the chunk was made
            let made = t - age;
            let w = self.weights[i];
            let pred = &self.chunks[(made % CHUNK_LEN as u64) as usize][age as usize];
            for (o, p) in out.iter_mut().zip(pred) {
                for a in 0..3 {
                    o[a] += w * p[a];
                }
            }
            total += w;
        }
        for o in out.iter_mut() {
            for v in o.iter_mut() {
                *v /= total;
            }
        }
        out
    }
}

impl Default for TemporalEnsembler {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The chunk made at step s predicts x = 100 s + i for step s + i, on every point.
    fn chunk(s: u64) -> Chunk {
        std::array::from_fn(|i| [[100.0 * s as f64 + i as f64, 0.0, 1.0]; ROBOT_POINTS])
    }

    #[test]
    fn reproduces_a_hand_computed_example() {
        let mut e = TemporalEnsembler::new();
        assert_eq!(e.step(&chunk(0))[0][0], 0.0);
        // Step 1: chunks 0 (i = 0, predicts 1) and 1 (i = 1, predicts 100).
        let w1 = (-0.01f64).exp();
        let x1 = e.step(&chunk(1))[0][0];
        assert!((x1 - (1.0 + 100.0 * w1) / (1.0 + w1)).abs() < 1e-12);
        // Step 2: chunks 0, 1, 2 predict 2, 101, 200 with weights 1, e^-0.01, e^-0.02:
        // (2 + 101 * 0.990049834 + 200 * 0.980198673) / 2.970248507 = 100.340011...
        let x2 = e.step(&chunk(2));
        assert!((x2[0][0] - 100.34001099976167).abs() < 1e-9, "{}", x2[0][0]);
        assert_eq!(x2[8][2], 1.0);
    }

    #[test]
    fn after_the_chunk_length_only_the_last_twenty_chunks_vote() {
        let mut e = TemporalEnsembler::new();
        let mut last = [[0.0; 3]; ROBOT_POINTS];
        for s in 0..45 {
            last = e.step(&chunk(s));
        }
        // Step 44: chunks 25..=44, chunk s predicts 100 s + (44 - s).
        let (mut num, mut den) = (0.0, 0.0);
        for (i, s) in (25..=44u64).enumerate() {
            let w = (-0.01 * i as f64).exp();
            num += w * (100.0 * s as f64 + (44 - s) as f64);
            den += w;
        }
        assert!((last[3][0] - num / den).abs() < 1e-9);
        e.reset();
        assert_eq!(e.step(&chunk(7))[0][0], 700.0);
    }
}
