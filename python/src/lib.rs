//! `stereodnn` for Python: the pure-Rust runtime behind a numpy API (no Burn, no PyTorch).
//!
//! Arrays in: `H×W×3` (RGB) or `H×W` (grey) images of dtype uint8, uint16 or float32 in `[0, 1]`,
//! converted exactly as the command line converts the decoded files, so `Model().infer` of the
//! arrays a file decodes to gives `stereodnn infer`'s map of that file to the bit. Arrays out:
//! float32 disparity in pixels with NaN where there is none. Every error is raised as a Python
//! exception carrying the CLI's one-line message; the network runs with the GIL released.

use numpy::ndarray::{Array2, ArrayView2};
use numpy::{IntoPyArray, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use stereodnn_core::{DisparityMap, ImageRgb, MaxDisparity, Preset, Readout, StereoCalibration};
use stereodnn_predict::{max_disp_for_width, ModelSource, Predictor, Refinement};
use stereodnn_refine::WeightedMedian;

/// A library error as Python sees it: the CLI's one line, as a `ValueError` (bad input) or an
/// `OSError` (a file that cannot be read or written).
fn value_error(err: &(dyn std::error::Error + 'static)) -> PyErr {
    PyValueError::new_err(stereodnn_core::error_line(err))
}

fn io_error(err: &(dyn std::error::Error + 'static)) -> PyErr {
    PyOSError::new_err(stereodnn_core::error_line(err))
}

/// The name of an array's dtype for messages (`float64`, `int32`, …).
fn dtype_name(obj: &Bound<'_, PyAny>) -> String {
    obj.getattr("dtype").and_then(|d| d.str()).map(|s| s.to_string()).unwrap_or_else(|_| "unknown".into())
}

/// Pixels of an image array, interleaved, in the dtypes the package takes.
enum Pixels {
    U8(Vec<u8>),
    U16(Vec<u16>),
    F32(Vec<f32>),
}

/// Reads an image array of shape `H×W` or `H×W×C` (C = 1, 3 or 4) into interleaved pixels.
fn read_pixels(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(usize, usize, usize, Pixels)> {
    let (shape, pixels) = if let Ok(a) = obj.cast::<PyArrayDyn<u8>>() {
        let a = a.readonly();
        (a.shape().to_vec(), Pixels::U8(a.as_array().iter().copied().collect()))
    } else if let Ok(a) = obj.cast::<PyArrayDyn<u16>>() {
        let a = a.readonly();
        (a.shape().to_vec(), Pixels::U16(a.as_array().iter().copied().collect()))
    } else if let Ok(a) = obj.cast::<PyArrayDyn<f32>>() {
        let a = a.readonly();
        (a.shape().to_vec(), Pixels::F32(a.as_array().iter().copied().collect()))
    } else if obj.hasattr("dtype")? {
        return Err(PyTypeError::new_err(format!(
            "{what}: dtype {} is not an image type: give uint8 (0–255), uint16 (0–65535) or float32 in [0, 1]",
            dtype_name(obj)
        )));
    } else {
        return Err(PyTypeError::new_err(format!(
            "{what}: expected a numpy array (H×W×3 RGB or H×W grey), got {}",
            obj.get_type().name().map(|n| n.to_string()).unwrap_or_default()
        )));
    };
    let (h, w, c) = match shape.as_slice() {
        [h, w] => (*h, *w, 1),
        [h, w, c] if matches!(c, 1 | 3 | 4) => (*h, *w, *c),
        _ => {
            return Err(PyValueError::new_err(format!(
                "{what}: shape {shape:?} is not an image: give H×W×3 (RGB), H×W×4 (RGBA, alpha dropped) or H×W (grey)"
            )))
        }
    };
    if h == 0 || w == 0 {
        return Err(PyValueError::new_err(format!("{what}: empty image ({w}×{h})")));
    }
    Ok((h, w, c, pixels))
}

/// An image array as the runtime's `ImageRgb`, converted as `stereodnn_io::read_image` converts a
/// decoded file (through the same `image` buffers), so the CLI and the package see equal pixels.
fn to_image(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<ImageRgb> {
    use image::{DynamicImage as D, ImageBuffer};
    let (h, w, c, pixels) = read_pixels(obj, what)?;
    let (wu, hu) = (w as u32, h as u32);
    let bad_size = || PyValueError::new_err(format!("{what}: {w}×{h} is too large"));
    let dynamic = match pixels {
        Pixels::U8(v) => match c {
            1 => D::ImageLuma8(ImageBuffer::from_raw(wu, hu, v).ok_or_else(bad_size)?),
            3 => D::ImageRgb8(ImageBuffer::from_raw(wu, hu, v).ok_or_else(bad_size)?),
            _ => D::ImageRgba8(ImageBuffer::from_raw(wu, hu, v).ok_or_else(bad_size)?),
        },
        Pixels::U16(v) => match c {
            1 => D::ImageLuma16(ImageBuffer::from_raw(wu, hu, v).ok_or_else(bad_size)?),
            3 => D::ImageRgb16(ImageBuffer::from_raw(wu, hu, v).ok_or_else(bad_size)?),
            _ => D::ImageRgba16(ImageBuffer::from_raw(wu, hu, v).ok_or_else(bad_size)?),
        },
        Pixels::F32(v) => {
            // Values outside [0, 1] are refused rather than clipped: they are almost always 8-bit
            // levels in a float array, which clipping would turn into a white image.
            if let Some((i, bad)) = v.iter().enumerate().find(|(_, x)| !(0.0..=1.0).contains(*x)) {
                let px = i / c;
                return Err(PyValueError::new_err(format!(
                    "{what}: float32 values must lie in [0, 1], found {bad} at x={}, y={} (divide 8-bit levels by 255, or pass uint8)",
                    px % w,
                    px / w
                )));
            }
            match c {
                1 => D::ImageRgb32F(
                    ImageBuffer::from_raw(wu, hu, v.iter().flat_map(|g| [*g; 3]).collect())
                        .ok_or_else(bad_size)?,
                ),
                3 => D::ImageRgb32F(ImageBuffer::from_raw(wu, hu, v).ok_or_else(bad_size)?),
                _ => D::ImageRgba32F(ImageBuffer::from_raw(wu, hu, v).ok_or_else(bad_size)?),
            }
        }
    };
    stereodnn_io::rgb_from_dynamic(Path::new(what), dynamic).map_err(|e| value_error(&e))
}

/// A disparity array (`H×W` float32, NaN or ±inf where there is none) as a `DisparityMap`.
fn to_disparity(arr: &PyReadonlyArray2<'_, f32>, what: &str) -> PyResult<DisparityMap> {
    let view = arr.as_array();
    let (h, w) = view.dim();
    DisparityMap::from_dense(w, h, view.iter().copied().collect())
        .map_err(|e| PyValueError::new_err(format!("{what}: {}", stereodnn_core::error_line(&e))))
}

/// A map as an `H×W` float32 array with NaN where it is invalid.
fn disparity_array<'py>(py: Python<'py>, map: &DisparityMap) -> Bound<'py, PyArray2<f32>> {
    let values =
        map.values_px().iter().zip(map.valid()).map(|(v, ok)| if *ok { *v } else { f32::NAN }).collect();
    plane_array(py, map.height(), map.width(), values)
}

fn plane_array<'py>(py: Python<'py>, h: usize, w: usize, values: Vec<f32>) -> Bound<'py, PyArray2<f32>> {
    // The length is h·w by construction.
    Array2::from_shape_vec((h, w), values).expect("h × w values").into_pyarray(py)
}

/// What a predictor was built for: a call asking for the same reuses it (and its buffers).
#[derive(Clone, Copy, PartialEq, Debug)]
struct Settings {
    max_disp_px: usize,
    readout: Readout,
    refine: Option<Refinement>,
}

/// The refinements of the CLI's `--refine`, built as the CLI builds them.
fn refinement(name: &str) -> PyResult<Option<Refinement>> {
    match name {
        "median" => Ok(Some(Refinement::DEFAULT)),
        "mirror-median" => {
            let filter = Refinement::DEFAULT
                .filter
                .with_confidence_exponent(WeightedMedian::DEFAULT_CONFIDENCE_EXPONENT)
                .map_err(|e| value_error(&e))?;
            Ok(Some(Refinement { filter, mirrored_pair: true, ..Refinement::DEFAULT }))
        }
        "none" => Ok(None),
        other => Err(PyValueError::new_err(format!(
            "refine={other:?}: must be \"median\" (the default), \"mirror-median\" or \"none\""
        ))),
    }
}

fn readout(name: &str, peak_radius_px: Option<usize>) -> PyResult<Readout> {
    match (name, peak_radius_px) {
        ("peak", r) => Ok(Readout::Peak { radius_px: r.unwrap_or(Readout::DEFAULT_RADIUS_PX) }),
        ("full", None) => Ok(Readout::Full),
        ("full", Some(r)) => Err(PyValueError::new_err(format!(
            "peak_radius_px={r} applies to readout=\"peak\" only (given with readout=\"full\")"
        ))),
        (other, _) => Err(PyValueError::new_err(format!(
            "readout={other:?}: must be \"peak\" (the default) or \"full\""
        ))),
    }
}

/// A trained network with its refinement, ready to turn rectified pairs into disparity.
///
/// ``Model()`` is the embedded default; ``Model("tiny-synth-v6")`` a bundled model by name;
/// ``Model("weights.safetensors")`` a file. A model is safe to share between threads: calls on
/// one model run one at a time and reuse its buffers; separate models run in parallel.
#[pyclass(module = "stereodnn", name = "Model", frozen)]
struct Model {
    source: ModelSource,
    preset: Preset,
    trained_max_disp_px: usize,
    name: String,
    label: String,
    cache: Mutex<Option<(Settings, Predictor)>>,
}

#[pymethods]
impl Model {
    #[new]
    #[pyo3(signature = (name_or_path = None))]
    fn new(py: Python<'_>, name_or_path: Option<PathBuf>) -> PyResult<Self> {
        let spec = name_or_path.map(|p| p.to_string_lossy().into_owned());
        py.detach(|| {
            let source = ModelSource::resolve(spec.as_deref()).map_err(|e| value_error(&e))?;
            let probe = Predictor::runtime(&source, None, Readout::DEFAULT).map_err(|e| value_error(&e))?;
            Ok(Model {
                preset: probe.preset(),
                trained_max_disp_px: probe.trained_max_disp(),
                name: probe.name().to_string(),
                label: probe.label().to_string(),
                source,
                cache: Mutex::new(None),
            })
        })
    }

    /// The network (``"small"``, ``"tiny"``, ``"baseline"``, …: the paper's presets).
    #[getter]
    fn preset(&self) -> String {
        self.preset.to_string()
    }

    /// The maximum disparity the weights were trained at, in pixels. ``infer`` picks one per image
    /// width when given none (a fifth of the width, multiple of 16, in [16, 256]), as the CLI does,
    /// except for ML-argmax networks, whose weights fix it.
    #[getter]
    fn max_disparity(&self) -> usize {
        self.trained_max_disp_px
    }

    /// The model's short name (bundled name or file path).
    #[getter]
    fn name(&self) -> &str {
        &self.name
    }

    /// The model in one line (name, and where its card is for a bundled model).
    #[getter]
    fn label(&self) -> &str {
        &self.label
    }

    fn __repr__(&self) -> String {
        format!(
            "stereodnn.Model({:?}: {} preset, trained at D = {} px)",
            self.name, self.preset, self.trained_max_disp_px
        )
    }

    /// Left disparity of a rectified pair, in pixels of the input (float32 ``H×W``, NaN where none).
    ///
    /// ``left``, ``right``: ``H×W×3`` RGB (or ``H×W×4``, alpha dropped) or ``H×W`` grey arrays of
    /// dtype uint8, uint16 or float32 in [0, 1], both the same size. ``max_disp``: even, in pixels at
    /// network resolution (default: picked from the width as the CLI picks it). ``refine``:
    /// ``"median"`` (default), ``"mirror-median"`` (the network runs twice) or ``"none"``.
    /// ``readout``: ``"peak"`` (default) or ``"full"``, with ``peak_radius_px``. ``scale``: resize
    /// by this factor in (0, 4] before the network (the map comes back at input size).
    /// ``return_confidence``: also return the network's confidence per pixel (float32 ``H×W`` in
    /// [0, 1]: the probability mass of the readout's window; ``None`` for ML-argmax networks), as
    /// ``(disparity, confidence)``. The GIL is released while the network runs.
    #[pyo3(signature = (left, right, max_disp = None, refine = "median", readout = "peak", peak_radius_px = None, scale = 1.0, return_confidence = false))]
    #[allow(clippy::too_many_arguments)]
    fn infer<'py>(
        &self,
        py: Python<'py>,
        left: &Bound<'py, PyAny>,
        right: &Bound<'py, PyAny>,
        max_disp: Option<usize>,
        refine: &str,
        readout: &str,
        peak_radius_px: Option<usize>,
        scale: f64,
        return_confidence: bool,
    ) -> PyResult<Py<PyAny>> {
        let refine = refinement(refine)?;
        let readout = self::readout(readout, peak_radius_px)?;
        if !(scale > 0.0 && scale <= 4.0) {
            return Err(PyValueError::new_err(format!("scale={scale}: must be in (0, 4]")));
        }
        let (left, right) = (to_image(left, "left")?, to_image(right, "right")?);
        if (left.width(), left.height()) != (right.width(), right.height()) {
            return Err(PyValueError::new_err(format!(
                "left and right: sizes differ ({}×{} vs {}×{})",
                left.width(),
                left.height(),
                right.width(),
                right.height()
            )));
        }
        let result =
            py.detach(|| self.run(&left, &right, max_disp, readout, refine, scale, return_confidence))?;
        let (map, confidence) = result;
        let disparity = disparity_array(py, &map);
        if !return_confidence {
            return Ok(disparity.into_any().unbind());
        }
        let confidence = confidence.map(|c| plane_array(py, map.height(), map.width(), c));
        Ok((disparity, confidence).into_pyobject(py)?.into_any().unbind())
    }
}

