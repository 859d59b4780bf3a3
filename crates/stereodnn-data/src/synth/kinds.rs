//! Scene kinds beside the default ones (tracker issue 37), for what our networks met on real
//! pairs and the default scenes lack: indoor rooms (large plain walls, floor and ceiling, dark
//! and white furniture with thin legs), KITTI-like streets (road plane with lane markings,
//! curbs, façades, cars with glossy windows, poles and signs) and close-ups (objects and slanted
//! planes at large disparity, cut by the image border).
//!
//! Rooms and streets are built in a level frame (camera at the origin, x right, y down, z
//! forward), turned by the camera's small tilt, and scaled about the camera so that their fixed
//! structure stays below `max_disp` (a scene scaled about a camera looks the same in it, only
//! its disparities shrink). Objects that would come nearer than `max_disp` allows are dropped.

use super::geometry::{v3, Frame, Outline, Shape, V3};
use super::scene::{
    log_uniform, plane_from_disparity, random_colour, random_lighting, random_material, random_outline,
    seam_away_from_camera, slanted_background, Camera, Lighting, Object, Scene,
};
use super::shading::Gloss;
use super::texture::{Material, Pattern};
use super::SynthConfig;
use crate::DataError;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f32::consts::PI;

/// Probabilities of the scene kinds of [`super::SynthConfig`], drawn per pair; the rest of the
/// pairs are the default scenes. All 0 (the default) keeps the earlier stream of pairs.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct SceneKinds {
    /// An indoor room seen from inside: back and side walls and ceiling as large planes of
    /// little texture (plain colours, faint noise, a few posters), a floor plain, tiled, of
    /// parquet or a photograph, each plane kept in view whatever the camera's tilt; furniture
    /// (tables, chairs with thin legs, shelves, cabinets, lamps; often black or white) at
    /// near-to-middle depths, a lamp under the ceiling; camera height and tilt vary a little.
    pub indoor_probability: f32,
    /// A street with KITTI's geometry (camera 1.55–1.75 m above the road, the config's focal
    /// length): lanes with dashed and solid markings, sidewalks with curbs, façades with window
    /// grids, cars with glossy dark windows, poles with signs, a far backdrop.
    pub street_probability: f32,
    /// A close-up: a slanted background at 45–85 % of `max_disp` and large objects and slanted
    /// planes at 55–95 %, many cut by the image border (Middlebury-like disparities).
    pub closeup_probability: f32,
}

/// A scene kind of [`SceneKinds`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    Indoor,
    Street,
    CloseUp,
}

impl SceneKinds {
    /// Whether every kind is off (manifests leave the default out, as earlier versions wrote
    /// them).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Checks that each probability is in `[0, 1]` and that they sum to at most 1.
    pub fn validate(&self) -> Result<(), DataError> {
        let all = [
            ("indoor probability", self.indoor_probability),
            ("street probability", self.street_probability),
            ("close-up probability", self.closeup_probability),
        ];
        for (name, p) in all {
            if !(0.0..=1.0).contains(&p) {
                return Err(DataError::Config {
                    setting: "synth",
                    message: format!("{name} {p} is not in [0, 1]"),
                });
            }
        }
        let sum = self.indoor_probability + self.street_probability + self.closeup_probability;
        if sum > 1.0 + 1e-6 {
            return Err(DataError::Config {
                setting: "synth",
                message: format!("the scene kinds' probabilities sum to {sum}, above 1"),
            });
        }
        Ok(())
    }

    /// The kind of one pair, `None` for a default scene; draws nothing when all are 0.
    pub(crate) fn draw(&self, rng: &mut ChaCha8Rng) -> Option<Kind> {
        let (pi, ps, pc) = (self.indoor_probability, self.street_probability, self.closeup_probability);
        if pi + ps + pc <= 0.0 {
            return None;
        }
        let u: f32 = rng.gen_range(0.0..1.0);
        if u < pi {
            Some(Kind::Indoor)
        } else if u < pi + ps {
            Some(Kind::Street)
        } else if u < pi + ps + pc {
            Some(Kind::CloseUp)
        } else {
            None
        }
    }
}

/// A scene of `kind` for one pair.
pub(crate) fn build_scene(kind: Kind, cfg: &SynthConfig, cam: &Camera, rng: &mut ChaCha8Rng) -> Scene {
    match kind {
        Kind::Indoor => indoor(cfg, cam, rng),
        Kind::Street => street(cfg, cam, rng),
        Kind::CloseUp => closeup(cfg, cam, rng),
    }
}

/// Index of the room's floor in an indoor scene's objects (back wall, left, right, floor, ceiling).
#[cfg(test)]
pub(crate) const ROOM_FLOOR: usize = 3;
/// Index of the room's ceiling in an indoor scene's objects.
#[cfg(test)]
pub(crate) const ROOM_CEILING: usize = 4;
/// Number of the room's planes (the first objects of an indoor scene).
#[cfg(test)]
pub(crate) const ROOM_PLANES: usize = 5;

/// A surface of a scene under construction: shape (level frame), look and glossiness (`None`
/// leaves it to [`super::shading::dress`]).
type Part = (Shape, Material, Option<Gloss>);

/// Collects a scene built in a level frame.
struct Builder<'a> {
    cam: &'a Camera,
    /// Nearest depth allowed (disparity at 97 % of `max_disp`), m.
    z_min_m: f32,
    /// The fixed structure's disparities are scaled below this, px.
    fit_px: f32,
    /// Level frame → camera frame.
    turn: Frame,
    /// Scale about the camera, ≥ 1.
    scale: f32,
    objects: Vec<Object>,
    next_label: u16,
}

