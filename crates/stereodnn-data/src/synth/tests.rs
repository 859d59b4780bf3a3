use super::*;

fn small() -> SynthConfig {
    SynthConfig { width: 128, height: 64, max_disp: 32.0, ..SynthConfig::default() }
}

/// [`crate::check::warp_mae`] over the pixels of `mask`.
pub(crate) fn warp_mae(s: &StereoSample, mask: &[bool]) -> (f64, usize) {
    crate::check::warp_mae(&s.left, &s.right, s.disp_left.as_ref().unwrap(), Some(mask)).unwrap()
}

#[test]
fn generate_is_deterministic_and_complete() {
    let cfg = small();
    let a = generate(&cfg, 5, 3).unwrap();
    let b = generate(&cfg, 5, 3).unwrap();
    assert_eq!(a, b);
    a.validate().unwrap();
    let c = generate(&cfg, 5, 4).unwrap();
    assert_ne!(a.left, c.left);
    assert_ne!(generate(&cfg, 6, 3).unwrap().left, a.left);
    assert_eq!(a.disp_left.as_ref().unwrap().valid_count(), 128 * 64);
    assert_eq!(a.disp_right.as_ref().unwrap().valid_count(), 128 * 64);
    assert_eq!(a.name, "000003_10");
}

#[test]
fn disparities_stay_in_range_and_lidar_is_sparse() {
    let cfg = small();
    let (mut min, mut max, mut dens, mut noc, mut obj) = (f32::INFINITY, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
    let k = 6;
    for i in 0..k {
        let s = generate(&cfg, 11, i).unwrap();
        for d in [s.disp_left.as_ref().unwrap(), s.disp_right.as_ref().unwrap()] {
            max = max.max(d.max_valid().unwrap());
            min = d.values_px().iter().cloned().fold(min, f32::min);
        }
        let n = (s.width() * s.height()) as f32;
        dens += s.lidar_left.as_ref().unwrap().valid_count() as f32 / n;
        noc += s.noc_mask.as_ref().unwrap().iter().filter(|v| **v).count() as f32 / n;
        obj += s.obj_map.as_ref().unwrap().iter().filter(|v| **v > 0).count() as f32 / n;
        // LIDAR points agree with the dense truth (range noise only, a few px at edges).
        let (lidar, dense) = (s.lidar_left.as_ref().unwrap(), s.disp_left.as_ref().unwrap());
        let mut close = 0usize;
        for y in 0..s.height() {
            for x in 0..s.width() {
                if let Some(l) = lidar.get(x, y) {
                    close += usize::from((l - dense.get(x, y).unwrap()).abs() < 0.5);
                }
            }
        }
        assert!(close as f32 >= 0.85 * lidar.valid_count() as f32, "{close} of {}", lidar.valid_count());
    }
    let kf = k as f32;
    assert!(max < cfg.max_disp, "max disparity {max}");
    assert!((0.5..3.0).contains(&min), "min disparity {min}");
    assert!((0.035..0.085).contains(&(dens / kf)), "LIDAR density {}", dens / kf);
    assert!((0.6..0.99).contains(&(noc / kf)), "noc fraction {}", noc / kf);
    assert!((0.1..0.95).contains(&(obj / kf)), "object fraction {}", obj / kf);
}

#[test]
fn right_disparity_is_consistent_with_left() {
    // A non-occluded left pixel x lands at x − d in the right view, whose disparity is d too.
    let s = generate(&small(), 21, 0).unwrap();
    let (dl, dr, noc) = (s.disp_left.unwrap(), s.disp_right.unwrap(), s.noc_mask.unwrap());
    let (mut ok, mut n) = (0, 0);
    for y in 0..64 {
        for x in 0..128 {
            if !noc[y * 128 + x] {
                continue;
            }
            let d = dl.get(x, y).unwrap();
            let xr = (x as f32 - d).round();
            if xr < 0.0 {
                continue;
            }
            n += 1;
            ok += usize::from((dr.get(xr as usize, y).unwrap() - d).abs() < 1.0);
        }
    }
    assert!(ok as f32 > 0.95 * n as f32, "{ok} of {n}");
}

#[test]
fn warping_the_right_image_with_the_truth_reproduces_the_left() {
    // Clean pairs (no camera mismatch, no noise): the photometric error on noc pixels is what
    // interpolation and anti-aliased edges leave, under 2 grey levels.
    let cfg = SynthConfig { width: 256, height: 128, max_disp: 48.0, ..SynthConfig::default() }.clean();
    let mut total = 0.0;
    let k = 4;
    for i in 0..k {
        let s = generate(&cfg, 3, i).unwrap();
        let noc = s.noc_mask.clone().unwrap();
        let (mae, n) = warp_mae(&s, &noc);
        assert!(n > 1000);
        total += mae;
        eprintln!("pair {i}: warp MAE on noc pixels {mae:.3} grey levels over {n} px");
        // Occluded pixels do not match: the check can fail.
        let occ: Vec<bool> = noc.iter().map(|v| !v).collect();
        let (mae_occ, n_occ) = warp_mae(&s, &occ);
        if n_occ > 200 {
            assert!(mae_occ > mae, "occluded {mae_occ} vs noc {mae}");
        }
    }
    let mean = total / k as f64;
    assert!(mean < 2.0, "warp MAE {mean:.3} grey levels");
    // A wrong disparity (off by 2 px) must fail the same check.
    let mut s = generate(&cfg, 3, 0).unwrap();
    let noc = s.noc_mask.clone().unwrap();
    s.disp_left.as_mut().unwrap().scale_values(1.0);
    let shifted: Vec<f32> = s.disp_left.as_ref().unwrap().values_px().iter().map(|d| d + 2.0).collect();
    s.disp_left = Some(DisparityMap::from_dense(256, 128, shifted).unwrap());
    assert!(warp_mae(&s, &noc).0 > 2.0 * mean);
}

/// Median of the left view's dense disparity over `k` pairs of `cfg`.
fn median_disparity(cfg: &SynthConfig, k: u64) -> f32 {
    let mut all: Vec<f32> = Vec::new();
    for i in 0..k {
        let s = generate(cfg, 21, i).unwrap();
        let d = s.disp_left.as_ref().unwrap();
        assert!(d.max_valid().unwrap() < cfg.max_disp);
        all.extend(d.values_px().iter().copied().filter(|v| v.is_finite()));
    }
    all.sort_by(f32::total_cmp);
    all[all.len() / 2]
}

#[test]
fn near_scenes_shift_disparities_up() {
    let far = small();
    let near = SynthConfig { near_probability: 1.0, ..small() };
    let (m_far, m_near) = (median_disparity(&far, 6), median_disparity(&near, 6));
    // Near scenes: background at 12–45 % of max_disp (3.8–14.4 px here), objects in front.
    assert!(m_near > 3.8 && m_near > 1.5 * m_far, "median disparity: near {m_near}, default {m_far}");
}

#[test]
fn near_probability_zero_keeps_the_default_stream() {
    let a = generate(&small(), 7, 2).unwrap();
    let b = generate(&SynthConfig { near_probability: 0.0, ..small() }, 7, 2).unwrap();
    assert_eq!(a, b);
}

/// Median over the objects of `cfg`'s scenes (labels covering ≥ 40 px of the left view) of
/// area / bounding-box diagonal²: about width / (2 · length) for a blade, 0.2–0.5 for a
/// compact shape.
fn median_compactness(cfg: &SynthConfig, k: u64) -> f32 {
    let mut ratios = Vec::new();
    for i in 0..k {
        let s = generate(cfg, 33, i).unwrap();
        let labels = s.obj_map.as_ref().unwrap();
        let w = s.width();
        let mut boxes = std::collections::HashMap::<u8, (usize, usize, usize, usize, usize)>::new();
        for (p, &l) in labels.iter().enumerate().filter(|(_, l)| **l != 0) {
            let (x, y) = (p % w, p / w);
            let b = boxes.entry(l).or_insert((x, x, y, y, 0));
            *b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y), b.4 + 1);
        }
        for (x0, x1, y0, y1, area) in boxes.into_values().filter(|b| b.4 >= 40) {
            let diag2 = ((x1 - x0 + 1).pow(2) + (y1 - y0 + 1).pow(2)) as f32;
            ratios.push(area as f32 / diag2);
        }
    }
    assert!(ratios.len() >= 10, "only {} objects", ratios.len());
    ratios.sort_by(f32::total_cmp);
    ratios[ratios.len() / 2]
}

