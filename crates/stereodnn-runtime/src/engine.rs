//! Running a [`Network`] on image pairs with a reusable workspace.
//!
//! The [`Engine`] keeps one workspace for the last input size, allocated once (zeroed borders
//! included) and reused, so a stream of frames of one size allocates nothing after the first.
//! Sizes (padded input `Hp × Wp`, features `h × w = Hp/2 × Wp/2`, `P` half-resolution planes,
//! level `s` the grid `P/2^s × h/2^s × w/2^s`):
//! - two padded input images, three feature temporaries, the left and right feature maps;
//! - the fused first layer's 2D maps (or, for correlation, a slab of the one-channel volume);
//! - per level `s ≥ 1` its input `x_{s−1}` (conv_c's output of level `s − 1`), the encoder's
//!   conv_a and conv_b outputs (`b_s` is the skip, which the decoder's step turns into its output
//!   `u_s` in place); the two middle buffers;
//! - the upsampler's scratch (a few channel-major rows per plane), the cost (`D × H × W`, or the
//!   channels-last `Hp × Wp × D` volume of the ML-argmax and its hidden maps) and the disparity.
//!
//! # Memory
//! Level 0's first-layer output is never held whole (with 32 channels a level-0 volume is 0.66 GB
//! at 640 × 480, D = 128, where its two volumes were 1.3 GB of the 2.2 GB peak): level 0 runs in
//! slabs of a few planes (`stereodnn_kernels::volume` docs). The encoder pass streams each slab of
//! the first layer's output through conv_b into conv_c, which writes its planes of `x_0`; the
//! decoder pass adds the transposed conv of `u_1` into the skip `b_0` (conv_b's output) in place
//! and feeds it to the upsampler, which writes its planes of the cost.
//!
//! How much of `b_0` is held between the passes is chosen per input size against a memory budget
//! ([`MemoryPlan`], [`plan_memory`]; default [`DEFAULT_MEMORY_BUDGET_BYTES`]): the planes kept
//! (`0 .. kept`, whole slabs) are packed to half precision by the encoder pass
//! ([`stereodnn_kernels::half_store`]: half the memory, 2⁻¹¹ relative rounding) and unpacked
//! slab by slab by the decoder pass, which computes the slabs past them again (conv_b and the
//! first layer's plane sums twice over those planes) and rounds them the same way, so every plan
//! gives the same bits. All kept is the fastest plan, none the least memory. On the six real
//! validation pairs the rounding changes no D1 and EPE by under 10⁻⁵ px. The decoder pass writes
//! the cost's planes of a slab after it has read that slab's held halves, so the cost takes the
//! held skip's memory where a slab's halves outweigh its cost planes (16 channels and more).
//!
//! Every other activation is a role of a liveness-based arena (`arena.rs`): buffers
//! whose live steps do not meet share memory, e.g. `x_0`, then `b_1` in one buffer, and level
//! 2's volumes in the slabs'. The small preset at 640 × 480, D = 128 keeps all of `b_0` at half
//! precision within 1 GB (0.95 GB estimated in all; the baseline at 1025 × 321, D = 136 needs
//! 1.35 GB for that and keeps none of it within 1 GB).
//! The 4D cost volume of the concat presets is never built.

use rayon::prelude::*;
pub use stereodnn_core::View;
use stereodnn_core::{DisparityMap, ImageRgb};

use stereodnn_kernels::conv::{Conv, Epilogue, Strided, SyncPtr, UpsamplerPlanes};
use stereodnn_kernels::first_layer::{correlation_planes, FusedScratch};
use stereodnn_kernels::half_store;
pub use stereodnn_kernels::soft_argmax;
use stereodnn_kernels::volume::{round_up, Volume, VolumeShape};
use stereodnn_kernels::winograd::Winograd3d;
use stereodnn_kernels::Isa;
use stereodnn_refine::Estimate;

use crate::arena::{Arena, ArenaPlan, Layout, Role};
use crate::error::RuntimeError;
use crate::net::{First, Network, Preset, Tower};

/// Shape of one volume buffer: `(d, h, w, c, cs, pad_d, pad_hw)`.
type Shape = (usize, usize, usize, usize, usize, usize, usize);

fn shape(s: Shape) -> VolumeShape {
    VolumeShape { d: s.0, h: s.1, w: s.2, c: s.3, cs: s.4, pad_d: s.5, pad_hw: s.6 }
}

/// Most planes of one level-0 slab. Each slab's first-layer planes carry a halo plane on either
/// side (computed again by the neighbouring slab: 25 % more plane sums at 8 planes), and a pass
/// holds two slabs (the first layer's planes and conv_b's): 8 planes, with halos 10, are 0.1 GB
/// a slab at 640 × 480 with 32 channels.
const SLAB_PLANES: usize = 8;

/// Planes of the level-0 slabs for `planes` planes. Winograd's depth tiles take a volume's planes
/// in fours where they come in fours and in pairs otherwise, and conv_c's stride 2 pairs them: a
/// slab must start where a tile of the whole volume does and hold whole tiles, to sum exactly as
/// the whole volume does. So: where `planes` is a multiple of 4, the largest divisor of it that
/// is a multiple of 4 up to `most` (4 at least); else the largest even divisor up to `most`. A
/// divisor, so every slab has the same shape. With `S ≥ 1` stages `P` is a multiple of 2.
fn slab_planes(planes: usize, most: usize) -> usize {
    let step = if planes.is_multiple_of(4) { 4 } else { 2 };
    (1..=most.max(step) / step).rev().map(|k| step * k).find(|&k| planes.is_multiple_of(k)).unwrap_or(planes)
}

/// Arena roles of the encoder-decoder's levels `s ≥ 1`.
#[derive(Clone, Copy, Debug)]
struct LevelRoles {
    /// conv_a's output (encoder).
    a: usize,
    /// conv_b's output, the decoder's skip, which the decoder's step at this level turns into
    /// its output `u_s` in place ([`stereodnn_kernels::conv::Deconv3d::forward_planes_skip`]:
    /// one volume a level instead of two).
    b: usize,
}

/// Arena roles of level 0 when it runs in slabs (`S ≥ 1`), per pass (encoder, decoder); a pass
/// without slabs of its own (all its planes in the kept skip) has none.
#[derive(Clone, Copy, Debug)]
struct SlabRoles {
    /// The first layer's planes of the slab and its halo.
    a: [Option<usize>; 2],
    /// conv_b's planes of the slab, its front padding holding the plane before; in the decoder
    /// they become the decoder's output in place.
    b: [Option<usize>; 2],
    /// conv_b's output planes `0 .. kept` (the skip `b_0`) at half precision
    /// ([`stereodnn_kernels::half_store`], two per float of a flat role), packed by the encoder
    /// pass and unpacked slab by slab by the decoder's; the cost then goes where the slabs read
    /// already were, where it fits behind the reads ([`cost_fits_behind_reads`]).
    kept: Option<usize>,
}

