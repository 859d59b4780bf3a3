//! Running a [`Network`] on image pairs with a reusable workspace.
//!
//! The [`Engine`] keeps one workspace for the last input size: every activation buffer of the
//! network is allocated once (zeroed borders included) and reused, so a stream of frames of one size
//! allocates nothing after the first. Buffers (padded size `Hp × Wp`, features `h × w = Hp/2 × Wp/2`,
//! `P` planes, widths `w_s`, per stage `s` the grid `P/2^s × h/2^s × w/2^s`):
//! - two padded input images, three feature temporaries, the left and right feature maps;
//! - the fused first layer's 2D maps (or the one-channel correlation volume);
//! - per stage `a_s` (conv_a output, later the decoder output) and `b_s` (conv_b output = skip),
//!   `x_s` for s ≥ 1 (conv_c output of stage s − 1), the two middle buffers;
//! - the upsampler's P scratch (a few planes), the cost (`D × H × W`, or the channels-last
//!   `Hp × Wp × D` volume of the ML-argmax and its two ping-pong buffers) and the disparity.
//!
//! The 4D cost volume of the concat presets is never built.

use rayon::prelude::*;
pub use stereodnn_core::View;
use stereodnn_core::{DisparityMap, ImageRgb};

use stereodnn_kernels::conv::{Conv, Epilogue, Strided, SyncPtr};
use stereodnn_kernels::first_layer::{correlation_volume, FusedScratch};
pub use stereodnn_kernels::soft_argmax;
use stereodnn_kernels::volume::{round_up, Volume, VolumeShape};
use stereodnn_kernels::winograd::Winograd3d;
use stereodnn_kernels::Isa;
use stereodnn_refine::Estimate;

use crate::error::RuntimeError;
use crate::net::{First, Network, Preset, Tower};
use stereodnn_core::network::{CostVolumeKind, LayerKind};

/// Shape of one volume buffer: `(d, h, w, c, cs, pad_d, pad_hw)`.
type Shape = (usize, usize, usize, usize, usize, usize, usize);

fn shape(s: Shape) -> VolumeShape {
    VolumeShape { d: s.0, h: s.1, w: s.2, c: s.3, cs: s.4, pad_d: s.5, pad_hw: s.6 }
}

fn alloc(s: Shape) -> Volume {
    Volume::zeros(shape(s))
}

fn len(s: Shape) -> usize {
    shape(s).stored_len()
}

/// Every buffer shape of one inference, in one place for allocation and for the memory estimate.
struct Plan {
    height: usize,
    width: usize,
    hp: usize,
    wp: usize,
    h: usize,
    w: usize,
    planes: usize,
    image: Shape,
    feature: Shape,
    corr: Option<Shape>,
    a: Vec<Shape>,
    b: Vec<Shape>,
    x: Vec<Shape>,
    mid: Shape,
    ml_in: Option<Shape>,
    ml_hidden: Option<Shape>,
    ml_out: Option<Shape>,
    /// Floats of the soft-argmax cost `D × H × W` (0 for ML-argmax).
    cost_len: usize,
    /// Floats of the readout window's mass, `H × W` (0 for ML-argmax, which has no readout).
    mass_len: usize,
}

