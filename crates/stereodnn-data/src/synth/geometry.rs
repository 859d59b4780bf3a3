//! Vectors, rotations and the ray–surface intersections of the synthetic scenes.
//!
//! Camera frame (metres): x right, y down, z forward; the left camera sits at the origin, the
//! right one at `(baseline_m, 0, 0)`. Rays are `origin + t · dir` with `dir.z = 1`, so the ray
//! parameter of a hit *is* its depth `z`.

use std::ops::{Add, Mul, Neg, Sub};

/// A 3-vector of `f32`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct V3 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

pub(crate) const fn v3(x: f32, y: f32, z: f32) -> V3 {
    V3 { x, y, z }
}

impl V3 {
    #[inline]
    pub fn dot(self, o: V3) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    #[inline]
    pub fn cross(self, o: V3) -> V3 {
        v3(self.y * o.z - self.z * o.y, self.z * o.x - self.x * o.z, self.x * o.y - self.y * o.x)
    }
    #[inline]
    pub fn norm(self) -> f32 {
        self.dot(self).sqrt()
    }
    #[inline]
    pub fn normalized(self) -> V3 {
        let n = self.norm();
        if n > 0.0 {
            self * (1.0 / n)
        } else {
            self
        }
    }
    #[inline]
    pub fn hadamard(self, o: V3) -> V3 {
        v3(self.x * o.x, self.y * o.y, self.z * o.z)
    }
}

impl Add for V3 {
    type Output = V3;
    #[inline]
    fn add(self, o: V3) -> V3 {
        v3(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}
impl Sub for V3 {
    type Output = V3;
    #[inline]
    fn sub(self, o: V3) -> V3 {
        v3(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}
impl Mul<f32> for V3 {
    type Output = V3;
    #[inline]
    fn mul(self, k: f32) -> V3 {
        v3(self.x * k, self.y * k, self.z * k)
    }
}
impl Neg for V3 {
    type Output = V3;
    #[inline]
    fn neg(self) -> V3 {
        v3(-self.x, -self.y, -self.z)
    }
}

/// An orthonormal frame: `axes[0..3]` are the images of x, y, z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Frame {
    pub axes: [V3; 3],
}

impl Frame {
    /// `Ry(yaw) · Rx(pitch) · Rz(roll)` (angles in radians).
    pub fn from_euler(yaw: f32, pitch: f32, roll: f32) -> Self {
        let (sy, cy) = yaw.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let (sr, cr) = roll.sin_cos();
        let ry = |v: V3| v3(cy * v.x + sy * v.z, v.y, -sy * v.x + cy * v.z);
        let rx = |v: V3| v3(v.x, cp * v.y - sp * v.z, sp * v.y + cp * v.z);
        let rz = |v: V3| v3(cr * v.x - sr * v.y, sr * v.x + cr * v.y, v.z);
        let r = |v: V3| ry(rx(rz(v)));
        Self { axes: [r(v3(1.0, 0.0, 0.0)), r(v3(0.0, 1.0, 0.0)), r(v3(0.0, 0.0, 1.0))] }
    }

    /// World vector of local coordinates.
    #[inline]
    pub fn to_world(self, l: V3) -> V3 {
        self.axes[0] * l.x + self.axes[1] * l.y + self.axes[2] * l.z
    }

    /// Local coordinates of a world vector.
    #[inline]
    pub fn to_local(self, w: V3) -> V3 {
        v3(self.axes[0].dot(w), self.axes[1].dot(w), self.axes[2].dot(w))
    }
}

/// The 2D outline of a planar patch, in its in-plane coordinates `(s, q)` (metres).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Outline {
    /// The whole plane (backgrounds).
    Infinite,
    /// `|s| ≤ hw`, `|q| ≤ hh`.
    Rect { hw: f32, hh: f32 },
    /// `(s/a)² + (q/b)² ≤ 1`.
    Ellipse { a: f32, b: f32 },
    /// A triangle, vertices counter-clockwise.
    Triangle { p: [(f32, f32); 3] },
    /// A star-like blob: `r ≤ r0 · (1 + amp · cos(k·φ + phase))`.
    Star { r0: f32, amp: f32, k: f32, phase: f32 },
    /// A fence: vertical slats (period, width) inside a rectangle, plus two horizontal rails.
    Fence { hw: f32, hh: f32, period: f32, slat: f32, rail: f32 },
}

impl Outline {
    #[inline]
    pub fn contains(&self, s: f32, q: f32) -> bool {
        match *self {
            Outline::Infinite => true,
            Outline::Rect { hw, hh } => s.abs() <= hw && q.abs() <= hh,
            Outline::Ellipse { a, b } => (s / a) * (s / a) + (q / b) * (q / b) <= 1.0,
            Outline::Triangle { p } => {
                let edge = |a: (f32, f32), b: (f32, f32)| (b.0 - a.0) * (q - a.1) - (b.1 - a.1) * (s - a.0);
                edge(p[0], p[1]) >= 0.0 && edge(p[1], p[2]) >= 0.0 && edge(p[2], p[0]) >= 0.0
            }
            Outline::Star { r0, amp, k, phase } => {
                let r2 = s * s + q * q;
                let lim = r0 * (1.0 + amp * (k * q.atan2(s) + phase).cos());
                r2 <= lim * lim
            }
            Outline::Fence { hw, hh, period, slat, rail } => {
                if s.abs() > hw || q.abs() > hh {
                    return false;
                }
                let ph = (s + hw) / period;
                let on_slat = ph - ph.floor() < slat / period;
                let on_rail = (q + hh * 0.55).abs() < rail || (q - hh * 0.55).abs() < rail;
                on_slat || on_rail
            }
        }
    }

    /// Half extents of a bounding rectangle, `None` for the infinite plane.
    pub fn half_extent(&self) -> Option<(f32, f32)> {
        match *self {
            Outline::Infinite => None,
            Outline::Rect { hw, hh } | Outline::Fence { hw, hh, .. } => Some((hw, hh)),
            Outline::Ellipse { a, b } => Some((a, b)),
            Outline::Triangle { p } => {
                let hw = p.iter().map(|v| v.0.abs()).fold(0.0, f32::max);
                let hh = p.iter().map(|v| v.1.abs()).fold(0.0, f32::max);
                Some((hw, hh))
            }
            Outline::Star { r0, amp, .. } => Some((r0 * (1.0 + amp), r0 * (1.0 + amp))),
        }
    }
}

/// A surface of the scene.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Shape {
    /// A planar patch through `origin`, in-plane axes `frame.axes[0..2]`, normal `frame.axes[2]`.
    Plane { origin: V3, frame: Frame, outline: Outline },
    /// A box centred at `centre`, edges along `frame`, half sizes `half`.
    Cuboid { centre: V3, frame: Frame, half: V3 },
    /// A capped cylinder from `base` along `frame.axes[2]` over `height`, of `radius`.
    Cylinder { base: V3, frame: Frame, radius: f32, height: f32 },
}

/// Where a ray meets a surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SurfaceHit {
    /// Ray parameter = depth z of the hit (rays have `dir.z = 1`).
    pub t: f32,
    /// Which face (boxes: 0..6, cylinders: 0 side, 1/2 caps).
    pub face: u8,
    /// Surface coordinates for texturing, metres.
    pub s: f32,
    /// Second surface coordinate, metres.
    pub q: f32,
    /// Unit normal (either side).
    pub normal: V3,
}