/// The arena roles of one inference.
#[derive(Clone, Debug)]
struct Roles {
    img: [usize; 2],
    t: [usize; 3],
    feat: [usize; 2],
    /// The correlation planes the first layer's slab reads, per pass (correlation presets).
    corr: [Option<usize>; 2],
    slabs: Option<SlabRoles>,
    /// `x[s]`: conv_c's output of level s, level s + 1's input.
    x: Vec<usize>,
    /// Levels 1 … S − 1 (index s − 1).
    levels: Vec<LevelRoles>,
    mid: [usize; 2],
    up_scratch: usize,
    /// The soft-argmax cost, flat `[D][H][W]` at the front of its role: the held skip's role
    /// where the cost fits behind the decoder's reads ([`cost_fits_behind_reads`]), else its own.
    cost: Option<usize>,
    /// ML-argmax: its input, the four hidden maps, its output.
    ml: Option<[usize; 6]>,
}

/// The steps of one inference, in order, that the arena's roles are live at: load, towers,
/// level 0's encoder pass (S = 0: the first layer into mid_a), conv_a, conv_b, conv_c of each
/// level s ≥ 1, mid_a, mid_b, the decoder of each level s ≥ 1 from the coarsest, level 0's
/// decoder pass (upsampler included), the readout (ML-argmax: one step per conv).
#[derive(Clone, Copy, Debug)]
struct Steps {
    stages: usize,
}

impl Steps {
    const LOAD: usize = 0;
    const TOWERS: usize = 1;
    const ENC0: usize = 2;

    /// conv_a, conv_b, conv_c (`k` = 0, 1, 2) of level `s ≥ 1`.
    fn conv(self, s: usize, k: usize) -> usize {
        3 * s + k
    }

    fn mid_a(self) -> usize {
        if self.stages == 0 {
            Self::ENC0
        } else {
            self.conv(self.stages, 0)
        }
    }

    fn mid_b(self) -> usize {
        self.mid_a() + 1
    }

    /// The decoder of level `s ≥ 1`.
    fn up(self, s: usize) -> usize {
        self.mid_b() + (self.stages - s)
    }

    fn dec0(self) -> usize {
        self.mid_b() + self.stages.max(1)
    }

    /// The readout's first step (the ML-argmax's conv `i` is `readout() + i`).
    fn readout(self) -> usize {
        self.dec0() + 1
    }
}

/// Every buffer shape of one inference and the arena that holds them, in one place for
/// allocation and for the memory estimate.
struct Plan {
    height: usize,
    width: usize,
    hp: usize,
    wp: usize,
    planes: usize,
    /// Planes of one level-0 slab (`S ≥ 1`).
    slab: usize,
    /// Level-0 planes the decoder pass reads, `0 .. read` (a multiple of the slab; the planes
    /// past D/2 have no output below D).
    read: usize,
    /// Planes of the skip `b_0` kept from the encoder pass, `0 .. kept` (a multiple of the slab,
    /// at most `read`): the decoder pass recomputes the slabs of `kept .. read` only.
    kept: usize,
    steps: Steps,
    roles: Roles,
    arena: ArenaPlan,
    /// Floats of each rayon worker's row buffer of the in-place decoder steps (the widest
    /// level's row).
    deconv_row: usize,
}

/// Level-0 planes the decoder pass reads: the slabs of `slab` planes that start at or below D/2
/// (`P` planes in all; without stages, none: level 0 has no decoder pass).
fn decoder_planes(stages: usize, planes: usize, slab: usize, max_disp: usize) -> usize {
    if stages == 0 {
        return 0;
    }
    planes.min((max_disp.div_ceil(2) / slab + 1) * slab)
}

/// Floats of a flat role that holds `planes` stored planes (borders included) of a volume of
/// `slab`'s layout at half precision, two halves a float.
fn held_floats(planes: usize, slab: VolumeShape) -> usize {
    (planes * plane_halves(slab)).div_ceil(2)
}

/// Halves of one stored plane (borders included) of `slab`'s layout.
fn plane_halves(slab: VolumeShape) -> usize {
    let VolumeShape { h, w, cs, pad_hw, .. } = slab;
    (h + 2 * pad_hw) * (w + 2 * pad_hw) * cs
}

/// Whether the cost (`max_disp` planes of `hw` floats) can be written from the front of the held
/// skip's role (`kept` planes of `slab`'s layout, [`held_floats`]) without ever overwriting a
/// held slab the decoder pass has yet to read. Processing slab `j` (planes `p0 = j·K … p0 + K`)
/// first reads held slab `j`, then writes the cost's disparities below `2·(p0 + K − 1)` (the
/// upsampler's planes up to `p0 + K − 1`, two disparities each; the last slab of all writes the
/// rest, and no held slab comes after it); held slab `j + 1` starts at half
/// `(j + 1)·K·plane_stride`. True where a slab's halves take at least the floats of its cost
/// (from 16 channels at level 0 the skip's plane is larger than two disparities' planes).
fn cost_fits_behind_reads(slab: VolumeShape, kept: usize, max_disp: usize, hw: usize) -> bool {
    let k = slab.d;
    (1..kept / k).all(|next| {
        // The slab before a held one is never the last of all (`usize::MAX` planes).
        let written = upsampler_planes_of_slab((next - 1) * k, k, usize::MAX).end;
        (2 * written).min(max_disp) * hw <= held_slab_start(slab, next)
    })
}

/// The upsampler planes `j` that the decoder pass emits with the slab of planes `p0 .. p0 + k`
/// (of `planes`): plane j reads u_0's planes j and j + 1 and writes disparities 2j and 2j + 1, so
/// a slab emits the planes before its last (its front padding holds the plane before it), the
/// last slab of all the rest.
fn upsampler_planes_of_slab(p0: usize, k: usize, planes: usize) -> std::ops::Range<usize> {
    let end = if p0 + k == planes { planes } else { p0 + k - 1 };
    p0.saturating_sub(1)..end
}

/// The first float of a flat role of halves ([`held_floats`], `slab`'s layout) that holds a half of
/// held slab `j`.
fn held_slab_start(slab: VolumeShape, j: usize) -> usize {
    j * slab.d * plane_halves(slab) / 2
}