impl Model {
    /// The network and refinement on one pair (no Python objects: runs with the GIL released).
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        left: &ImageRgb,
        right: &ImageRgb,
        max_disp: Option<usize>,
        readout: Readout,
        refine: Option<Refinement>,
        scale: f64,
        with_confidence: bool,
    ) -> PyResult<(DisparityMap, Option<Vec<f32>>)> {
        let scaled =
            |img: &ImageRgb| stereodnn_data::augment::scale_image(img, scale).map_err(|e| value_error(&e));
        let (small_l, small_r) =
            if scale == 1.0 { (left.clone(), right.clone()) } else { (scaled(left)?, scaled(right)?) };
        let net_w = small_l.width();
        let max_disp_px = match max_disp {
            Some(d) => {
                MaxDisparity::new(d, "max_disp").map_err(|e| value_error(&e))?;
                if d > net_w {
                    return Err(PyValueError::new_err(format!(
                        "max_disp {d}: larger than the image width ({net_w} px at network resolution)"
                    )));
                }
                d
            }
            None if self.preset.ml_argmax() => self.trained_max_disp_px,
            None => max_disp_for_width(net_w),
        };
        self.check_memory(max_disp_px, small_l.height(), net_w)?;
        let settings = Settings { max_disp_px, readout, refine };
        // One call at a time per model: the predictor's workspace is reused, never shared.
        let mut cache = self.cache.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if cache.as_ref().is_none_or(|(s, _)| *s != settings) {
            *cache = None; // free the old workspace before the new one is built
            let predictor = Predictor::runtime(&self.source, Some(max_disp_px), readout)
                .and_then(|p| p.with_refine(refine))
                .map_err(|e| value_error(&e))?;
            *cache = Some((settings, predictor));
        }
        let (_, predictor) = cache.as_mut().expect("filled above");
        let (map, confidence) = if with_confidence {
            predictor.predict_with_confidence(&small_l, &small_r)
        } else {
            predictor.predict(&small_l, &small_r).map(|m| (m, None))
        }
        .map_err(|e| value_error(&e))?;
        drop(cache);
        if scale == 1.0 {
            return Ok((map, confidence));
        }
        // Back to the input's size as the CLI does (nearest, values × the factor); the confidence
        // by the same nearest sampling.
        let (w, h) = (left.width(), left.height());
        let full = stereodnn_eval::to_resolution(&map, w, h).map_err(|e| value_error(&e))?;
        let confidence = confidence.map(|c| {
            let (sw, sh) = (map.width(), map.height());
            let mut out = Vec::with_capacity(w * h);
            for y in 0..h {
                let sy = (y * sh / h).min(sh - 1);
                out.extend((0..w).map(|x| c[sy * sw + (x * sw / w).min(sw - 1)]));
            }
            out
        });
        Ok((full, confidence))
    }

    /// Refuses a pair whose estimated peak memory exceeds what the system has, as the CLI does:
    /// an allocation failure would abort the interpreter.
    fn check_memory(&self, max_disp_px: usize, height: usize, width: usize) -> PyResult<()> {
        let need = stereodnn_runtime::estimate_peak_bytes(self.preset, max_disp_px, height, width)
            .map_err(|e| value_error(&e))?;
        if let Some(avail) = stereodnn_core::process::available_memory_bytes() {
            if need > avail {
                return Err(PyValueError::new_err(format!(
                    "{width}×{height} px (at network resolution) at max disparity {max_disp_px} needs about {:.2} GiB \
                     (cost volume and activations), more than the {:.2} GiB available: use scale=0.5 or a smaller max_disp",
                    need as f64 / (1u64 << 30) as f64,
                    avail as f64 / (1u64 << 30) as f64
                )));
            }
        }
        Ok(())
    }
}