impl<'a> Builder<'a> {
    fn new(cfg: &SynthConfig, cam: &'a Camera, turn: Frame) -> Self {
        let d_limit = cfg.max_disp * 0.97;
        Self {
            cam,
            z_min_m: cam.fb() / d_limit,
            fit_px: 0.92 * d_limit,
            turn,
            scale: 1.0,
            objects: Vec::new(),
            next_label: 1,
        }
    }

    /// A point of the level frame in the camera frame.
    fn point(&self, p: V3) -> V3 {
        self.turn.to_world(p * self.scale)
    }

    /// Adds the fixed structure (label 0: walls, road, façades), and scales the scene so that
    /// its largest disparity stays below the fit limit. Call before [`Builder::object`].
    fn structure(&mut self, parts: Vec<Part>) {
        let turned: Vec<Shape> = parts.iter().map(|p| p.0.rotated(self.turn)).collect();
        // Scaling about the left camera divides its disparities by the scale, but moves the
        // structure relative to the right camera (a wall beside it comes into its view, nearer):
        // scale again until both views fit. As the scale grows the right camera's offset becomes
        // negligible, so a few rounds do.
        let mut scale = 1.0f32;
        for _ in 0..12 {
            let scaled: Vec<Shape> = turned.iter().map(|s| s.scaled_about_origin(scale)).collect();
            let d_px = sampled_max_disparity(self.cam, &scaled);
            if d_px <= self.fit_px {
                break;
            }
            scale *= 1.01 * d_px / self.fit_px;
        }
        self.scale = scale;
        for ((_, material, gloss), shape) in parts.into_iter().zip(turned) {
            let (shape, material) = (shape.scaled_about_origin(self.scale), material.scaled(self.scale));
            self.objects.push(Object { shape, material, label: 0, gloss });
        }
    }

    /// Adds a background surface given in the camera frame.
    fn background(&mut self, shape: Shape, material: Material, gloss: Option<Gloss>) {
        self.objects.push(Object { shape, material, label: 0, gloss });
    }

    /// Adds one object of the level frame (its parts share a label) unless part of its bounds
    /// comes nearer than allowed; whether it was added.
    fn object(&mut self, parts: Vec<Part>) -> bool {
        let placed: Vec<Shape> =
            parts.iter().map(|p| p.0.scaled_about_origin(self.scale).rotated(self.turn)).collect();
        let nearest_m = placed
            .iter()
            .filter_map(|s| s.bounding_corners())
            .flatten()
            .map(|c| c.z)
            .fold(f32::INFINITY, f32::min);
        if !(nearest_m >= self.z_min_m && nearest_m.is_finite()) {
            return false;
        }
        let label = self.next_label.min(255) as u8;
        self.next_label += 1;
        for ((_, material, gloss), shape) in parts.into_iter().zip(placed) {
            let shape = seam_away_from_camera(shape);
            self.objects.push(Object { shape, material: material.scaled(self.scale), label, gloss });
        }
        true
    }

    fn finish(self, lighting: Lighting) -> Scene {
        Scene { objects: self.objects, lighting }
    }
}

/// Largest disparity of `shapes` (camera frame) in either view, sampled along the image border
/// (where a plane's disparity peaks) and on a coarse grid inside, px.
fn sampled_max_disparity(cam: &Camera, shapes: &[Shape]) -> f32 {
    let (w, h) = (cam.width as f32, cam.height as f32);
    let mut points = vec![(-0.5, -0.5), (w - 0.5, -0.5), (-0.5, h - 0.5), (w - 0.5, h - 0.5)];
    let border = |n: f32, k: usize| -0.5 + n * k as f32 / 64.0;
    for k in 0..=64 {
        points.extend([
            (border(w, k), -0.5),
            (border(w, k), h - 0.5),
            (-0.5, border(h, k)),
            (w - 0.5, border(h, k)),
        ]);
    }
    for gy in 1..16 {
        for gx in 1..16 {
            points.push((border(w, gx * 4), border(h, gy * 4)));
        }
    }
    let mut best = 0.0f32;
    for origin_x in [0.0, cam.baseline_m] {
        for &(u, v) in &points {
            let d = cam.ray(u, v);
            let t = shapes
                .iter()
                .filter_map(|s| s.intersect(v3(origin_x, 0.0, 0.0), d))
                .map(|hit| hit.t)
                .fold(f32::INFINITY, f32::min);
            if t.is_finite() {
                best = best.max(cam.fb() / t);
            }
        }
    }
    best
}

/// A plain or faintly noisy material of `colour` (noise of ± `contrast`) about `size_m` across.
fn plain(rng: &mut ChaCha8Rng, colour: V3, contrast: f32, size_m: f32) -> Material {
    let angle = rng.gen_range(0.0..PI);
    Material {
        pattern: Pattern::Noise { octaves: 4 },
        palette: [colour * (1.0 - contrast), colour, colour * (1.0 + contrast)],
        freq: rng.gen_range(1.0..4.0) / size_m,
        rot: (angle.cos(), angle.sin()),
        offset: (rng.gen_range(-50.0..50.0), rng.gen_range(-50.0..50.0)),
        seed: rng.gen(),
    }
}

/// Uniform in `[lo, hi)`, or `lo` where the range is empty (a room too narrow for the margins
/// asked, at extreme image shapes), where `gen_range` would panic.
fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    let u: f32 = rng.gen_range(0.0..1.0);
    if hi > lo {
        lo + (hi - lo) * u
    } else {
        lo
    }
}

