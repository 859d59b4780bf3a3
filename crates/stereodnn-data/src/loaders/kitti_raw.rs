//! KITTI raw data with velodyne scans projected into both colour cameras, and MonoDepth-style
//! split lists of it.

use super::{list_dirs, list_files, with_image_fallback};
use crate::sample::out_of_range;
use crate::{DataError, StereoDataset, StereoSample};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use stereodnn_core::{DisparityMap, StereoCalibration};
use stereodnn_io::calib::{self, KittiCamToCam, KittiVeloToCam};

/// The calibration of one recording day (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`).
#[derive(Debug, Clone, PartialEq)]
pub struct RawCalibration {
    /// Rectified cameras.
    pub cam_to_cam: KittiCamToCam,
    /// Velodyne to camera 0.
    pub velo_to_cam: KittiVeloToCam,
    /// Stereo calibration of cameras 02 / 03.
    pub stereo: StereoCalibration,
    /// `P_rect_0k · R_rect_00 · [R|T]` for k = 2 (index 0) and 3 (index 1), row-major 3×4.
    pub image_from_velodyne: [[f64; 12]; 2],
}

impl RawCalibration {
    /// Reads the two files of a date folder.
    pub fn read(date_dir: &Path) -> Result<Self, DataError> {
        let cam_to_cam = calib::read_kitti_cam_to_cam(&date_dir.join("calib_cam_to_cam.txt"))?;
        let velo_to_cam = calib::read_kitti_velo_to_cam(&date_dir.join("calib_velo_to_cam.txt"))?;
        Ok(Self::new(cam_to_cam, velo_to_cam)?)
    }

    /// Combines the matrices: `p = P_rect_0k · R_rect_00 (4×4) · [R|T] (4×4) · [x y z 1]ᵀ`.
    pub fn new(
        cam_to_cam: KittiCamToCam,
        velo_to_cam: KittiVeloToCam,
    ) -> Result<Self, stereodnn_io::IoError> {
        let stereo = calib::kitti_stereo_calibration(&cam_to_cam)?;
        let (r, t, rr) = (&velo_to_cam.r, &velo_to_cam.t, &cam_to_cam.r_rect_00);
        // rect_from_velo (3×4) = R_rect · [R|T].
        let mut rect = [0.0f64; 12];
        for i in 0..3 {
            for j in 0..3 {
                rect[i * 4 + j] = (0..3).map(|k| rr[i * 3 + k] * r[k * 3 + j]).sum();
            }
            rect[i * 4 + 3] = (0..3).map(|k| rr[i * 3 + k] * t[k]).sum();
        }
        let mut image_from_velodyne = [[0.0f64; 12]; 2];
        for (out, p) in image_from_velodyne.iter_mut().zip([&cam_to_cam.p_rect[2], &cam_to_cam.p_rect[3]]) {
            for i in 0..3 {
                for j in 0..4 {
                    let mut v: f64 = (0..3).map(|k| p[i * 4 + k] * rect[k * 4 + j]).sum();
                    if j == 3 {
                        v += p[i * 4 + 3];
                    }
                    out[i * 4 + j] = v;
                }
            }
        }
        Ok(Self { cam_to_cam, velo_to_cam, stereo, image_from_velodyne })
    }
}

/// Reads a velodyne `.bin`: little-endian `f32` × 4 per point (x forward, y left, z up in
/// metres, reflectance).
pub fn read_velodyne_bin(path: &Path) -> Result<Vec<[f32; 4]>, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::file(path, e))?;
    if bytes.len() % 16 != 0 {
        return Err(DataError::format(
            path,
            format!("{} bytes is not a whole number of 16-byte points (x, y, z, reflectance)", bytes.len()),
        ));
    }
    Ok(bytes
        .chunks_exact(16)
        .map(|c| {
            let f = |k: usize| f32::from_le_bytes([c[4 * k], c[4 * k + 1], c[4 * k + 2], c[4 * k + 3]]);
            [f(0), f(1), f(2), f(3)]
        })
        .collect())
}

