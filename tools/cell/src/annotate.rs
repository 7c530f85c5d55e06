//! `pp-annotate`'s model and its HTTP server: a local page where a person clicks a task's object
//! points on the two reference views (the other view's epipolar line drawn to guide the click),
//! groups them into rigid bodies, sees each point's triangulated position and reprojection error,
//! and saves the annotation file the tracker reads (`pp_tracker::annotation`).
//!
//! The server is a few lines over `std::net` on loopback: the page (one HTML file with its
//! script, no build step), the two images, the state, triangulation and save, each request
//! through the door of [`crate::local_server`] (a token, the Host and Origin, JSON only). Saving refuses an
//! inconsistent annotation (a point in one view only, a body of fewer than 3 points, a name
//! twice) with the reason, which the page shows; what it writes is read back by the tracker's own
//! parser before it is kept.

use std::io::Write;
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use nalgebra::{Matrix3, Vector2};
use pp_geometry::calibration::Calibration;
use pp_geometry::camera::Camera;
use pp_geometry::triangulate::{TriangulationSettings, triangulate};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::local_server::{self, Door};

const PAGE: &str = include_str!("annotate.html");

/// Fewest points of a rigid body: the tracker poses a body from three.
pub const MIN_BODY_POINTS: usize = 3;

/// One reference view: its camera and image.
pub struct View {
    pub camera: Camera,
    pub image: PathBuf,
    png: Vec<u8>,
}

/// What the page edits: names, the body of each point, and its pixel in each view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Points {
    pub point_names: Vec<String>,
    /// Body number of each point (0-based).
    pub bodies: Vec<usize>,
    /// `pixels[view][point]`, null where not clicked yet.
    pub pixels: Vec<Vec<Option<[f64; 2]>>>,
}

pub struct Session {
    pub task: String,
    pub views: Vec<View>,
    pub out: PathBuf,
    pub points: Points,
}

/// `F` with `l_to = F x_from` (pixels, homogeneous): the epipolar line in view `to` of a pixel
/// of view `from` (distortion not modelled: the line guides a click); `None` where a camera
/// matrix is singular (the session refuses such a calibration).
pub fn fundamental(from: &Camera, to: &Camera) -> Option<Matrix3<f64>> {
    let rel = to.base_to_camera * from.base_to_camera.inverse();
    let t = rel.translation.vector;
    let tx = Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0);
    let r = rel.rotation.to_rotation_matrix().into_inner();
    let kf = from.k.try_inverse()?;
    let kt = to.k.try_inverse()?;
    Some(kt.transpose() * tx * r * kf)
}

impl Session {
    /// The session of `views` (`(camera name, image)`), from an existing annotation if `load`.
    pub fn new(
        task: &str,
        calibration: &Path,
        views: &[(String, PathBuf)],
        out: &Path,
        load: Option<&Path>,
    ) -> Result<Session, String> {
        let cal = Calibration::load(calibration).map_err(|e| e.to_string())?;
        let mut vs = Vec::new();
        for (name, image) in views {
            let camera = cal
                .cameras
                .iter()
                .find(|c| &c.name == name)
                .ok_or_else(|| format!("{}: no camera {name:?}", calibration.display()))?
                .clone();
            if camera.k.try_inverse().is_none() {
                return Err(format!(
                    "{}: camera {name:?}: field `k`: a singular camera matrix",
                    calibration.display()
                ));
            }
            let png = std::fs::read(image).map_err(|e| format!("{}: {e}", image.display()))?;
            if !png.starts_with(b"\x89PNG") {
                return Err(format!("{}: not a PNG image", image.display()));
            }
            vs.push(View {
                camera,
                image: image.clone(),
                png,
            });
        }
        let points = match load {
            None => Points {
                point_names: Vec::new(),
                bodies: Vec::new(),
                pixels: vec![Vec::new(); vs.len()],
            },
            Some(path) => {
                let a =
                    pp_tracker::annotation::Annotation::load(path).map_err(|e| e.to_string())?;
                let n = a.point_names.len();
                let mut bodies = vec![0; n];
                for (g, members) in a.groups.iter().enumerate() {
                    for &i in members {
                        bodies[i] = g;
                    }
                }
                let mut pixels = Vec::new();
                for v in &vs {
                    let va = a
                        .views
                        .iter()
                        .find(|x| x.camera == v.camera.name)
                        .ok_or_else(|| {
                            format!("{}: no view of {}", path.display(), v.camera.name)
                        })?;
                    pixels.push(va.points.iter().map(|p| Some(*p)).collect());
                }
                Points {
                    point_names: a.point_names,
                    bodies,
                    pixels,
                }
            }
        };
        Ok(Session {
            task: task.into(),
            views: vs,
            out: out.into(),
            points,
        })
    }

