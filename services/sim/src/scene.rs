//! The scene as MJCF: a table in front of the robot's base, one task's objects, optional
//! distractors, the embodiment (the robot's Franka Hand, or a scripted human hand), the two
//! cameras and their calibration markers.
//!
//! Frames: the world frame is the robot's base frame (z up, x forward from the base); the table
//! top is the plane z = 0. The hand's mocap target and the hand body's frame are the end
//! effector's (libfranka's `EE`, the Franka Hand's TCP): z along the approach direction, the
//! fingers opening along y, the flange 0.1034 m behind along -z.
//!
//! What a pose varies with per episode (object placements, the drawer's opening) is set at reset
//! through joints and mocap bodies; what a model varies with (object instances, distractors)
//! makes another model.

use std::fmt::Write;

use crate::cameras::CameraRig;
use crate::tasks::Task;

/// Who acts in the scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Embodiment {
    /// The robot's Franka Hand.
    Robot,
    /// A scripted human hand (wrist, thumb, index finger), for the demonstrations.
    Human,
}

/// The object instance set of a task: the training one, a novel one (the paper's
/// generalisation to unseen objects: another size, shape or texture), or one drawn from a seed
/// within the task's kind ([`crate::tasks::dims`], [`Instance::unseen`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Instance {
    Train,
    Novel,
    Drawn(u64),
}

/// Drawn instances of seeds from here on are never seen in training (by the correspondence
/// model or the policy); those below are for training the correspondence model.
pub const UNSEEN_INSTANCES_FROM: u64 = 1_000_000;

impl Instance {
    /// An instance whose seed is kept from every training.
    pub fn unseen(self) -> bool {
        matches!(self, Instance::Drawn(s) if s >= UNSEEN_INSTANCES_FROM)
    }
}

/// A scene model: which task, which objects, who acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SceneSpec {
    pub task: Task,
    pub instance: Instance,
    /// Background objects that take no part in the task (the paper's third axis).
    pub distractors: bool,
    pub embodiment: Embodiment,
    /// Small bright spheres at known positions, for the calibration test.
    pub markers: bool,
    /// The ArUco calibration board above the table ([`crate::board`]).
    pub board: bool,
    /// The ChArUco intrinsics board, stowed until placed ([`crate::charuco`]).
    pub charuco: bool,
}

impl SceneSpec {
    pub fn new(task: Task) -> SceneSpec {
        SceneSpec {
            task,
            instance: Instance::Train,
            distractors: false,
            embodiment: Embodiment::Robot,
            markers: false,
            board: false,
            charuco: false,
        }
    }
}

/// Physics step (s): the FCI's 1 kHz control period.
pub const TIMESTEP_S: f64 = 0.001;

/// The Franka Hand's geometry (Franka Hand product manual): the TCP 0.1034 m from the flange,
/// fingers stroke 0-0.04 m each (0-0.08 m width), 70 N continuous grasp force, 0.73 kg.
pub mod hand {
    pub const FLANGE_TO_TCP_M: f64 = 0.1034;
    pub const MAX_WIDTH_M: f64 = 0.08;
    pub const FORCE_N: f64 = 70.0;
    pub const MASS_KG: f64 = 0.73;
    /// Width speed of the fingers together (the hand moves each finger at up to 0.05 m/s).
    pub const WIDTH_SPEED_M_S: f64 = 0.1;
}

/// Calibration markers: (name, base-frame position). On the table and above it, spread over
/// both cameras' views and depths.
pub const MARKERS: [(&str, [f64; 3]); 6] = [
    ("marker0", [0.40, -0.20, 0.01]),
    ("marker1", [0.40, 0.20, 0.01]),
    ("marker2", [0.70, -0.25, 0.01]),
    ("marker3", [0.70, 0.25, 0.01]),
    ("marker4", [0.55, 0.0, 0.20]),
    ("marker5", [0.75, 0.05, 0.30]),
];
pub const MARKER_RADIUS_M: f64 = 0.006;

/// The texture files the MJCF of `spec` names, generated (PNG bytes by file name). A model
/// loads them from memory (World) or from files beside the XML (sim-bench's peer).
pub fn scene_assets(spec: &SceneSpec) -> Vec<(String, Vec<u8>)> {
    let mut files = vec![(
        "table.png".to_owned(),
        crate::textures::noise_png(11, [0.62, 0.48, 0.33], 0.3),
    )];
    files.extend(crate::tasks::texture_files(spec.task, spec.instance));
    if spec.board {
        files.push((
            "board.png".to_owned(),
            crate::board::texture_png().expect("OpenCV draws the board's markers"),
        ));
    }
    if spec.charuco {
        files.push((
            "charuco.png".to_owned(),
            crate::charuco::texture_png().expect("OpenCV draws the ChArUco board"),
        ));
    }
    files
}