/// Projects velodyne points into camera 2 (`camera = 2`, left) or 3 (right) as sparse
/// disparity: points with `x < 0` (behind the sensor), non-positive depth or outside the image
/// are dropped; pixel = nearest integer to `(p0/p2, p1/p2)`; the nearest point per pixel wins;
/// disparity = `f · B / z` with `z = p2`.
pub fn project_velodyne(
    points: &[[f32; 4]],
    calib: &RawCalibration,
    camera: usize,
    width: usize,
    height: usize,
) -> Result<DisparityMap, DataError> {
    if camera != 2 && camera != 3 {
        return Err(DataError::config("KITTI camera", format!("{camera} is not a colour camera (2 or 3)")));
    }
    let m = &calib.image_from_velodyne[camera - 2];
    let fb = calib.stereo.focal_px * calib.stereo.baseline_m;
    let mut depth = vec![f64::INFINITY; width * height];
    for p in points {
        let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        if !(x >= 0.0 && x.is_finite() && y.is_finite() && z.is_finite()) {
            continue;
        }
        let q = |r: usize| m[r * 4] * x + m[r * 4 + 1] * y + m[r * 4 + 2] * z + m[r * 4 + 3];
        let zc = q(2);
        if zc <= 0.0 {
            continue;
        }
        let (u, v) = ((q(0) / zc).round(), (q(1) / zc).round());
        if u < 0.0 || v < 0.0 || u >= width as f64 || v >= height as f64 {
            continue;
        }
        let i = v as usize * width + u as usize;
        depth[i] = depth[i].min(zc);
    }
    let values: Vec<f32> = depth.iter().map(|z| if z.is_finite() { (fb / z) as f32 } else { 0.0 }).collect();
    let valid: Vec<bool> = depth.iter().map(|z| z.is_finite()).collect();
    DisparityMap::new(width, height, values, valid).map_err(|e| DataError::core("projected LIDAR", e))
}

#[derive(Debug, Clone)]
struct RawFrame {
    name: String,
    left: PathBuf,
    right: PathBuf,
    velodyne: Option<PathBuf>,
    date_dir: Option<PathBuf>,
}

/// KITTI raw pairs (`image_02` left, `image_03` right) with their velodyne scan projected into
/// both views as sparse disparity ([`project_velodyne`]) and the calibration of their day.
pub struct KittiRaw {
    name: String,
    frames: Vec<RawFrame>,
    calibs: Mutex<HashMap<PathBuf, Arc<RawCalibration>>>,
}

impl std::fmt::Debug for KittiRaw {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KittiRaw").field("name", &self.name).field("frames", &self.frames.len()).finish()
    }
}

/// The drive folder, date folder and frame stem of `…/DATE/DRIVE/image_02/data/STEM.ext`.
fn raw_parts(left: &Path) -> Option<(PathBuf, PathBuf, String)> {
    let stem = left.file_stem()?.to_str()?.to_string();
    let data = left.parent()?;
    let cam = data.parent()?;
    if data.file_name()? != "data" || cam.file_name()? != "image_02" {
        return None;
    }
    let drive = cam.parent()?;
    Some((drive.to_path_buf(), drive.parent()?.to_path_buf(), stem))
}

fn frame_for(left: PathBuf, right: PathBuf) -> RawFrame {
    match raw_parts(&left) {
        Some((drive, date, stem)) => {
            let velodyne = drive.join("velodyne_points").join("data").join(format!("{stem}.bin"));
            let drive_name = drive.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            RawFrame {
                name: format!("{drive_name}/{stem}"),
                left,
                right,
                velodyne: velodyne.is_file().then_some(velodyne),
                date_dir: date.join("calib_cam_to_cam.txt").is_file().then_some(date),
            }
        }
        None => {
            let name = left.file_stem().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            RawFrame { name, left, right, velodyne: None, date_dir: None }
        }
    }
}

impl KittiRaw {
    /// Scans `root` (holding date folders, or one date folder) for
    /// `DATE_drive_XXXX_sync/image_02/data/*.png` with a matching `image_03` image.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let dates: Vec<PathBuf> = if root.join("calib_cam_to_cam.txt").is_file() {
            vec![root.to_path_buf()]
        } else {
            list_dirs(root)?.into_iter().filter(|d| d.join("calib_cam_to_cam.txt").is_file()).collect()
        };
        let mut frames = Vec::new();
        for date in &dates {
            for drive in list_dirs(date)? {
                let left_dir = drive.join("image_02").join("data");
                if !left_dir.is_dir() {
                    continue;
                }
                for left in list_files(&left_dir, super::is_image)? {
                    let Some(name) = left.file_name() else { continue };
                    let right = drive.join("image_03").join("data").join(name);
                    if right.is_file() {
                        frames.push(frame_for(left, right));
                    }
                }
            }
        }
        if frames.is_empty() {
            return Err(DataError::layout(
                "KITTI raw",
                root,
                "no DATE/DRIVE_sync/image_02/data/*.png with image_03 and a calib_cam_to_cam.txt",
            ));
        }
        Ok(Self { name: format!("kitti-raw:{}", root.display()), frames, calibs: Mutex::new(HashMap::new()) })
    }

    /// Reads a MonoDepth-style split list: one pair per line, `<left path> <right path>`
    /// relative to `root` (e.g. `2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000005.jpg
    /// …/image_03/data/0000000005.jpg`); a missing `.jpg` falls back to `.png` and back.
    /// KITTI raw paths get their velodyne scan and calibration; other pairs come without truth.
    pub fn from_split_file(root: &Path, list: &Path) -> Result<Self, DataError> {
        let text = std::fs::read_to_string(list).map_err(|e| DataError::file(list, e))?;
        let mut frames = Vec::new();
        for (no, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut parts = line.split_whitespace();
            let (Some(l), Some(r)) = (parts.next(), parts.next()) else {
                return Err(DataError::format(list, format!("line {}: expected `<left> <right>`", no + 1)));
            };
            let find = |p: &str| {
                with_image_fallback(&root.join(p)).ok_or_else(|| {
                    DataError::format(
                        list,
                        format!("line {}: {} not found (nor .png/.jpg)", no + 1, root.join(p).display()),
                    )
                })
            };
            frames.push(frame_for(find(l)?, find(r)?));
        }
        if frames.is_empty() {
            return Err(DataError::format(list, "split list has no pairs"));
        }
        let name = format!(
            "split:{}",
            list.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
        );
        Ok(Self { name, frames, calibs: Mutex::new(HashMap::new()) })
    }

    fn calibration(&self, date: &Path) -> Result<Arc<RawCalibration>, DataError> {
        if let Some(c) = self.calibs.lock().unwrap_or_else(|e| e.into_inner()).get(date) {
            return Ok(c.clone());
        }
        let c = Arc::new(RawCalibration::read(date)?);
        self.calibs.lock().unwrap_or_else(|e| e.into_inner()).insert(date.to_path_buf(), c.clone());
        Ok(c)
    }
}

