//! Marks the frames that start a control cycle: every k-th camera frame, k = camera rate /
//! control rate rounded (30 Hz / 6 Hz = 5; DESIGN 4).

use shared_types::NO_CYCLE;

#[derive(Debug, Clone)]
pub struct CycleMarker {
    frames_per_cycle: u64,
    next_cycle_id: u64,
}

impl CycleMarker {
    pub fn new(camera_hz: f64, control_hz: f64) -> Self {
        let k = (camera_hz / control_hz).round().max(1.0) as u64;
        CycleMarker {
            frames_per_cycle: k,
            next_cycle_id: 0,
        }
    }

    pub fn frames_per_cycle(&self) -> u64 {
        self.frames_per_cycle
    }

    /// The cycle id frame `frame_seq` starts, or [`NO_CYCLE`]. Cycle ids count up from 0.
    pub fn mark(&mut self, frame_seq: u64) -> u64 {
        if frame_seq.is_multiple_of(self.frames_per_cycle) {
            let id = self.next_cycle_id;
            self.next_cycle_id += 1;
            id
        } else {
            NO_CYCLE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_fifth_frame_at_30_hz_starts_a_6_hz_cycle() {
        let mut m = CycleMarker::new(30.0, 6.0);
        let ids: Vec<u64> = (0..11).map(|s| m.mark(s)).collect();
        assert_eq!(ids[0], 0);
        assert_eq!(ids[5], 1);
        assert_eq!(ids[10], 2);
        assert_eq!(ids.iter().filter(|&&c| c != NO_CYCLE).count(), 3);
    }

    #[test]
    fn camera_slower_than_control_marks_every_frame() {
        let mut m = CycleMarker::new(3.0, 6.0);
        assert_eq!((m.mark(0), m.mark(1)), (0, 1));
    }
}
