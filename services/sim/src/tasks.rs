//! The paper's three tasks: their objects (MJCF), where the objects start (a training
//! distribution and a held-out set), the object points a user would annotate, and the success
//! detectors.

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rand::Rng;
use rand::rngs::StdRng;

use crate::scene::Instance;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    /// Push an open drawer shut.
    CloseDrawer,
    /// Pick a slice of bread and place it on a plate.
    BreadOnPlate,
    /// Pick a bottle lying on its side and stand it up.
    BottleUpright,
}

impl Task {
    pub const ALL: [Task; 3] = [Task::CloseDrawer, Task::BreadOnPlate, Task::BottleUpright];

    pub fn name(self) -> &'static str {
        match self {
            Task::CloseDrawer => "close_drawer",
            Task::BreadOnPlate => "bread_on_plate",
            Task::BottleUpright => "bottle_upright",
        }
    }

    /// The sites whose positions are the task's object points (annotated once by a user on a
    /// reference frame; ground truth for the tracker's tests).
    pub fn object_points(self) -> &'static [&'static str] {
        match self {
            Task::CloseDrawer => &[
                "kp_front_tl",
                "kp_front_tr",
                "kp_front_bl",
                "kp_front_br",
                "kp_front_l",
                "kp_front_r",
            ],
            Task::BreadOnPlate => &[
                "kp_bread_0",
                "kp_bread_1",
                "kp_bread_2",
                "kp_bread_3",
                "kp_bread_4",
                "kp_bread_5",
                "kp_plate_0",
                "kp_plate_1",
                "kp_plate_2",
                "kp_plate_3",
            ],
            Task::BottleUpright => &[
                "kp_bottle_base_0",
                "kp_bottle_base_1",
                "kp_bottle_mid_0",
                "kp_bottle_mid_1",
                "kp_bottle_shoulder_0",
                "kp_bottle_shoulder_1",
                "kp_bottle_top",
            ],
        }
    }
}

impl Task {
    /// Which object points belong to one rigid body (indices into [`Task::object_points`]).
    pub fn rigid_groups(self) -> Vec<Vec<usize>> {
        match self {
            Task::CloseDrawer => vec![(0..6).collect()],
            Task::BreadOnPlate => vec![(0..6).collect(), (6..10).collect()],
            Task::BottleUpright => vec![(0..7).collect()],
        }
    }
}

/// Which positions an episode's objects are drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    /// The distribution the demonstrations cover.
    Train,
    /// Positions outside it (the paper's spatial generalisation).
    HeldOut,
}

/// Where an episode's objects start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Placement {
    /// The cabinet's front-centre on the table (x, y), and how far the drawer is open (m).
    Drawer { cabinet: [f64; 2], opening: f64 },
    /// Bread and plate centres (x, y), the bread's yaw.
    Bread {
        bread: [f64; 2],
        yaw: f64,
        plate: [f64; 2],
    },
    /// The lying bottle's centre (x, y) and yaw about its upright-to-be axis' lying direction.
    Bottle { bottle: [f64; 2], yaw: f64 },
}

