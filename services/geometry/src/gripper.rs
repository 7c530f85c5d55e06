//! The gripper command from the policy's gripper output, with the reference's hysteresis
//! (DESIGN 6): open and value > -0.3 -> close; closed and value < 0.6 -> open.
//!
//! As in the reference, a value inside (-0.3, 0.6) toggles the state every step; a trained
//! policy's outputs sit near -1 or 1.

/// Above this, an open gripper closes.
pub const CLOSE_ABOVE: f64 = -0.3;
/// Below this, a closed gripper opens.
pub const OPEN_BELOW: f64 = 0.6;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GripperHysteresis {
    closed: bool,
}

impl GripperHysteresis {
    /// Starts open, as the reference does after reset.
    pub fn new() -> Self {
        GripperHysteresis { closed: false }
    }

    /// Takes the de-normalised gripper value; returns true when the gripper is to be closed.
    pub fn update(&mut self, value: f64) -> bool {
        if !self.closed && value > CLOSE_ABOVE {
            self.closed = true;
        } else if self.closed && value < OPEN_BELOW {
            self.closed = false;
        }
        self.closed
    }

    pub fn closed(&self) -> bool {
        self.closed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn follows_the_reference_thresholds() {
        let mut g = GripperHysteresis::new();
        assert!(!g.update(-0.5));
        assert!(g.update(0.9));
        assert!(g.update(0.7));
        assert!(!g.update(0.5));
        assert!(!g.update(-0.31));
        assert!(g.update(-0.29));
        assert!(!g.update(0.0), "inside the band the reference toggles");
    }
}
