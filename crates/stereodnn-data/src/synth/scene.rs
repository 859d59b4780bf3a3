//! Random scenes in the spirit of FlyingThings3D: a background (a slanted plane, or a road-like
//! ground with a far backdrop) and many objects at random depths.

use super::geometry::{v3, Frame, Outline, Shape, V3};
use super::shading::Gloss;
use super::texture::{photos, Material, Pattern};
use super::{kinds, SynthConfig};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f32::consts::PI;

/// Pinhole geometry of the rectified rig (both cameras share it; the right one is shifted by
/// `baseline_m` along x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Camera {
    pub width: usize,
    pub height: usize,
    pub focal_px: f32,
    pub cx_px: f32,
    pub cy_px: f32,
    pub baseline_m: f32,
}

impl Camera {
    pub fn from_config(cfg: &SynthConfig) -> Self {
        Self {
            width: cfg.width,
            height: cfg.height,
            focal_px: cfg.focal_ratio * cfg.width as f32,
            cx_px: 0.5 * cfg.width as f32 - 0.5,
            cy_px: cfg.principal_row_ratio * cfg.height as f32 - 0.5,
            baseline_m: cfg.baseline_m,
        }
    }

    /// `focal_px · baseline_m`: disparity (px) times depth (m).
    #[inline]
    pub fn fb(&self) -> f32 {
        self.focal_px * self.baseline_m
    }

    /// Direction (with `z = 1`) of the ray through pixel coordinates `(u, v)`.
    #[inline]
    pub fn ray(&self, u: f32, v: f32) -> V3 {
        v3((u - self.cx_px) / self.focal_px, (v - self.cy_px) / self.focal_px, 1.0)
    }

    /// Pixel coordinates of a world point seen from a camera at `(origin_x, 0, 0)`.
    #[inline]
    pub fn project(&self, p: V3, origin_x: f32) -> Option<(f32, f32)> {
        (p.z > 1e-6).then(|| {
            (self.cx_px + self.focal_px * (p.x - origin_x) / p.z, self.cy_px + self.focal_px * p.y / p.z)
        })
    }
}

/// One surface with its look; `label` 0 is background (KITTI `obj_map`).
#[derive(Debug, Clone)]
pub(crate) struct Object {
    pub shape: Shape,
    pub material: Material,
    pub label: u8,
    /// Specular highlights (used with `Shading::specular`); `None` leaves the choice to
    /// [`super::shading::dress`].
    pub gloss: Option<Gloss>,
}

impl Object {
    /// A surface whose glossiness is left to [`super::shading::dress`].
    pub fn new(shape: Shape, material: Material, label: u8) -> Self {
        Self { shape, material, label, gloss: None }
    }
}

/// Lighting: ambient plus one light, Lambertian and two-sided unless shadows are cast (the same
/// radiance from both cameras, so the views agree photometrically, unless highlights are on).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lighting {
    /// Toward the light (a directional light; a point light's direction from the scene's middle).
    pub direction: V3,
    pub ambient: f32,
    pub diffuse: f32,
    pub colour: V3,
    /// A point light's position (indoor rooms), `None` for a directional light.
    pub position: Option<V3>,
    /// The light's size for soft shadows: angular radius (rad) of a directional light, radius
    /// (m) of a point light; 0 until [`super::shading::dress`] picks one.
    pub size: f32,
}

/// A scene: background surfaces first (label 0), then objects.
#[derive(Debug, Clone)]
pub(crate) struct Scene {
    pub objects: Vec<Object>,
    pub lighting: Lighting,
}

pub(super) fn log_uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    (rng.gen_range(lo.ln()..hi.ln())).exp()
}

pub(super) fn random_colour(rng: &mut ChaCha8Rng) -> V3 {
    if rng.gen_bool(0.25) {
        let g = rng.gen_range(0.1..0.9);
        v3(g, g, g) + v3(rng.gen_range(-0.04..0.04), rng.gen_range(-0.04..0.04), rng.gen_range(-0.04..0.04))
    } else {
        v3(rng.gen_range(0.05..0.95), rng.gen_range(0.05..0.95), rng.gen_range(0.05..0.95))
    }
}