fn uniform(rng: &mut StdRng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

/// A value in [lo, hi] but outside [in_lo, in_hi] (held-out positions flank the training ones).
fn outside(rng: &mut StdRng, lo: f64, in_lo: f64, in_hi: f64, hi: f64) -> f64 {
    let left = in_lo - lo;
    let right = hi - in_hi;
    let u = uniform(rng, 0.0, left + right);
    if u < left { lo + u } else { in_hi + (u - left) }
}

impl Placement {
    pub fn sample(task: Task, split: Split, rng: &mut StdRng) -> Placement {
        match (task, split) {
            (Task::CloseDrawer, Split::Train) => Placement::Drawer {
                cabinet: [uniform(rng, 0.60, 0.68), uniform(rng, -0.10, 0.10)],
                opening: uniform(rng, 0.10, 0.14),
            },
            (Task::CloseDrawer, Split::HeldOut) => Placement::Drawer {
                cabinet: [
                    uniform(rng, 0.58, 0.70),
                    outside(rng, -0.20, -0.10, 0.10, 0.20),
                ],
                opening: uniform(rng, 0.08, 0.15),
            },
            (Task::BreadOnPlate, Split::Train) => Placement::Bread {
                bread: [uniform(rng, 0.46, 0.56), uniform(rng, -0.20, -0.10)],
                yaw: uniform(rng, -0.3, 0.3),
                plate: [uniform(rng, 0.48, 0.58), uniform(rng, 0.08, 0.16)],
            },
            (Task::BreadOnPlate, Split::HeldOut) => Placement::Bread {
                bread: [
                    outside(rng, 0.40, 0.46, 0.56, 0.64),
                    uniform(rng, -0.26, -0.08),
                ],
                yaw: uniform(rng, -0.5, 0.5),
                plate: [
                    outside(rng, 0.42, 0.48, 0.58, 0.66),
                    uniform(rng, 0.08, 0.22),
                ],
            },
            (Task::BottleUpright, Split::Train) => Placement::Bottle {
                bottle: [uniform(rng, 0.48, 0.58), uniform(rng, -0.10, 0.05)],
                yaw: uniform(rng, -0.2, 0.2),
            },
            (Task::BottleUpright, Split::HeldOut) => Placement::Bottle {
                bottle: [
                    outside(rng, 0.40, 0.48, 0.58, 0.66),
                    uniform(rng, -0.20, 0.15),
                ],
                yaw: uniform(rng, -0.35, 0.35),
            },
        }
    }
}

/// A drawer's handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Handle {
    /// A bar across the front on two posts.
    Bar,
    /// A round knob on a short stem.
    Knob,
}

/// The shape of one instance of each task's objects: sizes, and the variants its kind allows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dims {
    /// Bread half sizes (box) along its length, across the pinch, up.
    pub bread: [f64; 3],
    pub plate_radius: f64,
    pub plate_half_height: f64,
    /// A round plate (a cylinder), else a square one.
    pub plate_round: bool,
    pub bottle_radius: f64,
    pub bottle_half_length: f64,
    /// The neck's radius, as a share of the bottle's, and its half length.
    pub neck_share: f64,
    pub neck_half_length: f64,
    /// Cabinet half sizes (depth, width, height).
    pub cabinet: [f64; 3],
    pub handle: Handle,
}

/// The ranges a drawn instance's sizes come from: each kind as far as the task stays one the
/// Franka Hand can do (a loaf narrower than its 80 mm stroke, a bottle it can close around, a
/// drawer front it can push).
mod ranges {
    pub const BREAD_HALF_M: [(f64, f64); 3] = [(0.035, 0.06), (0.016, 0.025), (0.012, 0.022)];
    pub const PLATE_RADIUS_M: (f64, f64) = (0.075, 0.105);
    pub const PLATE_HALF_HEIGHT_M: (f64, f64) = (0.005, 0.008);
    pub const BOTTLE_RADIUS_M: (f64, f64) = (0.02, 0.028);
    pub const BOTTLE_HALF_LENGTH_M: (f64, f64) = (0.06, 0.08);
    pub const NECK_SHARE: (f64, f64) = (0.35, 0.6);
    pub const NECK_HALF_LENGTH_M: (f64, f64) = (0.012, 0.028);
    pub const CABINET_HALF_M: [(f64, f64); 3] = [(0.12, 0.15), (0.15, 0.22), (0.08, 0.11)];
}

/// A random number generator of drawn instance `seed`, one stream per purpose (`salt`).
fn drawn_rng(seed: u64, salt: u64) -> StdRng {
    use rand::SeedableRng;
    StdRng::seed_from_u64(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ salt)
}

