//! The runtime's frames as Foxglove messages: the views as `CompressedImage`, the points and the
//! predicted chunk drawn on them (`ImageAnnotations`) and in 3D (`SceneUpdate`), the hand, its
//! target and the cameras as transforms (`FrameTransforms`), and the rest (robot state,
//! commands with their flags, verdicts, heartbeats, cycle stamps) as JSON with its schema.
//!
//! Frames: `base` (the robot's base, the calibration's world), `ee` (the hand's TCP), `target`
//! (the last command's pose), and one per camera, named as in the calibration.

use foxglove::schemas::{
    Color, CompressedImage, FrameTransform, FrameTransforms, ImageAnnotations, LinePrimitive,
    Point2, Point3, PointsAnnotation, Pose as FgPose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, Timestamp, Vector3 as FgVector3, line_primitive, points_annotation,
};
use nalgebra::Vector3;
use pp_geometry::calibration::Calibration;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use shared_types::method::{CHUNK_LEN, ROBOT_POINTS};
use shared_types::{
    ActionFrame, CycleStamps, Heartbeat, KeypointFrame, Pose, RobotState, SafetyState,
    SafetyVerdict, ServiceId, StereoHeader, TargetCommand, TrackingStatus,
};

/// The monotonic clock the frames are stamped with, read as wall-clock time (what MCAP and
/// Foxglove show): the offset between the two, taken once at start.
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    offset_ns: i128,
}

impl WallClock {
    pub fn now() -> WallClock {
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_nanos() as i128;
        WallClock {
            offset_ns: wall - i128::from(pp_runtime::monotonic_ns()),
        }
    }

    /// Nanoseconds since the Unix epoch of monotonic time `mono_ns`.
    pub fn wall_ns(&self, mono_ns: u64) -> u64 {
        (i128::from(mono_ns) + self.offset_ns).max(0) as u64
    }

    pub fn stamp(&self, mono_ns: u64) -> Timestamp {
        let ns = self.wall_ns(mono_ns);
        Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
    }
}

const GREEN: Color = rgba(0.1, 0.85, 0.2, 1.0);
const YELLOW: Color = rgba(1.0, 0.85, 0.0, 1.0);
const BLUE: Color = rgba(0.15, 0.4, 1.0, 1.0);
const RED: Color = rgba(1.0, 0.1, 0.1, 1.0);

const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn p3(p: &[f64; 3]) -> Point3 {
    Point3 {
        x: p[0],
        y: p[1],
        z: p[2],
    }
}

