//! The two simulated cameras: placed like the paper's third-person views (one either side of the
//! workspace, facing the robot), 640x480 like the D435 colour stream at that size, and written
//! out as calibration files in the project's format so that every service downstream uses the
//! simulator exactly as it would use calibrated real cameras.

use nalgebra::{Matrix3, Vector3};
use pp_geometry::calibration::Calibration;
use pp_geometry::camera::Camera;
use shared_types::method::{IMAGE_HEIGHT, IMAGE_WIDTH};

/// One simulated camera: where it is, what it looks at, its vertical field of view.
#[derive(Debug, Clone, PartialEq)]
pub struct SimCamera {
    pub name: String,
    pub eye: Vector3<f64>,
    pub target: Vector3<f64>,
    pub fovy_deg: f64,
    pub image_size: [u32; 2],
}

impl SimCamera {
    /// The pinhole intrinsics MuJoCo's renderer realises: square pixels, focal length from the
    /// vertical field of view, principal point at the image centre in OpenCV's convention
    /// (pixel centres on integers, hence the half pixel), no distortion.
    pub fn k(&self) -> Matrix3<f64> {
        let [w, h] = self.image_size.map(f64::from);
        let f = 0.5 * h / (0.5 * self.fovy_deg.to_radians()).tan();
        Matrix3::new(f, 0.0, 0.5 * w - 0.5, 0.0, f, 0.5 * h - 0.5, 0.0, 0.0, 1.0)
    }

    /// The calibrated camera (OpenCV frame: x right, y down, z forward).
    pub fn camera(&self) -> Camera {
        Camera::looking_at(
            &self.name,
            self.image_size,
            self.k(),
            [0.0; 5],
            self.eye,
            self.target,
            Vector3::z(),
        )
    }

    /// The MJCF `<camera>`: MuJoCo's camera frame has x right, y up and looks along -z, so its
    /// axes are OpenCV's x and -y.
    pub fn mjcf(&self) -> String {
        let r = self
            .camera()
            .base_to_camera
            .rotation
            .inverse()
            .to_rotation_matrix();
        let x = r.matrix().column(0);
        let y = -r.matrix().column(1);
        format!(
            r#"<camera name="{}" pos="{:.6} {:.6} {:.6}" xyaxes="{:.9} {:.9} {:.9} {:.9} {:.9} {:.9}" fovy="{}"/>"#,
            self.name,
            self.eye.x,
            self.eye.y,
            self.eye.z,
            x[0],
            x[1],
            x[2],
            y[0],
            y[1],
            y[2],
            self.fovy_deg
        )
    }
}

/// The cameras of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraRig {
    pub image_size: [u32; 2],
    pub cameras: Vec<SimCamera>,
}

impl CameraRig {
    /// Two views from either side of the robot, looking across the workspace (the drawer's
    /// front faces the robot), 1.1 m from its centre, 45 deg vertical field of view (f = 579 px
    /// at 640x480; the D435 colour stream's is about 615).
    pub fn stereo() -> CameraRig {
        let image_size = [IMAGE_WIDTH as u32, IMAGE_HEIGHT as u32];
        let target = Vector3::new(0.58, 0.0, 0.05);
        let cam = |name: &str, y: f64| SimCamera {
            name: name.into(),
            eye: Vector3::new(0.12, y, 0.70),
            target,
            fovy_deg: 45.0,
            image_size,
        };
        CameraRig {
            image_size,
            cameras: vec![cam("cam_left", 0.75), cam("cam_right", -0.75)],
        }
    }

    pub fn calibration(&self) -> Calibration {
        Calibration {
            cameras: self.cameras.iter().map(SimCamera::camera).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_workspace_centre_projects_to_the_principal_point() {
        for cam in CameraRig::stereo().cameras {
            let c = cam.camera();
            let px = c.project(&cam.target).expect("in front");
            assert!(
                (px.x - 319.5).abs() < 1e-9 && (px.y - 239.5).abs() < 1e-9,
                "{px}"
            );
            // A point above the target appears higher in the image (smaller v).
            let up = c
                .project(&(cam.target + Vector3::new(0.0, 0.0, 0.1)))
                .unwrap();
            assert!(up.y < px.y);
        }
    }
}