/// A random material for a surface about `size_m` across.
pub(super) fn random_material(rng: &mut ChaCha8Rng, cfg: &SynthConfig, size_m: f32) -> Material {
    let palette = [random_colour(rng), random_colour(rng), random_colour(rng)];
    let angle = rng.gen_range(0.0..PI);
    let seed = rng.gen::<u32>();
    let offset = (rng.gen_range(-50.0..50.0), rng.gen_range(-50.0..50.0));
    let n_photos = photos().len();
    let (pattern, freq) = if n_photos > 0 && rng.gen_bool(f64::from(cfg.photo_probability.clamp(0.0, 1.0))) {
        let index = rng.gen_range(0..n_photos);
        let covers = size_m * rng.gen_range(0.3..1.5);
        let texels_per_m = photos()[index].size() as f32 / covers;
        (Pattern::Photo { index, texels_per_m }, rng.gen_range(1.0..4.0) / size_m)
    } else {
        match rng.gen_range(0..10) {
            0..=3 => (Pattern::Noise { octaves: 6 }, rng.gen_range(1.0..5.0) / size_m),
            4..=5 => (
                Pattern::Stripes { duty: rng.gen_range(0.2..0.7), soft: rng.gen_range(0.02..0.3) },
                rng.gen_range(2.0..14.0) / size_m,
            ),
            6 => (Pattern::Checker { soft: rng.gen_range(0.02..0.2) }, rng.gen_range(2.0..10.0) / size_m),
            _ => (Pattern::Blobs { threshold: rng.gen_range(0.4..0.6) }, rng.gen_range(1.5..6.0) / size_m),
        }
    };
    Material { pattern, palette, freq, rot: (angle.cos(), angle.sin()), offset, seed }
}

/// A plane from its disparity `d(u, v) = α + β (u − cx) + γ (v − cy)` (px): the plane
/// `n · P = 1` with `n = (β f, γ f, α) / (f B)`.
pub(super) fn plane_from_disparity(cam: &Camera, alpha: f32, beta: f32, gamma: f32) -> Shape {
    let n = v3(beta * cam.focal_px, gamma * cam.focal_px, alpha) * (1.0 / cam.fb());
    let len = n.norm();
    let normal = n * (1.0 / len);
    let origin = normal * (1.0 / len);
    let a0 = v3(0.0, 1.0, 0.0).cross(normal).normalized();
    let a1 = normal.cross(a0);
    Shape::Plane { origin, frame: Frame { axes: [a0, a1, normal] }, outline: Outline::Infinite }
}

/// A slanted background plane filling the view, disparity between `d_min` and `d_max`.
pub(super) fn slanted_background(
    cam: &Camera,
    rng: &mut ChaCha8Rng,
    d_min: f32,
    d_max: f32,
    margin_px: f32,
) -> Shape {
    let (w, h) = (cam.width as f32, cam.height as f32);
    let (u0, u1, v0, v1) = (-0.5 - cam.cx_px, w - 0.5 - cam.cx_px, -0.5 - cam.cy_px, h - 0.5 - cam.cy_px);
    for _ in 0..32 {
        let d_tl = log_uniform(rng, d_min, d_max);
        let d_tr = log_uniform(rng, d_min, d_max);
        let d_bl = log_uniform(rng, d_min, d_max);
        let beta = (d_tr - d_tl) / (u1 - u0);
        let gamma = (d_bl - d_tl) / (v1 - v0);
        let alpha = d_tl - beta * u0 - gamma * v0;
        let d = |u: f32, v: f32| alpha + beta * u + gamma * v;
        let d_br = d(u1, v1);
        // The right camera sees up to max disparity beyond the right edge: keep d > 0.5 there.
        let ext =
            [d(u0 - margin_px, v0), d(u1 + margin_px, v0), d(u0 - margin_px, v1), d(u1 + margin_px, v1)];
        if (d_min..=d_max).contains(&d_br) && ext.iter().all(|e| *e > 0.5) {
            return plane_from_disparity(cam, alpha, beta, gamma);
        }
    }
    plane_from_disparity(cam, log_uniform(rng, d_min, d_max), 0.0, 0.0)
}