fn pose_at(p: &[f64; 3]) -> FgPose {
    FgPose {
        position: Some(FgVector3 {
            x: p[0],
            y: p[1],
            z: p[2],
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

fn transform(clock: &WallClock, t_ns: u64, child: &str, pose: &Pose) -> FrameTransform {
    let [x, y, z] = pose.position_m;
    let [qx, qy, qz, qw] = pose.orientation_xyzw;
    FrameTransform {
        timestamp: Some(clock.stamp(t_ns)),
        parent_frame_id: "base".into(),
        child_frame_id: child.into(),
        translation: Some(FgVector3 { x, y, z }),
        rotation: Some(Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        }),
    }
}

/// One view of a stereo frame, encoded.
pub fn image(
    clock: &WallClock,
    t_capture_ns: u64,
    camera: &str,
    data: Vec<u8>,
    format: &str,
) -> CompressedImage {
    CompressedImage {
        timestamp: Some(clock.stamp(t_capture_ns)),
        frame_id: camera.into(),
        data: data.into(),
        format: format.into(),
    }
}

/// The hand where the robot says it is.
pub fn hand_transform(clock: &WallClock, s: &RobotState) -> FrameTransforms {
    FrameTransforms {
        transforms: vec![transform(clock, s.t_ns, "ee", &s.ee_pose)],
    }
}

/// The pose the controller sent the arm to.
pub fn target_transform(clock: &WallClock, c: &TargetCommand) -> FrameTransforms {
    FrameTransforms {
        transforms: vec![transform(clock, c.stamps.t_command_ns, "target", &c.pose)],
    }
}

/// Where the cameras are (static; sent once a second so a viewer that joins late has them).
pub fn camera_transforms(clock: &WallClock, t_ns: u64, cal: &Calibration) -> FrameTransforms {
    let transforms = cal
        .cameras
        .iter()
        .map(|c| {
            let pose = c.base_to_camera.inverse();
            let q = pose.rotation.quaternion();
            let p = pose.translation.vector;
            transform(
                clock,
                t_ns,
                &c.name,
                &Pose {
                    position_m: [p.x, p.y, p.z],
                    orientation_xyzw: [q.i, q.j, q.k, q.w],
                },
            )
        })
        .collect();
    FrameTransforms { transforms }
}

/// The object points (green where seen, yellow where predicted) and the robot points (blue) of
/// a tracked frame, in 3D.
pub fn points_scene(clock: &WallClock, kp: &KeypointFrame) -> SceneUpdate {
    let t = clock.stamp(kp.stamps.t_tracked_ns);
    let sphere = |p: &[f64; 3], size: f64, color: Color| SpherePrimitive {
        pose: Some(pose_at(p)),
        size: Some(FgVector3 {
            x: size,
            y: size,
            z: size,
        }),
        color: Some(color),
    };
    let n = (kp.object_count as usize).min(kp.object_points_m.len());
    let objects = (0..n)
        .map(|i| {
            let seen = kp.object_visible_mask & (1 << i) != 0;
            sphere(
                &kp.object_points_m[i],
                0.012,
                if seen { GREEN } else { YELLOW },
            )
        })
        .collect();
    let robot = kp
        .robot_points_m
        .iter()
        .map(|p| sphere(p, 0.01, BLUE))
        .collect();
    let entity = |id: &str, spheres| SceneEntity {
        timestamp: Some(t),
        frame_id: "base".into(),
        id: id.into(),
        spheres,
        ..Default::default()
    };
    SceneUpdate {
        deletions: vec![],
        entities: vec![entity("objects", objects), entity("robot", robot)],
    }
}

/// The centre of the robot points at each step of the predicted chunk.
fn chunk_path(a: &ActionFrame) -> [[f64; 3]; CHUNK_LEN] {
    let mut path = [[0.0; 3]; CHUNK_LEN];
    for (step, points) in a.chunk_robot_points_m.iter().enumerate() {
        for p in points {
            for k in 0..3 {
                path[step][k] += f64::from(p[k]) / ROBOT_POINTS as f64;
            }
        }
    }
    path
}

/// The policy's predicted chunk (red), in 3D.
pub fn chunk_scene(clock: &WallClock, a: &ActionFrame) -> SceneUpdate {
    let line = LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: Some(pose_at(&[0.0; 3])),
        thickness: 3.0,
        scale_invariant: true,
        points: chunk_path(a).iter().map(p3).collect(),
        color: Some(RED),
        ..Default::default()
    };
    SceneUpdate {
        deletions: vec![],
        entities: vec![SceneEntity {
            timestamp: Some(clock.stamp(a.stamps.t_action_ns)),
            frame_id: "base".into(),
            id: "chunk".into(),
            lines: vec![line],
            ..Default::default()
        }],
    }
}

fn pixels(cal: &Calibration, view: usize, points: impl Iterator<Item = [f64; 3]>) -> Vec<Point2> {
    let Some(camera) = cal.cameras.get(view) else {
        return vec![];
    };
    points
        .filter_map(|p| camera.project(&Vector3::from(p)))
        .map(|px| Point2 { x: px.x, y: px.y })
        .collect()
}

fn dots(points: Vec<Point2>, color: Color, size: f64) -> PointsAnnotation {
    PointsAnnotation {
        r#type: points_annotation::Type::Points as i32,
        points,
        outline_color: Some(color),
        fill_color: Some(color),
        thickness: size,
        ..Default::default()
    }
}

/// A tracked frame's points drawn on view `view`, stamped as that view's image.
pub fn points_on_view(
    clock: &WallClock,
    cal: &Calibration,
    view: usize,
    kp: &KeypointFrame,
) -> ImageAnnotations {
    let n = (kp.object_count as usize).min(kp.object_points_m.len());
    let (mut seen, mut predicted) = (vec![], vec![]);
    for i in 0..n {
        if kp.object_visible_mask & (1 << i) != 0 {
            seen.push(kp.object_points_m[i]);
        } else {
            predicted.push(kp.object_points_m[i]);
        }
    }
    ImageAnnotations {
        timestamp: Some(clock.stamp(kp.stamps.t_capture_ns[view])),
        points: vec![
            dots(pixels(cal, view, seen.into_iter()), GREEN, 6.0),
            dots(pixels(cal, view, predicted.into_iter()), YELLOW, 6.0),
            dots(
                pixels(cal, view, kp.robot_points_m.iter().copied()),
                BLUE,
                5.0,
            ),
        ],
        ..Default::default()
    }
}

/// The predicted chunk drawn on view `view`, stamped as that view's image of the cycle.
pub fn chunk_on_view(
    clock: &WallClock,
    cal: &Calibration,
    view: usize,
    a: &ActionFrame,
) -> ImageAnnotations {
    ImageAnnotations {
        timestamp: Some(clock.stamp(a.stamps.t_capture_ns[view])),
        points: vec![PointsAnnotation {
            r#type: points_annotation::Type::LineStrip as i32,
            points: pixels(cal, view, chunk_path(a).into_iter()),
            outline_color: Some(RED),
            thickness: 2.0,
            ..Default::default()
        }],
        ..Default::default()
    }
}

/// The stamps of a cycle, monotonic nanoseconds as the services took them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Stamps {
    pub episode: u64,
    pub cycle_epoch: u64,
    pub t_capture_ns: [u64; 2],
    pub t_camera_publish_ns: u64,
    pub t_tracked_ns: u64,
    pub t_action_ns: u64,
    pub t_command_ns: u64,
    pub t_bridge_ns: u64,
}

impl From<&CycleStamps> for Stamps {
    fn from(s: &CycleStamps) -> Self {
        Stamps {
            episode: s.episode,
            cycle_epoch: s.cycle_epoch,
            t_capture_ns: s.t_capture_ns,
            t_camera_publish_ns: s.t_camera_publish_ns,
            t_tracked_ns: s.t_tracked_ns,
            t_action_ns: s.t_action_ns,
            t_command_ns: s.t_command_ns,
            t_bridge_ns: s.t_bridge_ns,
        }
    }
}

impl From<&Stamps> for CycleStamps {
    fn from(s: &Stamps) -> Self {
        CycleStamps {
            episode: s.episode,
            cycle_epoch: s.cycle_epoch,
            t_capture_ns: s.t_capture_ns,
            t_camera_publish_ns: s.t_camera_publish_ns,
            t_tracked_ns: s.t_tracked_ns,
            t_action_ns: s.t_action_ns,
            t_command_ns: s.t_command_ns,
            t_bridge_ns: s.t_bridge_ns,
        }
    }
}

/// A stereo frame's header, written just before its two views: what a replay needs to publish
/// the frame again as the camera did (its sequence, cycle mark, flags and stamps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraFrame {
    pub frame_seq: u64,
    pub cycle_id: u64,
    pub view_flags: [u32; 2],
    pub stamps: Stamps,
}