impl Plan {
    fn new(net: &Network, height: usize, width: usize) -> Result<Plan, RuntimeError> {
        if height == 0 || width == 0 {
            return Err(RuntimeError::BadSize(format!("{width}x{height}: images must not be empty")));
        }
        let t = net.layers();
        let s_count = t.stages();
        let (hp, wp) = stereodnn_core::preset::padded_size(s_count, height, width);
        let (h, w) = (hp / 2, wp / 2);
        let planes = stereodnn_core::preset::volume_planes(s_count, net.max_disp());
        // Channels of stage s's level (the last entry: the coarsest, the middle convs').
        let widths: Vec<usize> =
            t.down.iter().map(|s| s.conv_b.channels_out).chain([t.mid[1].channels_out]).collect();
        let f = t.features.conv1.channels_out;
        let image = (1, hp, wp, t.features.conv1.channels_in, 3, 0, 2);
        let feature = (1, h, w, f, net.conv1.out_cs(), 0, 2);
        let correlation = t.cost_volume.kind == LayerKind::CostVolume(CostVolumeKind::Correlation);
        let corr = correlation.then_some((planes, h, w, 1, 1, 1, 1));
        let first_cs = match &net.first {
            First::Concat { conv, .. } => conv.out_cs(),
            First::Correlation(c) => c.out_cs(),
        };
        let grid = |s: usize| (planes >> s, h >> s, w >> s);
        let mut a = Vec::new();
        let mut b = Vec::new();
        let mut x = Vec::new();
        for (s, st) in net.down.iter().enumerate() {
            let (d_, h_, w_) = grid(s);
            let cs = if s == 0 { first_cs } else { st.conv_b.out_cs() };
            a.push((d_, h_, w_, widths[s], cs, 1, 1));
            b.push((d_, h_, w_, widths[s], st.conv_b.out_cs(), 1, 1));
            let (d2, h2, w2) = grid(s + 1);
            x.push((d2, h2, w2, widths[s + 1], st.conv_c.out_cs(), 1, 1));
        }
        let (dm, hm, wm) = grid(s_count);
        let mid = (dm, hm, wm, widths[s_count], net.mid_b.out_cs(), 1, 1);
        let d = net.max_disp();
        let (ml_in, ml_hidden, ml_out, cost_len, mass_len) = if !net.aggregator.is_empty() {
            let hidden = net.aggregator[0].out_cs();
            (
                Some((1, hp, wp, d, round_up(d, 16), 0, 1)),
                Some((1, hp, wp, d, hidden, 0, 1)),
                Some((1, hp, wp, 1, net.aggregator[4].out_cs(), 0, 1)),
                0,
                0,
            )
        } else {
            (None, None, None, d * height * width, height * width)
        };
        Ok(Plan {
            height,
            width,
            hp,
            wp,
            h,
            w,
            planes,
            image,
            feature,
            corr,
            a,
            b,
            x,
            mid,
            ml_in,
            ml_hidden,
            ml_out,
            cost_len,
            mass_len,
        })
    }

    /// Floats of every buffer together.
    fn floats(&self, net: &Network) -> usize {
        let mut n = 2 * len(self.image) + 5 * len(self.feature);
        n += match &net.first {
            First::Concat { conv, .. } => conv.scratch_len(self.h, self.w),
            First::Correlation(_) => 0,
        };
        n += self.corr.map_or(0, len);
        n += self.a.iter().chain(&self.b).chain(&self.x).map(|s| len(*s)).sum::<usize>();
        n += 2 * len(self.mid);
        n += net.upsampler.scratch_len(self.planes, self.h, self.w);
        n += self.ml_in.map_or(0, len) + 2 * self.ml_hidden.map_or(0, len) + self.ml_out.map_or(0, len);
        n + self.cost_len + self.height * self.width + self.mass_len
    }
}

/// All buffers of one input size.
struct Workspace {
    plan: Plan,
    img_l: Volume,
    img_r: Volume,
    /// Tower temporaries.
    t: [Volume; 3],
    fl: Volume,
    fr: Volume,
    fused: Option<FusedScratch>,
    corr: Option<Volume>,
    a: Vec<Volume>,
    b: Vec<Volume>,
    x: Vec<Volume>,
    mid_a: Volume,
    mid_b: Volume,
    up_scratch: Volume,
    ml_in: Option<Volume>,
    ml_h: Option<[Volume; 2]>,
    ml_out: Option<Volume>,
    cost: Vec<f32>,
    disparity: Vec<f32>,
    /// The readout window's probability mass per pixel, from the soft-argmax pass.
    mass: Vec<f32>,
}