/// A grey drawn from `grey` with a small random tint (± `tint` of it per channel).
fn tinted(rng: &mut ChaCha8Rng, grey: std::ops::Range<f32>, tint: f32) -> V3 {
    let g = rng.gen_range(grey);
    v3(g, g, g) + v3(rng.gen_range(-tint..tint), rng.gen_range(-tint..tint), rng.gen_range(-tint..tint)) * g
}

/// A cuboid at `centre` + `frame`-local offset `local`, of half sizes `half`, along `frame`.
fn block(origin: V3, frame: Frame, local: V3, half: V3) -> Shape {
    Shape::Cuboid { centre: origin + frame.to_world(local), frame, half }
}

/// An upright cylinder (axis up, −y) standing on `foot`.
fn upright(foot: V3, radius: f32, height: f32) -> Shape {
    Shape::Cylinder {
        base: foot,
        frame: Frame { axes: [v3(1.0, 0.0, 0.0), v3(0.0, 0.0, 1.0), v3(0.0, -1.0, 0.0)] },
        radius,
        height,
    }
}

// ── Indoor rooms ─────────────────────────────────────────────────────────────────────────────

fn wall_colour(rng: &mut ChaCha8Rng) -> V3 {
    match rng.gen_range(0..20) {
        0..=11 => tinted(rng, 0.7..0.92, 0.05),
        12..=16 => (random_colour(rng) + v3(1.5, 1.5, 1.5)) * 0.4,
        _ => tinted(rng, 0.3..0.6, 0.15),
    }
}

/// Faint noise on most walls, none on some.
fn wall_contrast(rng: &mut ChaCha8Rng) -> f32 {
    if rng.gen_bool(0.3) {
        0.0
    } else {
        rng.gen_range(0.01..0.06)
    }
}

/// A furniture surface: black, white, wood or any material; glossy (varnish, lacquer) at times.
fn furniture_look(rng: &mut ChaCha8Rng, cfg: &SynthConfig, size_m: f32) -> (Material, Option<Gloss>) {
    let material = match rng.gen_range(0..100) {
        0..=24 => {
            let colour = tinted(rng, 0.02..0.06, 0.1);
            plain(rng, colour, 0.05, size_m)
        }
        25..=44 => {
            let colour = tinted(rng, 0.82..0.95, 0.03);
            plain(rng, colour, 0.03, size_m)
        }
        45..=74 => {
            let wood = v3(0.45, 0.3, 0.18) * rng.gen_range(0.5..1.4);
            let mut m = plain(rng, wood, 0.12, size_m);
            m.pattern = Pattern::Stripes { duty: rng.gen_range(0.3..0.6), soft: 0.4 };
            m.freq = rng.gen_range(8.0..30.0) / size_m;
            m
        }
        _ => random_material(rng, cfg, size_m),
    };
    let gloss = if rng.gen_bool(0.35) { Gloss::random(rng, (0.15, 0.6), (10.0, 80.0)) } else { Gloss::MATTE };
    (material, Some(gloss))
}

