//! One simulated world: the MuJoCo model and data of a scene, the hand's Cartesian follower,
//! the gripper, the off-screen renderer of both cameras, and the episode's book-keeping.
//!
//! Stepping is deterministic: a reset from a seed sets every state the physics reads, and the
//! world advances only when told to (lockstep); the real-time mode of the `sim` service calls
//! the same steps on the wall clock.

use std::rc::Rc;

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::cameras::CameraRig;
use crate::motion::{CartesianFollower, CartesianLimits, PLANNING_MARGIN};
use crate::scene::{self, Embodiment, SceneSpec, hand};
use crate::tasks::{self, Judgement, Placement, Split, Task, TaskState};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("scene model does not compile: {0}")]
    Model(String),
    #[error("scene model lacks {0:?}")]
    Missing(String),
    #[error("off-screen rendering (EGL) failed: {0}; is Mesa's EGL installed (scripts/setup.sh)?")]
    Render(String),
    #[error("image buffer of {got} bytes, the view needs {need}")]
    Buffer { got: usize, need: usize },
}

/// The hand's home pose: above the workspace centre, pointing down, fingers across y.
pub fn home_pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Vector3::new(0.45, 0.0, 0.30).into(),
        pp_geometry::backtrack::reference_reset_orientation(),
    )
}

/// Ids resolved once at start-up, so that the step and render paths never look up names.
#[derive(Debug, Clone)]
struct Ids {
    hand_body: usize,
    mocap: usize,
    fingers_qadr: [usize; 2],
    hand_qadr: usize,
    hand_dofadr: usize,
    pads: [usize; 2],
    hand_geoms: Vec<usize>,
    obstacles: Vec<usize>,
    task_geoms: Vec<usize>,
    drawer_qadr: Option<usize>,
    cabinet_mocap: Option<usize>,
    charuco_mocap: Option<usize>,
    /// Free joints of task objects and distractors: (qpos address, dof address).
    free: Vec<(String, usize, usize)>,
    cameras: Vec<usize>,
    object_points: Vec<usize>,
    landmarks: Vec<usize>,
}

/// What an episode did so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Episode {
    pub seed: u64,
    pub time_s: f64,
    pub steps: u64,
    /// Onsets of contact between the hand and the table, a distractor or the cabinet's walls.
    pub collisions: u32,
}

pub struct World {
    spec: SceneSpec,
    rig: CameraRig,
    data: MjData<Rc<MjModel>>,
    renderer: Option<MjRenderer>,
    ids: Ids,
    follower: CartesianFollower,
    target: Isometry3<f64>,
    close: bool,
    /// Commanded position per finger (robot: m; human: curl rad).
    finger_cmd: f64,
    in_collision: bool,
    episode: Episode,
    placement: Option<Placement>,
}

