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

/// FNV-1a over every byte a pair holds (images, dense truth of both views, LIDAR, masks).
fn fingerprint(s: &StereoSample) -> u64 {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h = (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01B3);
        }
    };
    for img in [&s.left, &s.right] {
        for v in img.data() {
            eat(&v.to_le_bytes());
        }
    }
    for d in [&s.disp_left, &s.disp_right, &s.lidar_left, &s.lidar_right].into_iter().flatten() {
        for (v, ok) in d.values_px().iter().zip(d.valid()) {
            eat(&v.to_le_bytes());
            eat(&[u8::from(*ok)]);
        }
    }
    eat(&s.noc_mask.as_ref().unwrap().iter().map(|v| u8::from(*v)).collect::<Vec<u8>>());
    eat(s.obj_map.as_ref().unwrap());
    h
}

/// The default settings render the same bytes as before the scene kinds and shading switches
/// (issue 37) existed: fingerprints recorded from the generator of commit a547620. The libm
/// behind `ln`, `exp` and `sin` may round differently on other platforms, hence the gate.
#[test]
#[cfg(all(target_os = "linux", target_arch = "x86_64"))]
fn default_settings_keep_the_recorded_stream() {
    let cfg = SynthConfig { width: 96, height: 48, max_disp: 24.0, ..SynthConfig::default() };
    let got: Vec<u64> = (0..4).map(|i| fingerprint(&generate(&cfg, 9, i).unwrap())).collect();
    eprintln!("fingerprints {got:#018x?}");
    assert_eq!(
        got,
        [0x7830_b475_0f90_0007, 0x9011_bdb8_c97d_2469, 0xeeb1_badb_1ef0_51a2, 0x6b6c_3541_3269_e2ad]
    );
}

// ── Scene kinds and shading (tracker issue 37) ──────────────────────────────────────────────

fn kinds(indoor: f32, street: f32, closeup: f32) -> SceneKinds {
    SceneKinds { indoor_probability: indoor, street_probability: street, closeup_probability: closeup }
}

#[test]
fn scene_kinds_and_shading_are_validated_and_default_when_absent() {
    assert!(SynthConfig { kinds: kinds(0.5, 0.3, 0.2), ..small() }.validate().is_ok());
    assert!(SynthConfig { kinds: kinds(0.5, 0.3, 0.3), ..small() }.validate().is_err());
    assert!(SynthConfig { kinds: kinds(-0.1, 0.0, 0.0), ..small() }.validate().is_err());
    assert!(SynthConfig { kinds: kinds(0.0, f32::NAN, 0.0), ..small() }.validate().is_err());
    // Settings written before the switches existed read as the switches off.
    let mut json = serde_json::to_value(small()).unwrap();
    let object = json.as_object_mut().unwrap();
    object.remove("kinds");
    object.remove("shading");
    let read: SynthConfig = serde_json::from_value(json).unwrap();
    assert_eq!(read, small());
    // Manifests of default settings are written as before the switches existed...
    let written = serde_json::to_value(SynthConfig::default()).unwrap();
    for key in ["kinds", "shading", "texture_scale_octaves", "sensor"] {
        assert!(written.get(key).is_none(), "a default config writes {key:?}");
    }
    // ...and settings with them on read back as written.
    let on = SynthConfig {
        kinds: kinds(0.2, 0.3, 0.1),
        shading: Shading { shadows: true, specular: false },
        texture_scale_octaves: 2.5,
        ..small()
    };
    let read: SynthConfig = serde_json::from_str(&serde_json::to_string(&on).unwrap()).unwrap();
    assert_eq!(read, on);
}