impl StereoDataset for KittiRaw {
    fn name(&self) -> &str {
        &self.name
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn get(&self, i: usize) -> Result<StereoSample, DataError> {
        let f = self.frames.get(i).ok_or_else(|| out_of_range(&self.name, i, self.frames.len()))?;
        let (left, right) = stereodnn_io::read_stereo_pair(&f.left, &f.right)?.into_parts();
        let (w, h) = (left.width(), left.height());
        let mut s = StereoSample::from_images(f.name.clone(), left, right);
        if let Some(date) = &f.date_dir {
            let c = self.calibration(date)?;
            s.calib = Some(c.stereo);
            if let Some(bin) = &f.velodyne {
                let points = read_velodyne_bin(bin)?;
                s.lidar_left = Some(project_velodyne(&points, &c, 2, w, h)?);
                s.lidar_right = Some(project_velodyne(&points, &c, 3, w, h)?);
            }
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const F: f64 = 700.0;
    const CX: f64 = 100.0;
    const CY: f64 = 30.0;
    const B: f64 = 0.54;

    fn write_calib(date: &Path) {
        std::fs::create_dir_all(date).unwrap();
        // Published layout of calib_cam_to_cam.txt (values shortened to the ones we use).
        let p = |tx: f64| {
            format!("{F:e} 0.000000e+00 {CX:e} {tx:e} 0.000000e+00 {F:e} {CY:e} 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00")
        };
        let mut text = String::from("calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n");
        for (i, tx) in [0.0, -F * B, F * 0.06, F * (0.06 - B)].iter().enumerate() {
            text += &format!(
                "S_0{i}: 1.392000e+03 5.120000e+02\nK_0{i}: 9.8e+02 0 6.9e+02 0 9.8e+02 2.3e+02 0 0 1\n"
            );
            text += &format!("D_0{i}: -3.7e-01 2.0e-01 2.2e-03 1.3e-03 -7.2e-02\nR_0{i}: 1 0 0 0 1 0 0 0 1\nT_0{i}: 0 0 0\n");
            text += &format!(
                "S_rect_0{i}: 2.000000e+02 6.000000e+01\nR_rect_0{i}: 1 0 0 0 1 0 0 0 1\nP_rect_0{i}: {}\n",
                p(*tx)
            );
        }
        std::fs::write(date.join("calib_cam_to_cam.txt"), text).unwrap();
        // Velodyne (x forward, y left, z up) to camera (x right, y down, z forward), 8 cm above
        // and 27 cm behind the camera.
        let velo = "calib_time: 15-Mar-2012 11:37:16\nR: 0 -1 0 0 0 -1 1 0 0\nT: 0 -0.08 -0.27\n\
                    delta_f: 0 0\ndelta_c: 0 0\n";
        std::fs::write(date.join("calib_velo_to_cam.txt"), velo).unwrap();
    }

    fn write_bin(path: &Path, points: &[[f32; 4]]) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let bytes: Vec<u8> = points.iter().flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes())).collect();
        std::fs::write(path, bytes).unwrap();
    }

