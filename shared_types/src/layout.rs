//! Layout checks of the wire contract.
//!
//! At compile time: the size and alignment of every frame, and that no frame has padding (the
//! sum of its field sizes is its size), which is what makes writing a frame in place sound.
//!
//! At test time: a fingerprint of every frame's layout (field names, offsets, sizes, types) is
//! compared with `layout.lock`, which records one fingerprint per (frame, layout version). A
//! layout change without a version bump fails that test; bump `LAYOUT_VERSION` (and the version
//! in the frame's `type_name`) and add the new line to `layout.lock`.

use core::mem::{align_of, offset_of, size_of};

use crate::frames::*;

/// One field of a frame layout.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldLayout {
    pub name: &'static str,
    pub offset: usize,
    pub size: usize,
    pub type_name: &'static str,
}

/// The layout of one frame type.
#[derive(Debug, Clone)]
pub struct FrameLayout {
    pub frame: &'static str,
    pub version: u32,
    pub size: usize,
    pub align: usize,
    pub fields: Vec<FieldLayout>,
}

impl FrameLayout {
    /// FNV-1a over everything that a reader of the bytes depends on.
    pub fn fingerprint(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= u64::from(*b);
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        eat(&(self.size as u64).to_le_bytes());
        eat(&(self.align as u64).to_le_bytes());
        for f in &self.fields {
            eat(f.name.as_bytes());
            eat(&(f.offset as u64).to_le_bytes());
            eat(&(f.size as u64).to_le_bytes());
            // The last path segment only: a type moving between modules is not a layout change.
            eat(f
                .type_name
                .rsplit("::")
                .next()
                .unwrap_or(f.type_name)
                .as_bytes());
        }
        h
    }

    pub fn padding_bytes(&self) -> usize {
        self.size - self.fields.iter().map(|f| f.size).sum::<usize>()
    }
}

fn field_size<T, F>(_: fn(&T) -> &F) -> usize {
    size_of::<F>()
}

fn field_type<T, F>(_: fn(&T) -> &F) -> &'static str {
    core::any::type_name::<F>()
}

/// The layout of `$t` with its fields, under `version`.
macro_rules! layout_with_version {
    ($t:ident, $version:expr, { $($f:ident),* $(,)? }) => {
        FrameLayout {
            frame: stringify!($t),
            version: $version,
            size: size_of::<$t>(),
            align: align_of::<$t>(),
            fields: vec![$(FieldLayout {
                name: stringify!($f),
                offset: offset_of!($t, $f),
                size: field_size(|x: &$t| &x.$f),
                type_name: field_type(|x: &$t| &x.$f),
            }),*],
        }
    };
}

/// A frame's layout, under its `LAYOUT_VERSION`.
macro_rules! layout_of {
    ($t:ident { $($f:ident),* $(,)? }) => {
        layout_with_version!($t, <$t as Frame>::LAYOUT_VERSION, { $($f),* })
    };
}

/// The layout of a struct nested in frames (no version of its own: a change of it changes
/// the fingerprint of no frame unless its size changes, so [`all_struct_layouts`] is part of
/// what clients in other languages check).
macro_rules! struct_layout_of {
    ($t:ident { $($f:ident),* $(,)? }) => {
        layout_with_version!($t, 0, { $($f),* })
    };
}

/// The layouts of the structs the frames are made of, innermost first.
pub fn all_struct_layouts() -> Vec<FrameLayout> {
    vec![
        struct_layout_of!(Pose {
            position_m,
            orientation_xyzw
        }),
        struct_layout_of!(CycleStamps {
            t_capture_ns,
            t_camera_publish_ns,
            t_tracked_ns,
            t_action_ns,
            t_command_ns,
            t_bridge_ns,
            episode,
            cycle_epoch,
        }),
        struct_layout_of!(StereoHeader {
            frame_seq,
            cycle_id,
            stamps,
            view_flags,
            width,
            height,
        }),
        struct_layout_of!(ServiceCounters {
            handled,
            rejected,
            clamped,
            late,
            resyncs
        }),
    ]
}

/// The layouts of every frame of the contract.
pub fn all_frame_layouts() -> Vec<FrameLayout> {
    vec![
        layout_of!(StereoFrame { header, images }),
        layout_of!(RobotState {
            seq,
            epoch,
            t_ns,
            ee_pose,
            q_rad,
            dq_rad_s,
            gripper_width_m,
            gripper_grasped,
            mode,
            error_flags,
            last_command_seq,
            last_command_stamps,
            target_pose,
            has_target,
            in_control,
        }),
        layout_of!(KeypointFrame {
            cycle_id,
            epoch,
            frame_seq,
            stamps,
            robot_state_seq,
            robot_points_m,
            object_points_m,
            object_reprojection_px,
            object_count,
            object_visible_mask,
            tracking,
            gripper_closed,
            view_flags,
        }),
        layout_of!(ActionFrame {
            cycle_id,
            epoch,
            stamps,
            target_pose,
            gripper_close,
            _reserved,
            chunk_robot_points_m,
            chunk_gripper,
        }),
        layout_of!(TargetCommand {
            seq,
            epoch,
            cycle_id,
            stamps,
            pose,
            gripper_close,
            flags,
            mac
        }),
        layout_of!(SafetyVerdict {
            seq,
            epoch,
            t_ns,
            cycle_id,
            state,
            reason,
            source,
            _reserved,
            mac
        }),
        layout_of!(Heartbeat {
            seq,
            epoch,
            t_ns,
            last_cycle_id,
            service,
            state,
            fault,
            pid,
            counters,
            mac
        }),
    ]
}