/// The halves stored in a flat role's floats ([`held_floats`]).
fn as_halves(floats: &mut [f32]) -> &mut [u16] {
    // SAFETY: u16's alignment (2) divides f32's (4) and the new slice covers exactly the same
    // bytes, borrowed exclusively for the same lifetime; every bit pattern is a valid u16 and a
    // valid f32, so neither view can observe an invalid value.
    unsafe { std::slice::from_raw_parts_mut(floats.as_mut_ptr().cast::<u16>(), floats.len() * 2) }
}

/// How plans are made beyond the budget: the engine's defaults, which tests change to reach every
/// path at small sizes.
#[derive(Clone, Copy, Debug)]
struct PlanKnobs {
    /// Most planes of a level-0 slab ([`SLAB_PLANES`]).
    most_slab: usize,
    /// Planes of level 0's skip to keep whatever the budget (`None`: as the budget allows).
    kept: Option<usize>,
    /// Whether the cost may share the held skip's memory ([`cost_fits_behind_reads`]).
    share_cost: bool,
}

impl PlanKnobs {
    const DEFAULT: PlanKnobs = PlanKnobs { most_slab: SLAB_PLANES, kept: None, share_cost: true };
}

impl Plan {
    /// The plan for `height × width` inputs that keeps the most of level 0's skip (in whole
    /// slabs) within `budget` bytes ([`Plan::peak_bytes`]); if none that keeps some fits, the
    /// one keeping none. `knobs.kept` forces a number of kept planes instead (tests).
    fn choose(
        net: &Network,
        (height, width): (usize, usize),
        budget: u64,
        knobs: PlanKnobs,
    ) -> Result<Plan, RuntimeError> {
        let least = Plan::new(net, height, width, knobs, 0)?;
        if let Some(kept) = knobs.kept {
            return Plan::new(net, height, width, knobs, kept.min(least.read));
        }
        // The most kept planes first: each kept slab spares the decoder pass its recomputation.
        for kept in (1..=least.read / least.slab.max(1)).rev().map(|n| n * least.slab) {
            let plan = Plan::new(net, height, width, knobs, kept)?;
            if plan.peak_bytes(net) <= budget {
                return Ok(plan);
            }
        }
        Ok(least)
    }