pub fn dims(instance: Instance) -> Dims {
    match instance {
        Instance::Train => Dims {
            bread: [0.045, 0.02, 0.018],
            plate_radius: 0.085,
            plate_half_height: 0.007,
            plate_round: true,
            bottle_radius: 0.024,
            bottle_half_length: 0.075,
            neck_share: 0.45,
            neck_half_length: 0.02,
            cabinet: [0.14, 0.17, 0.10],
            handle: Handle::Bar,
        },
        Instance::Novel => Dims {
            bread: [0.055, 0.022, 0.015],
            plate_radius: 0.10,
            plate_half_height: 0.006,
            plate_round: false,
            bottle_radius: 0.026,
            bottle_half_length: 0.065,
            neck_share: 0.45,
            neck_half_length: 0.02,
            cabinet: [0.13, 0.21, 0.085],
            handle: Handle::Knob,
        },
        Instance::Drawn(seed) => {
            let mut rng = drawn_rng(seed, 1);
            let mut draw = |(lo, hi): (f64, f64)| uniform(&mut rng, lo, hi);
            use ranges::*;
            Dims {
                bread: BREAD_HALF_M.map(&mut draw),
                plate_radius: draw(PLATE_RADIUS_M),
                plate_half_height: draw(PLATE_HALF_HEIGHT_M),
                plate_round: draw((0.0, 1.0)) < 0.5,
                bottle_radius: draw(BOTTLE_RADIUS_M),
                bottle_half_length: draw(BOTTLE_HALF_LENGTH_M),
                neck_share: draw(NECK_SHARE),
                neck_half_length: draw(NECK_HALF_LENGTH_M),
                cabinet: CABINET_HALF_M.map(&mut draw),
                handle: if draw((0.0, 1.0)) < 0.5 {
                    Handle::Bar
                } else {
                    Handle::Knob
                },
            }
        }
    }
}

/// The task's object textures: (file name, seed, base colour, contrast). Every surface a point
/// is annotated on has its own pattern (see [`crate::textures`]).
fn texture_specs(task: Task, instance: Instance) -> Vec<(&'static str, u64, [f64; 3], f64)> {
    if let Instance::Drawn(seed) = instance {
        // Any colour and pattern: what an instance of the kind looks like is not its shape.
        let mut rng = drawn_rng(seed, 2);
        let mut surface = |name: &'static str, k: u64| {
            let base = [0; 3].map(|_| uniform(&mut rng, 0.12, 0.9));
            let contrast = uniform(&mut rng, 0.35, 0.75);
            (
                name,
                1_000 + seed.wrapping_mul(8).wrapping_add(k),
                base,
                contrast,
            )
        };
        return match task {
            Task::CloseDrawer => vec![surface("cabinet.png", 0), surface("drawer_front.png", 1)],
            Task::BreadOnPlate => vec![surface("bread.png", 2), surface("plate.png", 3)],
            Task::BottleUpright => vec![surface("bottle.png", 4)],
        };
    }
    let novel = instance == Instance::Novel;
    let pick = |train: [f64; 3], other: [f64; 3]| if novel { other } else { train };
    let seed = |s: u64| if novel { s + 100 } else { s };
    match task {
        Task::CloseDrawer => vec![
            (
                "cabinet.png",
                seed(21),
                pick([0.78, 0.78, 0.74], [0.30, 0.48, 0.36]),
                0.45,
            ),
            (
                "drawer_front.png",
                seed(22),
                pick([0.72, 0.70, 0.64], [0.26, 0.40, 0.52]),
                0.6,
            ),
        ],
        Task::BreadOnPlate => vec![
            (
                "bread.png",
                seed(23),
                pick([0.82, 0.58, 0.30], [0.58, 0.36, 0.18]),
                0.6,
            ),
            (
                "plate.png",
                seed(24),
                pick([0.85, 0.85, 0.82], [0.45, 0.60, 0.85]),
                0.7,
            ),
        ],
        Task::BottleUpright => vec![(
            "bottle.png",
            seed(25),
            pick([0.25, 0.60, 0.35], [0.62, 0.25, 0.58]),
            0.6,
        )],
    }
}