fn calibration(
    focal_px: f64,
    baseline_m: f64,
    cx_px: f64,
    cy_px: f64,
    doffs_px: f64,
) -> PyResult<StereoCalibration> {
    StereoCalibration::new(focal_px, cx_px, cy_px, baseline_m, doffs_px).map_err(|e| value_error(&e))
}

/// Depth in metres of every pixel, ``focal_px · baseline_m / (disp + doffs_px)`` (float32 ``H×W``,
/// NaN where the disparity is missing or at infinity).
#[pyfunction]
#[pyo3(signature = (disp, focal_px, baseline_m, doffs_px = 0.0))]
fn depth_from_disparity<'py>(
    py: Python<'py>,
    disp: PyReadonlyArray2<'py, f32>,
    focal_px: f64,
    baseline_m: f64,
    doffs_px: f64,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let map = to_disparity(&disp, "disp")?;
    let calib = calibration(focal_px, baseline_m, 0.0, 0.0, doffs_px)?;
    let depth = stereodnn_viz::depth_from_disparity(&map, &calib);
    Ok(plane_array(py, map.height(), map.width(), depth.into_iter().map(|z| z.unwrap_or(f32::NAN)).collect()))
}

/// Points (`N×3` metres) and their colours (`N×3` RGB8).
type Cloud<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray2<u8>>);