    /// The plan for `height × width` inputs, level 0 in slabs of at most `knobs.most_slab` planes, its
    /// skip's planes `0 .. kept` kept (rounded down to whole slabs, at most the planes read).
    fn new(
        net: &Network,
        height: usize,
        width: usize,
        knobs: PlanKnobs,
        kept: usize,
    ) -> Result<Plan, RuntimeError> {
        if height == 0 || width == 0 {
            return Err(RuntimeError::BadSize(format!("{width}x{height}: images must not be empty")));
        }
        let t = net.layers();
        let s_count = t.stages();
        let (hp, wp) = stereodnn_core::preset::padded_size(s_count, height, width);
        let (h, w) = (hp / 2, wp / 2);
        let planes = stereodnn_core::preset::volume_planes(s_count, net.max_disp());
        // Level 0 in slabs of `slab` planes; without stages the middle convs run at level 0 and
        // it is held whole (one "slab" of every plane).
        let slab = if s_count == 0 { planes } else { slab_planes(planes, knobs.most_slab) };
        let read = decoder_planes(s_count, planes, slab, net.max_disp());
        let kept = kept.min(read) / slab * slab;
        // Whether the decoder pass computes some slabs again (the first layer's planes and conv_b
        // of the planes past the kept ones).
        let recompute = kept < read;
        // Channels of stage s's level (the last entry: the coarsest, the middle convs').
        let widths: Vec<usize> =
            t.down.iter().map(|s| s.conv_b.channels_out).chain([t.mid[1].channels_out]).collect();
        let f = t.features.conv1.channels_out;
        let first_cs = match &net.first {
            First::Concat { conv, .. } => conv.out_cs(),
            First::Correlation(c) => c.out_cs(),
        };
        let grid = |s: usize| (planes >> s, h >> s, w >> s);
        let d = net.max_disp();
        let correlation = matches!(net.first, First::Correlation(_));

        let steps = Steps { stages: s_count };
        let (load, towers, enc0) = (Steps::LOAD, Steps::TOWERS, Steps::ENC0);
        let conv_step = |s: usize, k: usize| steps.conv(s, k);
        let (mid_a_step, mid_b_step) = (steps.mid_a(), steps.mid_b());
        let up_step = |s: usize| steps.up(s);
        let (dec0, readout) = (steps.dec0(), steps.readout());

        let mut roles = Vec::new();
        let mut role = |layout: Layout, first: usize, last: usize| {
            roles.push(Role { layout, first, last });
            roles.len() - 1
        };
        let vol = |s: Shape| Layout::Volume(shape(s));
        let image = vol((1, hp, wp, t.features.conv1.channels_in, 3, 0, 2));
        let feature = vol((1, h, w, f, net.conv1.out_cs(), 0, 2));
        let img = [role(image, load, towers), role(image, load, towers)];
        let tmp =
            [role(feature, towers, towers), role(feature, towers, towers), role(feature, towers, towers)];
        // Concat presets read the features once, into the fused layer's 2D maps (at the towers'
        // step); correlation presets build their planes from them in each pass that runs the
        // first layer.
        let feat_last = match (correlation, recompute) {
            (true, true) => dec0,
            (true, false) => enc0,
            (false, _) => towers,
        };
        let feat = [role(feature, towers, feat_last), role(feature, towers, feat_last)];
        // A slab of the correlation volume: planes p0 − 2 … p0 + K + 1 for the first layer's
        // planes p0 − 1 … p0 + K (K + 2 interior planes and their halo).
        let corr_slab = vol((slab + 2, h, w, 1, 1, 1, 1));
        let corr = if !correlation {
            [None, None]
        } else if s_count == 0 {
            [Some(role(corr_slab, enc0, enc0)), None]
        } else {
            [Some(role(corr_slab, enc0, enc0)), recompute.then(|| role(corr_slab, dec0, dec0))]
        };
        let mut x = Vec::new();
        let mut levels = Vec::new();
        let mut slabs: Option<SlabRoles> = None;
        let mut cost_in_held = false;
        let mid_shape =
            |cs: usize| vol((grid(s_count).0, grid(s_count).1, grid(s_count).2, widths[s_count], cs, 1, 1));
        let mid = if s_count == 0 {
            [
                role(mid_shape(net.mid_b.out_cs()), enc0, mid_b_step),
                role(mid_shape(net.mid_b.out_cs()), mid_b_step, dec0),
            ]
        } else {
            let conv_b0 = &net.down[0].conv_b;
            let a0 = vol((slab, h, w, widths[0], first_cs, 1, 1));
            let b0 = vol((slab, h, w, widths[0], conv_b0.out_cs(), 1, 1));
            let b0_shape = shape((slab, h, w, widths[0], conv_b0.out_cs(), 1, 1));
            let mut held_len = held_floats(kept, b0_shape);
            // The soft-argmax cost shares the held skip's role where there is one: the decoder
            // pass writes the cost's planes of slab j after it has read held slab j, so the cost
            // goes where the slabs read already were, one volume of memory instead of two.
            if knobs.share_cost
                && kept > 0
                && net.aggregator.is_empty()
                && cost_fits_behind_reads(b0_shape, kept, d, height * width)
            {
                held_len = held_len.max(d * height * width);
                cost_in_held = true;
            }
            let held = Layout::Flat(held_len);
            slabs = Some(SlabRoles {
                // Both passes run conv_b's output in slabs; the decoder's first layer only where
                // it recomputes.
                a: [Some(role(a0, enc0, enc0)), recompute.then(|| role(a0, dec0, dec0))],
                b: [Some(role(b0, enc0, enc0)), (read > 0).then(|| role(b0, dec0, dec0))],
                kept: (kept > 0).then(|| role(held, enc0, if cost_in_held { readout } else { dec0 })),
            });
            for (s, st) in net.down.iter().enumerate() {
                let (d2, h2, w2) = grid(s + 1);
                let written = if s == 0 { enc0 } else { conv_step(s, 2) };
                let read = if s + 1 == s_count { mid_a_step } else { conv_step(s + 1, 0) };
                x.push(role(vol((d2, h2, w2, widths[s + 1], st.conv_c.out_cs(), 1, 1)), written, read));
                if s > 0 {
                    let (d_, h_, w_) = grid(s);
                    let level = vol((d_, h_, w_, widths[s], st.conv_b.out_cs(), 1, 1));
                    let u_read = if s == 1 { dec0 } else { up_step(s - 1) };
                    levels.push(LevelRoles {
                        a: role(level, conv_step(s, 0), conv_step(s, 1)),
                        b: role(level, conv_step(s, 1), u_read),
                    });
                }
            }
            let mid_b_read = if s_count >= 2 { up_step(s_count - 1) } else { dec0 };
            [
                role(mid_shape(net.mid_b.out_cs()), mid_a_step, mid_b_step),
                role(mid_shape(net.mid_b.out_cs()), mid_b_step, mid_b_read),
            ]
        };
        let up_scratch = role(Layout::Volume(net.upsampler.scratch_shape(planes, h, w)), dec0, dec0);
        let (cost, ml) = if cost_in_held {
            (slabs.and_then(|s| s.kept), None)
        } else if net.aggregator.is_empty() {
            (Some(role(Layout::Flat(d * height * width), dec0, readout)), None)
        } else {
            let hidden = vol((1, hp, wp, d, net.aggregator[0].out_cs(), 0, 1));
            let ml_in = role(vol((1, hp, wp, d, round_up(d, 16), 0, 1)), dec0, readout);
            let g = [0, 1, 2, 3].map(|i| role(hidden, readout + i, readout + i + 1));
            let out = role(vol((1, hp, wp, 1, net.aggregator[4].out_cs(), 0, 1)), readout + 4, readout + 4);
            (None, Some([ml_in, g[0], g[1], g[2], g[3], out]))
        };
        let roles_ids = Roles { img, t: tmp, feat, corr, slabs, x, levels, mid, up_scratch, cost, ml };
        // The in-place decoder steps' row buffer: the widest level's row.
        let deconv_row = (0..s_count).map(|s| (w >> s) * net.up[s].out_cs()).max().unwrap_or(0);
        Ok(Plan {
            height,
            width,
            hp,
            wp,
            planes,
            slab,
            read,
            kept,
            steps,
            roles: roles_ids,
            arena: ArenaPlan::new(roles),
            deconv_row,
        })
    }

    /// Floats of every buffer together (the rayon workers' row buffers included).
    fn floats(&self, net: &Network) -> usize {
        let (h, w) = (self.hp / 2, self.wp / 2);
        let fused = match &net.first {
            First::Concat { conv, .. } => conv.scratch_len(h, w),
            First::Correlation(_) => 0,
        };
        let mass_len = if net.aggregator.is_empty() { self.height * self.width } else { 0 };
        self.arena.floats()
            + fused
            + self.height * self.width
            + mass_len
            + rayon::current_num_threads() * self.deconv_row
    }

    /// Estimated peak bytes of one inference ([`estimate_peak_bytes`]): the workspace, the
    /// images' own copies (input pair, disparity map), the packed weights and the kernels'
    /// per-call buffers.
    fn peak_bytes(&self, net: &Network) -> u64 {
        let io = 2 * 3 * self.height * self.width + 2 * self.height * self.width;
        ((self.floats(net) + io) * 4 + net.weight_bytes() + transient_bytes() + PROCESS_BYTES) as u64
    }

    fn memory_plan(&self, net: &Network, budget: u64) -> MemoryPlan {
        MemoryPlan {
            skip_planes_kept: self.kept,
            skip_planes_read: self.read,
            peak_bytes: self.peak_bytes(net),
            budget_bytes: budget,
        }
    }
}

/// All buffers of one input size.
struct Workspace {
    plan: Plan,
    /// The plan's memory, as [`plan_memory`] reports it.
    memory: MemoryPlan,
    arena: Arena,
    fused: Option<FusedScratch>,
    disparity: Vec<f32>,
    /// The readout window's probability mass per pixel, from the soft-argmax pass.
    mass: Vec<f32>,
}

impl Workspace {
    fn new(net: &Network, plan: Plan, budget: u64) -> Workspace {
        let (height, width) = (plan.height, plan.width);
        let fused = match &net.first {
            First::Concat { conv, .. } => Some(conv.alloc_scratch(plan.hp / 2, plan.wp / 2)),
            First::Correlation(_) => None,
        };
        let mass_len = if net.aggregator.is_empty() { height * width } else { 0 };
        Workspace {
            arena: Arena::new(plan.arena.clone()),
            fused,
            disparity: vec![0.0; height * width],
            mass: vec![0.0; mass_len],
            memory: plan.memory_plan(net, budget),
            plan,
        }
    }