/// The PNG files the task's MJCF refers to (by name), generated.
pub fn texture_files(task: Task, instance: Instance) -> Vec<(String, Vec<u8>)> {
    texture_specs(task, instance)
        .into_iter()
        .map(|(name, seed, base, contrast)| {
            (
                name.to_owned(),
                crate::textures::noise_png(seed, base, contrast),
            )
        })
        .collect()
}

/// Textures and materials of the task objects.
pub fn assets_xml(task: Task, instance: Instance) -> String {
    let mut x = String::new();
    for (file, ..) in texture_specs(task, instance) {
        let name = file.trim_end_matches(".png");
        x.push_str(&format!(
            "    <texture name=\"{name}\" type=\"2d\" file=\"{file}\"/>\n    <material name=\"{name}\" texture=\"{name}\" specular=\"0.15\"/>\n"
        ));
    }
    x
}

/// The task's bodies, at nominal positions (reset moves them).
pub fn objects_xml(task: Task, instance: Instance) -> String {
    let d = dims(instance);
    match task {
        Task::CloseDrawer => drawer_xml(&d),
        Task::BreadOnPlate => {
            let [bl, bw, bh] = d.bread;
            let (pr, ph) = (d.plate_radius, d.plate_half_height);
            let plate_geom = if d.plate_round {
                format!(
                    r#"<geom name="plate" type="cylinder" size="{pr} {ph}" material="plate" mass="0.35"/>"#
                )
            } else {
                format!(
                    r#"<geom name="plate" type="box" size="{pr} {pr} {ph}" material="plate" mass="0.35"/>"#
                )
            };
            let s = 0.7 * pr;
            format!(
                r#"    <body name="bread" pos="0.5 -0.15 {bz}">
      <freejoint name="bread"/>
      <geom name="bread" type="box" size="{bl} {bw} {bh}" material="bread" mass="0.06" friction="1.2 0.01 0.0005" condim="4"/>
      <site name="kp_bread_0" pos="{kx} {ky} {bh}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bread_1" pos="-{kx} {ky} {bh}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bread_2" pos="-{kx} -{ky} {bh}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bread_3" pos="{kx} -{ky} {bh}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bread_4" pos="{ex} 0 {bh}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bread_5" pos="-{ex} 0 {bh}" size="0.003" rgba="0 0 0 0"/>
    </body>
    <body name="plate" pos="0.52 0.12 {ph}">
      <freejoint name="plate"/>
      {plate_geom}
      <site name="kp_plate_0" pos="{s} 0 {ph}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_plate_1" pos="0 {s} {ph}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_plate_2" pos="-{s} 0 {ph}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_plate_3" pos="0 -{s} {ph}" size="0.003" rgba="0 0 0 0"/>
    </body>
"#,
                bz = bh + 0.0005,
                kx = 0.6 * bl,
                ex = 0.85 * bl,
                ky = 0.5 * bw,
            )
        }
        Task::BottleUpright => {
            // The bottle's own z axis runs from its base to its cap; lying, it points along
            // world +y (standing it up is a rotation of +90 deg about world x).
            let (r, l) = (d.bottle_radius, d.bottle_half_length);
            let (neck_r, neck_l) = (d.neck_share * r, d.neck_half_length);
            format!(
                r#"    <body name="bottle" pos="0.53 0 {r}" quat="0.70710678 -0.70710678 0 0">
      <freejoint name="bottle"/>
      <geom name="bottle" type="cylinder" size="{r} {l}" material="bottle" mass="0.15" friction="1.2 0.01 0.0005" condim="4"/>
      <geom name="bottle_neck" type="cylinder" pos="0 0 {nz}" size="{neck_r} {neck_l}" material="bottle" mass="0.01" condim="4"/>
      <geom name="bottle_cap" type="cylinder" pos="0 0 {cz}" size="{cap_r} 0.006" rgba="0.9 0.9 0.2 1" mass="0.002"/>
      <site name="kp_bottle_base_0" pos="{sx} -{sy} -{zb}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bottle_base_1" pos="-{sx} -{sy} -{zb}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bottle_mid_0" pos="{sx} -{sy} 0" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bottle_mid_1" pos="-{sx} -{sy} 0" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bottle_shoulder_0" pos="{sx} -{sy} {zb}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bottle_shoulder_1" pos="-{sx} -{sy} {zb}" size="0.003" rgba="0 0 0 0"/>
      <site name="kp_bottle_top" pos="0 -{r} 0" size="0.003" rgba="0 0 0 0"/>
    </body>
"#,
                nz = l + neck_l,
                cz = l + 2.0 * neck_l + 0.006,
                cap_r = neck_r + 0.002,
                // On the label, 40 deg either side of the top line, and along it.
                sx = r * 0.643,
                sy = r * 0.766,
                zb = 0.75 * l,
            )
        }
    }
}