    fn write_rgb(path: &Path) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        stereodnn_io::write_rgb_png(path, 200, 60, &vec![128; 200 * 60 * 3]).unwrap();
    }

    #[test]
    fn velodyne_points_land_where_the_calibration_says() {
        let dir = tempfile::tempdir().unwrap();
        let date = dir.path().join("2011_09_26");
        write_calib(&date);
        let drive = date.join("2011_09_26_drive_0001_sync");
        write_rgb(&drive.join("image_02/data/0000000000.png"));
        write_rgb(&drive.join("image_03/data/0000000000.png"));
        let points = [
            [10.0, 0.0, 0.0, 0.5],  // straight ahead
            [20.0, 0.3, -0.2, 0.5], // left of centre, below
            [15.0, -0.2, 0.1, 0.5], // right, above
            [-10.0, 0.0, 0.0, 0.5], // behind: dropped
            [10.0, 9.0, 0.0, 0.5],  // far left, outside the image: dropped
            [10.3, 0.0, 0.0, 0.5],  // same pixel as the first in image_02, farther: loses there
        ];
        write_bin(&drive.join("velodyne_points/data/0000000000.bin"), &points);
        let ds = KittiRaw::open(dir.path()).unwrap();
        assert_eq!(ds.len(), 1);
        let s = ds.get(0).unwrap();
        assert_eq!(s.name, "2011_09_26_drive_0001_sync/0000000000");
        let c = s.calib.unwrap();
        assert!((c.baseline_m - B).abs() < 1e-9 && (c.focal_px - F).abs() < 1e-9);
        for (cam_x, map) in
            [(0.06, s.lidar_left.as_ref().unwrap()), (0.06 - B, s.lidar_right.as_ref().unwrap())]
        {
            // Naive reference: every point in front, by hand, nearest per pixel.
            let mut want: HashMap<(usize, usize), f32> = HashMap::new();
            for p in points.iter().filter(|p| p[0] >= 0.0) {
                let (xc, yc, zc) = (-f64::from(p[1]), -f64::from(p[2]) - 0.08, f64::from(p[0]) - 0.27);
                let (u, v) = ((CX + F * (xc + cam_x) / zc).round(), (CY + F * yc / zc).round());
                if u >= 0.0 && v >= 0.0 && u < 200.0 && v < 60.0 {
                    let d = (F * B / zc) as f32;
                    let e = want.entry((u as usize, v as usize)).or_insert(d);
                    *e = e.max(d);
                }
            }
            assert_eq!(map.valid_count(), want.len());
            for ((u, v), d) in &want {
                let got = map.get(*u, *v).unwrap_or_else(|| panic!("no point at ({u}, {v})"));
                assert!((got - d).abs() < 1e-4, "({u}, {v}): {got} vs {d}");
            }
        }
        // By hand: straight ahead at 10 m is 9.73 m in front of camera 2, 6 cm right of its
        // axis and 8 cm above: (100 + 700·0.06/9.73, 30 − 700·0.08/9.73) = (104.3, 24.2),
        // disparity 700·0.54/9.73 = 38.85 px; the point at 10.3 m falls in the same pixel.
        let l = s.lidar_left.as_ref().unwrap();
        assert!((l.get(104, 24).unwrap() - 38.849).abs() < 1e-2);
        assert_eq!(l.valid_count(), 3);
        assert_eq!(s.lidar_right.as_ref().unwrap().valid_count(), 4);
        // In image_03 the same point is 6 − 54 = −48 cm off axis: u = 100 − 700·0.48/9.73 = 65.5.
        assert!(s.lidar_right.as_ref().unwrap().get(65, 24).is_some());
    }

    #[test]
    fn split_list_falls_back_from_jpg_to_png() {
        let dir = tempfile::tempdir().unwrap();
        let date = dir.path().join("2011_09_26");
        write_calib(&date);
        let drive = date.join("2011_09_26_drive_0002_sync");
        write_rgb(&drive.join("image_02/data/0000000005.png"));
        write_rgb(&drive.join("image_03/data/0000000005.png"));
        write_bin(&drive.join("velodyne_points/data/0000000005.bin"), &[[10.0, 0.0, 0.0, 1.0]]);
        let list = dir.path().join("kitti_train_files.txt");
        std::fs::write(
            &list,
            "2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000005.jpg \
             2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000005.jpg\n",
        )
        .unwrap();
        let ds = KittiRaw::from_split_file(dir.path(), &list).unwrap();
        let s = ds.get(0).unwrap();
        assert_eq!(s.lidar_left.unwrap().valid_count(), 1);
        std::fs::write(&list, "a.jpg b.jpg\n").unwrap();
        let err = KittiRaw::from_split_file(dir.path(), &list).unwrap_err().to_string();
        assert!(err.contains("line 1") && err.contains("a.jpg"), "{err}");
    }

    #[test]
    fn truncated_bin_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.bin");
        std::fs::write(&p, [0u8; 20]).unwrap();
        assert!(read_velodyne_bin(&p).unwrap_err().to_string().contains("16-byte"));
    }
}