    fn bytes(&self) -> usize {
        let n = self.arena.bytes() + (self.disparity.len() + self.mass.len()) * 4;
        n + self.fused.as_ref().map_or(0, FusedScratch::bytes)
    }
}

/// The memory budget an [`Engine`] plans for unless told otherwise
/// ([`Engine::set_memory_budget`]): 1 GB (10⁹ bytes), for the peak resident memory of a whole
/// `stereodnn infer` ([`PROCESS_BYTES`] included in the estimate).
pub const DEFAULT_MEMORY_BUDGET_BYTES: u64 = 1_000_000_000;

/// What a process running an inference holds beyond the engine's own buffers and weights (the
/// program, the decoded images, the refinement's maps, thread stacks), counted in every estimate
/// so that a budget bounds the whole process: `stereodnn infer` measured 33–36 MB above the
/// estimate without it (640×480 at D = 128 and 740×500 at D = 64, peak RSS by `/usr/bin/time`).
pub const PROCESS_BYTES: usize = 40_000_000;

/// How an inference runs level 0 (the full-size 3D level), chosen per input size against a
/// memory budget, and its estimated peak memory.
///
/// Level 0 always runs in slabs of a few planes. Its skip `b_0` (conv_b's output, 0.33 GB at half
/// precision for the small preset at 640 × 480, D = 128) is needed twice, by the encoder and by
/// the decoder: the planes of it that are kept from the encoder pass are computed once, the others
/// (whole slabs) are computed again by the decoder pass (the first 3D layer and conv_b over the
/// same planes, rounded as the kept ones are: the same bits). Keeping every plane the decoder reads
/// is the fastest plan; keeping none needs the least memory. Which plan runs never changes the
/// output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryPlan {
    /// Planes of the skip kept from the encoder pass (`0 ..= skip_planes_read`).
    pub skip_planes_kept: usize,
    /// Planes of the skip the decoder reads (0 for networks without an encoder-decoder).
    pub skip_planes_read: usize,
    /// Estimated peak bytes of one inference with this plan ([`estimate_peak_bytes`]).
    pub peak_bytes: u64,
    /// The budget the plan was chosen under.
    pub budget_bytes: u64,
}

impl MemoryPlan {
    /// Whether level 0 is computed once: every skip plane the decoder reads is kept.
    pub fn computes_level0_once(&self) -> bool {
        self.skip_planes_kept == self.skip_planes_read
    }

    /// Whether the estimated peak is within the budget.
    pub fn fits(&self) -> bool {
        self.peak_bytes <= self.budget_bytes
    }
}

/// A budget in the unit it was given in: GB for whole GB (the default), else GiB with at most
/// two decimals (`--mem-limit-gib 1.5`: `1.5 GiB`).
fn budget_label(bytes: u64) -> String {
    if bytes > 0 && bytes.is_multiple_of(1_000_000_000) {
        return format!("{} GB", bytes / 1_000_000_000);
    }
    let s = format!("{:.2}", bytes as f64 / (1u64 << 30) as f64);
    let s = s.trim_end_matches('0').trim_end_matches('.');
    format!("{s} GiB")
}

impl std::fmt::Display for MemoryPlan {
    /// The plan in a phrase, e.g. "level 0 in slabs, its skip recomputed, to stay under 1 GB".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (kept, read, budget) =
            (self.skip_planes_kept, self.skip_planes_read, budget_label(self.budget_bytes));
        if read == 0 {
            write!(f, "no level-0 skip")
        } else if kept == read {
            write!(f, "level 0's skip kept whole, within the {budget} budget")
        } else if !self.fits() {
            write!(f, "level 0 in slabs, its skip recomputed, over the {budget} budget")
        } else if kept == 0 {
            write!(f, "level 0 in slabs, its skip recomputed, to stay under {budget}")
        } else {
            write!(f, "level 0 in slabs, {kept} of its {read} skip planes kept, to stay under {budget}")
        }
    }
}

/// The plan an [`Engine`] with memory budget `budget_bytes` runs one inference of `preset`
/// (max disparity `max_disp`) at `height × width` with: the one keeping the most of level 0's
/// skip within the budget, or the least memory if none fits (then
/// [`MemoryPlan::fits`] is false: refuse the request if the budget is a hard limit).
pub fn plan_memory(
    preset: Preset,
    max_disp: usize,
    height: usize,
    width: usize,
    budget_bytes: u64,
) -> Result<MemoryPlan, RuntimeError> {
    let net = Network::zeros(preset, max_disp, Isa::detect())?;
    let plan = Plan::choose(&net, (height, width), budget_bytes, PlanKnobs::DEFAULT)?;
    Ok(plan.memory_plan(&net, budget_bytes))
}

/// Estimated peak bytes of the runtime for one inference of `preset` (max disparity `max_disp`) at
/// `height × width` by an engine with the default budget ([`DEFAULT_MEMORY_BUDGET_BYTES`]; any
/// budget: [`plan_memory`]): the workspace plus the packed weights (both exact for this CPU's
/// kernels), plus the input/output images' own copies. Use it to refuse requests that would not
/// fit in memory.
pub fn estimate_peak_bytes(
    preset: Preset,
    max_disp: usize,
    height: usize,
    width: usize,
) -> Result<u64, RuntimeError> {
    Ok(plan_memory(preset, max_disp, height, width, DEFAULT_MEMORY_BUDGET_BYTES)?.peak_bytes)
}

/// The kernels' per-call buffers beyond the workspace: each rayon worker's Winograd blocks.
pub(crate) fn transient_bytes() -> usize {
    rayon::current_num_threads() * Winograd3d::SCRATCH_BYTES_PER_THREAD
}

/// A network plus the workspace of the last input size.
pub struct Engine {
    net: Network,
    ws: Option<Workspace>,
    /// The memory budget the plans are chosen under ([`plan_memory`]).
    budget: u64,
    /// [`PlanKnobs::DEFAULT`] but in tests.
    knobs: PlanKnobs,
}

impl Engine {
    /// Wrap a loaded network.
    pub fn new(net: Network) -> Engine {
        Engine { net, ws: None, budget: DEFAULT_MEMORY_BUDGET_BYTES, knobs: PlanKnobs::DEFAULT }
    }

    /// Load a weights file (see [`Network::load`]).
    pub fn from_file(path: &std::path::Path, expected: Option<Preset>) -> Result<Engine, RuntimeError> {
        Ok(Engine::new(Network::load(path, expected)?))
    }