impl CameraFrame {
    pub fn of(h: &StereoHeader) -> CameraFrame {
        CameraFrame {
            frame_seq: h.frame_seq,
            cycle_id: h.cycle_id,
            view_flags: h.view_flags,
            stamps: (&h.stamps).into(),
        }
    }
}

/// A tracked frame: its stamps, how well the objects were tracked, and the points (base frame,
/// m) for analysis without the 3D scene's protobuf.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct Cycle {
    pub cycle_id: u64,
    pub frame_seq: u64,
    pub tracking: String,
    pub object_count: u32,
    pub object_visible_mask: u32,
    // Not in recordings made before 2026-12-17.
    #[serde(default)]
    pub object_points_m: Vec<[f64; 3]>,
    #[serde(default)]
    pub robot_points_m: Vec<[f64; 3]>,
    pub object_reprojection_px: Vec<f32>,
    pub gripper_closed: bool,
    pub view_flags: [u32; 2],
    pub stamps: Stamps,
}

impl Cycle {
    pub fn of(kp: &KeypointFrame) -> Cycle {
        let n = (kp.object_count as usize).min(kp.object_reprojection_px.len());
        Cycle {
            cycle_id: kp.cycle_id,
            frame_seq: kp.frame_seq,
            tracking: TrackingStatus::try_from(kp.tracking)
                .map_or_else(|_| format!("unknown {}", kp.tracking), |t| format!("{t:?}")),
            object_count: kp.object_count,
            object_visible_mask: kp.object_visible_mask,
            object_points_m: kp.object_points_m[..n].to_vec(),
            robot_points_m: kp.robot_points_m.to_vec(),
            object_reprojection_px: kp.object_reprojection_px[..n].to_vec(),
            gripper_closed: kp.gripper_closed != 0,
            view_flags: kp.view_flags,
            stamps: (&kp.stamps).into(),
        }
    }
}

