//! Ray casting of a scene into both cameras: supersampled radiance, per-pixel depth of the
//! nearest surface, visibility in the other view, and a simulated LIDAR scan.

use super::geometry::{v3, SurfaceHit, V3};
use super::scene::{Camera, Scene};
use super::shading::LightModel;
use super::LidarConfig;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Side of the square screen tiles objects are binned into, px.
const TILE: usize = 16;

/// For one camera: which objects may be hit in each screen tile.
pub(crate) struct View {
    pub origin_x: f32,
    tiles_x: usize,
    tiles_y: usize,
    lists: Vec<Vec<u16>>,
}

impl View {
    /// Bins the scene's objects by the screen rectangle of their bounding box.
    pub fn new(scene: &Scene, cam: &Camera, origin_x: f32) -> Self {
        let tiles_x = cam.width.div_ceil(TILE);
        let tiles_y = cam.height.div_ceil(TILE);
        let mut lists = vec![Vec::new(); tiles_x * tiles_y];
        for (i, obj) in scene.objects.iter().enumerate() {
            let rect = obj.shape.bounding_corners().and_then(|corners| {
                let mut r = (f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY);
                for c in corners {
                    let (u, v) = cam.project(c, origin_x)?;
                    r = (r.0.min(u), r.1.min(v), r.2.max(u), r.3.max(v));
                }
                Some(r)
            });
            let (tx0, ty0, tx1, ty1) = match rect {
                // Unbounded, or reaching behind the camera: every tile.
                None => (0, 0, tiles_x - 1, tiles_y - 1),
                Some((u0, v0, u1, v1)) => {
                    let to_tile = |p: f32, n: usize| -> Option<usize> {
                        let t = ((p + 0.5) / TILE as f32).floor();
                        (t >= 0.0).then(|| (t as usize).min(n - 1))
                    };
                    if u1 < -1.0 || v1 < -1.0 || u0 > cam.width as f32 || v0 > cam.height as f32 {
                        continue;
                    }
                    let tx0 = to_tile(u0 - 1.0, tiles_x).unwrap_or(0);
                    let ty0 = to_tile(v0 - 1.0, tiles_y).unwrap_or(0);
                    let tx1 = to_tile(u1 + 1.0, tiles_x).unwrap_or(0);
                    let ty1 = to_tile(v1 + 1.0, tiles_y).unwrap_or(0);
                    (tx0, ty0, tx1, ty1)
                }
            };
            for ty in ty0..=ty1 {
                for tx in tx0..=tx1 {
                    lists[ty * tiles_x + tx].push(i as u16);
                }
            }
        }
        Self { origin_x, tiles_x, tiles_y, lists }
    }

    /// The nearest surface along the ray through pixel coordinates `(u, v)` of this camera.
    #[inline]
    pub fn cast(&self, scene: &Scene, cam: &Camera, u: f32, v: f32) -> Option<(u16, SurfaceHit)> {
        let tx = (((u + 0.5) / TILE as f32).max(0.0) as usize).min(self.tiles_x - 1);
        let ty = (((v + 0.5) / TILE as f32).max(0.0) as usize).min(self.tiles_y - 1);
        let o = v3(self.origin_x, 0.0, 0.0);
        let d = cam.ray(u, v);
        let mut best: Option<(u16, SurfaceHit)> = None;
        for &i in &self.lists[ty * self.tiles_x + tx] {
            if let Some(hit) = scene.objects[i as usize].shape.intersect(o, d) {
                if best.is_none_or(|(_, b)| hit.t < b.t) {
                    best = Some((i, hit));
                }
            }
        }
        best
    }
}

/// What a camera sees.
pub(crate) struct ViewImage {
    /// Radiance `[3, H, W]`, before the camera's response.
    pub radiance: Vec<f32>,
    /// Depth of the nearest surface through each pixel centre, m (`INFINITY` if none).
    pub depth_m: Vec<f32>,
    /// Object index hit through each pixel centre (`u16::MAX` if none).
    pub object: Vec<u16>,
}