/// Nearest distance a surface may be at.
pub(crate) const T_NEAR: f32 = 0.05;

impl Shape {
    /// Nearest hit with `t > T_NEAR`, or `None`.
    #[inline]
    pub fn intersect(&self, o: V3, d: V3) -> Option<SurfaceHit> {
        match self {
            Shape::Plane { origin, frame, outline } => {
                let n = frame.axes[2];
                let denom = n.dot(d);
                if denom.abs() < 1e-12 {
                    return None;
                }
                let t = n.dot(*origin - o) / denom;
                if t <= T_NEAR {
                    return None;
                }
                let rel = o + d * t - *origin;
                let s = frame.axes[0].dot(rel);
                let q = frame.axes[1].dot(rel);
                outline.contains(s, q).then_some(SurfaceHit { t, face: 0, s, q, normal: n })
            }
            Shape::Cuboid { centre, frame, half } => {
                let lo = frame.to_local(o - *centre);
                let ld = frame.to_local(d);
                let (mut tmin, mut tmax, mut axis) = (f32::NEG_INFINITY, f32::INFINITY, 0usize);
                let (los, lds, hs) = ([lo.x, lo.y, lo.z], [ld.x, ld.y, ld.z], [half.x, half.y, half.z]);
                for k in 0..3 {
                    if lds[k].abs() < 1e-12 {
                        if los[k].abs() > hs[k] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / lds[k];
                    let mut t0 = (-hs[k] - los[k]) * inv;
                    let mut t1 = (hs[k] - los[k]) * inv;
                    if t0 > t1 {
                        std::mem::swap(&mut t0, &mut t1);
                    }
                    if t0 > tmin {
                        tmin = t0;
                        axis = k;
                    }
                    tmax = tmax.min(t1);
                    if tmin > tmax {
                        return None;
                    }
                }
                if tmin <= T_NEAR {
                    return None;
                }
                let p = [los[0] + lds[0] * tmin, los[1] + lds[1] * tmin, los[2] + lds[2] * tmin];
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                let face = (2 * axis + usize::from(p[axis] > 0.0)) as u8;
                Some(SurfaceHit { t: tmin, face, s: p[a], q: p[b], normal: frame.axes[axis] })
            }
            Shape::Cylinder { base, frame, radius, height } => {
                let lo = frame.to_local(o - *base);
                let ld = frame.to_local(d);
                let mut best: Option<SurfaceHit> = None;
                let a = ld.x * ld.x + ld.y * ld.y;
                if a > 1e-12 {
                    let b = lo.x * ld.x + lo.y * ld.y;
                    let c = lo.x * lo.x + lo.y * lo.y - radius * radius;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        let h = lo.z + ld.z * t;
                        if t > T_NEAR && (0.0..=*height).contains(&h) {
                            let (px, py) = (lo.x + ld.x * t, lo.y + ld.y * t);
                            let normal = frame.to_world(v3(px, py, 0.0) * (1.0 / radius));
                            let s = py.atan2(px) * radius;
                            best = Some(SurfaceHit { t, face: 0, s, q: h, normal });
                        }
                    }
                }
                if ld.z.abs() > 1e-12 {
                    for (face, h) in [(1u8, 0.0f32), (2u8, *height)] {
                        let t = (h - lo.z) / ld.z;
                        if t > T_NEAR && best.is_none_or(|b| t < b.t) {
                            let (px, py) = (lo.x + ld.x * t, lo.y + ld.y * t);
                            if px * px + py * py <= radius * radius {
                                best = Some(SurfaceHit { t, face, s: px, q: py, normal: frame.axes[2] });
                            }
                        }
                    }
                }
                best
            }
        }
    }