/// Turns a cylinder about its axis so that the seam of its texture coordinates (the angle's
/// branch cut, opposite `frame.axes[0]`) faces away from the cameras.
pub(super) fn seam_away_from_camera(shape: Shape) -> Shape {
    match shape {
        Shape::Cylinder { base, frame, radius, height } => {
            let axis = frame.axes[2];
            let to_cam = -(base + axis * (0.5 * height));
            let perp = to_cam - axis * axis.dot(to_cam);
            if perp.norm() < 1e-6 {
                return Shape::Cylinder { base, frame, radius, height };
            }
            let a0 = perp.normalized();
            let a1 = axis.cross(a0);
            Shape::Cylinder { base, frame: Frame { axes: [a0, a1, axis] }, radius, height }
        }
        other => other,
    }
}

/// A blade centred at `centre`: a plane at any in-plane angle, slanted in depth, whose outline is
/// a tapering leaf (triangle), a slender ellipse or a strip, 4–18 px wide and 15–60 % of the
/// image width (`width_px`) long at the depth of `centre` (`px_to_m` metres per pixel there).
fn blade_shape(rng: &mut ChaCha8Rng, centre: V3, px_to_m: f32, width_px: f32) -> Shape {
    let half_len = 0.5 * width_px * log_uniform(rng, 0.15, 0.6) * px_to_m;
    let half_wide = 0.5 * rng.gen_range(4.0..18.0) * px_to_m;
    let frame =
        Frame::from_euler(rng.gen_range(-1.0..1.0), rng.gen_range(-0.8..0.8), rng.gen_range(0.0..2.0 * PI));
    let outline = match rng.gen_range(0..3) {
        // Base across s = −a, tip at s = +a; counter-clockwise in (s, q).
        0 => Outline::Triangle { p: [(-half_len, -half_wide), (half_len, 0.0), (-half_len, half_wide)] },
        1 => Outline::Ellipse { a: half_len, b: half_wide },
        _ => Outline::Rect { hw: half_len, hh: 0.5 * half_wide },
    };
    Shape::Plane { origin: centre, frame, outline }
}

/// A rectangle, ellipse, triangle or star about `a` × `b` (half sizes, metres).
pub(super) fn random_outline(rng: &mut ChaCha8Rng, a: f32, b: f32) -> Outline {
    match rng.gen_range(0..4) {
        0 => Outline::Rect { hw: a, hh: b },
        1 => Outline::Ellipse { a, b },
        2 => {
            let p = [(-a, -b), (a, rng.gen_range(-b..b)), (rng.gen_range(-a..a), b)];
            // Counter-clockwise in (s, q).
            let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[1].1 - p[0].1) * (p[2].0 - p[0].0);
            Outline::Triangle { p: if area >= 0.0 { p } else { [p[0], p[2], p[1]] } }
        }
        _ => Outline::Star {
            r0: 0.7 * a,
            amp: rng.gen_range(0.15..0.4),
            k: rng.gen_range(3..8) as f32,
            phase: rng.gen_range(0.0..2.0 * PI),
        },
    }
}

/// Ambient plus a directional light from above and mostly behind the cameras, slightly tinted.
pub(super) fn random_lighting(rng: &mut ChaCha8Rng) -> Lighting {
    let direction =
        v3(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..0.3), rng.gen_range(-1.0..-0.2)).normalized();
    let tint = 0.08;
    Lighting {
        direction,
        ambient: rng.gen_range(0.3..0.55),
        diffuse: rng.gen_range(0.35..0.75),
        colour: v3(
            1.0 + rng.gen_range(-tint..tint),
            1.0 + rng.gen_range(-tint..tint),
            1.0 + rng.gen_range(-tint..tint),
        ),
        position: None,
        size: 0.0,
    }
}