#[test]
fn blades_are_long_and_thin() {
    let cfg = SynthConfig { width: 256, height: 128, max_disp: 32.0, ..SynthConfig::default() };
    let blades = SynthConfig { blade_probability: 1.0, ..cfg.clone() };
    let (plain, thin) = (median_compactness(&cfg, 4), median_compactness(&blades, 4));
    assert!(thin < 0.12 && thin < 0.5 * plain, "area / diagonal²: blades {thin}, default {plain}");
    // Blades are rendered like any object: on clean pairs the right view warped through the
    // truth reproduces the left within what anti-aliased edges leave (see the test above).
    for i in 0..2 {
        let s = generate(&blades.clone().clean(), 2, i).unwrap();
        let (mae, _) = warp_mae(&s, &s.noc_mask.clone().unwrap());
        assert!(mae < 2.0, "pair {i}: warp MAE {mae:.3} grey levels");
    }
}

#[test]
fn blade_probability_zero_keeps_the_default_stream() {
    let a = generate(&small(), 7, 4).unwrap();
    let b = generate(&SynthConfig { blade_probability: 0.0, ..small() }, 7, 4).unwrap();
    assert_eq!(a, b);
    assert!(SynthConfig { blade_probability: 1.5, ..small() }.validate().is_err());
}