/// Radiance along the ray `dir` from the camera at `(origin_x, 0, 0)` that hit `obj` at `hit`.
#[inline]
fn shade(
    scene: &Scene,
    cam: &Camera,
    light: &LightModel,
    obj: u16,
    hit: &SurfaceHit,
    origin_x: f32,
    dir: V3,
) -> V3 {
    let o = &scene.objects[obj as usize];
    let dn = dir.norm();
    let cos_view = (hit.normal.dot(dir) / dn).abs().max(0.2);
    // World size of one pixel on the surface (stretched by obliquity).
    let footprint_m = hit.t * dn / (cam.focal_px * cos_view);
    let albedo = o.material.albedo(hit.s, hit.q, hit.face, footprint_m);
    let l = &scene.lighting;
    let base =
        v3(albedo.x.clamp(0.0, 1.0), albedo.y.clamp(0.0, 1.0), albedo.z.clamp(0.0, 1.0)).hadamard(l.colour);
    if light.is_plain() {
        let k = l.ambient + l.diffuse * hit.normal.dot(l.direction).abs();
        return base * k;
    }
    light.shade(scene, obj, hit, v3(origin_x, 0.0, 0.0) + dir * hit.t, dir, base)
}

/// Renders one camera, anti-aliased adaptively: a pixel whose centre ray hits the same surface
/// (object and face) as the centre rays of its four neighbours is shaded once at its centre
/// (textures are band-limited, so one sample is alias-free there); every other pixel — edges,
/// thin structures — is the box-filtered mean of `ss × ss` rays.
pub(crate) fn render_view(
    scene: &Scene,
    cam: &Camera,
    view: &View,
    ss: usize,
    light: &LightModel,
) -> ViewImage {
    let (w, h) = (cam.width, cam.height);
    let n = w * h;
    let mut radiance = vec![0.0f32; 3 * n];
    let mut depth_m = vec![f32::INFINITY; n];
    let mut object = vec![u16::MAX; n];
    let mut hits: Vec<Option<SurfaceHit>> = vec![None; n];
    let mut faces = vec![u8::MAX; n];
    for y in 0..h {
        for x in 0..w {
            if let Some((obj, hit)) = view.cast(scene, cam, x as f32, y as f32) {
                let p = y * w + x;
                depth_m[p] = hit.t;
                object[p] = obj;
                faces[p] = hit.face;
                hits[p] = Some(hit);
            }
        }
    }
    let ss = ss.max(1);
    let offsets: Vec<f32> = (0..ss).map(|k| (k as f32 + 0.5) / ss as f32 - 0.5).collect();
    let inv = 1.0 / (ss * ss) as f32;
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            let same = |q: usize| object[q] == object[p] && faces[q] == faces[p];
            let interior = (x == 0 || same(p - 1))
                && (x + 1 == w || same(p + 1))
                && (y == 0 || same(p - w))
                && (y + 1 == h || same(p + w));
            let colour = match (interior, hits[p]) {
                (true, Some(hit)) => {
                    shade(scene, cam, light, object[p], &hit, view.origin_x, cam.ray(x as f32, y as f32))
                }
                (true, None) => V3::default(),
                (false, _) => {
                    let mut acc = V3::default();
                    for oy in &offsets {
                        for ox in &offsets {
                            let (u, v) = (x as f32 + ox, y as f32 + oy);
                            if let Some((obj, hit)) = view.cast(scene, cam, u, v) {
                                acc = acc + shade(scene, cam, light, obj, &hit, view.origin_x, cam.ray(u, v));
                            }
                        }
                    }
                    acc * inv
                }
            };
            radiance[p] = colour.x;
            radiance[n + p] = colour.y;
            radiance[2 * n + p] = colour.z;
        }
    }
    ViewImage { radiance, depth_m, object }
}

/// Left pixels whose surface point (through the pixel centre) is visible from the right camera.
pub(crate) fn visible_in_other(
    scene: &Scene,
    cam: &Camera,
    depth_m: &[f32],
    origin_x: f32,
    other: &View,
) -> Vec<bool> {
    let (w, h) = (cam.width, cam.height);
    let mut out = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let z = depth_m[y * w + x];
            if !z.is_finite() {
                continue;
            }
            let p = cam.ray(x as f32, y as f32) * z + v3(origin_x, 0.0, 0.0);
            let Some((u, v)) = cam.project(p, other.origin_x) else { continue };
            if u < -0.5 || u > w as f32 - 0.5 {
                continue;
            }
            if let Some((_, hit)) = other.cast(scene, cam, u, v) {
                out[y * w + x] = hit.t >= z * (1.0 - 1e-3);
            }
        }
    }
    out
}

