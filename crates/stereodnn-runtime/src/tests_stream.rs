//! The engine runs level 0 in slabs, keeping as much of its skip as the memory budget allows and
//! recomputing the rest, and shares buffers through the arena; these tests check that it
//! computes bit for bit what the whole-volume pipeline computes (every activation its own buffer,
//! level 0 held whole: the engine as it was before), for every preset, both views, both
//! readouts, several slab sizes and every number of kept planes, frame after frame through one
//! workspace; and that the plan follows the budget.

use stereodnn_core::ImageRgb;
use stereodnn_kernels::conv::{Epilogue, Strided};
use stereodnn_kernels::first_layer::correlation_volume;
use stereodnn_kernels::soft_argmax;
use stereodnn_kernels::volume::{round_up, Volume, VolumeShape};
use stereodnn_kernels::Isa;

use crate::engine::{load_image, plan_memory, tower, Engine, MemoryPlan, View};
use crate::net::{First, Network, Preset, Readout};
use crate::tests_net::{image, random_weights, to_safetensors};

fn zeros(s: (usize, usize, usize, usize, usize, usize, usize)) -> Volume {
    Volume::zeros(VolumeShape { d: s.0, h: s.1, w: s.2, c: s.3, cs: s.4, pad_d: s.5, pad_hw: s.6 })
}