    fn state(&self) -> Value {
        let mut f = serde_json::Map::new();
        for (i, a) in self.views.iter().enumerate() {
            for (j, b) in self.views.iter().enumerate() {
                if i != j
                    && let Some(m) = fundamental(&a.camera, &b.camera)
                {
                    let rows: Vec<Vec<f64>> = (0..3)
                        .map(|r| (0..3).map(|c| m[(r, c)]).collect())
                        .collect();
                    f.insert(format!("{i}->{j}"), json!(rows));
                }
            }
        }
        json!({
            "task": self.task,
            "out": self.out,
            "views": self.views.iter().map(|v| json!({
                "camera": v.camera.name,
                "width": v.camera.image_size[0],
                "height": v.camera.image_size[1],
            })).collect::<Vec<_>>(),
            "fundamental": f,
            "points": self.points,
        })
    }

    /// Each point's base-frame position and reprojection error per view, where both views have it.
    pub fn triangulated(&self, points: &Points) -> Vec<Value> {
        let cams: Vec<&Camera> = self.views.iter().map(|v| &v.camera).collect();
        (0..points.point_names.len())
            .map(|i| {
                let px: Option<Vec<Vector2<f64>>> = points
                    .pixels
                    .iter()
                    .map(|v| {
                        v.get(i)
                            .copied()
                            .flatten()
                            .map(|p| Vector2::new(p[0], p[1]))
                    })
                    .collect();
                match px.map(|px| triangulate(&cams, &px, &TriangulationSettings::default())) {
                    Some(Ok(t)) => json!({
                        "position_m": [t.point.x, t.point.y, t.point.z],
                        "error_px": t.reprojection_px[..t.views].to_vec(),
                    }),
                    Some(Err(e)) => json!({ "problem": e.to_string() }),
                    None => json!({ "problem": "not in both views" }),
                }
            })
            .collect()
    }

    /// Why `points` cannot be saved, if it cannot.
    pub fn check(&self, p: &Points) -> Result<(), String> {
        let n = p.point_names.len();
        if n == 0 {
            return Err("no points: add the task's object points first".into());
        }
        if n > shared_types::method::MAX_OBJECT_POINTS {
            return Err(format!(
                "{n} points: at most {}",
                shared_types::method::MAX_OBJECT_POINTS
            ));
        }
        if p.bodies.len() != n || p.pixels.len() != self.views.len() {
            return Err("malformed request".into());
        }
        for (i, name) in p.point_names.iter().enumerate() {
            if name.trim().is_empty() {
                return Err(format!("point {} has no name", i + 1));
            }
            if p.point_names[..i].contains(name) {
                return Err(format!("the name {name:?} is given twice"));
            }
            for (v, view) in p.pixels.iter().enumerate() {
                if view.get(i).copied().flatten().is_none() {
                    return Err(format!(
                        "{name} is not marked in {} (every point needs both views)",
                        self.views[v].camera.name
                    ));
                }
            }
        }
        let bodies = p.bodies.iter().max().map_or(0, |m| m + 1);
        for b in 0..bodies {
            let count = p.bodies.iter().filter(|&&x| x == b).count();
            if count < MIN_BODY_POINTS {
                return Err(format!(
                    "body {} has {count} point{}: a rigid body needs at least {MIN_BODY_POINTS}",
                    b + 1,
                    if count == 1 { "" } else { "s" }
                ));
            }
        }
        Ok(())
    }