/// One piece of furniture standing at `foot` (on the floor, level frame), turned by `yaw`, in
/// room metres of `unit_m`.
fn furniture(rng: &mut ChaCha8Rng, cfg: &SynthConfig, foot: V3, yaw: f32, unit_m: f32) -> Vec<Part> {
    let f = Frame::from_euler(yaw, 0.0, 0.0);
    let u = unit_m;
    let (material, gloss) = furniture_look(rng, cfg, u);
    let mut shapes = Vec::new();
    let mut extra: Vec<Part> = Vec::new();
    match rng.gen_range(0..100) {
        // Table: a slab on four thin legs.
        0..=24 => {
            let (hw, hd, th) = (u * rng.gen_range(0.4..0.8), u * rng.gen_range(0.25..0.45), u * 0.02);
            let height = u * rng.gen_range(0.7..0.78);
            let leg = u * rng.gen_range(0.015..0.03);
            shapes.push(block(foot, f, v3(0.0, -height + th, 0.0), v3(hw, th, hd)));
            let leg_half = 0.5 * (height - 2.0 * th);
            for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                let at = v3(sx * (hw - 1.5 * leg), -leg_half, sz * (hd - 1.5 * leg));
                shapes.push(block(foot, f, at, v3(leg, leg_half, leg)));
            }
        }
        // Chair: seat, thin legs, a back (seen from behind half of the time).
        25..=54 => {
            let (s, th) = (u * rng.gen_range(0.2..0.25), u * 0.025);
            let seat_h = u * rng.gen_range(0.42..0.48);
            let leg = u * rng.gen_range(0.012..0.02);
            let back_h = u * rng.gen_range(0.35..0.5);
            shapes.push(block(foot, f, v3(0.0, -seat_h + th, 0.0), v3(s, th, s)));
            shapes.push(block(foot, f, v3(0.0, -seat_h - 0.5 * back_h, s - th), v3(s, 0.5 * back_h, th)));
            let leg_half = 0.5 * (seat_h - 2.0 * th);
            for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                shapes.push(block(
                    foot,
                    f,
                    v3(sx * (s - leg), -leg_half, sz * (s - leg)),
                    v3(leg, leg_half, leg),
                ));
            }
        }
        // Shelf: sides, back, boards, and rows of book spines on some boards.
        55..=69 => {
            let (hw, hd, height, th) = (
                u * rng.gen_range(0.3..0.6),
                u * rng.gen_range(0.15..0.22),
                u * rng.gen_range(1.0..2.0),
                u * 0.012,
            );
            for sx in [-1.0, 1.0] {
                shapes.push(block(foot, f, v3(sx * (hw - th), -0.5 * height, 0.0), v3(th, 0.5 * height, hd)));
            }
            shapes.push(block(foot, f, v3(0.0, -0.5 * height, hd - th), v3(hw, 0.5 * height, th)));
            let boards = rng.gen_range(3..=6);
            let gap = (height - 2.0 * th) / boards as f32;
            for k in 0..=boards {
                let y = -(th + gap * k as f32);
                shapes.push(block(foot, f, v3(0.0, y, 0.0), v3(hw, th, hd)));
                if k < boards && rng.gen_bool(0.6) {
                    let books_hw = (hw - 2.0 * th) * rng.gen_range(0.3..0.95);
                    let books_hh = 0.5 * gap * rng.gen_range(0.6..0.9);
                    let x = rng.gen_range(-1.0..1.0) * (hw - 2.0 * th - books_hw);
                    let spines = Material {
                        pattern: Pattern::Stripes { duty: rng.gen_range(0.4..0.8), soft: 0.1 },
                        palette: [random_colour(rng), random_colour(rng), random_colour(rng)],
                        freq: 1.0 / (u * rng.gen_range(0.025..0.06)),
                        rot: (1.0, 0.0),
                        offset: (rng.gen_range(-5.0..5.0), 0.0),
                        seed: rng.gen(),
                    };
                    let books =
                        block(foot, f, v3(x, y - th - books_hh, 0.0), v3(books_hw, books_hh, 0.8 * hd));
                    extra.push((books, spines, None));
                }
            }
        }
        // Cabinet or box.
        70..=84 => {
            let half =
                v3(u * rng.gen_range(0.25..0.6), u * rng.gen_range(0.2..0.5), u * rng.gen_range(0.2..0.35));
            shapes.push(block(foot, f, v3(0.0, -half.y, 0.0), half));
        }
        // Floor lamp: a base, a thin pole, a drum shade.
        _ => {
            let height = u * rng.gen_range(1.2..1.7);
            shapes.push(upright(foot, u * 0.12, u * 0.02));
            shapes.push(upright(foot, u * rng.gen_range(0.008..0.018), height));
            let shade_h = u * rng.gen_range(0.2..0.3);
            shapes.push(upright(foot + v3(0.0, -height, 0.0), u * rng.gen_range(0.12..0.22), shade_h));
        }
    }
    shapes.into_iter().map(|s| (s, material.clone(), gloss)).chain(extra).collect()
}