/// A cabinet (a mocap body: immovable, placed at reset) with a drawer on a slide joint that
/// opens toward the robot (-x). The drawer has its own mass, damping and friction, so a push
/// closes it only as far as the hand pushes.
fn drawer_xml(d: &Dims) -> String {
    let [cx, cy, cz] = d.cabinet;
    let wall = 0.01;
    let handle = match d.handle {
        Handle::Bar => format!(
            r#"<geom name="handle" type="capsule" fromto="-{hx} -0.06 0 -{hx} 0.06 0" size="0.008" material="metal" mass="0.05"/>
        <geom class="visual" type="box" pos="-{px} -0.055 0" size="0.015 0.005 0.005" material="metal"/>
        <geom class="visual" type="box" pos="-{px} 0.055 0" size="0.015 0.005 0.005" material="metal"/>"#,
            hx = 0.035,
            px = 0.02,
        ),
        Handle::Knob => r#"<geom name="handle" type="sphere" pos="-0.03 0 0" size="0.015" material="metal" mass="0.05"/>
        <geom class="visual" type="cylinder" fromto="-0.03 0 0 -0.005 0 0" size="0.006" material="metal"/>"#
            .to_owned(),
    };
    let fh = cz - 0.012; // drawer front half height
    let fw = cy - 0.008; // drawer front half width
    // Object points on the front panel, clear of its edges and of the handle.
    let (kw, kh) = (0.75 * fw, 0.6 * fh);
    format!(
        r#"    <body name="cabinet" mocap="true" pos="0.64 0 0">
      <geom name="cabinet_top" type="box" pos="{cx} 0 {top}" size="{cx} {cy} {wall}" material="cabinet"/>
      <geom name="cabinet_bottom" type="box" pos="{cx} 0 {wall}" size="{cx} {cy} {wall}" material="cabinet"/>
      <geom name="cabinet_left" type="box" pos="{cx} {side} {cz}" size="{cx} {wall} {cz}" material="cabinet"/>
      <geom name="cabinet_right" type="box" pos="{cx} -{side} {cz}" size="{cx} {wall} {cz}" material="cabinet"/>
      <geom name="cabinet_back" type="box" pos="{back} 0 {cz}" size="{wall} {cy} {cz}" material="cabinet"/>
      <body name="drawer" pos="0 0 {cz}">
        <joint name="drawer" type="slide" axis="-1 0 0" range="0 0.18" damping="8" frictionloss="1.5" armature="0.5"/>
        <geom name="drawer_front" type="box" pos="0 0 0" size="{wall} {fw} {fh}" material="drawer_front" mass="0.4"/>
        <geom name="drawer_bottom" type="box" pos="{dx} 0 -{dz}" size="{dxh} {dw} 0.005" material="white" mass="0.3"/>
        <geom name="drawer_side_l" type="box" pos="{dx} {dw} -0.02" size="{dxh} 0.005 {sz}" material="white" mass="0.1"/>
        <geom name="drawer_side_r" type="box" pos="{dx} -{dw} -0.02" size="{dxh} 0.005 {sz}" material="white" mass="0.1"/>
        {handle}
        <site name="kp_front_tl" pos="-{wall} {kw} {kh}" size="0.003" rgba="0 0 0 0"/>
        <site name="kp_front_tr" pos="-{wall} -{kw} {kh}" size="0.003" rgba="0 0 0 0"/>
        <site name="kp_front_bl" pos="-{wall} {kw} -{kh}" size="0.003" rgba="0 0 0 0"/>
        <site name="kp_front_br" pos="-{wall} -{kw} -{kh}" size="0.003" rgba="0 0 0 0"/>
        <site name="kp_front_l" pos="-{wall} {kw} 0" size="0.003" rgba="0 0 0 0"/>
        <site name="kp_front_r" pos="-{wall} -{kw} 0" size="0.003" rgba="0 0 0 0"/>
      </body>
    </body>
"#,
        top = 2.0 * cz - wall,
        side = cy - wall,
        back = 2.0 * cx - wall,
        dx = cx - 0.01,
        dxh = cx - 0.03,
        dw = cy - 0.03,
        dz = cz - 0.03,
        sz = cz - 0.05,
    )
}