impl Workspace {
    fn new(net: &Network, height: usize, width: usize) -> Result<Workspace, RuntimeError> {
        let plan = Plan::new(net, height, width)?;
        let fused = match &net.first {
            First::Concat { conv, .. } => Some(conv.alloc_scratch(plan.h, plan.w)),
            First::Correlation(_) => None,
        };
        Ok(Workspace {
            img_l: alloc(plan.image),
            img_r: alloc(plan.image),
            t: [alloc(plan.feature), alloc(plan.feature), alloc(plan.feature)],
            fl: alloc(plan.feature),
            fr: alloc(plan.feature),
            fused,
            corr: plan.corr.map(alloc),
            a: plan.a.iter().map(|s| alloc(*s)).collect(),
            b: plan.b.iter().map(|s| alloc(*s)).collect(),
            x: plan.x.iter().map(|s| alloc(*s)).collect(),
            mid_a: alloc(plan.mid),
            mid_b: alloc(plan.mid),
            up_scratch: net.upsampler.alloc_scratch(plan.planes, plan.h, plan.w),
            ml_in: plan.ml_in.map(alloc),
            ml_h: plan.ml_hidden.map(|s| [alloc(s), alloc(s)]),
            ml_out: plan.ml_out.map(alloc),
            cost: stereodnn_kernels::volume::zeroed(plan.cost_len),
            disparity: vec![0.0; plan.height * plan.width],
            mass: vec![0.0; plan.mass_len],
            plan,
        })
    }

    fn bytes(&self) -> usize {
        let mut n = self.img_l.bytes() + self.img_r.bytes() + self.fl.bytes() + self.fr.bytes();
        n += self.t.iter().map(Volume::bytes).sum::<usize>();
        n += self.corr.as_ref().map_or(0, Volume::bytes);
        n += self.a.iter().chain(&self.b).chain(&self.x).map(Volume::bytes).sum::<usize>();
        n += self.mid_a.bytes() + self.mid_b.bytes() + self.up_scratch.bytes();
        n += self.ml_in.as_ref().map_or(0, Volume::bytes) + self.ml_out.as_ref().map_or(0, Volume::bytes);
        n += self.ml_h.as_ref().map_or(0, |v| v[0].bytes() + v[1].bytes());
        n += (self.cost.len() + self.disparity.len() + self.mass.len()) * 4;
        n + self.fused.as_ref().map_or(0, FusedScratch::bytes)
    }
}

/// Estimated peak bytes of the runtime for one inference of `preset` (max disparity `max_disp`) at
/// `height × width`: the workspace plus the packed weights (both exact for this CPU's kernels), plus
/// the input/output images' own copies. Use it to refuse requests that would not fit in memory.
pub fn estimate_peak_bytes(
    preset: Preset,
    max_disp: usize,
    height: usize,
    width: usize,
) -> Result<u64, RuntimeError> {
    let net = Network::zeros(preset, max_disp, Isa::detect())?;
    let plan = Plan::new(&net, height, width)?;
    let io = 2 * 3 * height * width + 2 * height * width;
    Ok(((plan.floats(&net) + io) * 4 + net.weight_bytes() + transient_bytes()) as u64)
}

/// The kernels' per-call buffers beyond the workspace: each rayon worker's Winograd blocks.
pub(crate) fn transient_bytes() -> usize {
    rayon::current_num_threads() * Winograd3d::SCRATCH_BYTES_PER_THREAD
}

/// A network plus the workspace of the last input size.
pub struct Engine {
    net: Network,
    ws: Option<Workspace>,
}

impl Engine {
    /// Wrap a loaded network.
    pub fn new(net: Network) -> Engine {
        Engine { net, ws: None }
    }

    /// Load a weights file (see [`Network::load`]).
    pub fn from_file(path: &std::path::Path, expected: Option<Preset>) -> Result<Engine, RuntimeError> {
        Ok(Engine::new(Network::load(path, expected)?))
    }

    /// The network.
    pub fn network(&self) -> &Network {
        &self.net
    }

    /// Allocate the workspace for `height × width` inputs (done by the first inference otherwise).
    pub fn prepare(&mut self, height: usize, width: usize) -> Result<(), RuntimeError> {
        let same = self.ws.as_ref().is_some_and(|w| (w.plan.height, w.plan.width) == (height, width));
        if !same {
            self.ws = None; // free the old one first
            self.ws = Some(Workspace::new(&self.net, height, width)?);
        }
        Ok(())
    }

    /// Bytes of the current workspace (0 before the first inference).
    pub fn workspace_bytes(&self) -> usize {
        self.ws.as_ref().map_or(0, Workspace::bytes)
    }