#[inline]
fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.gen_range(f32::EPSILON..1.0);
    let u2: f32 = rng.gen_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
}

/// The azimuth step (rad) that gives the wanted density, from the angular length of the beams
/// inside the image (beam k at elevation θ meets the image along
/// `v(u) = cy − tan θ · sqrt((u − cx)² + f²)`, i.e. at azimuth φ: `u = cx + f tan φ`,
/// `v = cy − f tan θ / cos φ`).
pub(crate) fn azimuth_step(cam: &Camera, lidar: &LidarConfig) -> f32 {
    let f = cam.focal_px;
    let phi_lo = ((-0.5 - cam.cx_px) / f).atan();
    let phi_hi = ((cam.width as f32 - 0.5 - cam.cx_px) / f).atan();
    let mut total = 0.0f32;
    for theta in lidar.elevations_rad() {
        let t = theta.tan();
        let room = if t > 0.0 { cam.cy_px + 0.5 } else { cam.height as f32 - 0.5 - cam.cy_px };
        let ratio = f * t.abs() / room;
        if ratio > 1.0 {
            continue;
        }
        let lim = ratio.acos();
        total += (phi_hi.min(lim) - phi_lo.max(-lim)).max(0.0);
    }
    let wanted = (lidar.density * (cam.width * cam.height) as f32 / (1.0 - lidar.dropout).max(0.01)).max(1.0);
    (total / wanted).max(1e-5)
}

/// A LIDAR scan from a sensor at the centre of the camera `view`, as sparse disparity of that
/// camera: range noise along the beam, random dropout, nearest point per pixel.
pub(crate) fn lidar_scan(
    scene: &Scene,
    cam: &Camera,
    view: &View,
    lidar: &LidarConfig,
    rng: &mut ChaCha8Rng,
) -> (Vec<f32>, Vec<bool>) {
    let (w, h) = (cam.width, cam.height);
    let mut disp = vec![0.0f32; w * h];
    let mut valid = vec![false; w * h];
    let step = azimuth_step(cam, lidar);
    let f = cam.focal_px;
    let phi_lo = ((-0.5 - cam.cx_px) / f).atan();
    let phi_hi = ((w as f32 - 0.5 - cam.cx_px) / f).atan();
    let fb = cam.fb();
    for theta in lidar.elevations_rad() {
        let tan_t = theta.tan();
        // Random phase per beam: real scans are not aligned across beams.
        let mut phi = phi_lo + rng.gen_range(0.0..step);
        while phi < phi_hi {
            let (u, v) = (cam.cx_px + f * phi.tan(), cam.cy_px - f * tan_t / phi.cos());
            phi += step;
            if !(v > -0.5 && v < h as f32 - 0.5) {
                continue;
            }
            let drop = rng.gen_bool(f64::from(lidar.dropout.clamp(0.0, 1.0)));
            let noise = gaussian(rng) * lidar.range_sigma_m;
            if drop {
                continue;
            }
            let Some((_, hit)) = view.cast(scene, cam, u, v) else { continue };
            let dir = cam.ray(u, v);
            let range = hit.t * dir.norm() + noise;
            let p = dir.normalized() * range.max(0.1) + v3(view.origin_x, 0.0, 0.0);
            let Some((pu, pv)) = cam.project(p, view.origin_x) else { continue };
            let (px, py) = (pu.round(), pv.round());
            if px < 0.0 || py < 0.0 || px >= w as f32 || py >= h as f32 {
                continue;
            }
            let i = py as usize * w + px as usize;
            let d = fb / p.z;
            // Nearest point per pixel.
            if !valid[i] || d > disp[i] {
                disp[i] = d;
                valid[i] = true;
            }
        }
    }
    (disp, valid)
}
