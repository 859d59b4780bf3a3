//! Shading beyond ambient + two-sided diffuse (tracker issue 37), each behind its own switch:
//! cast shadows with a soft penumbra (a few shadow rays toward jittered points of an area light;
//! a shadowed surface keeps the ambient term) and Blinn–Phong highlights of per-surface
//! glossiness. Highlights depend on the view direction, so they differ between the two views:
//! the matching cost must learn to ignore them, as on glossy car windows and furniture.

use super::geometry::{v3, SurfaceHit, V3};
use super::scene::{log_uniform, Lighting, Scene};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The shading switches of [`super::SynthConfig`]; both off renders as before they existed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct Shading {
    /// Cast shadows: a surface lit from behind, or whose rays toward the light (8 jittered over
    /// the light's size, for a penumbra) meet another surface, keeps only the ambient term
    /// (partly, in the penumbra). Diffuse becomes one-sided.
    pub shadows: bool,
    /// Blinn–Phong highlights on glossy surfaces (car windows and paint, varnished furniture,
    /// about 30 % of the other objects), different in the two views.
    pub specular: bool,
}

impl Shading {
    /// Whether any switch is on.
    pub fn any(&self) -> bool {
        self.shadows || self.specular
    }

    /// Whether both switches are off (manifests leave the default out, as earlier versions
    /// wrote them).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// Specular response of a surface: `strength · (n·h)^exponent`, white (dielectric) highlights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Gloss {
    /// Peak reflectance of the highlight (times the light's diffuse intensity).
    pub strength: f32,
    /// Blinn–Phong exponent: 10 is a broad sheen, 300 a sharp glint.
    pub exponent: f32,
}

impl Gloss {
    /// No highlight.
    pub const MATTE: Gloss = Gloss { strength: 0.0, exponent: 1.0 };

    /// A random gloss with `strength` and `exponent` drawn from the given ranges (log-uniform
    /// exponent).
    pub fn random(rng: &mut ChaCha8Rng, strength: (f32, f32), exponent: (f32, f32)) -> Gloss {
        Gloss {
            strength: rng.gen_range(strength.0..strength.1),
            exponent: log_uniform(rng, exponent.0, exponent.1),
        }
    }
}

/// Draws what the shading switches need and the scene builder left open (glossiness of surfaces
/// without one, the light's size) from `rng`, a generator of its own: the scene's geometry and
/// the rest of the pair stay those of the same pair without the switches.
pub(crate) fn dress(scene: &mut Scene, shading: &Shading, rng: &mut ChaCha8Rng) {
    if shading.specular {
        for o in &mut scene.objects {
            if o.gloss.is_none() {
                o.gloss = Some(if rng.gen_bool(0.3) {
                    Gloss::random(rng, (0.15, 0.7), (8.0, 200.0))
                } else {
                    Gloss::MATTE
                });
            }
        }
    }
    if shading.shadows && scene.lighting.size <= 0.0 {
        // Sun-like to overcast-like: 0.3°–2.3° of angular radius.
        scene.lighting.size = rng.gen_range(0.005..0.04);
    }
}

/// Points of the unit disk (a Vogel spiral) the shadow rays aim at on the light: a fixed
/// pattern, so that a surface point is shaded alike in both views.
const SHADOW_SAMPLES: [(f32, f32); 8] = [
    // (√((k + ½) / 8) cos kψ, √((k + ½) / 8) sin kψ), ψ the golden angle.
    (0.2500, 0.0000),
    (-0.3193, 0.2925),
    (0.0489, -0.5569),
    (0.4024, 0.5249),
    (-0.7385, -0.1306),
    (0.6996, -0.4450),
    (-0.2340, 0.8705),
    (-0.4463, -0.8593),
];

/// A bounding sphere of consecutive objects of one label (a table's top and legs), and of each.
struct Group {
    centre: V3,
    radius: f32,
    members: Vec<(u16, V3, f32)>,
}