    /// Checks `p`, writes the annotation file and reads it back with the tracker's parser.
    pub fn save(&mut self, p: Points) -> Result<PathBuf, String> {
        self.check(&p)?;
        let bodies = p.bodies.iter().max().map_or(0, |m| m + 1);
        let groups: Vec<Vec<usize>> = (0..bodies)
            .map(|b| (0..p.bodies.len()).filter(|&i| p.bodies[i] == b).collect())
            .collect();
        let dir = self.out.parent().unwrap_or(Path::new("."));
        let views: Vec<Value> = self
            .views
            .iter()
            .zip(&p.pixels)
            .map(|(v, px)| {
                let image = v.image.canonicalize().unwrap_or_else(|_| v.image.clone());
                // Beside the file: a relative name, so the folder can move; else absolute.
                let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_owned());
                let name = image
                    .strip_prefix(&dir)
                    .map(Path::to_path_buf)
                    .unwrap_or(image);
                json!({
                    "camera": v.camera.name,
                    "image": name,
                    "points": px.iter().map(|q| q.expect("checked")).collect::<Vec<_>>(),
                })
            })
            .collect();
        let file = json!({
            "format": pp_tracker::annotation::FORMAT,
            "version": pp_tracker::annotation::VERSION,
            "task": self.task,
            "point_names": p.point_names,
            "groups": groups,
            "views": views,
        });
        let text = serde_json::to_string_pretty(&file).expect("JSON");
        pp_tracker::annotation::Annotation::parse(&self.out, text.as_bytes())
            .map_err(|e| format!("the tracker would refuse it: {e}"))?;
        std::fs::write(&self.out, text).map_err(|e| format!("{}: {e}", self.out.display()))?;
        self.points = p;
        Ok(self.out.clone())
    }

    fn handle(&mut self, method: &str, path: &str, body: &[u8]) -> (u16, &'static str, Vec<u8>) {
        let json_reply =
            |code: u16, v: Value| (code, "application/json", v.to_string().into_bytes());
        match (method, path) {
            ("GET", "/") => (200, "text/html; charset=utf-8", PAGE.as_bytes().to_vec()),
            ("GET", "/api/state") => json_reply(200, self.state()),
            ("GET", p) if p.starts_with("/image/") => {
                match p["/image/".len()..]
                    .parse::<usize>()
                    .ok()
                    .and_then(|i| self.views.get(i))
                {
                    Some(v) => (200, "image/png", v.png.clone()),
                    None => json_reply(404, json!({"error": "no such view"})),
                }
            }
            ("POST", "/api/triangulate") => match serde_json::from_slice::<Points>(body) {
                Ok(p) => json_reply(200, json!(self.triangulated(&p))),
                Err(e) => json_reply(400, json!({"error": e.to_string()})),
            },
            ("POST", "/api/save") => match serde_json::from_slice::<Points>(body) {
                Ok(p) => match self.save(p) {
                    Ok(path) => json_reply(200, json!({"saved": path})),
                    Err(e) => json_reply(400, json!({"error": e})),
                },
                Err(e) => json_reply(400, json!({"error": e.to_string()})),
            },
            _ => json_reply(404, json!({"error": "not found"})),
        }
    }
}