fn indoor(cfg: &SynthConfig, cam: &Camera, rng: &mut ChaCha8Rng) -> Scene {
    let f = cam.focal_px;
    // Depth at which disparity reaches max_disp: rooms are sized in it, so that their
    // disparities are alike for any rig.
    let near_m = cam.fb() / cfg.max_disp;
    let back_m = near_m * log_uniform(rng, 3.5, 14.0);
    let tan_x = 0.5 * cam.width as f32 / f;
    let (tan_up, tan_down) = ((cam.cy_px + 0.5) / f, (cam.height as f32 - 0.5 - cam.cy_px) / f);
    let mut left_m = back_m * tan_x * rng.gen_range(0.3..0.95);
    let mut right_m = back_m * tan_x * rng.gen_range(0.3..0.95);
    let mut floor_m = back_m * tan_down * rng.gen_range(0.3..0.75);
    let mut ceiling_m = back_m * tan_up * rng.gen_range(0.35..0.8);
    let turn =
        Frame::from_euler(rng.gen_range(-0.3..0.3), rng.gen_range(-0.12..0.12), rng.gen_range(-0.04..0.04));
    // The camera's turn can swing a side wall, the floor or the ceiling out of view: narrow the
    // room toward the view's centre until the middle of each edge where a plane meets the back
    // wall lies in the image, 8 % of its size inside (15 % for the floor, which furniture hides
    // in part); the plane then shows between that edge and the border. At the default focal
    // length the back wall's centre is in view for any turn drawn above, so this ends; at a much
    // longer one it may not, and the room stays as the last round left it.
    let (w, h) = (cam.width as f32, cam.height as f32);
    let (mu, mv) = (0.08 * w, 0.08 * h);
    let in_view = |p: V3, keep: &dyn Fn(f32, f32) -> bool| {
        cam.project(turn.to_world(p), 0.0).is_some_and(|(u, v)| keep(u, v))
    };
    for _ in 0..16 {
        let ceiling_ok = in_view(v3(0.0, -ceiling_m, back_m), &|u, v| v >= mv && (0.0..w).contains(&u));
        let floor_ok = in_view(v3(0.0, floor_m, back_m), &|u, v| v <= 0.85 * h && (0.0..w).contains(&u));
        let left_ok = in_view(v3(-left_m, 0.0, back_m), &|u, v| u >= mu && (0.0..h).contains(&v));
        let right_ok = in_view(v3(right_m, 0.0, back_m), &|u, v| u <= w - mu && (0.0..h).contains(&v));
        if ceiling_ok && floor_ok && left_ok && right_ok {
            break;
        }
        let narrow = |ok: bool, extent: &mut f32| {
            if !ok {
                *extent *= 0.85;
            }
        };
        narrow(ceiling_ok, &mut ceiling_m);
        narrow(floor_ok, &mut floor_m);
        narrow(left_ok, &mut left_m);
        narrow(right_ok, &mut right_m);
    }
    // Room metres: a 2.6 m high room.
    let unit_m = (floor_m + ceiling_m) / 2.6;
    let mut b = Builder::new(cfg, cam, turn);

    let (x, y, z) = (v3(1.0, 0.0, 0.0), v3(0.0, 1.0, 0.0), v3(0.0, 0.0, 1.0));
    let plane = |origin: V3, axes: [V3; 3]| Shape::Plane {
        origin,
        frame: Frame { axes },
        outline: Outline::Infinite,
    };
    let size = 2.0 * back_m;
    let walls = wall_colour(rng);
    let wall = |rng: &mut ChaCha8Rng| {
        let colour = if rng.gen_bool(0.2) { wall_colour(rng) } else { walls };
        let contrast = wall_contrast(rng);
        (plain(rng, colour, contrast, size), Some(Gloss::MATTE))
    };
    let mut parts: Vec<Part> = Vec::new();
    for shape in [
        plane(v3(0.0, 0.0, back_m), [x, y, z]),
        plane(v3(-left_m, 0.0, 0.0), [z, y, x]),
        plane(v3(right_m, 0.0, 0.0), [z, y, x]),
    ] {
        let (m, g) = wall(rng);
        parts.push((shape, m, g));
    }
    let floor_look = match rng.gen_range(0..20) {
        0..=6 => {
            let index = if rng.gen_bool(0.5) { 0 } else { 4 };
            let mut m = {
                let colour = tinted(rng, 0.4..0.8, 0.1);
                plain(rng, colour, 0.0, unit_m)
            };
            m.palette = [m.palette[0] * 0.6, m.palette[0] * 1.2, m.palette[0] * 0.3];
            m.pattern = Pattern::Photo { index, texels_per_m: 300.0 / (unit_m * rng.gen_range(1.0..3.0)) };
            m
        }
        7..=12 => {
            let colour = wall_colour(rng) * rng.gen_range(0.4..1.0);
            let contrast = rng.gen_range(0.02..0.1);
            plain(rng, colour, contrast, unit_m)
        }
        13..=16 => {
            let mut m = {
                let colour = tinted(rng, 0.4..0.85, 0.05);
                plain(rng, colour, 0.08, unit_m)
            };
            m.pattern = Pattern::Checker { soft: 0.05 };
            m.freq = 1.0 / (unit_m * rng.gen_range(0.3..0.6));
            m
        }
        _ => random_material(rng, cfg, 2.0 * unit_m),
    };
    let floor_gloss =
        if rng.gen_bool(0.25) { Gloss::random(rng, (0.1, 0.4), (10.0, 60.0)) } else { Gloss::MATTE };
    parts.push((plane(v3(0.0, floor_m, 0.0), [x, z, y]), floor_look, Some(floor_gloss)));
    let ceiling_look = {
        let colour = tinted(rng, 0.8..0.95, 0.02);
        let contrast = rng.gen_range(0.0..0.02);
        plain(rng, colour, contrast, size)
    };
    parts.push((plane(v3(0.0, -ceiling_m, 0.0), [x, z, y]), ceiling_look, Some(Gloss::MATTE)));
    // Posters and framed photographs a centimetre in front of the walls.
    for _ in 0..rng.gen_range(0..=3) {
        let (hw, hh) = (unit_m * rng.gen_range(0.25..0.6), unit_m * rng.gen_range(0.2..0.5));
        let height = uniform(rng, -ceiling_m + hh + 0.2 * unit_m, floor_m - hh - 0.8 * unit_m);
        let gap = 0.01 * unit_m;
        let shape = match rng.gen_range(0..3) {
            0 => {
                let across = uniform(rng, -left_m + hw, right_m - hw);
                plane(v3(across, height, back_m - gap), [x, y, z])
            }
            side => {
                let along = uniform(rng, 0.3 * back_m, back_m - hw);
                let wall_x = if side == 1 { -left_m + gap } else { right_m - gap };
                plane(v3(wall_x, height, along), [z, y, x])
            }
        };
        let Shape::Plane { origin, frame, .. } = shape else { continue };
        let poster = Shape::Plane { origin, frame, outline: Outline::Rect { hw, hh } };
        let mut look = random_material(rng, cfg, 2.0 * hw);
        if let Some(index) =
            (!super::texture::photos().is_empty()).then(|| rng.gen_range(0..super::texture::photos().len()))
        {
            look.pattern = Pattern::Photo { index, texels_per_m: 200.0 / hw };
        }
        parts.push((poster, look, None));
    }
    b.structure(parts);

    let n = rng.gen_range((cfg.min_objects / 4).max(2)..=(cfg.max_objects / 4).max(3));
    for _ in 0..n {
        // Near-to-middle depths; a few tries for pieces that would come too near.
        for _ in 0..3 {
            let depth = log_uniform(rng, 0.12 * back_m, 0.85 * back_m);
            let across = uniform(rng, -left_m + 0.3 * unit_m, right_m - 0.3 * unit_m);
            let yaw = if rng.gen_bool(0.6) {
                rng.gen_range(0..4) as f32 * 0.5 * PI + rng.gen_range(-0.05..0.05)
            } else {
                rng.gen_range(0.0..2.0 * PI)
            };
            let parts = furniture(rng, cfg, v3(across, floor_m, depth), yaw, unit_m);
            if b.object(parts) {
                break;
            }
        }
    }
    // A lamp under the ceiling.
    let lamp = v3(
        rng.gen_range(-0.6 * left_m..0.6 * right_m),
        -ceiling_m + 0.3 * unit_m,
        rng.gen_range(0.25..0.75) * back_m,
    );
    let position = b.point(lamp);
    let middle = b.point(v3(0.0, 0.0, 0.5 * back_m));
    let tint = 0.1;
    let lighting = Lighting {
        direction: (position - middle).normalized(),
        ambient: rng.gen_range(0.35..0.6),
        diffuse: rng.gen_range(0.35..0.65),
        colour: v3(1.0 + rng.gen_range(-tint..tint), 1.0, 1.0 + rng.gen_range(-tint..tint)),
        position: Some(position),
        size: 0.2 * unit_m * b.scale,
    };
    b.finish(lighting)
}

