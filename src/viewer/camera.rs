//! The orbit camera of the 3D views: it circles a target point of the voxel grid.
//!
//! World frame = the velodyne frame of the scene (x forward, y left, z up, metres).

use glam::{Mat4, Vec3, Vec4};

/// An orbit camera (perspective, or orthographic for exact top-down pictures).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitCamera {
    /// The point looked at.
    pub target: Vec3,
    /// Heading of the eye around the target, degrees; 180 = behind the ego car (-x).
    pub yaw: f32,
    /// Elevation of the eye, degrees above the xy plane (90 = straight down).
    pub pitch: f32,
    /// Eye to target, metres.
    pub distance: f32,
    /// Vertical field of view, degrees (perspective).
    pub fov_y: f32,
    /// Orthographic: the visible height in metres; None = perspective.
    pub ortho_height: Option<f32>,
}

impl OrbitCamera {
    /// Behind and above the ego car, looking at the middle of the grid.
    pub fn default_for(center: Vec3, extent: f32) -> Self {
        Self {
            target: center,
            yaw: 200.0,
            pitch: 35.0,
            distance: 1.25 * extent,
            fov_y: 45.0,
            ortho_height: None,
        }
    }

    /// Straight down on `center`, orthographic, `height` metres visible.
    pub fn top_down(center: Vec3, height: f32) -> Self {
        Self {
            target: center,
            yaw: 180.0,
            pitch: 90.0,
            distance: 100.0,
            fov_y: 45.0,
            ortho_height: Some(height),
        }
    }

    pub fn eye(&self) -> Vec3 {
        let (yaw, pitch) = (self.yaw.to_radians(), self.pitch.to_radians());
        let dir = Vec3::new(
            pitch.cos() * yaw.cos(),
            pitch.cos() * yaw.sin(),
            pitch.sin(),
        );
        self.target + self.distance * dir
    }

    /// World to clip space (wgpu depth 0..1).
    pub fn view_proj(&self, aspect: f32) -> Mat4 {
        let eye = self.eye();
        // Looking straight down, "up" on screen is +x (forward).
        let up = if self.pitch.abs() > 89.0 {
            Vec3::new(
                self.yaw.to_radians().cos(),
                self.yaw.to_radians().sin(),
                0.0,
            ) * -1.0
        } else {
            Vec3::Z
        };
        let view = look_at_rh(eye, self.target, up);
        let far = self.distance * 4.0 + 200.0;
        let proj = match self.ortho_height {
            Some(h) => {
                let w = h * aspect;
                orthographic_rh(w, h, 0.1, far)
            }
            None => perspective_rh(self.fov_y.to_radians(), aspect, 0.1, far),
        };
        proj * view
    }

    /// Orbit by a mouse drag of (dx, dy) pixels.
    pub fn orbit(&mut self, dx: f32, dy: f32) {
        self.yaw = (self.yaw - 0.3 * dx).rem_euclid(360.0);
        self.pitch = (self.pitch + 0.3 * dy).clamp(-10.0, 90.0);
    }

    /// Move the target in the view plane by a drag of (dx, dy) pixels.
    pub fn pan(&mut self, dx: f32, dy: f32) {
        let yaw = self.yaw.to_radians();
        let right = Vec3::new(-yaw.sin(), yaw.cos(), 0.0);
        let forward = Vec3::new(-yaw.cos(), -yaw.sin(), 0.0);
        let k = self.distance * 0.0015;
        self.target += right * (-dx * k) + forward * (dy * k);
    }

    /// Zoom by a scroll of `steps` (positive = closer).
    pub fn zoom(&mut self, steps: f32) {
        self.distance = (self.distance * 0.9f32.powf(steps)).clamp(1.0, 500.0);
        if let Some(h) = &mut self.ortho_height {
            *h = (*h * 0.9f32.powf(steps)).clamp(1.0, 500.0);
        }
    }
}

/// Right-handed view matrix (camera looks down -z).
fn look_at_rh(eye: Vec3, target: Vec3, up: Vec3) -> Mat4 {
    let f = (target - eye).normalize();
    let s = f.cross(up).normalize();
    let u = s.cross(f);
    Mat4::from_cols(
        Vec4::new(s.x, u.x, -f.x, 0.0),
        Vec4::new(s.y, u.y, -f.y, 0.0),
        Vec4::new(s.z, u.z, -f.z, 0.0),
        Vec4::new(-s.dot(eye), -u.dot(eye), f.dot(eye), 1.0),
    )
}

/// Right-handed perspective projection to wgpu clip space (depth 0..1).
fn perspective_rh(fov_y: f32, aspect: f32, near: f32, far: f32) -> Mat4 {
    let f = 1.0 / (fov_y / 2.0).tan();
    let r = far / (near - far);
    Mat4::from_cols(
        Vec4::new(f / aspect, 0.0, 0.0, 0.0),
        Vec4::new(0.0, f, 0.0, 0.0),
        Vec4::new(0.0, 0.0, r, -1.0),
        Vec4::new(0.0, 0.0, r * near, 0.0),
    )
}

/// Right-handed orthographic projection of a `w x h` window centred on the view axis.
fn orthographic_rh(w: f32, h: f32, near: f32, far: f32) -> Mat4 {
    let r = 1.0 / (near - far);
    Mat4::from_cols(
        Vec4::new(2.0 / w, 0.0, 0.0, 0.0),
        Vec4::new(0.0, 2.0 / h, 0.0, 0.0),
        Vec4::new(0.0, 0.0, r, 0.0),
        Vec4::new(0.0, 0.0, r * near, 1.0),
    )
}