/// The scene's light as the renderer uses it: switches, light and the occluders of its shadow
/// rays (bounded surfaces only: the unbounded ones are backgrounds, room walls and roads, which
/// cannot stand between a visible surface and a light on the cameras' side).
pub(crate) struct LightModel {
    shading: Shading,
    lighting: Lighting,
    groups: Vec<Group>,
}

impl LightModel {
    pub fn new(scene: &Scene, shading: Shading) -> Self {
        let mut groups: Vec<(u8, Group)> = Vec::new();
        if shading.shadows {
            for (i, o) in scene.objects.iter().enumerate() {
                let Some((c, r)) = o.shape.bounding_sphere() else { continue };
                let member = (i as u16, c, r);
                match groups.last_mut() {
                    Some((label, g)) if *label == o.label && o.label != 0 => g.members.push(member),
                    _ => groups.push((o.label, Group { centre: c, radius: r, members: vec![member] })),
                }
            }
        }
        let groups = groups
            .into_iter()
            .map(|(_, mut g)| {
                let n = g.members.len() as f32;
                g.centre = g.members.iter().fold(V3::default(), |a, m| a + m.1) * (1.0 / n);
                g.radius = g.members.iter().map(|m| (m.1 - g.centre).norm() + m.2).fold(0.0, f32::max);
                g
            })
            .collect();
        Self { shading, lighting: scene.lighting, groups }
    }

    /// Whether shading is today's ambient + two-sided diffuse from a directional light.
    #[inline]
    pub fn is_plain(&self) -> bool {
        !self.shading.any() && self.lighting.position.is_none()
    }

    /// Radiance of a surface point `point` of object `obj` (hit by the ray `dir` from a camera)
    /// of albedo `base` (already times the light's colour).
    pub fn shade(&self, scene: &Scene, obj: u16, hit: &SurfaceHit, point: V3, dir: V3, base: V3) -> V3 {
        let l = &self.lighting;
        let (to_light, dist_m) = match l.position {
            None => (l.direction.normalized(), f32::INFINITY),
            Some(p) => ((p - point).normalized(), (p - point).norm()),
        };
        let to_eye = -dir.normalized();
        // The side of the surface the camera sees (both cameras see the same side, but for
        // planes through the baseline).
        let n = if hit.normal.dot(to_eye) >= 0.0 { hit.normal } else { -hit.normal };
        let cos_l = n.dot(to_light);
        let (cos_diffuse, lit) = if self.shading.shadows {
            if cos_l <= 0.0 {
                (0.0, 0.0)
            } else {
                (cos_l, self.visibility(scene, obj, point, to_light, dist_m))
            }
        } else {
            (cos_l.abs(), 1.0)
        };
        let mut c = base * (l.ambient + l.diffuse * lit * cos_diffuse);
        if self.shading.specular && cos_l > 0.0 && lit > 0.0 {
            let g = scene.objects[obj as usize].gloss.unwrap_or(Gloss::MATTE);
            if g.strength > 0.0 {
                let h = (to_light + to_eye).normalized();
                let spec = g.strength * l.diffuse * lit * n.dot(h).max(0.0).powf(g.exponent);
                c = c + l.colour * spec;
            }
        }
        c
    }

