//! Criterion benches of the refinement on a map shaped like a network's.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn values(n: usize, seed: u32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            (((i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 8) as f32 / 16_777_216.0) - 0.5
        })
        .collect()
}

/// The weighted-median refinement on a 384×192 map shaped like a network's: planes with steps,
/// guided by an image whose colour edges sit on the steps, with texture inside.
fn bench_refine(c: &mut Criterion) {
    let (w, h) = (384, 192);
    let noise = values(w * h * 3, 7);
    let step = |x: usize, y: usize| ((x / 48 + y / 32) % 3) as f32;
    let disparity: Vec<f32> =
        (0..w * h).map(|i| 8.0 + 12.0 * step(i % w, i / w) + 0.01 * (i % w) as f32).collect();
    let guide: Vec<f32> =
        (0..3 * w * h).map(|i| 0.2 + 0.25 * step(i % w, (i / w) % h) + 0.02 * noise[i]).collect();
    let disparity = stereodnn_core::DisparityMap::from_dense(w, h, disparity).unwrap();
    let guide = stereodnn_core::ImageRgb::from_planar(w, h, guide).unwrap();
    let mut group = c.benchmark_group("refine");
    group.throughput(Throughput::Elements((w * h) as u64));
    for radius_px in [3, 5] {
        let filter = stereodnn_refine::WeightedMedian::new(radius_px, 15.0).unwrap();
        group.bench_with_input(BenchmarkId::new("weighted_median_384x192", radius_px), &filter, |b, f| {
            b.iter(|| f.apply(&disparity, &guide).unwrap())
        });
    }
    // The plane fits: over a plain guide every block is one segment and is fitted (the most work),
    // over the textured one no segment is large enough (the union-find pass alone).
    let plain: Vec<f32> = (0..3 * w * h).map(|i| 0.2 + 0.25 * step(i % w, (i / w) % h)).collect();
    let plain = stereodnn_core::ImageRgb::from_planar(w, h, plain).unwrap();
    let planes = stereodnn_refine::SegmentPlanes::DEFAULT;
    for (name, image) in [("plain", &plain), ("textured", &guide)] {
        group.bench_with_input(BenchmarkId::new("segment_planes_384x192", name), image, |b, g| {
            b.iter(|| planes.apply(&disparity, g).unwrap())
        });
    }
    group.finish();
}

/// The weighted median at the product's size, 740×500, with the default filter: one map with its
/// confidence (`--refine median`) and two pooled maps with theirs (`mirror-median`, the default).
/// The guide is on the 8-bit grid, as a decoded PNG or JPEG is.
fn bench_median_740x500(c: &mut Criterion) {
    let (w, h) = (740, 500);
    let noise = values(w * h * 3, 11);
    let step = |x: usize, y: usize| ((x / 60 + y / 45) % 3) as f32;
    let map = |seed: u32| {
        let jitter = values(w * h, seed);
        let d: Vec<f32> = (0..w * h)
            .map(|i| 10.0 + 20.0 * step(i % w, i / w) + 0.02 * (i % w) as f32 + jitter[i])
            .collect();
        stereodnn_core::DisparityMap::from_dense(w, h, d).unwrap()
    };
    let confidence = |seed: u32| -> Vec<f32> { values(w * h, seed).iter().map(|v| 0.5 + 0.9 * v).collect() };
    let guide: Vec<f32> = (0..3 * w * h)
        .map(|i| ((0.2 + 0.25 * step(i % w, (i / w) % h) + 0.03 * noise[i]) * 255.0).round() / 255.0)
        .collect();
    let guide = stereodnn_core::ImageRgb::from_planar(w, h, guide).unwrap();
    let (first, second) = (map(3), map(5));
    let (c1, c2) = (confidence(13), confidence(17));
    let one = [stereodnn_refine::Vote { disparity: &first, confidence: Some(&c1) }];
    let two = [one[0], stereodnn_refine::Vote { disparity: &second, confidence: Some(&c2) }];
    let filter = stereodnn_refine::WeightedMedian::DEFAULT;
    let mut group = c.benchmark_group("refine");
    group.sample_size(10);
    group.throughput(Throughput::Elements((w * h) as u64));
    for (name, votes) in [("one_map_confidence", &one[..]), ("two_maps_confidence", &two[..])] {
        group.bench_with_input(BenchmarkId::new("weighted_median_740x500", name), votes, |b, v| {
            b.iter(|| filter.apply_votes(v, &guide).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_refine, bench_median_740x500);
criterion_main!(benches);