// ── Streets ──────────────────────────────────────────────────────────────────────────────────

/// A car on the road at `foot` (level frame, on the road surface) heading along `yaw`: painted
/// body and roof, dark glossy glass all around the cabin, four wheels.
fn car(rng: &mut ChaCha8Rng, foot: V3, yaw: f32, length_m: f32) -> Vec<Part> {
    let f = Frame::from_euler(yaw, 0.0, 0.0);
    let (hl, hw) = (0.5 * length_m, 0.5 * rng.gen_range(1.6..1.9));
    let (clearance, body_h, cabin_h) = (0.25, rng.gen_range(0.55..0.75), rng.gen_range(0.45..0.6));
    let wheel_r = rng.gen_range(0.3..0.36);
    let paint_colour = match rng.gen_range(0..10) {
        0..=2 => tinted(rng, 0.75..0.92, 0.02),
        3..=4 => tinted(rng, 0.03..0.08, 0.1),
        5..=6 => tinted(rng, 0.4..0.6, 0.03),
        _ => random_colour(rng),
    };
    let paint = plain(rng, paint_colour, 0.02, length_m);
    let paint_gloss = Some(Gloss::random(rng, (0.3, 0.7), (30.0, 120.0)));
    let glass = {
        let colour = v3(0.03, 0.04, 0.06) * rng.gen_range(0.6..1.6);
        plain(rng, colour, 0.05, length_m)
    };
    let glass_gloss = Some(Gloss::random(rng, (0.7, 1.0), (100.0, 400.0)));
    let rubber = {
        let colour = tinted(rng, 0.04..0.06, 0.05);
        plain(rng, colour, 0.1, 1.0)
    };
    let cabin_hl = hl * rng.gen_range(0.45..0.6);
    let cabin_z = -0.05 * length_m;
    let body_y = -(clearance + 0.5 * body_h);
    let cabin_y = -(clearance + body_h + 0.5 * cabin_h);
    let mut parts = vec![
        (block(foot, f, v3(0.0, body_y, 0.0), v3(hw, 0.5 * body_h, hl)), paint.clone(), paint_gloss),
        (
            block(foot, f, v3(0.0, cabin_y, cabin_z), v3(0.9 * hw, 0.5 * cabin_h, cabin_hl)),
            glass,
            glass_gloss,
        ),
        (
            block(
                foot,
                f,
                v3(0.0, cabin_y - 0.5 * cabin_h - 0.02, cabin_z),
                v3(0.92 * hw, 0.025, 0.85 * cabin_hl),
            ),
            paint,
            paint_gloss,
        ),
    ];
    for (side, along) in [(-1.0f32, -1.0f32), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        // Axis across the car, outward; the wheel sticks out of the body by 2 cm.
        let axis = f.axes[0] * -side;
        let axes = [f.axes[1], axis.cross(f.axes[1]), axis];
        let base = foot + f.to_world(v3(side * (hw + 0.02), -wheel_r, along * 0.32 * length_m));
        let wheel = Shape::Cylinder { base, frame: Frame { axes }, radius: wheel_r, height: 0.24 };
        parts.push((wheel, rubber.clone(), Some(Gloss::MATTE)));
    }
    parts
}

/// A pole standing on `foot` (level frame), with a sign facing the cameras half of the time.
fn pole(rng: &mut ChaCha8Rng, cfg: &SynthConfig, foot: V3) -> Vec<Part> {
    let (radius, height) = (rng.gen_range(0.04..0.12), rng.gen_range(3.0..8.0));
    let metal = {
        let colour = tinted(rng, 0.3..0.7, 0.05);
        plain(rng, colour, 0.05, height)
    };
    let gloss = if rng.gen_bool(0.4) { Gloss::random(rng, (0.2, 0.5), (20.0, 80.0)) } else { Gloss::MATTE };
    let mut parts = vec![(upright(foot, radius, height), metal, Some(gloss))];
    if rng.gen_bool(0.5) {
        let half = rng.gen_range(0.3..0.45);
        let centre = foot + v3(0.0, -rng.gen_range(2.0..height.max(2.1)) + half, -radius - 0.03);
        let frame = Frame { axes: [v3(1.0, 0.0, 0.0), v3(0.0, 1.0, 0.0), v3(0.0, 0.0, 1.0)] };
        let aspect = rng.gen_range(0.6..1.0);
        let sign = Shape::Plane { origin: centre, frame, outline: random_outline(rng, half, half * aspect) };
        parts.push((sign, random_material(rng, cfg, 2.0 * half), None));
    }
    parts
}