/// Serves `session` on `listener` until the process ends: each connection on a thread of its
/// own (at most [`local_server::MAX_CONNECTIONS`]), each request through `door`.
pub fn serve(session: Session, listener: TcpListener, door: Door) {
    let session = Arc::new(Mutex::new(session));
    let door = Arc::new(door);
    let open = Arc::new(AtomicUsize::new(0));
    for stream in listener.incoming().flatten() {
        if open.load(Ordering::Acquire) >= local_server::MAX_CONNECTIONS {
            // Busy: the client tries again; the connections served go on.
            continue;
        }
        open.fetch_add(1, Ordering::AcqRel);
        let (session, door, served) = (session.clone(), door.clone(), open.clone());
        let spawned = std::thread::Builder::new()
            .name("annotate-client".into())
            .spawn(move || {
                if let Err(e) = one(&session, &door, stream) {
                    eprintln!("pp-annotate: a request failed: {e}");
                }
                served.fetch_sub(1, Ordering::AcqRel);
            });
        if spawned.is_err() {
            open.fetch_sub(1, Ordering::AcqRel);
        }
    }
}

/// One connection: one request, refused at the door or answered by the session.
fn one(session: &Mutex<Session>, door: &Door, mut stream: TcpStream) -> std::io::Result<()> {
    let (code, kind, reply, cookie) = match local_server::read_request(&stream)? {
        Err((code, reason)) => (code, "text/plain", reason.as_bytes().to_vec(), None),
        Ok(req) => match door.admit(&req) {
            Err((code, reason)) => (code, "text/plain", reason.as_bytes().to_vec(), None),
            Ok(()) => {
                // A poisoned lock (a panic mid-request) still holds a usable session.
                let mut s = session.lock().unwrap_or_else(|p| p.into_inner());
                let (code, kind, reply) = s.handle(&req.method, &req.path, &req.body);
                (code, kind, reply, door.cookie_for(&req))
            }
        },
    };
    let reason = match code {
        200 => "OK",
        400 => "Bad Request",
        403 => "Forbidden",
        413 => "Content Too Large",
        415 => "Unsupported Media Type",
        431 => "Request Header Fields Too Large",
        _ => "Not Found",
    };
    write!(
        stream,
        "HTTP/1.1 {code} {reason}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\n{}Connection: close\r\n\r\n",
        reply.len(),
        cookie.unwrap_or_default()
    )?;
    stream.write_all(&reply)?;
    stream.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// Point `p` of view `from` as a line `[a, b, c]` (`a x + b y + c = 0`) in view `to`, as
    /// the page computes it.
    fn epipolar_line(f: &Matrix3<f64>, p: [f64; 2]) -> Vector3<f64> {
        f * Vector3::new(p[0], p[1], 1.0)
    }

    #[test]
    fn a_points_epipolar_line_passes_through_its_match() {
        let cal = pp_geometry::calibration::Calibration {
            cameras: vec![
                Camera::looking_at(
                    "a",
                    [640, 480],
                    Matrix3::new(600.0, 0.0, 319.5, 0.0, 600.0, 239.5, 0.0, 0.0, 1.0),
                    [0.0; 5],
                    Vector3::new(0.1, 0.7, 0.7),
                    Vector3::new(0.6, 0.0, 0.05),
                    Vector3::z(),
                ),
                Camera::looking_at(
                    "b",
                    [640, 480],
                    Matrix3::new(610.0, 0.0, 320.0, 0.0, 610.0, 240.0, 0.0, 0.0, 1.0),
                    [0.0; 5],
                    Vector3::new(0.1, -0.7, 0.7),
                    Vector3::new(0.6, 0.0, 0.05),
                    Vector3::z(),
                ),
            ],
        };
        let f = fundamental(&cal.cameras[0], &cal.cameras[1]).unwrap();
        for x in [Vector3::new(0.5, 0.1, 0.02), Vector3::new(0.7, -0.2, 0.1)] {
            let a = cal.cameras[0].project(&x).unwrap();
            let b = cal.cameras[1].project(&x).unwrap();
            let l = epipolar_line(&f, [a.x, a.y]);
            let d = (l.x * b.x + l.y * b.y + l.z).abs() / (l.x * l.x + l.y * l.y).sqrt();
            assert!(d < 1e-6, "{d} px off the line");
        }
    }
}