/// The MJCF of `spec` seen by `rig`.
pub fn scene_xml(spec: &SceneSpec, rig: &CameraRig) -> String {
    let mut x = String::with_capacity(16 * 1024);
    let [w, h] = rig.image_size;
    let _ = write!(
        x,
        r#"<mujoco model="pointpolicy-{task}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP_S}" cone="elliptic" impratio="10" integrator="implicitfast"/>
  <visual>
    <global offwidth="{w}" offheight="{h}"/>
    <quality shadowsize="1024"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.4 0.4 0.4" specular="0.05 0.05 0.05"/>
  </visual>
  <default>
    <geom solref="0.004 1" solimp="0.95 0.99 0.001"/>
    <default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>
    <default class="pad"><geom condim="6" friction="1.5 0.02 0.0005" priority="1"/></default>
  </default>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.32 0.33 0.35" rgb2="0.26 0.27 0.29" width="256" height="256" mark="random" random="0.04" markrgb="0.5 0.5 0.5"/>
    <material name="floor" texture="floor" texrepeat="6 6"/>
    <texture name="wood" type="2d" file="table.png"/>
    <material name="table" texture="wood" texrepeat="3 3" specular="0.1"/>
    <material name="metal" rgba="0.55 0.56 0.58 1" specular="0.5" shininess="0.6"/>
    <material name="white" rgba="0.92 0.92 0.90 1" specular="0.2"/>
    <material name="dark" rgba="0.12 0.12 0.13 1"/>
    <!-- Self-lit, so that shading does not move a marker's image centroid. -->
    <material name="marker" rgba="1 0 0 1" emission="1" specular="0"/>
    <material name="skin" rgba="0.87 0.68 0.56 1" specular="0.05"/>
{assets}  </asset>
  <worldbody>
    <!-- No cast shadows: a hand's moving shadow on a textured object breaks the brightness
         constancy point trackers rely on, a lab's diffuse lighting mostly does not. -->
    <light name="key" pos="0.9 0.6 1.6" dir="-0.4 -0.3 -1" diffuse="0.55 0.55 0.55" castshadow="false"/>
    <light name="fill" pos="0.2 -0.8 1.2" dir="0.3 0.6 -1" diffuse="0.25 0.25 0.25" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.76" size="3 3 0.1" material="floor"/>
    <body name="table" pos="0.6 0 -0.02">
      <geom name="table_top" type="box" size="0.45 0.6 0.02" material="table" friction="0.8 0.005 0.0001"/>
      <geom class="visual" type="box" pos="0.4 0.55 -0.37" size="0.025 0.025 0.35" material="metal"/>
      <geom class="visual" type="box" pos="0.4 -0.55 -0.37" size="0.025 0.025 0.35" material="metal"/>
      <geom class="visual" type="box" pos="-0.4 0.55 -0.37" size="0.025 0.025 0.35" material="metal"/>
      <geom class="visual" type="box" pos="-0.4 -0.55 -0.37" size="0.025 0.025 0.35" material="metal"/>
    </body>
    <!-- The FR3's base (link0 footprint), for the eye: the arm itself is not simulated. -->
    <geom name="robot_base" class="visual" type="cylinder" pos="0 0 0.05" size="0.09 0.05" material="white"/>
"#,
        task = spec.task.name(),
        assets = crate::tasks::assets_xml(spec.task, spec.instance)
            + if spec.board {
                crate::board::ASSETS_XML
            } else {
                ""
            }
            + if spec.charuco {
                crate::charuco::ASSETS_XML
            } else {
                ""
            },
    );
    if spec.board {
        x.push_str(&crate::board::geom_xml());
    }
    if spec.charuco {
        x.push_str(&crate::charuco::body_xml());
    }
    for cam in &rig.cameras {
        let _ = writeln!(x, "    {}", cam.mjcf());
    }
    if spec.markers {
        for (name, p) in MARKERS {
            let _ = writeln!(
                x,
                r#"    <geom name="{name}" class="visual" type="sphere" pos="{} {} {}" size="{MARKER_RADIUS_M}" material="marker"/>"#,
                p[0], p[1], p[2]
            );
        }
    }
    x.push_str(&crate::tasks::objects_xml(spec.task, spec.instance));
    if spec.distractors {
        x.push_str(DISTRACTORS);
    }
    match spec.embodiment {
        Embodiment::Robot => x.push_str(&franka_hand_xml()),
        Embodiment::Human => x.push_str(&crate::human::human_hand_xml()),
    }
    x.push_str("  </worldbody>\n");
    x.push_str(&actuators_xml(spec.embodiment));
    x.push_str("</mujoco>\n");
    x
}