/// The left view of pair `index` as the generator renders it, with the scene behind it.
fn left_view(cfg: &SynthConfig, seed: u64, index: u64) -> (scene::Scene, render::ViewImage) {
    let cam = scene::Camera::from_config(cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(pair_seed(seed, index));
    let (sc, light) = dressed_scene(cfg, &cam, seed, index, &mut rng);
    let view = render::View::new(&sc, &cam, 0.0);
    let img = render::render_view(&sc, &cam, &view, cfg.supersample, &light);
    (sc, img)
}

/// Local contrast of the surfaces of `keep`: the mean, over 7 × 7 windows (every 4 px) that lie
/// on one surface, of the grey radiance's standard deviation in the window; the number of such
/// windows beside it. Texture, not edges between surfaces.
fn texture_energy(img: &render::ViewImage, w: usize, h: usize, keep: impl Fn(u16) -> bool) -> (f32, usize) {
    let n = w * h;
    let grey = |p: usize| (img.radiance[p] + img.radiance[n + p] + img.radiance[2 * n + p]) / 3.0;
    let (mut sum, mut count) = (0.0f32, 0usize);
    for y0 in (0..h.saturating_sub(6)).step_by(4) {
        for x0 in (0..w.saturating_sub(6)).step_by(4) {
            let o = img.object[y0 * w + x0];
            let window: Vec<usize> =
                (y0..y0 + 7).flat_map(|y| (x0..x0 + 7).map(move |x| y * w + x)).collect();
            if o == u16::MAX || !keep(o) || window.iter().any(|p| img.object[*p] != o) {
                continue;
            }
            let mean = window.iter().map(|p| grey(*p)).sum::<f32>() / 49.0;
            let var = window.iter().map(|p| (grey(*p) - mean).powi(2)).sum::<f32>() / 49.0;
            sum += var.sqrt();
            count += 1;
        }
    }
    (sum / count.max(1) as f32, count)
}

/// The left view of pair `index` lit by a uniform white ambient light alone: its radiance is
/// the surfaces' albedo (texture without shading).
fn albedo_view(cfg: &SynthConfig, seed: u64, index: u64) -> (scene::Scene, render::ViewImage) {
    let cam = scene::Camera::from_config(cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(pair_seed(seed, index));
    let (mut sc, _) = dressed_scene(cfg, &cam, seed, index, &mut rng);
    sc.lighting = scene::Lighting {
        direction: geometry::v3(0.0, -1.0, 0.0),
        ambient: 1.0,
        diffuse: 0.0,
        colour: geometry::v3(1.0, 1.0, 1.0),
        position: None,
        size: 0.0,
    };
    let view = render::View::new(&sc, &cam, 0.0);
    let img = render::render_view(
        &sc,
        &cam,
        &view,
        cfg.supersample,
        &shading::LightModel::new(&sc, Shading::default()),
    );
    (sc, img)
}

#[test]
fn indoor_rooms_are_large_plain_planes_with_floor_and_ceiling() {
    let base = SynthConfig { width: 160, height: 96, max_disp: 32.0, ..SynthConfig::default() }.clean();
    let indoor = SynthConfig { kinds: kinds(1.0, 0.0, 0.0), ..base.clone() };
    let n = 160 * 96;
    let (mut room_fraction, mut room_texture, mut default_texture) = (0.0, 0.0, 0.0);
    let k = 8;
    // Walls and ceiling (the floor may be parquet, tiles or a photograph).
    let plain = |o: u16| usize::from(o) < kinds::ROOM_PLANES && usize::from(o) != kinds::ROOM_FLOOR;
    let mut enclosed = 0u64;
    for i in 0..k {
        let (_, img) = left_view(&indoor, 8, i);
        let on = |o: usize| img.object.iter().filter(|v| usize::from(**v) == o).count() as f32 / n as f32;
        eprintln!("pair {i}: floor {:.3}, ceiling {:.3}", on(kinds::ROOM_FLOOR), on(kinds::ROOM_CEILING));
        enclosed += u64::from(on(kinds::ROOM_FLOOR) > 0.01 && on(kinds::ROOM_CEILING) > 0.01);
        room_fraction += (0..kinds::ROOM_PLANES).map(on).sum::<f32>() / k as f32;
        room_texture += texture_energy(&albedo_view(&indoor, 8, i).1, 160, 96, plain).0 / k as f32;
        // The default scenes' surfaces, for comparison.
        default_texture += texture_energy(&albedo_view(&base, 8, i).1, 160, 96, |_| true).0 / k as f32;
    }
    eprintln!(
        "room planes cover {room_fraction:.2}; contrast {room_texture:.4}, default {default_texture:.4}"
    );
    // Furniture near the camera may hide the floor now and then.
    assert!(enclosed + 1 >= k, "floor and ceiling in only {enclosed} of {k} pairs");
    assert!(room_fraction > 0.4, "room planes cover {room_fraction}");
    // Less than a grey level of local contrast, and a fraction of the default scenes'.
    assert!(
        room_texture < 1.0 / 255.0 && room_texture < 0.5 * default_texture,
        "texture: room {room_texture}, default {default_texture}"
    );
    // Furniture stands in the room (objects with labels) and everything stays in range.
    let s = generate(&indoor, 8, 0).unwrap();
    assert!(s.obj_map.as_ref().unwrap().iter().any(|l| *l > 0));
    assert!(s.disp_left.as_ref().unwrap().max_valid().unwrap() < indoor.max_disp);
}

#[test]
fn streets_have_a_road_plane_growing_toward_the_bottom_with_markings() {
    let cfg = SynthConfig {
        width: 256,
        height: 128,
        max_disp: 64.0,
        kinds: kinds(0.0, 1.0, 0.0),
        ..SynthConfig::default()
    }
    .clean();
    let (w, h) = (256usize, 128usize);
    let (mut marked, mut road, mut fitted) = (0usize, 0usize, 0usize);
    for i in 0..4 {
        let s = generate(&cfg, 12, i).unwrap();
        let (d, obj) = (s.disp_left.as_ref().unwrap(), s.obj_map.as_ref().unwrap());
        let ground = |x: usize, y: usize| obj[y * w + x] == 0;
        // Least squares d = a + b·u + c·v over the bottom rows' middle (the road ahead).
        let mut rows: Vec<([f64; 3], f64)> = Vec::new();
        for y in (h * 85 / 100)..h {
            for x in (w * 2 / 5)..(w * 3 / 5) {
                if ground(x, y) {
                    rows.push(([1.0, x as f64, y as f64], f64::from(d.get(x, y).unwrap())));
                }
            }
        }
        if rows.len() < 100 {
            continue; // a car close ahead hides the road
        }
        let (mut ata, mut atb) = ([[0.0f64; 3]; 3], [0.0f64; 3]);
        for (r, v) in &rows {
            for a in 0..3 {
                atb[a] += r[a] * v;
                for b in 0..3 {
                    ata[a][b] += r[a] * r[b];
                }
            }
        }
        let coef = solve3(ata, atb);
        // Ground disparity grows by baseline / camera height per row (0.54 / 1.65 ≈ 0.33 px)...
        assert!((0.25..0.4).contains(&coef[2]), "pair {i}: disparity grows by {} px per row", coef[2]);
        // ...and linearly: the truth of a plane is a plane in (u, v, d), to float precision.
        let rms =
            (rows.iter().map(|(r, v)| (coef[0] + coef[1] * r[1] + coef[2] * r[2] - v).powi(2)).sum::<f64>()
                / rows.len() as f64)
                .sqrt();
        assert!(rms < 0.01, "pair {i}: the road's disparity is {rms} px (RMS) off a plane");
        // It grows row by row down the image: the fit's mean disparity per row increases.
        let row_mean = |y: usize| {
            let v: Vec<f64> = rows.iter().filter(|(r, _)| r[2] as usize == y).map(|(_, v)| *v).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        let means: Vec<f64> = ((h * 85 / 100)..h).filter_map(row_mean).collect();
        assert!(means.windows(2).all(|m| m[1] > m[0]), "pair {i}: row means {means:?}");
        fitted += 1;
        // Over the lower rows of the whole width: pixels on that plane, and bright paint among them.
        let mut greys = Vec::new();
        for y in (h * 75 / 100)..h {
            for x in 0..w {
                let plane = coef[0] + coef[1] * x as f64 + coef[2] * y as f64;
                if ground(x, y) && (f64::from(d.get(x, y).unwrap()) - plane).abs() < 0.3 {
                    let g = (0..3).map(|c| s.left.get(c, x, y)).sum::<f32>() / 3.0;
                    greys.push(g);
                }
            }
        }
        let mut sorted = greys.clone();
        sorted.sort_by(f32::total_cmp);
        let median = sorted[sorted.len() / 2];
        road += greys.len();
        marked += greys.iter().filter(|g| **g > median + 0.2).count();
    }
    assert!(fitted >= 2, "the road was hidden in {} of 4 pairs", 4 - fitted);
    assert!(marked as f32 > 0.005 * road as f32, "{marked} marking pixels of {road} road pixels");
}

/// `x` of `a x = b` (Cramer's rule).
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> [f64; 3] {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = a;
        for r in 0..3 {
            m[r][k] = b[r];
        }
        *xk = det(m) / d;
    }
    x
}

#[test]
fn closeups_sit_at_large_disparities_and_are_cut_by_the_border() {
    let cfg = SynthConfig { kinds: kinds(0.0, 0.0, 1.0), ..small() };
    let median = median_disparity(&cfg, 6);
    assert!(median > 0.6 * cfg.max_disp, "median disparity {median} of {}", cfg.max_disp);
    let mut cut = 0;
    for i in 0..6 {
        let s = generate(&cfg, 4, i).unwrap();
        let obj = s.obj_map.as_ref().unwrap();
        let (w, h) = (s.width(), s.height());
        let mut labels: Vec<u8> = (0..w)
            .flat_map(|x| [obj[x], obj[(h - 1) * w + x]])
            .chain((0..h).flat_map(|y| [obj[y * w], obj[y * w + w - 1]]))
            .filter(|l| *l > 0)
            .collect();
        labels.sort_unstable();
        labels.dedup();
        cut += labels.len();
    }
    assert!(cut >= 6, "{cut} objects cut by the border in 6 pairs");
}

#[test]
fn large_disparities_reach_the_top_of_the_range_in_every_kind() {
    // Issue 37: disparities up to 192 at widths up to 768.
    let d_max = 192.0;
    let base = SynthConfig { width: 768, height: 384, max_disp: d_max, ..SynthConfig::default() }.clean();
    base.validate().unwrap();
    assert!(SynthConfig { width: 768, height: 768, max_disp: 256.0, ..base.clone() }.validate().is_ok());
    let mut histogram = [0usize; 8];
    let mut top_all = 0.0f32;
    for (name, kinds) in [
        ("default", kinds(0.0, 0.0, 0.0)),
        ("indoor", kinds(1.0, 0.0, 0.0)),
        ("street", kinds(0.0, 1.0, 0.0)),
        ("close-up", kinds(0.0, 0.0, 1.0)),
    ] {
        let cfg = SynthConfig { kinds, ..base.clone() };
        let mut top = 0.0f32;
        // Streets reach the top only with a car close ahead (half of them), hence six pairs.
        for i in 0..6 {
            let s = generate(&cfg, 30, i).unwrap();
            let d = s.disp_left.as_ref().unwrap();
            for v in d.values_px() {
                histogram[((v / d_max * 8.0) as usize).min(7)] += 1;
            }
            top = top.max(d.max_valid().unwrap());
            assert!(s.disp_right.as_ref().unwrap().max_valid().unwrap() < d_max);
            let (mae, _) = warp_mae(&s, &s.noc_mask.clone().unwrap());
            assert!(mae < 2.5, "{name} pair {i}: warp MAE {mae:.2} grey levels");
        }
        eprintln!("{name}: largest disparity {top:.1} px");
        assert!(top < d_max && top > 0.6 * d_max, "{name}: largest disparity {top} px of {d_max}");
        top_all = top_all.max(top);
    }
    assert!(top_all > 150.0, "largest disparity {top_all} px");
    let total: usize = histogram.iter().sum();
    eprintln!("disparity histogram (eighths of {d_max} px): {histogram:?}");
    // Every eighth of the upper half holds some of the pixels.
    for (k, count) in histogram.iter().enumerate().skip(4) {
        assert!(*count as f32 > 0.003 * total as f32, "eighth {k}: {count} of {total} px");
    }
}

#[test]
fn kinds_and_shading_are_deterministic_and_shading_keeps_the_geometry() {
    let all = SynthConfig {
        kinds: kinds(0.3, 0.3, 0.3),
        shading: Shading { shadows: true, specular: true },
        ..small()
    };
    for i in 0..4 {
        let a = generate(&all, 17, i).unwrap();
        assert_eq!(a, generate(&all, 17, i).unwrap(), "pair {i}");
        a.validate().unwrap();
        // The shading switches draw from a generator of their own: same scene, other light.
        let flat = generate(&SynthConfig { shading: Shading::default(), ..all.clone() }, 17, i).unwrap();
        assert_eq!(a.disp_left, flat.disp_left);
        assert_eq!(a.obj_map, flat.obj_map);
        assert_ne!(a.left, flat.left);
    }
}

#[test]
fn shadows_only_darken_and_highlights_only_brighten_generated_scenes() {
    let base = SynthConfig { width: 160, height: 96, max_disp: 32.0, ..SynthConfig::default() }.clean();
    let n = 160 * 96;
    let (mut pixels, mut shadowed, mut highlighted) = (0usize, 0usize, 0usize);
    for (name, kinds) in [
        ("default", kinds(0.0, 0.0, 0.0)),
        ("indoor", kinds(1.0, 0.0, 0.0)),
        ("street", kinds(0.0, 1.0, 0.0)),
    ] {
        let off = SynthConfig { kinds, ..base.clone() };
        let with = |shadows, specular| SynthConfig { shading: Shading { shadows, specular }, ..off.clone() };
        for i in 0..3 {
            let (_, plain) = left_view(&off, 6, i);
            let (_, shadows) = left_view(&with(true, false), 6, i);
            let (_, specular) = left_view(&with(false, true), 6, i);
            assert_eq!(plain.object, shadows.object, "{name} pair {i}: shadows moved the geometry");
            for p in 0..n {
                let grey =
                    |img: &render::ViewImage| (0..3).map(|c| img.radiance[c * n + p]).sum::<f32>() / 3.0;
                let (g0, gs, gh) = (grey(&plain), grey(&shadows), grey(&specular));
                assert!(gs <= g0 + 1e-5, "{name} pair {i} pixel {p}: shadows brightened {g0} to {gs}");
                assert!(gh >= g0 - 1e-5, "{name} pair {i} pixel {p}: highlights darkened {g0} to {gh}");
                shadowed += usize::from(gs < 0.85 * g0);
                highlighted += usize::from(gh > g0 + 0.05);
            }
            pixels += n;
        }
    }
    let (s, h) = (shadowed as f32 / pixels as f32, highlighted as f32 / pixels as f32);
    eprintln!("shadowed {:.2} %, highlighted {:.2} % of the pixels", 100.0 * s, 100.0 * h);
    assert!(s > 0.02, "only {:.2} % of the pixels are in shadow", 100.0 * s);
    assert!(h > 0.002, "only {:.2} % of the pixels carry a highlight", 100.0 * h);
}

#[test]
fn highlights_differ_between_the_views_of_generated_pairs() {
    // A Lambertian surface point has one brightness in both views (clean pairs match after
    // warping with the truth). A highlight moves over the surface with the viewpoint: what it
    // adds to a left pixel differs from what it adds to the same scene point in the right view.
    let off = SynthConfig {
        width: 192,
        height: 96,
        max_disp: 32.0,
        kinds: kinds(0.3, 0.4, 0.0),
        ..SynthConfig::default()
    }
    .clean();
    let on = SynthConfig { shading: Shading { shadows: false, specular: true }, ..off.clone() };
    let (w, h) = (192, 96);
    let grey = |img: &ImageRgb, x: usize, y: usize| (0..3).map(|c| img.get(c, x, y)).sum::<f32>() / 3.0;
    let (mut added_left, mut mismatch, mut pixels, mut far_apart) = (0.0f64, 0.0f64, 0usize, 0usize);
    for i in 0..8 {
        let (a, b) = (generate(&off, 3, i).unwrap(), generate(&on, 3, i).unwrap());
        assert_eq!(a.disp_left, b.disp_left);
        let (d, noc) = (a.disp_left.as_ref().unwrap(), a.noc_mask.as_ref().unwrap());
        // The highlight of the right view at `x − d`, linearly between the two nearest pixels.
        let added_right = |x: f32, y: usize| {
            let x0 = x.floor();
            let t = x - x0;
            let at = |x: usize| grey(&b.right, x, y) - grey(&a.right, x, y);
            let x0 = x0 as usize;
            at(x0) * (1.0 - t) + at((x0 + 1).min(w - 1)) * t
        };
        for y in 0..h {
            for x in 0..w {
                let xr = x as f32 - d.get(x, y).unwrap();
                let added = grey(&b.left, x, y) - grey(&a.left, x, y);
                // Left pixels with a highlight of 3 grey levels or more, seen from the right.
                if !noc[y * w + x] || xr < 0.0 || added < 3.0 / 255.0 {
                    continue;
                }
                let apart = (added - added_right(xr, y)).abs();
                added_left += f64::from(added);
                mismatch += f64::from(apart);
                far_apart += usize::from(apart > 8.0 / 255.0);
                pixels += 1;
            }
        }
    }
    let (added, mismatch) = (255.0 * added_left / pixels as f64, 255.0 * mismatch / pixels as f64);
    let far = far_apart as f64 / pixels as f64;
    eprintln!(
        "{pixels} highlight pixels: {added:.2} grey levels added, {mismatch:.2} apart in the views, \
         {:.1} % more than 8 apart",
        100.0 * far
    );
    assert!(pixels > 200, "only {pixels} highlight pixels in 8 pairs");
    // The cameras see a point from directions a few degrees apart: broad sheens change little,
    // sharp glints (glass, paint) a lot.
    assert!(
        mismatch > 1.0 && mismatch > 0.05 * added,
        "highlights of {added:.2} grey levels differ by {mismatch:.2}"
    );
    assert!(
        far > 0.01,
        "only {:.1} % of the highlight pixels differ by more than 8 grey levels",
        100.0 * far
    );
}

#[test]
fn texture_scales_spread_by_the_configured_octaves_and_keep_the_geometry() {
    use super::texture::Pattern;
    let off = SynthConfig { kinds: kinds(0.25, 0.25, 0.25), ..small() };
    let octaves = 3.0f32;
    let on = SynthConfig { texture_scale_octaves: octaves, ..off.clone() };
    let cam = scene::Camera::from_config(&off);
    let build = |cfg: &SynthConfig, i: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(pair_seed(2, i));
        dressed_scene(cfg, &cam, 2, i, &mut rng).0
    };
    let (mut lo, mut hi, mut metric) = (f32::INFINITY, 0.0f32, 0usize);
    let bound = octaves.exp2() * 1.0001;
    for i in 0..8 {
        let (a, b) = (build(&off, i), build(&on, i));
        assert_eq!(a.objects.len(), b.objects.len());
        for (x, y) in a.objects.iter().zip(&b.objects) {
            assert_eq!((&x.shape, x.label), (&y.shape, y.label));
            let factor = y.material.freq / x.material.freq;
            match (&x.material.pattern, &y.material.pattern) {
                (Pattern::Road | Pattern::Lanes { .. } | Pattern::Facade { .. }, _) => {
                    assert_eq!(x.material, y.material, "a metric pattern was rescaled");
                    metric += 1;
                    continue;
                }
                (Pattern::Photo { texels_per_m: t0, .. }, Pattern::Photo { texels_per_m: t1, .. }) => {
                    assert!((t1 / t0 / factor - 1.0).abs() < 1e-4, "a photo's texels and noise disagree");
                }
                (p, q) => assert_eq!(std::mem::discriminant(p), std::mem::discriminant(q)),
            }
            assert!((1.0 / bound..=bound).contains(&factor), "factor {factor}");
            (lo, hi) = (lo.min(factor), hi.max(factor));
        }
        // The pair: the same truth, other images.
        let (sa, sb) = (generate(&off, 2, i).unwrap(), generate(&on, 2, i).unwrap());
        assert_eq!((&sa.disp_left, &sa.obj_map), (&sb.disp_left, &sb.obj_map));
        assert_ne!(sa.left, sb.left);
    }
    // The factors fill most of the ±3 octaves, and streets' metric patterns were met.
    assert!(lo < 0.25 && hi > 4.0, "texture scale factors {lo}..{hi}");
    assert!(metric > 0);
    for bad in [-0.5, MAX_TEXTURE_SCALE_OCTAVES + 0.5, f32::NAN] {
        assert!(SynthConfig { texture_scale_octaves: bad, ..small() }.validate().is_err(), "{bad}");
    }
}

#[test]
fn photo_probability_puts_photographs_on_the_surfaces() {
    use super::texture::Pattern;
    let cam = scene::Camera::from_config(&small());
    let photos = |p: f32| {
        let cfg = SynthConfig { photo_probability: p, road_probability: 0.0, ..small() };
        let (mut with_photo, mut all) = (0usize, 0usize);
        for i in 0..4 {
            let mut rng = ChaCha8Rng::seed_from_u64(pair_seed(7, i));
            for o in scene::build_scene(&cfg, &cam, &mut rng).objects {
                with_photo += usize::from(matches!(o.material.pattern, Pattern::Photo { .. }));
                all += 1;
            }
        }
        with_photo as f32 / all as f32
    };
    assert_eq!(photos(0.0), 0.0);
    assert_eq!(photos(1.0), 1.0);
    let default = photos(SynthConfig::default().photo_probability);
    assert!((0.15..0.45).contains(&default), "photo fraction {default} at the default 0.3");
}

#[test]
fn scene_kinds_stay_in_range_at_extreme_image_shapes() {
    // Settings validate accepts must render, whatever the image's shape and disparity range.
    for (w, h, d) in [(8, 8, 4.0), (16, 256, 8.0), (512, 8, 64.0), (64, 32, 200.0), (96, 48, 4.0)] {
        for kinds in [kinds(1.0, 0.0, 0.0), kinds(0.0, 1.0, 0.0), kinds(0.0, 0.0, 1.0)] {
            let cfg = SynthConfig {
                width: w,
                height: h,
                max_disp: d,
                kinds,
                shading: Shading { shadows: true, specular: true },
                texture_scale_octaves: 2.0,
                ..SynthConfig::default()
            };
            for i in 0..3 {
                let s = generate(&cfg, 1, i).unwrap();
                for disp in [&s.disp_left, &s.disp_right] {
                    let top = disp.as_ref().unwrap().max_valid().unwrap();
                    assert!(top < d, "{w}×{h}, D = {d}, {kinds:?} pair {i}: disparity {top}");
                }
            }
        }
    }
}