/// Back-projects every valid disparity into the left camera frame (x right, y down, z forward,
/// metres): ``(points, colors)``, ``N×3`` float32 and ``N×3`` uint8 (from ``image``, same size as
/// ``disp``, or white). ``cx_px``, ``cy_px`` default to the image centre; points farther than
/// ``max_depth_m`` are dropped. The same cloud as ``stereodnn infer``'s ``cloud.ply``.
#[pyfunction]
#[pyo3(signature = (disp, focal_px, baseline_m, cx_px = None, cy_px = None, doffs_px = 0.0, image = None, max_depth_m = None))]
#[allow(clippy::too_many_arguments)]
fn point_cloud<'py>(
    py: Python<'py>,
    disp: PyReadonlyArray2<'py, f32>,
    focal_px: f64,
    baseline_m: f64,
    cx_px: Option<f64>,
    cy_px: Option<f64>,
    doffs_px: f64,
    image: Option<&Bound<'py, PyAny>>,
    max_depth_m: Option<f32>,
) -> PyResult<Cloud<'py>> {
    let map = to_disparity(&disp, "disp")?;
    let (w, h) = (map.width() as f64, map.height() as f64);
    let calib =
        calibration(focal_px, baseline_m, cx_px.unwrap_or(w / 2.0), cy_px.unwrap_or(h / 2.0), doffs_px)?;
    let image = image.map(|i| to_image(i, "image")).transpose()?;
    let cloud = stereodnn_viz::point_cloud_from_disparity(&map, &calib, image.as_ref(), max_depth_m)
        .map_err(|e| value_error(&e))?;
    let n = cloud.len();
    let points =
        Array2::from_shape_vec((n, 3), cloud.points_m.into_iter().flatten().collect()).expect("n × 3");
    let colors = Array2::from_shape_vec((n, 3), cloud.colors.into_iter().flatten().collect()).expect("n × 3");
    Ok((points.into_pyarray(py), colors.into_pyarray(py)))
}