/// Background objects: a mug, a box of tea, a can; free bodies, placed at reset.
const DISTRACTORS: &str = r#"    <body name="distractor_mug" pos="0.82 0.42 0.05">
      <freejoint name="distractor_mug"/>
      <geom type="cylinder" size="0.04 0.05" rgba="0.15 0.35 0.75 1" mass="0.3"/>
      <geom type="box" pos="0.05 0 0" size="0.012 0.006 0.03" rgba="0.15 0.35 0.75 1" mass="0.02"/>
    </body>
    <body name="distractor_box" pos="0.85 -0.42 0.06">
      <freejoint name="distractor_box"/>
      <geom type="box" size="0.05 0.035 0.06" rgba="0.85 0.75 0.15 1" mass="0.2"/>
    </body>
    <body name="distractor_can" pos="0.30 0.45 0.06">
      <freejoint name="distractor_can"/>
      <geom type="cylinder" size="0.033 0.06" rgba="0.75 0.1 0.12 1" mass="0.35"/>
    </body>
"#;

/// The distractors' bodies and their nominal table positions (xy).
pub const DISTRACTOR_BODIES: [(&str, [f64; 2]); 3] = [
    ("distractor_mug", [0.82, 0.42]),
    ("distractor_box", [0.85, -0.42]),
    ("distractor_can", [0.30, 0.45]),
];

/// The Franka Hand: a free body held to the `ee_target` mocap body by a stiff weld (the arm's
/// Cartesian controller), gravity-compensated like the arm does; two fingers on slide joints,
/// position-controlled with the hand's force limit. Geometry from the hand's drawing: housing
/// 0.204 x 0.063 x 0.058 m, fingers 0.054 m long, pads at the TCP.
fn franka_hand_xml() -> String {
    let housing_z = -hand::FLANGE_TO_TCP_M + 0.029;
    format!(
        r#"    <body name="ee_target" mocap="true" pos="0.45 0 0.3" quat="0 1 0 0"/>
    <body name="hand" pos="0.45 0 0.3" quat="0 1 0 0" gravcomp="1">
      <freejoint name="hand"/>
      <inertial pos="0 0 {housing_z}" mass="{mass}" diaginertia="0.0025 0.0005 0.0025"/>
      <geom name="hand_housing" type="box" pos="0 0 {housing_z}" size="0.0315 0.102 0.029" material="white" mass="0"/>
      <geom name="hand_flange" class="visual" type="cylinder" pos="0 0 {flange_z}" size="0.04 0.006" material="dark"/>
      <geom name="hand_logo" class="visual" type="box" pos="0.032 0 {housing_z}" size="0.001 0.05 0.008" material="dark"/>
      <site name="tcp" pos="0 0 0" size="0.004" rgba="0 1 0 0"/>
      <body name="finger_left" pos="0 0 0" gravcomp="1">
        <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.04" damping="20" armature="0.1"/>
        <geom name="finger_left" type="box" pos="0 0.012 -0.027" size="0.0095 0.008 0.019" material="metal" mass="0.02"/>
        <geom name="pad_left" class="pad" type="box" pos="0 0.004 -0.002" size="0.0085 0.004 0.011" material="dark" mass="0.005"/>
      </body>
      <body name="finger_right" pos="0 0 0" gravcomp="1">
        <joint name="finger_right" type="slide" axis="0 -1 0" range="0 0.04" damping="20" armature="0.1"/>
        <geom name="finger_right" type="box" pos="0 -0.012 -0.027" size="0.0095 0.008 0.019" material="metal" mass="0.02"/>
        <geom name="pad_right" class="pad" type="box" pos="0 -0.004 -0.002" size="0.0085 0.004 0.011" material="dark" mass="0.005"/>
      </body>
    </body>
"#,
        mass = hand::MASS_KG,
        flange_z = -hand::FLANGE_TO_TCP_M + 0.003,
    )
}

fn actuators_xml(embodiment: Embodiment) -> String {
    let (left, right, body) = match embodiment {
        Embodiment::Robot => ("finger_left", "finger_right", "hand"),
        Embodiment::Human => ("thumb", "index", "human_hand"),
    };
    let (range, kp) = match embodiment {
        Embodiment::Robot => ("0 0.04", 1500.0),
        Embodiment::Human => (crate::human::CURL_RANGE, 30.0),
    };
    let force = match embodiment {
        Embodiment::Robot => hand::FORCE_N,
        Embodiment::Human => 2.0,
    };
    format!(
        r#"  <equality>
    <weld name="ee_follow" body1="ee_target" body2="{body}" solref="0.003 1" solimp="0.99 0.999 0.001"/>
  </equality>
  <contact>
    <exclude body1="{body}" body2="{left}"/>
    <exclude body1="{body}" body2="{right}"/>
    <exclude body1="{left}" body2="{right}"/>
  </contact>
  <actuator>
    <position name="{left}" joint="{left}" kp="{kp}" ctrlrange="{range}" forcerange="-{force} {force}"/>
    <position name="{right}" joint="{right}" kp="{kp}" ctrlrange="{range}" forcerange="-{force} {force}"/>
  </actuator>
"#
    )
}