/// What the policy asked for.
#[derive(Debug, Serialize, JsonSchema)]
pub struct Action {
    pub cycle_id: u64,
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    pub gripper_close: bool,
    pub chunk_gripper: Vec<f32>,
    pub stamps: Stamps,
}

impl Action {
    pub fn of(a: &ActionFrame) -> Action {
        Action {
            cycle_id: a.cycle_id,
            position_m: a.target_pose.position_m,
            orientation_xyzw: a.target_pose.orientation_xyzw,
            gripper_close: a.gripper_close != 0,
            chunk_gripper: a.chunk_gripper.to_vec(),
            stamps: (&a.stamps).into(),
        }
    }
}

/// The arm as the bridge reports it.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct Robot {
    pub seq: u64,
    pub t_ns: u64,
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    pub q_rad: [f64; 7],
    pub dq_rad_s: [f64; 7],
    pub gripper_width_m: f64,
    pub gripper_grasped: bool,
    pub mode: u32,
    pub error_flags: u64,
    pub last_command_seq: u64,
    /// The target the bridge follows or holds (`has_target`), else the arm's pose.
    pub target_position_m: [f64; 3],
    pub target_orientation_xyzw: [f64; 4],
    pub has_target: bool,
    /// The bridge commands the arm (false once control ended).
    pub in_control: bool,
}

impl Robot {
    pub fn of(s: &RobotState) -> Robot {
        Robot {
            seq: s.seq,
            t_ns: s.t_ns,
            position_m: s.ee_pose.position_m,
            orientation_xyzw: s.ee_pose.orientation_xyzw,
            q_rad: s.q_rad,
            dq_rad_s: s.dq_rad_s,
            gripper_width_m: s.gripper_width_m,
            gripper_grasped: s.gripper_grasped != 0,
            mode: s.mode,
            error_flags: s.error_flags,
            last_command_seq: s.last_command_seq,
            target_position_m: s.target_pose.position_m,
            target_orientation_xyzw: s.target_pose.orientation_xyzw,
            has_target: s.has_target != 0,
            in_control: s.in_control != 0,
        }
    }

    /// The state again, as a replay publishes it: the bridge's epoch is `epoch`, the stamps
    /// of its last command are not recorded (zero).
    pub fn to_state(&self, epoch: u64) -> RobotState {
        RobotState {
            seq: self.seq,
            epoch,
            t_ns: self.t_ns,
            ee_pose: Pose {
                position_m: self.position_m,
                orientation_xyzw: self.orientation_xyzw,
            },
            q_rad: self.q_rad,
            dq_rad_s: self.dq_rad_s,
            gripper_width_m: self.gripper_width_m,
            gripper_grasped: u32::from(self.gripper_grasped),
            mode: self.mode,
            error_flags: self.error_flags,
            last_command_seq: self.last_command_seq,
            last_command_stamps: CycleStamps::default(),
            target_pose: Pose {
                position_m: self.target_position_m,
                orientation_xyzw: self.target_orientation_xyzw,
            },
            has_target: u32::from(self.has_target),
            in_control: u32::from(self.in_control),
        }
    }
}