fn id(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize, SimError> {
    model
        .name_to_id(kind, name)
        .ok_or_else(|| SimError::Missing(name.to_owned()))
}

impl World {
    /// Compiles the scene of `spec` seen by `rig`. Rendering starts on the first render call.
    pub fn new(spec: SceneSpec, rig: CameraRig) -> Result<World, SimError> {
        let xml = scene::scene_xml(&spec, &rig);
        let mut vfs = mujoco_rs::wrappers::mj_auxiliary::MjVfs::new();
        let model_error = |e: &dyn std::fmt::Display| SimError::Model(e.to_string());
        vfs.add_from_buffer("scene.xml", xml.as_bytes())
            .map_err(|e| model_error(&e))?;
        for (name, png) in scene::scene_assets(&spec) {
            vfs.add_from_buffer(&name, &png)
                .map_err(|e| model_error(&e))?;
        }
        let model = Rc::new(MjModel::from_xml_vfs("scene.xml", &vfs).map_err(|e| model_error(&e))?);
        let ids = Self::resolve(&model, &spec, &rig)?;
        let data = MjData::new(model);
        let mut w = World {
            spec,
            rig,
            data,
            renderer: None,
            ids,
            follower: CartesianFollower::new(
                home_pose(),
                CartesianLimits::FR3.scaled(PLANNING_MARGIN),
            ),
            target: home_pose(),
            close: false,
            finger_cmd: 0.0,
            in_collision: false,
            episode: Episode::default(),
            placement: None,
        };
        w.reset(0, Split::Train);
        Ok(w)
    }

    fn resolve(model: &MjModel, spec: &SceneSpec, rig: &CameraRig) -> Result<Ids, SimError> {
        let (hand_name, fingers, pads, hand_geom_names): (_, [&str; 2], [&str; 2], &[&str]) =
            match spec.embodiment {
                Embodiment::Robot => (
                    "hand",
                    ["finger_left", "finger_right"],
                    ["pad_left", "pad_right"],
                    &[
                        "hand_housing",
                        "finger_left",
                        "finger_right",
                        "pad_left",
                        "pad_right",
                    ],
                ),
                Embodiment::Human => (
                    "human_hand",
                    ["thumb", "index"],
                    ["thumb_pad", "index_pad"],
                    &["palm", "thumb_pad", "index_pad"],
                ),
            };
        let hand_body = id(model, MjtObjBase::mjOBJ_BODY, hand_name)?;
        let mocap = model.body_mocapid()[id(model, MjtObjBase::mjOBJ_BODY, "ee_target")?] as usize;
        let joint = |n: &str| -> Result<(usize, usize), SimError> {
            let j = id(model, MjtObjBase::mjOBJ_JOINT, n)?;
            Ok((
                model.jnt_qposadr()[j] as usize,
                model.jnt_dofadr()[j] as usize,
            ))
        };
        let f0 = joint(fingers[0])?;
        let f1 = joint(fingers[1])?;
        let hj = joint(hand_name)?;
        let geoms = |names: &[&str]| -> Result<Vec<usize>, SimError> {
            names
                .iter()
                .map(|n| id(model, MjtObjBase::mjOBJ_GEOM, n))
                .collect()
        };
        let mut obstacles = geoms(&["table_top"])?;
        let task_geom_names: &[&str] = match spec.task {
            Task::CloseDrawer => &["drawer_front", "handle"],
            Task::BreadOnPlate => &["bread", "plate"],
            Task::BottleUpright => &["bottle", "bottle_neck"],
        };
        if spec.task == Task::CloseDrawer {
            obstacles.extend(geoms(&["cabinet_top", "cabinet_left", "cabinet_right"])?);
        }
        let mut free = Vec::new();
        let free_names: &[&str] = match spec.task {
            Task::CloseDrawer => &[],
            Task::BreadOnPlate => &["bread", "plate"],
            Task::BottleUpright => &["bottle"],
        };
        for n in free_names {
            let (q, d) = joint(n)?;
            free.push(((*n).to_owned(), q, d));
        }
        if spec.distractors {
            for (n, _) in scene::DISTRACTOR_BODIES {
                let (q, d) = joint(n)?;
                free.push((n.to_owned(), q, d));
                let body = id(model, MjtObjBase::mjOBJ_BODY, n)?;
                let ngeom = model.ffi().ngeom as usize;
                obstacles.extend((0..ngeom).filter(|&g| model.geom_bodyid()[g] as usize == body));
            }
        }
        let (drawer_qadr, cabinet_mocap) = if spec.task == Task::CloseDrawer {
            (
                Some(joint("drawer")?.0),
                Some(model.body_mocapid()[id(model, MjtObjBase::mjOBJ_BODY, "cabinet")?] as usize),
            )
        } else {
            (None, None)
        };
        let sites = |names: &[&str]| -> Result<Vec<usize>, SimError> {
            names
                .iter()
                .map(|n| id(model, MjtObjBase::mjOBJ_SITE, n))
                .collect()
        };
        Ok(Ids {
            hand_body,
            mocap,
            fingers_qadr: [f0.0, f1.0],
            hand_qadr: hj.0,
            hand_dofadr: hj.1,
            pads: [
                id(model, MjtObjBase::mjOBJ_GEOM, pads[0])?,
                id(model, MjtObjBase::mjOBJ_GEOM, pads[1])?,
            ],
            hand_geoms: geoms(hand_geom_names)?,
            obstacles,
            task_geoms: geoms(task_geom_names)?,
            drawer_qadr,
            cabinet_mocap,
            charuco_mocap: if spec.charuco {
                Some(model.body_mocapid()[id(model, MjtObjBase::mjOBJ_BODY, "charuco")?] as usize)
            } else {
                None
            },
            free,
            cameras: rig
                .cameras
                .iter()
                .map(|c| id(model, MjtObjBase::mjOBJ_CAMERA, &c.name))
                .collect::<Result<_, _>>()?,
            object_points: sites(spec.task.object_points())?,
            landmarks: match spec.embodiment {
                Embodiment::Human => sites(&crate::human::LANDMARKS)?,
                Embodiment::Robot => Vec::new(),
            },
        })
    }

    pub fn spec(&self) -> &SceneSpec {
        &self.spec
    }

    pub fn rig(&self) -> &CameraRig {
        &self.rig
    }

    pub fn episode(&self) -> Episode {
        self.episode
    }

    /// Starts an episode: the objects drawn from `split` with `seed`, the hand at home, open.
    pub fn reset(&mut self, seed: u64, split: Split) -> Placement {
        let mut rng = StdRng::seed_from_u64(seed);
        let placement = Placement::sample(self.spec.task, split, &mut rng);
        self.reset_to(seed, placement, &mut rng);
        placement
    }

    /// Starts an episode at a given placement (the distractors still drawn from `rng`).
    pub fn reset_to(&mut self, seed: u64, placement: Placement, rng: &mut StdRng) {
        self.data.reset();
        let home = home_pose();
        self.follower.reset(home);
        self.target = home;
        self.close = false;
        self.finger_cmd = self.open_cmd();
        self.in_collision = false;
        self.episode = Episode {
            seed,
            ..Episode::default()
        };
        self.placement = Some(placement);
        let d = tasks::dims(self.spec.instance);
        self.set_free_pose(self.spec.embodiment_body(), &home);
        self.set_mocap(self.ids.mocap, &home);
        for (i, &q) in self.ids.fingers_qadr.iter().enumerate() {
            self.data.qpos_mut()[q] = self.finger_cmd;
            self.data.ctrl_mut()[i] = self.finger_cmd;
        }
        let yaw_pose = |x: f64, y: f64, z: f64, yaw: f64, base: UnitQuaternion<f64>| {
            Isometry3::from_parts(
                Vector3::new(x, y, z).into(),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * base,
            )
        };
        match placement {
            Placement::Drawer { cabinet, opening } => {
                let pose = Isometry3::translation(cabinet[0], cabinet[1], 0.0);
                self.set_mocap(self.ids.cabinet_mocap.expect("drawer scene"), &pose);
                self.data.qpos_mut()[self.ids.drawer_qadr.expect("drawer scene")] = opening;
            }
            Placement::Bread { bread, yaw, plate } => {
                let b = yaw_pose(
                    bread[0],
                    bread[1],
                    d.bread[2] + 0.0005,
                    yaw,
                    UnitQuaternion::identity(),
                );
                let p = yaw_pose(
                    plate[0],
                    plate[1],
                    d.plate_half_height,
                    0.0,
                    UnitQuaternion::identity(),
                );
                self.set_free_pose("bread", &b);
                self.set_free_pose("plate", &p);
            }
            Placement::Bottle { bottle, yaw } => {
                let lying = UnitQuaternion::from_axis_angle(
                    &Vector3::x_axis(),
                    -std::f64::consts::FRAC_PI_2,
                );
                let b = yaw_pose(bottle[0], bottle[1], d.bottle_radius + 0.0005, yaw, lying);
                self.set_free_pose("bottle", &b);
            }
        }
        if self.spec.distractors {
            use rand::Rng;
            for (name, xy) in scene::DISTRACTOR_BODIES {
                let (dx, dy, yaw) = (
                    rng.random_range(-0.04..0.04),
                    rng.random_range(-0.04..0.04),
                    rng.random_range(-3.1..3.1),
                );
                let z = self.free_pose(name).translation.z;
                self.set_free_pose(
                    name,
                    &yaw_pose(xy[0] + dx, xy[1] + dy, z, yaw, UnitQuaternion::identity()),
                );
            }
        }
        self.data.forward();
    }

    fn open_cmd(&self) -> f64 {
        match self.spec.embodiment {
            Embodiment::Robot => 0.5 * hand::MAX_WIDTH_M,
            Embodiment::Human => 0.0,
        }
    }

    fn closed_cmd(&self) -> f64 {
        match self.spec.embodiment {
            Embodiment::Robot => 0.0,
            Embodiment::Human => crate::human::CURL_CLOSED_RAD,
        }
    }

    /// Holds the ChArUco board with its print's centre frame at `centre` (base frame) for
    /// the next renders; a scene without the board is left as it is.
    pub fn place_charuco(&mut self, centre: &Isometry3<f64>) {
        if let Some(m) = self.ids.charuco_mocap {
            self.set_mocap(m, &crate::charuco::plane_pose(centre));
            self.data.forward();
        }
    }

    fn set_mocap(&mut self, mocap: usize, pose: &Isometry3<f64>) {
        let t = pose.translation.vector;
        let q = pose.rotation;
        self.data.mocap_pos_mut()[mocap] = [t.x, t.y, t.z];
        self.data.mocap_quat_mut()[mocap] = [q.w, q.i, q.j, q.k];
    }

    fn free_adr(&self, name: &str) -> (usize, usize) {
        if name == self.spec.embodiment_body() {
            return (self.ids.hand_qadr, self.ids.hand_dofadr);
        }
        let (_, q, d) = self
            .ids
            .free
            .iter()
            .find(|(n, _, _)| n == name)
            .expect("free body of this scene");
        (*q, *d)
    }

    fn set_free_pose(&mut self, name: &str, pose: &Isometry3<f64>) {
        let (q, d) = self.free_adr(name);
        let t = pose.translation.vector;
        let r = pose.rotation;
        self.data.qpos_mut()[q..q + 7].copy_from_slice(&[t.x, t.y, t.z, r.w, r.i, r.j, r.k]);
        self.data.qvel_mut()[d..d + 6].fill(0.0);
    }

    fn free_pose(&self, name: &str) -> Isometry3<f64> {
        let (q, _) = self.free_adr(name);
        let s = &self.data.qpos()[q..q + 7];
        tasks::pose_of(&[s[0], s[1], s[2]], &[s[3], s[4], s[5], s[6]])
    }

    fn free_speed(&self, name: &str) -> f64 {
        let (_, d) = self.free_adr(name);
        let v = &self.data.qvel()[d..d + 3];
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
    }

    /// The end-effector target and gripper command the hand follows from now on.
    pub fn command(&mut self, target: Isometry3<f64>, close: bool) {
        self.target = target;
        self.close = close;
    }

    /// Advances `steps` physics steps (1 ms each): the follower moves the hand's mocap target,
    /// the fingers move at the hand's speed toward open or closed. Allocation-free.
    pub fn step(&mut self, steps: u32) {
        let dt = scene::TIMESTEP_S;
        let goal = if self.close {
            self.closed_cmd()
        } else {
            self.open_cmd()
        };
        let rate = match self.spec.embodiment {
            Embodiment::Robot => 0.5 * hand::WIDTH_SPEED_M_S,
            Embodiment::Human => 3.0, // rad/s: a quick human pinch
        };
        for _ in 0..steps {
            let pose = self.follower.step(&self.target, dt);
            self.set_mocap(self.ids.mocap, &pose);
            let delta = (goal - self.finger_cmd).clamp(-rate * dt, rate * dt);
            self.finger_cmd += delta;
            self.data.ctrl_mut()[0] = self.finger_cmd;
            self.data.ctrl_mut()[1] = self.finger_cmd;
            self.data.step();
            self.episode.steps += 1;
            let colliding = self.hand_touches(&self.ids.obstacles);
            if colliding && !self.in_collision {
                self.episode.collisions += 1;
            }
            self.in_collision = colliding;
        }
        self.episode.time_s = self.data.time();
    }

    fn hand_touches(&self, others: &[usize]) -> bool {
        self.data.contact().iter().any(|c| {
            let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
            (self.ids.hand_geoms.contains(&a) && others.contains(&b))
                || (self.ids.hand_geoms.contains(&b) && others.contains(&a))
        })
    }

    /// Whether both finger pads touch a task object.
    fn pads_hold(&self) -> bool {
        let touches = |pad: usize| {
            self.data.contact().iter().any(|c| {
                let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
                (a == pad && self.ids.task_geoms.contains(&b))
                    || (b == pad && self.ids.task_geoms.contains(&a))
            })
        };
        touches(self.ids.pads[0]) && touches(self.ids.pads[1])
    }

    fn any_pad_touches_object(&self) -> bool {
        self.data.contact().iter().any(|c| {
            let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
            (self.ids.pads.contains(&a) && self.ids.task_geoms.contains(&b))
                || (self.ids.pads.contains(&b) && self.ids.task_geoms.contains(&a))
        })
    }

    /// The hand's measured pose (the body, not its target: contacts can hold it back).
    pub fn ee_pose(&self) -> Isometry3<f64> {
        let b = self.ids.hand_body;
        tasks::pose_of(&self.data.xpos()[b], &self.data.xquat()[b])
    }

    /// The pose the follower commands this instant (what the arm would be told to be at).
    pub fn commanded_pose(&self) -> Isometry3<f64> {
        self.follower.pose()
    }

    /// Finger opening: robot, the width between the pads (m); human, the thumb-index tip distance.
    pub fn gripper_width(&self) -> f64 {
        match self.spec.embodiment {
            Embodiment::Robot => self
                .ids
                .fingers_qadr
                .iter()
                .map(|&q| self.data.qpos()[q])
                .sum(),
            Embodiment::Human => {
                let l = self.landmarks();
                (Vector3::from(l[4]) - Vector3::from(l[8])).norm()
            }
        }
    }

    /// Closed on an object: a close command, both pads on a task object.
    pub fn grasped(&self) -> bool {
        self.close && self.pads_hold()
    }

    /// Base-frame positions of the task's object points (the annotation's ground truth).
    pub fn object_points(&self) -> Vec<[f64; 3]> {
        self.ids
            .object_points
            .iter()
            .map(|&s| self.data.site_xpos()[s])
            .collect()
    }

    /// The human hand's nine landmarks (MediaPipe order), base frame; empty for the robot.
    pub fn landmarks(&self) -> Vec<[f64; 3]> {
        self.ids
            .landmarks
            .iter()
            .map(|&s| self.data.site_xpos()[s])
            .collect()
    }

    pub fn task_state(&self) -> TaskState {
        let none = Isometry3::identity();
        let has = |n: &str| self.ids.free.iter().any(|(f, _, _)| f == n);
        let speed = self
            .ids
            .free
            .iter()
            .filter(|(n, _, _)| !n.starts_with("distractor"))
            .map(|(n, _, _)| self.free_speed(n))
            .fold(0.0, f64::max);
        TaskState {
            drawer_opening: self.ids.drawer_qadr.map_or(0.0, |q| self.data.qpos()[q]),
            bread: if has("bread") {
                self.free_pose("bread")
            } else {
                none
            },
            plate: if has("plate") {
                self.free_pose("plate")
            } else {
                none
            },
            bottle: if has("bottle") {
                self.free_pose("bottle")
            } else {
                none
            },
            object_speed: speed,
            held: self.any_pad_touches_object(),
        }
    }

    pub fn judge(&self) -> Judgement {
        tasks::judge(self.spec.task, self.spec.instance, &self.task_state())
    }

    /// Renders view `view` into `out` (row-major RGB8, the rig's image size).
    pub fn render(&mut self, view: usize, out: &mut [u8]) -> Result<(), SimError> {
        self.render_views(view, out, None)
    }

    /// Renders view `view` into `rgb`, and into `depth` each pixel's distance along the
    /// camera's axis (metres; the OpenCV frame's z), row-major, the rig's image size. For
    /// ground truth, not the cycle: the depth buffer is read back only here.
    pub fn render_with_depth(
        &mut self,
        view: usize,
        rgb: &mut [u8],
        depth: &mut [f32],
    ) -> Result<(), SimError> {
        self.render_views(view, rgb, Some(depth))
    }

    fn render_views(
        &mut self,
        view: usize,
        out: &mut [u8],
        depth: Option<&mut [f32]>,
    ) -> Result<(), SimError> {
        let [w, h] = self.rig.image_size;
        let need = (w * h * 3) as usize;
        if out.len() != need {
            return Err(SimError::Buffer {
                got: out.len(),
                need,
            });
        }
        if let Some(d) = &depth
            && d.len() != (w * h) as usize
        {
            return Err(SimError::Buffer {
                got: d.len(),
                need: (w * h) as usize,
            });
        }
        if self.renderer.is_none() {
            let r = MjRenderer::builder()
                .width(w)
                .height(h)
                .build(self.data.model())
                .map_err(|e| SimError::Render(e.to_string()))?;
            self.renderer = Some(r);
        }
        let renderer = self.renderer.as_mut().expect("created above");
        renderer.set_camera(MjvCamera::new_fixed(self.ids.cameras[view]));
        if depth.is_some() != renderer.depth_enabled() {
            renderer.set_depth_rendering(depth.is_some());
        }
        renderer
            .sync_data(&mut self.data)
            .map_err(|e| SimError::Render(e.to_string()))?;
        renderer
            .render()
            .map_err(|e| SimError::Render(e.to_string()))?;
        out.copy_from_slice(renderer.rgb_flat().expect("rgb rendering is on"));
        if let Some(d) = depth {
            d.copy_from_slice(renderer.depth_flat().expect("depth rendering is on"));
        }
        Ok(())
    }

    /// A body's pose (base frame) by its MJCF name, if the scene has it.
    pub fn body_pose(&self, name: &str) -> Option<Isometry3<f64>> {
        let b = self.data.model().name_to_id(MjtObjBase::mjOBJ_BODY, name)?;
        Some(tasks::pose_of(&self.data.xpos()[b], &self.data.xquat()[b]))
    }
}

impl SceneSpec {
    /// The free body that carries the embodiment.
    pub fn embodiment_body(&self) -> &'static str {
        match self.embodiment {
            Embodiment::Robot => "hand",
            Embodiment::Human => "human_hand",
        }
    }
}