    /// The network.
    pub fn network(&self) -> &Network {
        &self.net
    }

    /// Allocate the workspace for `height × width` inputs (done by the first inference otherwise),
    /// its plan chosen under the memory budget.
    pub fn prepare(&mut self, height: usize, width: usize) -> Result<(), RuntimeError> {
        let same = self.ws.as_ref().is_some_and(|w| (w.plan.height, w.plan.width) == (height, width));
        if !same {
            self.ws = None; // free the old one first
            let plan = Plan::choose(&self.net, (height, width), self.budget, self.knobs)?;
            self.ws = Some(Workspace::new(&self.net, plan, self.budget));
        }
        Ok(())
    }

    /// Plan for at most `bytes` of peak memory ([`plan_memory`]; default
    /// [`DEFAULT_MEMORY_BUDGET_BYTES`]): a larger budget lets level 0 be computed once, a
    /// smaller one recomputes it in part or whole. Over budget even at the least, the engine
    /// still runs (refusing is the caller's choice). Takes effect at the next input size, or now
    /// if it changes the current one's plan.
    pub fn set_memory_budget(&mut self, bytes: u64) {
        self.budget = bytes;
        let replan = self.ws.as_ref().is_some_and(|w| {
            let plan = Plan::choose(&self.net, (w.plan.height, w.plan.width), bytes, self.knobs);
            plan.map_or(true, |p| p.kept != w.plan.kept)
        });
        if replan {
            self.ws = None;
        } else if let Some(w) = &mut self.ws {
            w.memory.budget_bytes = bytes;
        }
    }

    /// This engine with [`Engine::set_memory_budget`].
    pub fn with_memory_budget(mut self, bytes: u64) -> Engine {
        self.set_memory_budget(bytes);
        self
    }

    /// The memory budget plans are chosen under.
    pub fn memory_budget(&self) -> u64 {
        self.budget
    }

    /// The plan of the current workspace (`None` before the first inference or
    /// [`Engine::prepare`]).
    pub fn memory_plan(&self) -> Option<MemoryPlan> {
        self.ws.as_ref().map(|w| w.memory)
    }

    /// Run level 0 in slabs of at most `planes` planes (even; at least 4 where the planes come in
    /// fours, see [`slab_planes`]; tests: many slabs at small sizes).
    #[cfg(test)]
    pub(crate) fn set_most_slab_planes(&mut self, planes: usize) {
        assert!(planes >= 2 && planes.is_multiple_of(2), "slabs of {planes} planes");
        self.knobs.most_slab = planes;
        self.ws = None;
    }

    /// Keep `planes` planes of level 0's skip (rounded down to whole slabs, at most those the
    /// decoder reads) whatever the budget; `None`: as the budget allows (tests).
    #[cfg(test)]
    pub(crate) fn set_kept_skip_planes(&mut self, planes: Option<usize>) {
        self.knobs.kept = planes;
        self.ws = None;
    }

    /// Let the cost share the held skip's memory where it can (the default), or never (tests:
    /// the plans with a cost of its own beside a held skip).
    #[cfg(test)]
    pub(crate) fn set_cost_sharing(&mut self, share: bool) {
        self.knobs.share_cost = share;
        self.ws = None;
    }