    /// Corners of a bounding box (world), `None` for unbounded surfaces.
    pub fn bounding_corners(&self) -> Option<Vec<V3>> {
        let corners = |c: V3, f: &Frame, h: V3| {
            let mut out = Vec::with_capacity(8);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    for sz in [-1.0, 1.0] {
                        out.push(c + f.to_world(v3(sx * h.x, sy * h.y, sz * h.z)));
                    }
                }
            }
            out
        };
        match self {
            Shape::Plane { origin, frame, outline } => {
                let (hw, hh) = outline.half_extent()?;
                Some(corners(*origin, frame, v3(hw, hh, 0.0)))
            }
            Shape::Cuboid { centre, frame, half } => Some(corners(*centre, frame, *half)),
            Shape::Cylinder { base, frame, radius, height } => {
                let c = *base + frame.axes[2] * (height * 0.5);
                Some(corners(c, frame, v3(*radius, *radius, height * 0.5)))
            }
        }
    }

    /// A sphere `(centre, radius)` around the surface, `None` for unbounded surfaces (the shadow
    /// rays' cheap rejection test).
    pub fn bounding_sphere(&self) -> Option<(V3, f32)> {
        let corners = self.bounding_corners()?;
        let centre = corners.iter().fold(V3::default(), |a, c| a + *c) * (1.0 / corners.len() as f32);
        let radius = corners.iter().map(|c| (*c - centre).norm()).fold(0.0, f32::max);
        Some((centre, radius))
    }

    /// The same surface turned by `r` about the camera centre (the origin): a scene built in a
    /// level frame (a room, a street) seen by a tilted camera.
    pub fn rotated(&self, r: Frame) -> Shape {
        let turn = |f: &Frame| Frame { axes: f.axes.map(|a| r.to_world(a)) };
        match self {
            Shape::Plane { origin, frame, outline } => {
                Shape::Plane { origin: r.to_world(*origin), frame: turn(frame), outline: outline.clone() }
            }
            Shape::Cuboid { centre, frame, half } => {
                Shape::Cuboid { centre: r.to_world(*centre), frame: turn(frame), half: *half }
            }
            Shape::Cylinder { base, frame, radius, height } => Shape::Cylinder {
                base: r.to_world(*base),
                frame: turn(frame),
                radius: *radius,
                height: *height,
            },
        }
    }

    /// The same surface scaled by `k` about the camera centre (the origin): its image in the
    /// left camera does not change, every depth is multiplied by `k`.
    pub fn scaled_about_origin(&self, k: f32) -> Shape {
        let scale_outline = |o: &Outline| match *o {
            Outline::Infinite => Outline::Infinite,
            Outline::Rect { hw, hh } => Outline::Rect { hw: hw * k, hh: hh * k },
            Outline::Ellipse { a, b } => Outline::Ellipse { a: a * k, b: b * k },
            Outline::Triangle { p } => Outline::Triangle { p: p.map(|(x, y)| (x * k, y * k)) },
            Outline::Star { r0, amp, k: kk, phase } => Outline::Star { r0: r0 * k, amp, k: kk, phase },
            Outline::Fence { hw, hh, period, slat, rail } => {
                Outline::Fence { hw: hw * k, hh: hh * k, period: period * k, slat: slat * k, rail: rail * k }
            }
        };
        match self {
            Shape::Plane { origin, frame, outline } => {
                Shape::Plane { origin: *origin * k, frame: *frame, outline: scale_outline(outline) }
            }
            Shape::Cuboid { centre, frame, half } => {
                Shape::Cuboid { centre: *centre * k, frame: *frame, half: *half * k }
            }
            Shape::Cylinder { base, frame, radius, height } => {
                Shape::Cylinder { base: *base * k, frame: *frame, radius: radius * k, height: height * k }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_is_orthonormal() {
        let f = Frame::from_euler(0.7, -0.3, 1.9);
        for i in 0..3 {
            assert!((f.axes[i].norm() - 1.0).abs() < 1e-5);
            for j in 0..i {
                assert!(f.axes[i].dot(f.axes[j]).abs() < 1e-5);
            }
        }
        let l = v3(0.3, -1.2, 2.0);
        let back = f.to_local(f.to_world(l));
        assert!((back - l).norm() < 1e-5);
    }

    #[test]
    fn plane_box_and_cylinder_hits_agree_with_hand_computation() {
        let o = V3::default();
        let id = Frame::from_euler(0.0, 0.0, 0.0);
        // Fronto-parallel rectangle at z = 5.
        let plane = Shape::Plane {
            origin: v3(0.0, 0.0, 5.0),
            frame: id,
            outline: Outline::Rect { hw: 1.0, hh: 1.0 },
        };
        let h = plane.intersect(o, v3(0.1, -0.1, 1.0)).unwrap();
        assert!((h.t - 5.0).abs() < 1e-5 && (h.s - 0.5).abs() < 1e-5 && (h.q + 0.5).abs() < 1e-5);
        assert!(plane.intersect(o, v3(0.3, 0.0, 1.0)).is_none()); // s = 1.5 outside
                                                                  // Unit box centred at z = 4: front face at z = 3.
        let cube = Shape::Cuboid { centre: v3(0.0, 0.0, 4.0), frame: id, half: v3(1.0, 1.0, 1.0) };
        let h = cube.intersect(o, v3(0.1, 0.0, 1.0)).unwrap();
        assert!((h.t - 3.0).abs() < 1e-5, "{h:?}");
        assert_eq!(h.face, 4);
        // Vertical pole (axis along y) of radius 0.5 at z = 10: front surface at z = 9.5.
        let pole_frame = Frame { axes: [v3(1.0, 0.0, 0.0), v3(0.0, 0.0, 1.0), v3(0.0, 1.0, 0.0)] };
        let pole = Shape::Cylinder { base: v3(0.0, -2.0, 10.0), frame: pole_frame, radius: 0.5, height: 4.0 };
        let h = pole.intersect(o, v3(0.0, 0.0, 1.0)).unwrap();
        assert!((h.t - 9.5).abs() < 1e-4, "{h:?}");
        assert!(pole.intersect(o, v3(0.0, 0.3, 1.0)).is_none()); // y = 3 at z ≈ 10: above the top
                                                                 // Scaling about the origin keeps the image and scales depth.
        let far = cube.scaled_about_origin(2.0);
        assert!((far.intersect(o, v3(0.1, 0.0, 1.0)).unwrap().t - 6.0).abs() < 1e-4);
    }

    #[test]
    fn outlines() {
        assert!(Outline::Ellipse { a: 2.0, b: 1.0 }.contains(1.9, 0.0));
        assert!(!Outline::Ellipse { a: 2.0, b: 1.0 }.contains(0.0, 1.1));
        let tri = Outline::Triangle { p: [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)] };
        assert!(tri.contains(0.2, 0.2) && !tri.contains(0.8, 0.8));
        let fence = Outline::Fence { hw: 1.0, hh: 1.0, period: 0.5, slat: 0.1, rail: 0.05 };
        assert!(fence.contains(-0.95, 0.0) && !fence.contains(-0.7, 0.0) && fence.contains(-0.7, 0.55));
    }
}