// Compile-time checks: sizes and alignments the other side of the wire relies on, and no padding
// in the nested structs (the frames' own padding is checked by `padding_bytes` in the tests,
// which sees every field).
const _: () = {
    assert!(size_of::<Pose>() == 56 && align_of::<Pose>() == 8);
    assert!(size_of::<CycleStamps>() == 9 * 8);
    assert!(size_of::<StereoHeader>() == 2 * 8 + size_of::<CycleStamps>() + 4 * 4);
    assert!(size_of::<ServiceCounters>() == 5 * 8);
    assert!(size_of::<StereoFrame>() == size_of::<StereoHeader>() + 2 * 640 * 480 * 3);
    assert!(align_of::<StereoFrame>() == 8);
    assert!(size_of::<RobotState>() == 360 && align_of::<RobotState>() == 8);
    assert!(size_of::<KeypointFrame>() == 792 && align_of::<KeypointFrame>() == 8);
    assert!(size_of::<ActionFrame>() == 2392 && align_of::<ActionFrame>() == 8);
    assert!(size_of::<TargetCommand>() == 176 && align_of::<TargetCommand>() == 8);
    assert!(size_of::<SafetyVerdict>() == 64 && align_of::<SafetyVerdict>() == 8);
    assert!(size_of::<Heartbeat>() == 104 && align_of::<Heartbeat>() == 8);
};

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

    const LOCK: &str = include_str!("../layout.lock");

    fn locked(frame: &str, version: u32) -> Option<u64> {
        LOCK.lines()
            .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty())
            .map(|l| l.split_whitespace().collect::<Vec<_>>())
            .find(|w| w.len() == 3 && w[0] == frame && w[1] == version.to_string())
            .map(|w| u64::from_str_radix(w[2], 16).expect("layout.lock: fingerprint is hex"))
    }

    #[test]
    fn no_frame_has_padding() {
        for l in all_frame_layouts().into_iter().chain(all_struct_layouts()) {
            assert_eq!(
                l.padding_bytes(),
                0,
                "{} has {} padding bytes",
                l.frame,
                l.padding_bytes()
            );
        }
    }

    #[test]
    fn layout_changes_come_with_a_version_bump() {
        let mut report = String::new();
        for l in all_frame_layouts() {
            let fp = l.fingerprint();
            match locked(l.frame, l.version) {
                Some(expected) if expected == fp => {}
                Some(expected) => report.push_str(&format!(
                    "{} v{}: layout changed (fingerprint {fp:016x}, locked {expected:016x}): \
                     bump LAYOUT_VERSION and its type_name, then add `{} {} {fp:016x}`\n",
                    l.frame,
                    l.version,
                    l.frame,
                    l.version + 1
                )),
                None => report.push_str(&format!(
                    "{} v{} is not in layout.lock: add `{} {} {fp:016x}`\n",
                    l.frame, l.version, l.frame, l.version
                )),
            }
        }
        assert!(report.is_empty(), "\n{report}");
    }

    #[test]
    fn fingerprint_sees_a_moved_field() {
        let mut l = all_frame_layouts().remove(4);
        let before = l.fingerprint();
        l.fields.swap(0, 1);
        assert_ne!(before, l.fingerprint());
    }

    #[test]
    fn type_names_carry_the_layout_version() {
        // SAFETY: type_name only returns a static string.
        let names = unsafe {
            [
                (StereoFrame::type_name(), StereoFrame::LAYOUT_VERSION),
                (RobotState::type_name(), RobotState::LAYOUT_VERSION),
                (KeypointFrame::type_name(), KeypointFrame::LAYOUT_VERSION),
                (ActionFrame::type_name(), ActionFrame::LAYOUT_VERSION),
                (TargetCommand::type_name(), TargetCommand::LAYOUT_VERSION),
                (SafetyVerdict::type_name(), SafetyVerdict::LAYOUT_VERSION),
                (Heartbeat::type_name(), Heartbeat::LAYOUT_VERSION),
            ]
        };
        for (name, version) in names {
            assert!(name.starts_with("pointpolicy::"), "{name}");
            assert!(
                name.ends_with(&format!(".v{version}")),
                "{name} does not end in .v{version}"
            );
        }
    }
}