/// The disparity of `view` by the whole-volume pipeline: the same kernels, every volume whole.
fn whole_volume_forward(net: &Network, left: &ImageRgb, right: &ImageRgb, view: View) -> Vec<f32> {
    let (height, width) = (left.height(), left.width());
    let t = net.layers();
    let s_count = t.stages();
    let (hp, wp) = stereodnn_core::preset::padded_size(s_count, height, width);
    let (h, w) = (hp / 2, wp / 2);
    let planes = stereodnn_core::preset::volume_planes(s_count, net.max_disp());
    let widths: Vec<usize> =
        t.down.iter().map(|s| s.conv_b.channels_out).chain([t.mid[1].channels_out]).collect();
    let grid = |s: usize| (planes >> s, h >> s, w >> s);
    let feature = (1, h, w, t.features.conv1.channels_out, net.conv1.out_cs(), 0, 2);
    let mut img = [zeros((1, hp, wp, 3, 3, 0, 2)), zeros((1, hp, wp, 3, 3, 0, 2))];
    load_image(left.data(), height, width, &mut img[0]);
    load_image(right.data(), height, width, &mut img[1]);
    let mut tmp = [zeros(feature), zeros(feature), zeros(feature)];
    let (mut fl, mut fr) = (zeros(feature), zeros(feature));
    let [t0, t1, t2] = &mut tmp;
    tower(net, &img[0], [t0, t1, t2], &mut fl).unwrap();
    tower(net, &img[1], [t0, t1, t2], &mut fr).unwrap();
    if view == View::Right {
        fl.mirror_w();
        fr.mirror_w();
    }
    let (fa, fb) = if view == View::Left { (&fl, &fr) } else { (&fr, &fl) };
    let level = |s: usize, cs: usize| {
        let (d, hh, ww) = grid(s);
        zeros((d, hh, ww, widths[s], cs, 1, 1))
    };
    let first_cs = match &net.first {
        First::Concat { conv, .. } => conv.out_cs(),
        First::Correlation(c) => c.out_cs(),
    };
    // The first layer's output: a_0, or mid_a without stages.
    let mut first = level(0, if s_count == 0 { net.mid_b.out_cs() } else { first_cs });
    match &net.first {
        First::Concat { conv, mirrored } => {
            let layer = if view == View::Left { conv } else { mirrored };
            let mut scratch = layer.alloc_scratch(h, w);
            layer.forward(fa, fb, &mut scratch, &mut first).unwrap();
            if view == View::Right {
                first.mirror_w();
            }
        }
        First::Correlation(c) => {
            let mut vol = zeros((planes, h, w, 1, 1, 1, 1));
            correlation_volume(fa, fb, &mut vol).unwrap();
            if view == View::Right {
                vol.mirror_w();
            }
            c.forward(&vol, &mut first, Epilogue::ELU).unwrap();
        }
    }
    let mut skips = Vec::new();
    let mut x = first;
    for (s, st) in net.down.iter().enumerate() {
        let a = match &st.conv_a {
            Some(conv_a) => {
                let mut a = level(s, st.conv_b.out_cs());
                conv_a.forward(&x, &mut a, Epilogue::ELU).unwrap();
                a
            }
            None => x,
        };
        let mut b = level(s, st.conv_b.out_cs());
        st.conv_b.forward(&a, &mut b, Epilogue::ELU).unwrap();
        let mut next = level(s + 1, st.conv_c.out_cs());
        st.conv_c.forward(&b, &mut next, Epilogue::ELU).unwrap();
        if s == 0 {
            // The engine holds level 0's skip at half precision between its passes.
            stereodnn_kernels::half_store::round_trip(net.isa, b.data_mut());
        }
        skips.push(b);
        x = next;
    }
    let mid_a = match &net.mid_a {
        Some(m) => {
            let mut out = level(s_count, net.mid_b.out_cs());
            m.forward(&x, &mut out, Epilogue::ELU).unwrap();
            out
        }
        None => x,
    };
    let mut u = level(s_count, net.mid_b.out_cs());
    net.mid_b.forward(&mid_a, &mut u, Epilogue::ELU).unwrap();
    for s in (0..s_count).rev() {
        let skip = &skips[s];
        let mut out = Volume::zeros(skip.shape());
        net.up[s].forward(&u, &mut out, Epilogue { pre_elu: true, residual: Some(skip) }).unwrap();
        u = out;
    }
    let d = net.max_disp();
    let mut scratch = net.upsampler.alloc_scratch(planes, h, w);
    let mut disparity = vec![0.0; height * width];
    if net.aggregator.is_empty() {
        let mut cost = vec![0.0; d * height * width];
        let dst = Strided { base: 0, sd: height * width, sy: width, sx: 1 };
        net.upsampler.forward(&u, &mut scratch, (d, height, width), &mut cost, dst).unwrap();
        let mut mass = vec![0.0; height * width];
        soft_argmax(net.isa, net.readout, &cost, (d, height, width), &mut disparity, &mut mass);
    } else {
        let ag = &net.aggregator;
        let mut input = zeros((1, hp, wp, d, round_up(d, 16), 0, 1));
        let dst =
            Strided { base: input.offset(0, 0, 0), sd: 1, sy: input.row_stride(), sx: input.shape().cs };
        net.upsampler.forward(&u, &mut scratch, (d, hp, wp), input.data_mut(), dst).unwrap();
        for conv in &ag[..4] {
            let mut out = zeros((1, hp, wp, d, conv.out_cs(), 0, 1));
            conv.forward(&input, &mut out, Epilogue::ELU).unwrap();
            input = out;
        }
        let mut out = zeros((1, hp, wp, 1, ag[4].out_cs(), 0, 1));
        ag[4].forward(&input, &mut out, Epilogue::NONE).unwrap();
        for y in 0..height {
            for x in 0..width {
                disparity[y * width + x] = d as f32 / (1.0 + (-out.get(0, y, x, 0)).exp());
            }
        }
    }
    disparity
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// One preset: the engine, level 0 in slabs of every allowed size and its skip kept in part,
/// whole or not at all, against the whole volumes.
fn streamed_equals_whole(preset: Preset) {
    // P = 12 (S = 2) or 16 (S = 4) planes, more than D/2 needs: the decoder pass stops early.
    let (height, width, max_disp) = if preset.stages() >= 4 { (19, 29, 10) } else { (13, 21, 18) };
    let wts = random_weights(preset, max_disp, 11);
    let bytes = to_safetensors(&wts, preset.name(), max_disp);
    let (left, right) = (image(width, height, 71), image(width, height, 72));
    let readouts = if preset == Preset::Tiny {
        vec![Readout::Full, Readout::Peak { radius_px: 2 }]
    } else {
        vec![Readout::Full]
    };
    for readout in readouts {
        let net =
            Network::from_bytes_with_isa(&bytes, Some(preset), Isa::detect()).unwrap().with_readout(readout);
        let want: Vec<Vec<u32>> =
            [View::Left, View::Right].map(|v| bits(&whole_volume_forward(&net, &left, &right, v))).into();
        let mut slab_sizes = Vec::new();
        for most in [2, 4, 8] {
            let mut engine = Engine::new(net.clone());
            engine.set_most_slab_planes(most);
            engine.prepare(height, width).unwrap();
            let read = engine.memory_plan().unwrap().skip_planes_read;
            slab_sizes.push(engine.slab_planes());
            // Every number of kept planes, none to all (the budget's choice among them).
            let slab = engine.slab_planes().unwrap();
            for kept in (0..=read).step_by(slab.max(1)) {
                engine.set_kept_skip_planes(Some(kept));
                // Left, right, left again: what one frame leaves in the shared buffers must not
                // reach the next.
                for (i, view) in [View::Left, View::Right, View::Left].into_iter().enumerate() {
                    let got = engine.infer_view(&left, &right, view).unwrap();
                    assert_eq!(
                        bits(got.values_px()),
                        want[i % 2],
                        "{preset} {readout:?} {view:?} (frame {i}), slabs of at most {most} planes, \
                         {kept} of {read} skip planes kept"
                    );
                }
                assert_eq!(engine.memory_plan().unwrap().skip_planes_kept, kept, "{preset}");
            }
            // The whole skip held with a cost of its own (the layout where the cost cannot
            // share the held skip's memory).
            engine.set_cost_sharing(false);
            engine.set_kept_skip_planes(Some(read));
            let got = engine.infer_view(&left, &right, View::Left).unwrap();
            assert_eq!(bits(got.values_px()), want[0], "{preset} {readout:?}, cost apart, slabs of {most}");
            engine.set_cost_sharing(true);
        }
        if preset.stages() > 0 {
            // Planes in fours: slabs of whole depth tiles of four.
            let expected = if preset.stages() >= 4 { [4, 4, 8] } else { [4, 4, 4] };
            assert_eq!(slab_sizes, expected.map(Some), "{preset}");
        }
    }
}

macro_rules! stream_tests {
    ($($name:ident => $preset:expr),* $(,)?) => {
        $(
            #[test]
            fn $name() {
                streamed_equals_whole($preset);
            }
        )*
    };
}

stream_tests! {
    baseline_streamed_equals_whole_volumes => Preset::Baseline,
    ml_argmax_streamed_equals_whole_volumes => Preset::MlArgmax,
    correlation_streamed_equals_whole_volumes => Preset::Correlation,
    no_bottleneck_equals_whole_volumes => Preset::NoBottleneck,
    single_tower_streamed_equals_whole_volumes => Preset::SingleTower,
    small_streamed_equals_whole_volumes => Preset::Small,
    tiny_streamed_equals_whole_volumes => Preset::Tiny,
}

#[test]
fn the_plan_keeps_as_much_of_the_skip_as_the_budget_allows() {
    // Small at D = 64, 96 × 160: P = 32 planes in slabs of 8, all read by the decoder.
    let (preset, max_disp, height, width) = (Preset::Small, 64, 96, 160);
    let plan = |budget: u64| plan_memory(preset, max_disp, height, width, budget).unwrap();
    let (least, most) = (plan(0), plan(u64::MAX));
    assert_eq!((least.skip_planes_kept, least.skip_planes_read), (0, 32));
    assert!(!least.fits() && !least.computes_level0_once());
    assert_eq!(most.skip_planes_kept, 32);
    assert!(most.fits() && most.computes_level0_once());
    // The whole skip costs at most its own size more (32 planes of 48 × 80 × 32 channels, with
    // its border, at half precision), less what the decoder pass's slabs no longer need.
    let skip = (32 * 50 * 82 * 32 * 2) as u64;
    assert!(most.peak_bytes > least.peak_bytes && most.peak_bytes < least.peak_bytes + skip, "{most:?}");
    // Between the two, the most kept planes whose peak fits; more budget never keeps fewer.
    let mut last = least;
    for i in 0..=8 {
        let budget = least.peak_bytes + (most.peak_bytes - least.peak_bytes) * i / 8;
        let p = plan(budget);
        assert!(p.fits(), "{p:?}");
        assert!(p.skip_planes_kept >= last.skip_planes_kept && p.skip_planes_kept % 8 == 0, "{p:?}");
        last = p;
    }
    // Just under the whole skip, part of it (keeping it all spares the decoder pass its two
    // slabs, so a plan keeping most of it can need more than keeping all).
    let part = plan(most.peak_bytes - 1);
    assert!(0 < part.skip_planes_kept && part.skip_planes_kept < 32 && part.fits(), "{part:?}");
    assert!(plan(part.peak_bytes - 1).skip_planes_kept < part.skip_planes_kept);
    assert_eq!(plan(most.peak_bytes).skip_planes_kept, 32);
    // The engine runs the plan the estimate describes, within its estimate.
    let net = crate::bench::random_network(preset, max_disp, 5).unwrap();
    for budget in [0, part.peak_bytes, u64::MAX] {
        let mut engine = Engine::new(net.clone()).with_memory_budget(budget);
        engine.prepare(height, width).unwrap();
        assert_eq!(engine.memory_plan(), Some(plan(budget)), "budget {budget}");
        assert!(engine.workspace_bytes() as u64 <= plan(budget).peak_bytes);
    }
    // A new budget re-plans the current size.
    let mut engine = Engine::new(net).with_memory_budget(u64::MAX);
    engine.prepare(height, width).unwrap();
    engine.set_memory_budget(0);
    engine.prepare(height, width).unwrap();
    assert_eq!(engine.memory_plan(), Some(least));
    engine.set_memory_budget(1);
    assert_eq!(engine.memory_plan().map(|p| p.budget_bytes), Some(1), "same plan, kept");
}

#[test]
fn plans_say_what_they_do() {
    let plan = |kept: usize, peak: u64, budget: u64| MemoryPlan {
        skip_planes_kept: kept,
        skip_planes_read: 64,
        peak_bytes: peak,
        budget_bytes: budget,
    };
    let (gb, gib) = (1_000_000_000, 1u64 << 30);
    let says = |kept, peak, budget| plan(kept, peak, budget).to_string();
    assert_eq!(says(0, 3 * gb / 4, gb), "level 0 in slabs, its skip recomputed, to stay under 1 GB");
    assert_eq!(says(24, gb - 1, gb), "level 0 in slabs, 24 of its 64 skip planes kept, to stay under 1 GB");
    assert_eq!(says(64, 3 * gib / 2, 5 * gib / 2), "level 0's skip kept whole, within the 2.5 GiB budget");
    assert_eq!(
        says(0, 3 * gib / 2, 3 * gib / 4),
        "level 0 in slabs, its skip recomputed, over the 0.75 GiB budget"
    );
}