/// The outcome of a task's success detector at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Judgement {
    pub success: bool,
    /// The figure the decision came from (drawer opening m, bread-to-plate distance m, bottle
    /// tilt rad), for the episode summary.
    pub measure: f64,
}

/// What the detectors read from the world.
#[derive(Debug, Clone, Copy)]
pub struct TaskState {
    pub drawer_opening: f64,
    pub bread: Isometry3<f64>,
    pub plate: Isometry3<f64>,
    pub bottle: Isometry3<f64>,
    /// The largest speed of any task object (m/s).
    pub object_speed: f64,
    /// Whether a finger pad touches a task object.
    pub held: bool,
}

/// Drawer open by less than this counts as closed.
pub const DRAWER_CLOSED_BELOW_M: f64 = 0.01;
/// A bottle within this tilt of vertical counts as upright.
pub const BOTTLE_UPRIGHT_WITHIN_RAD: f64 = 0.26; // 15 deg
/// Objects moving slower than this count as at rest.
pub const AT_REST_BELOW_M_S: f64 = 0.05;

/// The success detector of `task`.
pub fn judge(task: Task, instance: Instance, s: &TaskState) -> Judgement {
    let d = dims(instance);
    let settled = !s.held && s.object_speed < AT_REST_BELOW_M_S;
    match task {
        Task::CloseDrawer => Judgement {
            success: s.drawer_opening < DRAWER_CLOSED_BELOW_M,
            measure: s.drawer_opening,
        },
        Task::BreadOnPlate => {
            let b = s.bread.translation.vector;
            let p = s.plate.translation.vector;
            let planar = ((b.x - p.x).powi(2) + (b.y - p.y).powi(2)).sqrt();
            let on_top = b.z > p.z && b.z - p.z < d.plate_half_height + 2.0 * d.bread[2] + 0.02;
            Judgement {
                success: settled && on_top && planar < d.plate_radius - 0.015,
                measure: planar,
            }
        }
        Task::BottleUpright => {
            let axis = s.bottle.rotation * Vector3::z();
            let tilt = axis.z.clamp(-1.0, 1.0).acos();
            let standing = (s.bottle.translation.z - d.bottle_half_length).abs() < 0.015;
            Judgement {
                success: settled && standing && tilt < BOTTLE_UPRIGHT_WITHIN_RAD,
                measure: tilt,
            }
        }
    }
}

/// The pose of a body from its position and MuJoCo quaternion (w, x, y, z).
pub fn pose_of(pos: &[f64; 3], quat: &[f64; 4]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Point3::from(*pos).coords.into(),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            quat[0], quat[1], quat[2], quat[3],
        )),
    )
}