    /// Planes of the current workspace's level-0 slabs (tests).
    #[cfg(test)]
    pub(crate) fn slab_planes(&self) -> Option<usize> {
        self.ws.as_ref().map(|w| w.plan.slab)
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
pub(crate) fn load_image(src: &[f32], height: usize, width: usize, dst: &mut Volume) {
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

pub(crate) fn tower(
    net: &Network,
    img: &Volume,
    t: [&mut Volume; 3],
    out: &mut Volume,
) -> Result<(), RuntimeError> {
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

/// Per-step wall times, summed by name over the run (steps inside the slab loops repeat) and
/// printed to stderr at its end when `STEREODNN_PROFILE` is set (development aid).
struct Profile {
    on: bool,
    t: std::time::Instant,
    totals_ms: Vec<(&'static str, f64)>,
}

impl Profile {
    fn new() -> Profile {
        static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        let on = *ON.get_or_init(|| std::env::var_os("STEREODNN_PROFILE").is_some());
        Profile { on, t: std::time::Instant::now(), totals_ms: Vec::new() }
    }

    fn step(&mut self, name: &'static str) {
        if self.on {
            let ms = self.t.elapsed().as_secs_f64() * 1e3;
            match self.totals_ms.iter_mut().find(|(n, _)| *n == name) {
                Some((_, total)) => *total += ms,
                None => self.totals_ms.push((name, ms)),
            }
            self.t = std::time::Instant::now();
        }
    }
}

impl Drop for Profile {
    fn drop(&mut self) {
        for (name, ms) in &self.totals_ms {
            eprintln!("  {name:<28} {ms:8.2} ms");
        }
    }
}

fn mismatch() -> RuntimeError {
    RuntimeError::BadSize("workspace does not match the network".into())
}

/// The first 3D layer's output planes `p0 − 1 … p0 + a.d` (`planes` in all; zeros outside) into
/// the volume of role `a`: the interior of a slab starting at plane `p0` and its halo.
///
/// The right view's volume, plane j = [f_R(x), f_L(x + j)] (zero where x + j ≥ w), is the
/// left-view volume of the mirrored maps with the roles swapped (mirrored f_R as the reference),
/// mirrored back. Its first conv is then the mirror of the x-reversed kernel's output over that
/// volume (stride 1, padding 1 on both sides): the fused left-view kernels serve unchanged, and
/// the layers after it need no change at all. The features are mirrored already.
#[allow(clippy::too_many_arguments)]
fn first_layer_planes(
    net: &Network,
    view: View,
    fused: Option<&FusedScratch>,
    arena: &mut Arena,
    roles: &Roles,
    (a, corr): (usize, Option<usize>),
    p0: usize,
    planes: usize,
) -> Result<(), RuntimeError> {
    let first = p0 as isize - 1;
    match (&net.first, fused, corr) {
        (First::Concat { conv, mirrored }, Some(scratch), _) => {
            let out = arena.one(a);
            out.set_pad_d(0);
            let layer = if view == View::Left { conv } else { mirrored };
            let written = layer.write_planes(scratch, planes, first, out);
            if view == View::Right {
                out.mirror_w();
            }
            out.set_pad_d(1);
            written?;
        }
        (First::Correlation(c), _, Some(corr)) => {
            let [fl, fr, vol, out] = arena.get([roles.feat[0], roles.feat[1], corr, a]);
            let (reference, other) = if view == View::Left { (fl, fr) } else { (fr, fl) };
            // The correlation planes p0 − 2 … p0 + K + 1 for output planes p0 − 1 … p0 + K: the
            // conv reads them as a slab of K + 2 planes. One input channel: the direct kernel,
            // whose planes are each their own sum, so a run starting at an odd plane is exact too.
            debug_assert_eq!(c.algorithm(), "direct");
            vol.set_pad_d(0);
            let built = correlation_planes(reference, other, planes, first - 1, vol);
            if view == View::Right {
                vol.mirror_w();
            }
            vol.set_pad_d(1);
            built?;
            out.set_pad_d(0);
            let conv = c.forward(vol, out, Epilogue::ELU);
            // Outside the volume the planes are its zero padding, not ELU(bias).
            for l in 0..out.shape().d as isize {
                if !(0..planes as isize).contains(&(first + l)) {
                    out.zero_plane(l);
                }
            }
            out.set_pad_d(1);
            conv?;
        }
        _ => return Err(mismatch()),
    }
    Ok(())
}

/// Where the upsampler writes: the soft-argmax cost `[D][H][W]`, or the ML-argmax's channels-last
/// input volume; its crop and strides.
fn upsampler_target<'a>(
    plan: &Plan,
    d: usize,
    v: &'a mut Volume,
    flat: bool,
) -> (&'a mut [f32], Strided, (usize, usize, usize)) {
    if flat {
        let (h, w) = (plan.height, plan.width);
        (&mut v.data_mut()[..d * h * w], Strided { base: 0, sd: h * w, sy: w, sx: 1 }, (d, h, w))
    } else {
        let dst = Strided { base: v.offset(0, 0, 0), sd: 1, sy: v.row_stride(), sx: v.shape().cs };
        (v.data_mut(), dst, (d, plan.hp, plan.wp))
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
    let Workspace { plan, arena, fused, disparity, mass, .. } = ws;
    let (r, steps) = (&plan.roles, plan.steps);
    let (height, width) = (plan.height, plan.width);
    arena.at(Steps::LOAD);
    {
        let [il, ir] = arena.get(r.img);
        load_image(left, height, width, il);
        load_image(right, height, width, ir);
    }
    prof.step("load images");
    arena.at(Steps::TOWERS);
    for i in 0..2 {
        let [img, t0, t1, t2, out] = arena.get([r.img[i], r.t[0], r.t[1], r.t[2], r.feat[i]]);
        tower(net, img, [t0, t1, t2], out)?;
    }
    if view == View::Right {
        let [fl, fr] = arena.get(r.feat);
        fl.mirror_w();
        fr.mirror_w();
    }
    if let (First::Concat { conv, mirrored }, Some(scratch)) = (&net.first, fused.as_mut()) {
        let [fl, fr] = arena.get(r.feat);
        match view {
            View::Left => conv.prepare(fl, fr, scratch)?,
            View::Right => mirrored.prepare(fr, fl, scratch)?,
        }
    }
    prof.step("feature towers");
    arena.at(Steps::ENC0);
    let fused = fused.as_ref();
    let (s_count, planes, k) = (net.down.len(), plan.planes, plan.slab);
    let d = net.max_disp();
    let (target_role, flat) = match (r.cost, r.ml) {
        (Some(c), _) => (c, true),
        (None, Some(ml)) => (ml[0], false),
        _ => return Err(mismatch()),
    };
    let kept = plan.kept;
    if let Some(slabs) = r.slabs {
        // Level 0's encoder pass: slab by slab, the first layer's planes (and halo) → conv_b →
        // conv_c's planes of x_0. conv_c reads the plane before each slab from the b slab's
        // front padding (the previous slab's last plane, zero before the first). The kept
        // planes of conv_b's output are packed to half precision for the decoder pass.
        let conv_b = &net.down[0].conv_b;
        let conv_c = &net.down[0].conv_c;
        let (a0, b0) = (slabs.a[0].ok_or_else(mismatch)?, slabs.b[0].ok_or_else(mismatch)?);
        arena.one(b0).zero_plane(-1);
        for p0 in (0..planes).step_by(k) {
            first_layer_planes(net, view, fused, arena, r, (a0, r.corr[0]), p0, planes)?;
            prof.step("enc0 first layer");
            let [a, b, x0] = arena.get([a0, b0, r.x[0]]);
            conv3(conv_b, a, b)?;
            prof.step("enc0 conv_b");
            conv_c.forward_planes(b, p0 as isize, x0, (p0 / 2)..(p0 + k) / 2, Epilogue::ELU)?;
            prof.step("enc0 conv_c");
            if p0 < kept {
                let [b, held] = arena.get([b0, slabs.kept.ok_or_else(mismatch)?]);
                let n = b.plane_stride() * k;
                half_store::pack(net.isa, b.planes(0, k), &mut as_halves(held.data_mut())[p0 / k * n..][..n]);
                prof.step("enc0 skip packed");
            }
            arena.one(b0).copy_plane(k as isize - 1, -1);
        }
        for s in 1..s_count {
            let (st, l) = (&net.down[s], r.levels[s - 1]);
            let conv_a = st.conv_a.as_ref().ok_or_else(mismatch)?;
            arena.at(steps.conv(s, 0));
            let [x, a] = arena.get([r.x[s - 1], l.a]);
            conv3(conv_a, x, a)?;
            prof.step("down conv_a");
            arena.at(steps.conv(s, 1));
            let [a, b] = arena.get([l.a, l.b]);
            conv3(&st.conv_b, a, b)?;
            prof.step("down conv_b");
            arena.at(steps.conv(s, 2));
            let [b, x] = arena.get([l.b, r.x[s]]);
            conv3(&st.conv_c, b, x)?;
            prof.step("down conv_c");
        }
        arena.at(steps.mid_a());
        let [x, m] = arena.get([r.x[s_count - 1], r.mid[0]]);
        conv3(net.mid_a.as_ref().ok_or_else(mismatch)?, x, m)?;
    } else {
        // No stages: the first layer's whole output into mid_a.
        first_layer_planes(net, view, fused, arena, r, (r.mid[0], r.corr[0]), 0, planes)?;
        prof.step("first 3D layer");
    }
    arena.at(steps.mid_b());
    let [ma, mb] = arena.get(r.mid);
    conv3(&net.mid_b, ma, mb)?;
    prof.step("mid");
    // Decoder: u_s = ELU(ELU(deconv(u_{s+1})) + b_s).
    for s in (1..s_count).rev() {
        let l = r.levels[s - 1];
        let input = if s + 1 == s_count { r.mid[1] } else { r.levels[s].b };
        arena.at(steps.up(s));
        let [input, skip] = arena.get([input, l.b]);
        // In place: the skip becomes u_s (bit for bit `forward` with this epilogue).
        net.up[s].forward_planes_skip(input, skip, 0)?;
        prof.step("up deconv");
    }
    arena.at(steps.dec0());
    if let Some(slabs) = r.slabs {
        // Level 0's decoder pass, slab by slab: the skip b_0 (unpacked from the held planes, or
        // the first layer's planes → conv_b again, rounded to half precision as the held ones
        // are: every plan computes the same bits) → the deconv of u_1 added in place (u_0) →
        // the upsampler. The upsampler's plane j reads u_0's planes j and j + 1, so each slab
        // emits the planes before its last (its front padding holds the plane before it), and
        // the last the rest. Planes past `plan.read` are read by no output plane below D.
        let conv_b = &net.down[0].conv_b;
        let u1 = if s_count == 1 { r.mid[1] } else { r.levels[0].b };
        let b1 = slabs.b[1].ok_or_else(mismatch)?;
        arena.one(b1).zero_plane(-1);
        for p0 in (0..plan.read).step_by(k) {
            if p0 < kept {
                // The held halves are unpacked row by row inside the deconv, in cache.
                let [b, held, u1] = arena.get([b1, slabs.kept.ok_or_else(mismatch)?, u1]);
                let n = b.plane_stride() * k;
                net.up[0].forward_planes_skip_half(
                    u1,
                    b,
                    p0,
                    &as_halves(held.data_mut())[p0 / k * n..][..n],
                )?;
            } else {
                let a1 = slabs.a[1].ok_or_else(mismatch)?;
                first_layer_planes(net, view, fused, arena, r, (a1, r.corr[1]), p0, planes)?;
                prof.step("dec0 first layer again");
                let [a, b] = arena.get([a1, b1]);
                conv3(conv_b, a, b)?;
                half_store::round_trip(net.isa, b.planes_mut(0, k));
                prof.step("dec0 conv_b again");
                let [b, u1] = arena.get([b1, u1]);
                net.up[0].forward_planes_skip(u1, b, p0)?;
            }
            prof.step("dec0 deconv");
            let [b, scratch, target] = arena.get([b1, r.up_scratch, target_role]);
            let jd =
                UpsamplerPlanes { first: p0, total: planes, jd: upsampler_planes_of_slab(p0, k, planes) };
            // Where the cost shares the held skip's role, these planes' cost must lie before the
            // next held slab's halves, which are still to be read (`cost_fits_behind_reads`).
            debug_assert!(
                r.cost != slabs.kept
                    || p0 + k >= kept
                    || (2 * jd.jd.end).min(d) * height * width <= held_slab_start(b.shape(), p0 / k + 1),
                "cost planes of slab {p0} over a held slab not yet read"
            );
            let (target, dst, crop) = upsampler_target(plan, d, target, flat);
            net.upsampler.forward_planes(b, &jd, scratch, crop, target, dst)?;
            prof.step("dec0 upsampler");
            b.copy_plane(k as isize - 1, -1);
        }
    } else {
        let [u, scratch, target] = arena.get([r.mid[1], r.up_scratch, target_role]);
        let (target, dst, crop) = upsampler_target(plan, d, target, flat);
        net.upsampler.forward(u, scratch, crop, target, dst)?;
        prof.step("upsampler");
    }
    if let Some([ml_in, g0, g1, g2, g3, ml_out]) = r.ml {
        let ag = &net.aggregator;
        for (i, (input, out)) in [(ml_in, g0), (g0, g1), (g1, g2), (g2, g3)].into_iter().enumerate() {
            arena.at(steps.readout() + i);
            let [input, out] = arena.get([input, out]);
            conv3(&ag[i], input, out)?;
        }
        arena.at(steps.readout() + 4);
        let [h, out] = arena.get([g3, ml_out]);
        ag[4].forward(h, out, Epilogue::NONE)?;
        let scale = d as f32;
        for y in 0..height {
            for x in 0..width {
                let v = out.get(0, y, x, 0);
                disparity[y * width + x] = scale / (1.0 + (-v).exp());
            }
        }
    } else {
        arena.at(steps.readout());
        let cost = &arena.flat(target_role)[..d * height * width];
        soft_argmax(net.isa, net.readout, cost, (d, height, width), disparity, mass);
        prof.step("soft argmax");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The decoder pass's order: slab j's held halves are read, then its cost planes written.
    /// Whether a write lands on a held slab not yet read.
    fn cost_overwrites_unread(slab: VolumeShape, kept: usize, planes: usize, d: usize, hw: usize) -> bool {
        let k = slab.d;
        let halves = k * (slab.h + 2 * slab.pad_hw) * (slab.w + 2 * slab.pad_hw) * slab.cs;
        (0..planes).step_by(k).any(|p0| {
            // The engine's planes of the slab; the halves' layout written out again here.
            let jd = upsampler_planes_of_slab(p0, k, planes);
            let written = (2 * jd.start).min(d) * hw..(2 * jd.end).min(d) * hw;
            // The first float that holds a half of the next held slab.
            let next = p0 / k + 1;
            next * k < kept && !written.is_empty() && written.end > next * halves / 2
        })
    }

    #[test]
    fn the_cost_shares_the_held_skip_exactly_when_it_never_overwrites_an_unread_slab() {
        let mut seen = [0, 0];
        for (k, h, w, cs) in
            [(4, 3, 5, 8), (8, 6, 11, 8), (4, 7, 9, 16), (2, 5, 5, 4), (8, 20, 30, 32), (4, 2, 3, 1)]
        {
            let slab = VolumeShape { d: k, h, w, c: cs, cs, pad_d: 1, pad_hw: 1 };
            for planes in [k, 2 * k, 5 * k] {
                for kept in (k..=planes).step_by(k) {
                    for d in [2, 2 * planes - 1, 2 * planes] {
                        let hw = (2 * h - 1) * (2 * w);
                        let fits = cost_fits_behind_reads(slab, kept, d, hw);
                        assert_eq!(
                            fits,
                            !cost_overwrites_unread(slab, kept, planes, d, hw),
                            "{slab:?} {kept} {d}"
                        );
                        seen[usize::from(fits)] += 1;
                    }
                }
            }
        }
        assert!(seen[0] > 0 && seen[1] > 0, "{seen:?}");
    }
}