/// Reads a disparity file (KITTI 16-bit PNG, Middlebury 8-bit PNG, PFM or NPY, recognised by
/// content) as float32 ``H×W`` pixels, NaN where unknown.
#[pyfunction]
fn read_disparity<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let map = stereodnn_io::read_disparity(&path, stereodnn_io::DisparityHint::default())
        .map_err(|e| io_error(&e))?;
    Ok(disparity_array(py, &map))
}

/// Reads a PNG (8 or 16 bit) or JPEG as the CLI reads it: float32 ``H×W×3`` RGB in [0, 1] (grey
/// promoted to three channels, alpha dropped).
#[pyfunction]
fn read_image<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let img = stereodnn_io::read_image(&path).map_err(|e| io_error(&e))?;
    let (w, h) = (img.width(), img.height());
    let n = w * h;
    let data = img.data();
    let mut interleaved = Vec::with_capacity(3 * n);
    for i in 0..n {
        interleaved.extend([data[i], data[n + i], data[2 * n + i]]);
    }
    let arr = numpy::ndarray::Array3::from_shape_vec((h, w, 3), interleaved).expect("h × w × 3");
    Ok(arr.into_pyarray(py).into_any())
}

/// Writes disparity (float32 ``H×W`` pixels, NaN where none) as a KITTI 16-bit PNG (``d × 256``,
/// 0 = none), atomically.
#[pyfunction]
fn write_kitti_png(path: PathBuf, disp: PyReadonlyArray2<'_, f32>) -> PyResult<()> {
    let map = to_disparity(&disp, "disp")?;
    stereodnn_io::kitti_png::write_kitti_disparity(&path, &map).map_err(|e| io_error(&e))
}