    /// Left-view disparity (px) of a rectified pair.
    pub fn infer(&mut self, left: &ImageRgb, right: &ImageRgb) -> Result<DisparityMap, RuntimeError> {
        self.infer_view(left, right, View::Left)
    }

    /// Disparity (px) of one view of a rectified pair: [`View::Right`] is the right image's, whose
    /// pixel `x` matches left pixel `x + d` (the twin towers' second output in training).
    pub fn infer_view(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
        view: View,
    ) -> Result<DisparityMap, RuntimeError> {
        let (w, h) = (left.width(), left.height());
        let disparity = self.infer_slice_view(left, right, view)?;
        DisparityMap::from_dense(w, h, disparity.to_vec()).map_err(|e| RuntimeError::BadSize(e.to_string()))
    }

    /// A second left-view disparity (px) of a rectified pair, from the mirrored pair: both images
    /// mirrored left-right and swapped are a rectified pair whose right view is the left image
    /// mirrored, so the network's right view of it, mirrored back, estimates the left view again.
    /// The feature towers and 3D kernels are not mirror-symmetric, so its errors differ from
    /// [`Engine::infer`]'s; pooling the two is what [`crate::WeightedMedian::apply_pooled`] is for.
    /// Needs a twin network (not single-tower, which was trained for the left view only).
    pub fn infer_mirrored(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
    ) -> Result<DisparityMap, RuntimeError> {
        self.check_twin()?;
        Ok(self.infer_view(&right.mirrored(), &left.mirrored(), View::Right)?.mirrored())
    }

    fn check_twin(&self) -> Result<(), RuntimeError> {
        if !self.net.preset.twin() {
            return Err(RuntimeError::BadSetting(format!(
                "the {} network has no trained right view, so the mirrored pair gives no second estimate",
                self.net.preset
            )));
        }
        Ok(())
    }

    /// [`Engine::infer_view`] and the network's confidence in each pixel: the probability mass of
    /// the readout's window (the second output of [`soft_argmax`]; 1 everywhere with
    /// [`Readout::Full`]). `None` for ML-argmax networks, which regress disparity without a
    /// distribution over it.
    pub fn infer_view_with_confidence(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
        view: View,
    ) -> Result<Estimate, RuntimeError> {
        let disparity = self.infer_view(left, right, view)?;
        if self.net.preset.ml_argmax() {
            return Ok(Estimate { disparity, confidence: None });
        }
        let ws = self.ws.as_ref().ok_or_else(|| RuntimeError::BadSize("no workspace".into()))?;
        Ok(Estimate { disparity, confidence: Some(ws.mass[..left.width() * left.height()].to_vec()) })
    }

    /// [`Engine::infer_mirrored`] with its confidence, mirrored back like the map.
    pub fn infer_mirrored_with_confidence(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
    ) -> Result<Estimate, RuntimeError> {
        self.check_twin()?;
        Ok(self.infer_view_with_confidence(&right.mirrored(), &left.mirrored(), View::Right)?.mirrored())
    }

    /// Left-view disparity (px), `[H][W]`, borrowed from the workspace (no allocation after the first
    /// call at this size).
    pub fn infer_slice(&mut self, left: &ImageRgb, right: &ImageRgb) -> Result<&[f32], RuntimeError> {
        self.infer_slice_view(left, right, View::Left)
    }

    fn infer_slice_view(
        &mut self,
        left: &ImageRgb,
        right: &ImageRgb,
        view: View,
    ) -> Result<&[f32], RuntimeError> {
        if (left.width(), left.height()) != (right.width(), right.height()) {
            return Err(RuntimeError::BadSize(format!(
                "left is {}x{}, right is {}x{}",
                left.width(),
                left.height(),
                right.width(),
                right.height()
            )));
        }
        self.prepare(left.height(), left.width())?;
        let ws = self.ws.as_mut().ok_or_else(|| RuntimeError::BadSize("no workspace".into()))?;
        run(&self.net, ws, left.data(), right.data(), view)?;
        Ok(&ws.disparity)
    }
}