    /// Fraction of the light seen from `point` of object `obj`: shadow rays toward
    /// [`SHADOW_SAMPLES`] on the light, against the occluders within the light's cone.
    fn visibility(&self, scene: &Scene, obj: u16, point: V3, to_light: V3, dist_m: f32) -> f32 {
        let l = &self.lighting;
        // Angular radius of the light seen from the point.
        let spread = match l.position {
            None => l.size,
            Some(_) => l.size / dist_m.max(1e-3),
        };
        let in_cone = |c: V3, r: f32| {
            let rel = c - point;
            let along = rel.dot(to_light);
            if along < -r || along - r > dist_m {
                return false;
            }
            let reach = r + spread * along.max(0.0) + 1e-3;
            rel.dot(rel) - along * along <= reach * reach
        };
        let mut candidates: Vec<u16> = Vec::new();
        for g in &self.groups {
            if !in_cone(g.centre, g.radius) {
                continue;
            }
            for &(i, c, r) in &g.members {
                if i != obj && in_cone(c, r) {
                    candidates.push(i);
                }
            }
        }
        if candidates.is_empty() {
            return 1.0;
        }
        // Objects are convex, so a point on the lit side of `obj` cannot shadow itself.
        let blocked = |d: V3, limit: f32| {
            candidates
                .iter()
                .any(|&i| scene.objects[i as usize].shape.intersect(point, d).is_some_and(|h| h.t < limit))
        };
        if spread <= 0.0 {
            return if blocked(to_light, dist_m) { 0.0 } else { 1.0 };
        }
        let helper = if to_light.x.abs() < 0.9 { v3(1.0, 0.0, 0.0) } else { v3(0.0, 1.0, 0.0) };
        let e1 = to_light.cross(helper).normalized();
        let e2 = to_light.cross(e1);
        let mut seen = 0usize;
        for (jx, jy) in SHADOW_SAMPLES {
            let (d, limit) = match l.position {
                None => ((to_light + (e1 * jx + e2 * jy) * spread).normalized(), f32::INFINITY),
                Some(p) => {
                    let to = p + (e1 * jx + e2 * jy) * l.size - point;
                    (to.normalized(), to.norm())
                }
            };
            seen += usize::from(!blocked(d, limit));
        }
        seen as f32 / SHADOW_SAMPLES.len() as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::geometry::{Frame, Outline, Shape};
    use crate::synth::render::{render_view, View, ViewImage};
    use crate::synth::scene::{Camera, Object};
    use crate::synth::texture::{Material, Pattern};

    fn camera() -> Camera {
        Camera { width: 128, height: 96, focal_px: 100.0, cx_px: 63.5, cy_px: 47.5, baseline_m: 0.5 }
    }

    /// Grey noise between `lo` and `hi` (equal: a plain grey), a few metres per cycle.
    fn grey(lo: f32, hi: f32) -> Material {
        Material {
            pattern: Pattern::Noise { octaves: 2 },
            palette: [v3(lo, lo, lo), v3(0.5 * (lo + hi), 0.5 * (lo + hi), 0.5 * (lo + hi)), v3(hi, hi, hi)],
            freq: 0.3,
            rot: (1.0, 0.0),
            offset: (0.0, 0.0),
            seed: 7,
        }
    }

    fn lighting(direction: V3, size: f32) -> Lighting {
        Lighting { direction, ambient: 0.4, diffuse: 0.5, colour: v3(1.0, 1.0, 1.0), position: None, size }
    }

    fn render(scene: &Scene, origin_x: f32, shading: Shading) -> ViewImage {
        let cam = camera();
        let view = View::new(scene, &cam, origin_x);
        render_view(scene, &cam, &view, 2, &LightModel::new(scene, shading))
    }

    fn grey_at(img: &ViewImage, x: usize, y: usize) -> f32 {
        img.radiance[y * 128 + x]
    }

    /// A plain ground 1.5 m below the cameras and a box floating above it at 8 m, lit from
    /// straight above.
    fn shadow_scene(size: f32) -> Scene {
        let id = Frame::from_euler(0.0, 0.0, 0.0);
        let ground_frame = Frame { axes: [v3(1.0, 0.0, 0.0), v3(0.0, 0.0, 1.0), v3(0.0, 1.0, 0.0)] };
        let ground =
            Shape::Plane { origin: v3(0.0, 1.5, 0.0), frame: ground_frame, outline: Outline::Infinite };
        let block = Shape::Cuboid { centre: v3(0.0, 0.5, 8.0), frame: id, half: v3(0.5, 0.3, 0.5) };
        Scene {
            objects: vec![Object::new(ground, grey(0.5, 0.5), 0), Object::new(block, grey(0.3, 0.6), 1)],
            lighting: lighting(v3(0.0, -1.0, 0.0), size),
        }
    }

    #[test]
    fn shadows_darken_by_the_ambient_ratio() {
        let cam = camera();
        let (x_shadow, y) = cam.project(v3(0.0, 1.5, 8.0), 0.0).unwrap();
        let (x_lit, _) = cam.project(v3(2.5, 1.5, 8.0), 0.0).unwrap();
        let (xs, xl, y) = (x_shadow.round() as usize, x_lit.round() as usize, y.round() as usize);
        let on = Shading { shadows: true, specular: false };
        let hard = render(&shadow_scene(0.0), 0.0, on);
        let ratio = grey_at(&hard, xs, y) / grey_at(&hard, xl, y);
        // Shadow: ambient only; lit: ambient + diffuse · (n · l = 1).
        assert!((ratio - 0.4 / 0.9).abs() < 1e-3, "shadowed / lit {ratio}");
        let off = render(&shadow_scene(0.0), 0.0, Shading::default());
        assert!((grey_at(&off, xs, y) / grey_at(&off, xl, y) - 1.0).abs() < 1e-4);
        // A large light: the row through the shadow passes through values in between (penumbra),
        // while the umbra stays at the ambient ratio.
        let soft = render(&shadow_scene(0.2), 0.0, on);
        let lit = grey_at(&soft, xl, y);
        let between = (xs..xl).filter(|&x| (0.5..0.95).contains(&(grey_at(&soft, x, y) / lit))).count();
        assert!(between >= 2, "{between} penumbra pixels");
        assert!((grey_at(&soft, xs, y) / lit - 0.4 / 0.9).abs() < 1e-3);
    }

    /// A textured glossy wall facing the cameras at 5 m (disparity exactly 10 px), lit from above
    /// and behind the cameras: the mirror direction lands about 30 rows above the centre.
    fn glossy_wall() -> Scene {
        let wall = Shape::Plane {
            origin: v3(0.0, 0.0, 5.0),
            frame: Frame::from_euler(0.0, 0.0, 0.0),
            outline: Outline::Infinite,
        };
        let mut o = Object::new(wall, grey(0.3, 0.7), 0);
        o.gloss = Some(Gloss { strength: 1.0, exponent: 60.0 });
        Scene { objects: vec![o], lighting: lighting(v3(0.0, -0.3, -1.0).normalized(), 0.0) }
    }

    /// Largest difference between the left view and the right view shifted by the truth (10 px),
    /// and the row where it is.
    fn warp_difference(shading: Shading) -> (f32, usize) {
        let scene = glossy_wall();
        let (left, right) = (render(&scene, 0.0, shading), render(&scene, 0.5, shading));
        let mut worst = (0.0f32, 0);
        for y in 0..96 {
            for x in 10..128 {
                let d = (grey_at(&left, x, y) - grey_at(&right, x - 10, y)).abs();
                if d > worst.0 {
                    worst = (d, y);
                }
            }
        }
        worst
    }

    #[test]
    fn highlights_differ_between_the_views_and_diffuse_matches_after_warping() {
        let (diffuse, _) = warp_difference(Shading::default());
        assert!(diffuse < 1e-3, "diffuse-only views differ by {diffuse}");
        let (specular, row) = warp_difference(Shading { shadows: false, specular: true });
        assert!(specular > 0.05, "specular views differ by only {specular}");
        assert!((5..35).contains(&row), "largest difference at row {row}, not at the highlight");
        // The highlight is where Blinn–Phong puts it: brighter than diffuse there.
        let lit = render(&glossy_wall(), 0.0, Shading { shadows: false, specular: true });
        let plain = render(&glossy_wall(), 0.0, Shading::default());
        assert!(grey_at(&lit, 64, 18) > grey_at(&plain, 64, 18) + 0.2);
        assert!((grey_at(&lit, 64, 90) - grey_at(&plain, 64, 90)).abs() < 0.05);
    }
}