/// What the controller sent the bridge, with its flags (rejected, clamped: `command_flags`).
#[derive(Debug, Serialize, JsonSchema)]
pub struct Command {
    pub seq: u64,
    pub cycle_id: u64,
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
    pub gripper_close: bool,
    pub flags: u32,
    pub stamps: Stamps,
}

impl Command {
    pub fn of(c: &TargetCommand) -> Command {
        Command {
            seq: c.seq,
            cycle_id: c.cycle_id,
            position_m: c.pose.position_m,
            orientation_xyzw: c.pose.orientation_xyzw,
            gripper_close: c.gripper_close != 0,
            flags: c.flags,
            stamps: (&c.stamps).into(),
        }
    }
}

/// What the watchdog said.
#[derive(Debug, Serialize, JsonSchema)]
pub struct VerdictRecord {
    pub seq: u64,
    pub t_ns: u64,
    pub cycle_id: u64,
    pub state: String,
    pub reason: u32,
    pub source: String,
}

impl VerdictRecord {
    pub fn of(v: &SafetyVerdict) -> VerdictRecord {
        VerdictRecord {
            seq: v.seq,
            t_ns: v.t_ns,
            cycle_id: v.cycle_id,
            state: SafetyState::try_from(v.state)
                .map_or_else(|_| format!("unknown {}", v.state), |s| format!("{s:?}")),
            reason: v.reason,
            source: service_name(v.source),
        }
    }
}

/// A service's heartbeat.
#[derive(Debug, Serialize, JsonSchema)]
pub struct Beat {
    pub service: String,
    pub seq: u64,
    pub t_ns: u64,
    pub pid: u32,
    pub epoch: u64,
    pub state: u32,
    pub fault: u32,
    pub last_cycle_id: u64,
    pub handled: u64,
    pub rejected: u64,
    pub clamped: u64,
    pub late: u64,
    pub resyncs: u64,
}

impl Beat {
    pub fn of(h: &Heartbeat) -> Beat {
        Beat {
            service: service_name(h.service),
            seq: h.seq,
            t_ns: h.t_ns,
            pid: h.pid,
            epoch: h.epoch,
            state: h.state,
            fault: h.fault,
            last_cycle_id: h.last_cycle_id,
            handled: h.counters.handled,
            rejected: h.counters.rejected,
            clamped: h.counters.clamped,
            late: h.counters.late,
            resyncs: h.counters.resyncs,
        }
    }
}

fn service_name(id: u32) -> String {
    ServiceId::try_from(id).map_or_else(|_| format!("unknown {id}"), |s| s.as_str().to_owned())
}

/// The JSON messages, named in the runtime's namespace (`pointpolicy.Command`) with their JSON
/// schema, subschemas inlined (Foxglove resolves no references).
macro_rules! json_messages {
    ($($t:ty => $name:literal),* $(,)?) => {$(
        impl foxglove::Encode for $t {
            type Error = serde_json::Error;

            fn get_schema() -> Option<foxglove::Schema> {
                Some(json_schema::<$t>($name))
            }

            fn get_message_encoding() -> String {
                "json".into()
            }

            fn encode(&self, buf: &mut impl bytes::BufMut) -> Result<(), Self::Error> {
                serde_json::to_writer(bytes::BufMut::writer(buf), self)
            }
        }
    )*};
}

json_messages! {
    CameraFrame => "pointpolicy.CameraFrame",
    Cycle => "pointpolicy.Cycle",
    Action => "pointpolicy.Action",
    Robot => "pointpolicy.RobotState",
    Command => "pointpolicy.Command",
    VerdictRecord => "pointpolicy.Verdict",
    Beat => "pointpolicy.Heartbeat",
}

fn json_schema<T: JsonSchema>(name: &str) -> foxglove::Schema {
    let generator = schemars::generate::SchemaSettings::draft07()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    let schema = generator.into_root_schema_for::<T>();
    foxglove::Schema::new(
        name,
        "jsonschema",
        serde_json::to_vec(&schema).expect("a JSON schema serialises"),
    )
}