/// Builds a random scene for one pair.
pub(crate) fn build_scene(cfg: &SynthConfig, cam: &Camera, rng: &mut ChaCha8Rng) -> Scene {
    // Drawn only when a kind is enabled, so that configurations without them keep their streams.
    if let Some(kind) = cfg.kinds.draw(rng) {
        return kinds::build_scene(kind, cfg, cam, rng);
    }
    let mut objects = Vec::new();
    let fb = cam.fb();
    let d_limit = cfg.max_disp * 0.97;
    let z_min = fb / d_limit;
    let bottom_row = cam.height as f32 - 0.5 - cam.cy_px;
    // Drawn only when enabled, so that configurations without near scenes keep their streams.
    let near = cfg.near_probability > 0.0 && rng.gen_bool(f64::from(cfg.near_probability.min(1.0)));
    let road = !near && rng.gen_bool(f64::from(cfg.road_probability.clamp(0.0, 1.0)));
    // Ground height (y down): KITTI's 1.65 m, raised if the bottom row would exceed 60 % of
    // the disparity range (ground disparity at row v is B (v − cy) / h).
    let ground_h = (cam.baseline_m * bottom_row / (0.6 * cfg.max_disp)).max(1.65);
    if road {
        let pitch = rng.gen_range(-0.02..0.02);
        let roll = rng.gen_range(-0.03..0.03);
        // Ground frame: in-plane axes x (across) and z (along), normal −y (up).
        let f = Frame::from_euler(0.0, pitch, roll);
        let (across, along, up) = (f.axes[0], f.axes[2], -f.axes[1]);
        let frame = Frame { axes: [across, along, up] };
        let size = 20.0;
        let mut material = random_material(rng, cfg, size);
        if rng.gen_bool(0.6) {
            material.pattern = Pattern::Road;
            material.rot = (1.0, 0.0);
            material.offset = (0.0, 0.0);
        }
        let lateral = rng.gen_range(-1.5..1.5);
        objects.push(Object::new(
            Shape::Plane { origin: v3(lateral, ground_h, 0.0), frame, outline: Outline::Infinite },
            material,
            0,
        ));
        // Backdrop: a far, nearly fronto-parallel plane (buildings, trees, sky).
        let d_back = log_uniform(rng, 1.0, 2.5);
        let yaw = rng.gen_range(-0.3..0.3);
        let back = plane_from_disparity(cam, d_back, yaw * d_back / cam.width as f32, 0.0);
        let size = fb / d_back;
        objects.push(Object::new(back, random_material(rng, cfg, size * 0.3), 0));
    } else if near {
        let (d_min, d_max) = ((cfg.max_disp * 0.12).max(1.0), (cfg.max_disp * 0.45).max(3.0).min(d_limit));
        let shape = slanted_background(cam, rng, d_min, d_max, cfg.max_disp);
        let size = fb / d_max * 2.0;
        objects.push(Object::new(shape, random_material(rng, cfg, size), 0));
    } else {
        let d_max = (cfg.max_disp * 0.25).max(3.0).min(d_limit);
        let shape = slanted_background(cam, rng, 1.0, d_max, cfg.max_disp);
        let size = fb / d_max * 2.0;
        objects.push(Object::new(shape, random_material(rng, cfg, size), 0));
    }
    // Near scenes: objects between the background and the cameras.
    let d_objects_min = if near { cfg.max_disp * 0.15 } else { 1.5_f32.min(d_limit * 0.5) };

    let n = rng.gen_range(cfg.min_objects..=cfg.max_objects.max(cfg.min_objects));
    let (w, h) = (cam.width as f32, cam.height as f32);
    let mut label: u16 = 1;
    for _ in 0..n {
        let d = log_uniform(rng, d_objects_min, cfg.max_disp * 0.9);
        let z = fb / d;
        let u = rng.gen_range(-0.1 * w..1.1 * w);
        let v = rng.gen_range(-0.1 * h..1.1 * h);
        let centre = cam.ray(u, v) * z;
        let px_to_m = z / cam.focal_px;
        let size_px = w * log_uniform(rng, 0.04, 0.3);
        let size_m = size_px * px_to_m;
        // Drawn only when enabled, so that configurations without blades keep their streams.
        let blade = cfg.blade_probability > 0.0 && rng.gen_bool(f64::from(cfg.blade_probability.min(1.0)));
        let shape = if blade {
            blade_shape(rng, centre, px_to_m, w)
        } else {
            let kind = rng.gen_range(0..100);
            if kind < 45 {
                // Slanted planar shape.
                let frame = Frame::from_euler(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-0.8..0.8),
                    rng.gen_range(0.0..2.0 * PI),
                );
                let (a, b) = (0.5 * size_m, 0.5 * size_m * rng.gen_range(0.3..1.0));
                Shape::Plane { origin: centre, frame, outline: random_outline(rng, a, b) }
            } else if kind < 70 {
                let half = v3(
                    0.5 * size_m * rng.gen_range(0.3..1.0),
                    0.5 * size_m * rng.gen_range(0.3..1.0),
                    0.5 * size_m * rng.gen_range(0.3..1.0),
                );
                if road && rng.gen_bool(0.5) {
                    // A box resting on the ground.
                    let frame = Frame::from_euler(rng.gen_range(0.0..PI), 0.0, 0.0);
                    Shape::Cuboid { centre: v3(centre.x, ground_h - half.y, centre.z), frame, half }
                } else {
                    let frame = Frame::from_euler(
                        rng.gen_range(0.0..PI),
                        rng.gen_range(-0.6..0.6),
                        rng.gen_range(-0.6..0.6),
                    );
                    Shape::Cuboid { centre, frame, half }
                }
            } else if kind < 85 {
                // Thin pole, 1–6 px wide, mostly vertical.
                let radius = 0.5 * rng.gen_range(1.0..6.0) * px_to_m;
                let height = h * rng.gen_range(0.3..1.2) * px_to_m;
                let up = if road {
                    v3(0.0, -1.0, 0.0)
                } else {
                    v3(rng.gen_range(-0.3..0.3), -1.0, rng.gen_range(-0.3..0.3)).normalized()
                };
                let a0 = up.cross(v3(0.0, 0.0, 1.0)).normalized();
                let a1 = up.cross(a0);
                let frame = Frame { axes: [a0, a1, up] };
                let base = if road && rng.gen_bool(0.7) {
                    v3(centre.x, ground_h, centre.z)
                } else {
                    centre - up * (0.5 * height)
                };
                Shape::Cylinder { base, frame, radius, height }
            } else if kind < 93 {
                // Fence: slats a few px wide.
                let hw = 0.5 * size_m * rng.gen_range(1.0..2.5);
                let hh = 0.5 * size_m * rng.gen_range(0.3..0.8);
                let period = rng.gen_range(4.0..14.0) * px_to_m;
                let slat = period * rng.gen_range(0.25..0.6);
                let rail = hh * rng.gen_range(0.04..0.1);
                let frame = Frame::from_euler(rng.gen_range(-1.0..1.0), 0.0, 0.0);
                let origin = if road { v3(centre.x, ground_h - hh, centre.z) } else { centre };
                Shape::Plane { origin, frame, outline: Outline::Fence { hw, hh, period, slat, rail } }
            } else {
                // Thick cylinder (drum, column).
                let radius = 0.5 * size_m * rng.gen_range(0.2..0.6);
                let height = size_m * rng.gen_range(0.5..1.5);
                let frame =
                    Frame::from_euler(rng.gen_range(0.0..PI), rng.gen_range(-PI..PI), rng.gen_range(-PI..PI));
                Shape::Cylinder { base: centre - frame.axes[2] * (0.5 * height), frame, radius, height }
            }
        };
        // Keep every object in front of the nearest allowed depth: scaling about the camera
        // centre leaves its left image unchanged and multiplies its depths.
        let Some(corners) = shape.bounding_corners() else { continue };
        let min_z = corners.iter().map(|c| c.z).fold(f32::INFINITY, f32::min);
        if min_z <= 0.0 {
            continue;
        }
        let shape = if min_z < z_min { shape.scaled_about_origin(z_min / min_z * 1.001) } else { shape };
        let shape = seam_away_from_camera(shape);
        let material = random_material(rng, cfg, size_m);
        objects.push(Object::new(shape, material, label.min(255) as u8));
        label += 1;
    }

    Scene { objects, lighting: random_lighting(rng) }
}