/// Copy a planar `[3][H][W]` image into the padded channels-last input, replicating the last row and
/// column into the padding up to `Hp × Wp`.
fn load_image(src: &[f32], height: usize, width: usize, dst: &mut Volume) {
    let VolumeShape { h: hp, w: wp, .. } = dst.shape();
    let g = dst.geom();
    let ptr = SyncPtr(dst.data_mut().as_mut_ptr());
    (0..hp).into_par_iter().for_each(|y| {
        let sy = y.min(height - 1);
        for x in 0..wp {
            let sx = x.min(width - 1);
            let o = g.offset(0, y as isize, x as isize);
            for c in 0..3 {
                // SAFETY: row y is written by this task only; o + c is inside the volume.
                unsafe { *ptr.get().add(o + c) = src[(c * height + sy) * width + sx] };
            }
        }
    });
}

fn tower(net: &Network, img: &Volume, t: &mut [Volume; 3], out: &mut Volume) -> Result<(), RuntimeError> {
    let [t0, t1, t2] = t;
    match &net.tower {
        Tower::Residual { blocks, conv_out } => {
            net.conv1.forward(img, t0, Epilogue::ELU)?;
            // x in t0, temp t1, result t2, then swap t0/t2.
            let (mut x, mut y) = (t0, t2);
            for (a, b) in blocks {
                a.forward(x, t1, Epilogue::ELU)?;
                b.forward(t1, y, Epilogue { pre_elu: false, residual: Some(x) })?;
                std::mem::swap(&mut x, &mut y);
            }
            conv_out.forward(x, out, Epilogue::NONE)?;
        }
        Tower::Plain(convs) => {
            net.conv1.forward(img, t0, Epilogue::ELU)?;
            let n = convs.len();
            let (mut x, mut y) = (t0, t1);
            for (i, c) in convs.iter().enumerate() {
                if i + 1 == n {
                    c.forward(x, out, Epilogue::ELU)?;
                } else {
                    c.forward(x, y, Epilogue::ELU)?;
                    std::mem::swap(&mut x, &mut y);
                }
            }
        }
    }
    Ok(())
}

fn conv3(c: &Conv, input: &Volume, out: &mut Volume) -> Result<(), RuntimeError> {
    Ok(c.forward(input, out, Epilogue::ELU)?)
}

/// Per-step wall times, printed to stderr when `STEREODNN_PROFILE` is set (development aid).
struct Profile {
    on: bool,
    t: std::time::Instant,
}

impl Profile {
    fn new() -> Profile {
        static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        let on = *ON.get_or_init(|| std::env::var_os("STEREODNN_PROFILE").is_some());
        Profile { on, t: std::time::Instant::now() }
    }

    fn step(&mut self, name: &str) {
        if self.on {
            eprintln!("  {name:<28} {:8.2} ms", self.t.elapsed().as_secs_f64() * 1e3);
            self.t = std::time::Instant::now();
        }
    }
}