/// Writes disparity (float32 ``H×W`` pixels, NaN where none) as a little-endian PFM (+inf where
/// none), atomically: the CLI's ``disparity.pfm``.
#[pyfunction]
fn write_pfm(path: PathBuf, disp: PyReadonlyArray2<'_, f32>) -> PyResult<()> {
    let map = to_disparity(&disp, "disp")?;
    stereodnn_io::pfm::write_pfm(&path, &map).map_err(|e| io_error(&e))
}

/// The official metrics of ``pred`` against ``gt`` (float32 ``H×W``, NaN where none; ``pred`` may
/// be at 1/2 or 1/4 of ``gt``'s size): the dict of ``stereodnn score --json`` (``summary``, with the
/// KITTI D1 and Middlebury bad-N of ``all`` and, given ``noc_mask`` (bool ``H×W``), ``noc``;
/// ``counts``; ``width``, ``height``, ``pred_upscale``, ``max_disp_px``).
#[pyfunction]
#[pyo3(signature = (pred, gt, noc_mask = None, max_disp = None))]
fn score<'py>(
    py: Python<'py>,
    pred: PyReadonlyArray2<'py, f32>,
    gt: PyReadonlyArray2<'py, f32>,
    noc_mask: Option<PyReadonlyArray2<'py, bool>>,
    max_disp: Option<f32>,
) -> PyResult<Bound<'py, PyDict>> {
    let (pred, gt) = (to_disparity(&pred, "pred")?, to_disparity(&gt, "gt")?);
    let (w, h) = (gt.width(), gt.height());
    if gt.valid_count() == 0 {
        return Err(PyValueError::new_err(format!("gt: no valid pixel ({w}×{h}, all NaN or inf)")));
    }
    if let Some(m) = max_disp.filter(|m| !(m.is_finite() && *m > 0.0)) {
        return Err(PyValueError::new_err(format!("max_disp={m}: must be a positive number")));
    }
    let noc: Option<Vec<bool>> = match &noc_mask {
        Some(m) => {
            let view: ArrayView2<'_, bool> = m.as_array();
            if view.dim() != (h, w) {
                let (mh, mw) = view.dim();
                return Err(PyValueError::new_err(format!("noc_mask: {mw}×{mh} but gt is {w}×{h}")));
            }
            Some(view.iter().copied().collect())
        }
        None => None,
    };
    let (pred, upscale) = stereodnn_metrics::match_resolution(&pred, w, h).map_err(|e| {
        PyValueError::new_err(format!("pred does not match gt: {}", stereodnn_core::error_line(&e)))
    })?;
    let mut ev = stereodnn_metrics::Evaluator::new(stereodnn_metrics::EvalConfig { max_disp_px: max_disp });
    let masks = stereodnn_metrics::EvalMasks { noc: noc.as_deref(), obj_map: None };
    ev.add("pred", &pred, &gt, &masks).map_err(|e| value_error(&e))?;
    let report = serde_json::json!({
        "width": w,
        "height": h,
        "pred_upscale": upscale,
        "max_disp_px": max_disp,
        "summary": ev.summary(),
        "counts": ev.images()[0],
    });
    let json = py.import("json")?;
    json.call_method1("loads", (report.to_string(),))?.cast_into::<PyDict>().map_err(PyErr::from)
}

/// The names of the models bundled in this build (``Model(name)`` takes them).
#[pyfunction]
fn bundled_models() -> Vec<String> {
    stereodnn_predict::EMBEDDED.iter().map(|m| m.name.to_string()).collect()
}

#[pymodule]
#[pyo3(name = "_native")]
fn stereodnn_native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Model>()?;
    m.add_function(wrap_pyfunction!(depth_from_disparity, m)?)?;
    m.add_function(wrap_pyfunction!(point_cloud, m)?)?;
    m.add_function(wrap_pyfunction!(read_disparity, m)?)?;
    m.add_function(wrap_pyfunction!(read_image, m)?)?;
    m.add_function(wrap_pyfunction!(write_kitti_png, m)?)?;
    m.add_function(wrap_pyfunction!(write_pfm, m)?)?;
    m.add_function(wrap_pyfunction!(score, m)?)?;
    m.add_function(wrap_pyfunction!(bundled_models, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