fn street(cfg: &SynthConfig, cam: &Camera, rng: &mut ChaCha8Rng) -> Scene {
    let height_m = rng.gen_range(1.55..1.75);
    let lanes = rng.gen_range(2..=4u32);
    let lane_m = rng.gen_range(3.2..3.7);
    let half_road_m = 0.5 * lanes as f32 * lane_m;
    let own_lane = rng.gen_range(0..lanes);
    // The road's centre relative to the camera, which drives in the middle of its lane.
    let road_x = half_road_m - (own_lane as f32 + 0.5) * lane_m;
    let lane_x = |k: u32| road_x - half_road_m + (k as f32 + 0.5) * lane_m;
    let turn =
        Frame::from_euler(rng.gen_range(-0.08..0.08), rng.gen_range(-0.03..0.03), rng.gen_range(-0.02..0.02));
    let mut b = Builder::new(cfg, cam, turn);
    let (x, y, z) = (v3(1.0, 0.0, 0.0), v3(0.0, 1.0, 0.0), v3(0.0, 0.0, 1.0));

    let mut parts: Vec<Part> = Vec::new();
    let road = Material {
        pattern: Pattern::Lanes {
            half_width_m: half_road_m,
            lanes,
            solid_centre: lanes % 2 == 0 && rng.gen_bool(0.6),
        },
        palette: [random_colour(rng), V3::default(), V3::default()],
        freq: 1.0,
        rot: (1.0, 0.0),
        offset: (0.0, 0.0),
        seed: rng.gen(),
    };
    let road_plane = Shape::Plane {
        origin: v3(road_x, height_m, 0.0),
        frame: Frame { axes: [x, z, y] },
        outline: Outline::Infinite,
    };
    parts.push((road_plane, road, Some(Gloss::MATTE)));
    let (far_m, curb_m) = (rng.gen_range(150.0..300.0), rng.gen_range(0.1..0.18));
    let mut sidewalks = [0.0f32; 2];
    for (k, side) in [-1.0f32, 1.0].into_iter().enumerate() {
        let walk_m = rng.gen_range(2.0..4.5);
        sidewalks[k] = walk_m;
        let centre =
            v3(road_x + side * (half_road_m + 0.5 * walk_m), height_m - 0.5 * curb_m, 0.5 * far_m - 5.0);
        let mut paving = {
            let colour = tinted(rng, 0.4..0.65, 0.05);
            plain(rng, colour, 0.1, 1.0)
        };
        if rng.gen_bool(0.5) {
            paving.pattern = Pattern::Checker { soft: 0.1 };
            paving.freq = 1.0 / rng.gen_range(0.3..0.6);
        }
        let slab = Shape::Cuboid {
            centre,
            frame: Frame { axes: [x, y, z] },
            half: v3(0.5 * walk_m, 0.5 * curb_m, 0.5 * far_m + 5.0),
        };
        parts.push((slab, paving, Some(Gloss::MATTE)));
        // Buildings along the sidewalk, with gaps between some.
        let mut along = -10.0;
        while along < far_m {
            let length_m = rng.gen_range(8.0..35.0);
            if rng.gen_bool(0.15) {
                along += rng.gen_range(3.0..10.0);
                continue;
            }
            let height = rng.gen_range(6.0..25.0);
            let face_x = road_x + side * (half_road_m + walk_m + rng.gen_range(0.0..2.5));
            let origin = v3(face_x, height_m - 0.5 * height, along + 0.5 * length_m);
            let facade = Shape::Plane {
                origin,
                frame: Frame { axes: [z, y, x] },
                outline: Outline::Rect { hw: 0.5 * length_m, hh: 0.5 * height },
            };
            let period_m = (rng.gen_range(2.5..4.5), rng.gen_range(2.8..3.6));
            let look = Material {
                pattern: Pattern::Facade {
                    period_m,
                    window_m: (period_m.0 * rng.gen_range(0.35..0.7), period_m.1 * rng.gen_range(0.4..0.65)),
                },
                palette: [
                    (random_colour(rng) + v3(0.8, 0.8, 0.8)) * 0.5,
                    v3(0.05, 0.07, 0.1) * rng.gen_range(0.6..2.0),
                    V3::default(),
                ],
                freq: 1.0,
                rot: (1.0, 0.0),
                offset: (rng.gen_range(0.0..period_m.0), rng.gen_range(0.0..period_m.1)),
                seed: rng.gen(),
            };
            let gloss =
                if rng.gen_bool(0.25) { Gloss::random(rng, (0.2, 0.6), (20.0, 150.0)) } else { Gloss::MATTE };
            parts.push((facade, look, Some(gloss)));
            along += length_m;
        }
    }
    b.structure(parts);
    // Backdrop: a far, nearly fronto-parallel plane (sky, far buildings) beyond the street's end.
    let d_back = log_uniform(rng, 1.0, 2.5);
    let yaw = rng.gen_range(-0.3..0.3);
    let backdrop = plane_from_disparity(cam, d_back, yaw * d_back / cam.width as f32, 0.0);
    let size = cam.fb() / d_back;
    let sky = if rng.gen_bool(0.5) {
        {
            let colour = v3(0.7, 0.8, 0.95) * rng.gen_range(0.75..1.05);
            plain(rng, colour, 0.02, size)
        }
    } else {
        random_material(rng, cfg, size * 0.3)
    };
    b.background(backdrop, sky, Some(Gloss::MATTE));

    // Cars: one close ahead in our lane at times (stop-and-go: the top of the disparity range),
    // others in the lanes (oncoming on the left), some parked along the curbs.
    let mut taken: Vec<(i64, f32, f32)> = Vec::new();
    let mut place_car =
        |b: &mut Builder, rng: &mut ChaCha8Rng, slot: i64, x_m: f32, rear_m: f32, yaw: f32| {
            let length_m = rng.gen_range(3.8..4.8);
            let centre = rear_m + 0.5 * length_m;
            if taken.iter().any(|&(s, c, l)| s == slot && (c - centre).abs() < 0.5 * (l + length_m) + 1.5) {
                return;
            }
            if b.object(car(rng, v3(x_m, height_m, centre), yaw, length_m)) {
                taken.push((slot, centre, length_m));
            }
        };
    if rng.gen_bool(0.5) {
        let rear = log_uniform(rng, b.z_min_m / b.scale * 1.05, 6.0_f32.max(b.z_min_m / b.scale * 1.2));
        let yaw = rng.gen_range(-0.03..0.03);
        place_car(&mut b, rng, i64::from(own_lane), lane_x(own_lane), rear, yaw);
    }
    for _ in 0..rng.gen_range(1..=5) {
        let lane = rng.gen_range(0..lanes);
        let oncoming = 2 * lane + 1 < lanes;
        let yaw = if oncoming { PI } else { 0.0 } + rng.gen_range(-0.03..0.03);
        let rear = log_uniform(rng, 6.0, 70.0);
        place_car(&mut b, rng, i64::from(lane), lane_x(lane), rear, yaw);
    }
    for _ in 0..rng.gen_range(0..=6) {
        let side = if rng.gen_bool(0.5) { -1.0 } else { 1.0 };
        let x_m = road_x + side * (half_road_m - 1.1);
        let yaw = if rng.gen_bool(0.5) { PI } else { 0.0 } + rng.gen_range(-0.05..0.05);
        let rear = rng.gen_range(2.5..60.0);
        place_car(&mut b, rng, -1 - i64::from(side > 0.0), x_m, rear, yaw);
    }
    for _ in 0..rng.gen_range(2..=8) {
        let k = usize::from(rng.gen_bool(0.5));
        let side = if k == 0 { -1.0 } else { 1.0 };
        let x_m = road_x + side * (half_road_m + rng.gen_range(0.3..sidewalks[k] - 0.2));
        let foot = v3(x_m, height_m - curb_m, log_uniform(rng, 3.0, 80.0));
        b.object(pole(rng, cfg, foot));
    }
    let tint = 0.06;
    let lighting = Lighting {
        direction: v3(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..-0.3), rng.gen_range(-1.0..0.7))
            .normalized(),
        ambient: rng.gen_range(0.3..0.5),
        diffuse: rng.gen_range(0.45..0.8),
        colour: v3(1.0 + rng.gen_range(-tint..tint), 1.0, 1.0 + rng.gen_range(-tint..tint)),
        position: None,
        size: 0.0,
    };
    b.finish(lighting)
}