fn run(
    net: &Network,
    ws: &mut Workspace,
    left: &[f32],
    right: &[f32],
    view: View,
) -> Result<(), RuntimeError> {
    let mut prof = Profile::new();
    let (height, width) = (ws.plan.height, ws.plan.width);
    load_image(left, height, width, &mut ws.img_l);
    load_image(right, height, width, &mut ws.img_r);
    prof.step("load images");
    tower(net, &ws.img_l, &mut ws.t, &mut ws.fl)?;
    tower(net, &ws.img_r, &mut ws.t, &mut ws.fr)?;
    prof.step("feature towers");
    let s_count = net.down.len();
    // First 3D layer → a_0 (or mid_a when S = 0).
    {
        let dst = if s_count == 0 { &mut ws.mid_a } else { &mut ws.a[0] };
        let (first, fused, corr) = (&net.first, ws.fused.as_mut(), ws.corr.as_mut());
        match view {
            View::Left => match (first, fused, corr) {
                (First::Concat { conv, .. }, Some(scratch), _) => {
                    conv.forward(&ws.fl, &ws.fr, scratch, dst)?
                }
                (First::Correlation(c), _, Some(vol)) => {
                    correlation_volume(&ws.fl, &ws.fr, vol)?;
                    conv3(c, vol, dst)?;
                }
                _ => return Err(RuntimeError::BadSize("workspace does not match the network".into())),
            },
            // The right view's volume, plane j = [f_R(x), f_L(x + j)] (zero where x + j ≥ w), is the
            // left-view volume of the mirrored maps with the roles swapped (mirrored f_R as the
            // reference), mirrored back. Its first conv is then the mirror of the x-reversed
            // kernel's output over that volume (stride 1, padding 1 on both sides): the fused
            // left-view kernels serve unchanged, and the layers after it need no change at all.
            View::Right => {
                ws.fl.mirror_w();
                ws.fr.mirror_w();
                match (first, fused, corr) {
                    (First::Concat { mirrored, .. }, Some(scratch), _) => {
                        mirrored.forward(&ws.fr, &ws.fl, scratch, dst)?;
                        dst.mirror_w();
                    }
                    (First::Correlation(c), _, Some(vol)) => {
                        correlation_volume(&ws.fr, &ws.fl, vol)?;
                        vol.mirror_w();
                        conv3(c, vol, dst)?;
                    }
                    _ => return Err(RuntimeError::BadSize("workspace does not match the network".into())),
                }
            }
        }
    }
    prof.step("first 3D layer");
    for (s, st) in net.down.iter().enumerate() {
        if let Some(a) = &st.conv_a {
            conv3(a, &ws.x[s - 1], &mut ws.a[s])?;
            prof.step("down conv_a");
        }
        conv3(&st.conv_b, &ws.a[s], &mut ws.b[s])?;
        prof.step("down conv_b");
        conv3(&st.conv_c, &ws.b[s], &mut ws.x[s])?;
        prof.step("down conv_c");
    }
    if let Some(m) = &net.mid_a {
        conv3(m, &ws.x[s_count - 1], &mut ws.mid_a)?;
    }
    conv3(&net.mid_b, &ws.mid_a, &mut ws.mid_b)?;
    prof.step("mid");
    // Decoder: a_s = ELU(ELU(deconv(u_{s+1})) + b_s).
    for s in (0..s_count).rev() {
        let (lo, hi) = ws.a.split_at_mut(s + 1);
        let input = if s + 1 == s_count { &ws.mid_b } else { &hi[0] };
        net.up[s].forward(input, &mut lo[s], Epilogue { pre_elu: true, residual: Some(&ws.b[s]) })?;
        prof.step("up deconv");
    }
    let u = if s_count == 0 { &ws.mid_b } else { &ws.a[0] };
    let d = net.max_disp();
    if !net.aggregator.is_empty() {
        let (Some(ml_in), Some([h0, h1]), Some(ml_out)) =
            (ws.ml_in.as_mut(), ws.ml_h.as_mut(), ws.ml_out.as_mut())
        else {
            return Err(RuntimeError::BadSize("workspace does not match the network".into()));
        };
        let (hp, wp) = (ws.plan.hp, ws.plan.wp);
        let dst =
            Strided { base: ml_in.offset(0, 0, 0), sd: 1, sy: ml_in.row_stride(), sx: ml_in.shape().cs };
        net.upsampler.forward(u, &mut ws.up_scratch, (d, hp, wp), ml_in.data_mut(), dst)?;
        let ag = &net.aggregator;
        conv3(&ag[0], ml_in, h0)?;
        conv3(&ag[1], h0, h1)?;
        conv3(&ag[2], h1, h0)?;
        conv3(&ag[3], h0, h1)?;
        ag[4].forward(h1, ml_out, Epilogue::NONE)?;
        let scale = d as f32;
        for y in 0..height {
            for x in 0..width {
                let v = ml_out.get(0, y, x, 0);
                ws.disparity[y * width + x] = scale / (1.0 + (-v).exp());
            }
        }
    } else {
        let dst = Strided { base: 0, sd: height * width, sy: width, sx: 1 };
        net.upsampler.forward(u, &mut ws.up_scratch, (d, height, width), &mut ws.cost, dst)?;
        prof.step("upsampler");
        soft_argmax(net.isa, net.readout, &ws.cost, (d, height, width), &mut ws.disparity, &mut ws.mass);
        prof.step("soft argmax");
    }
    Ok(())
}