// ── Close-ups ────────────────────────────────────────────────────────────────────────────────

fn closeup(cfg: &SynthConfig, cam: &Camera, rng: &mut ChaCha8Rng) -> Scene {
    let fb = cam.fb();
    let identity = Frame { axes: [v3(1.0, 0.0, 0.0), v3(0.0, 1.0, 0.0), v3(0.0, 0.0, 1.0)] };
    let mut b = Builder::new(cfg, cam, identity);
    let (d_min, d_max) = (0.5 * cfg.max_disp, 0.88 * cfg.max_disp);
    let background = slanted_background(cam, rng, d_min, d_max, cfg.max_disp);
    let look = random_material(rng, cfg, fb / d_max * 2.0);
    b.background(background, look, None);
    let (w, h) = (cam.width as f32, cam.height as f32);
    let n = rng.gen_range((cfg.min_objects / 3).max(3)..=(cfg.max_objects / 3).max(4));
    for _ in 0..n {
        let z = fb / log_uniform(rng, 0.6 * cfg.max_disp, 0.95 * cfg.max_disp);
        // Centres well past the border: objects cut by it are common.
        let (u, v) = (rng.gen_range(-0.25 * w..1.25 * w), rng.gen_range(-0.25 * h..1.25 * h));
        let centre = cam.ray(u, v) * z;
        let size_m = w * log_uniform(rng, 0.12, 0.7) * z / cam.focal_px;
        let frame = Frame::from_euler(
            rng.gen_range(-1.2..1.2),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(0.0..2.0 * PI),
        );
        let shape = match rng.gen_range(0..100) {
            // Slanted planes, strongly slanted at times.
            0..=54 => {
                let (a, bb) = (0.5 * size_m, 0.5 * size_m * rng.gen_range(0.3..1.0));
                Shape::Plane { origin: centre, frame, outline: random_outline(rng, a, bb) }
            }
            55..=79 => {
                let mut half = || 0.5 * size_m * rng.gen_range(0.3..1.0);
                Shape::Cuboid { centre, frame, half: v3(half(), half(), half()) }
            }
            _ => {
                let (radius, height) =
                    (0.5 * size_m * rng.gen_range(0.15..0.5), size_m * rng.gen_range(0.5..1.5));
                Shape::Cylinder { base: centre - frame.axes[2] * (0.5 * height), frame, radius, height }
            }
        };
        // As in the default scenes: scaled about the camera in front of the nearest depth.
        let Some(near_m) =
            shape.bounding_corners().map(|c| c.iter().map(|p| p.z).fold(f32::INFINITY, f32::min))
        else {
            continue;
        };
        if near_m <= 0.0 {
            continue;
        }
        let shape =
            if near_m < b.z_min_m { shape.scaled_about_origin(b.z_min_m / near_m * 1.001) } else { shape };
        let look = random_material(rng, cfg, size_m);
        b.object(vec![(shape, look, None)]);
    }
    b.finish(random_lighting(rng))
}
