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

criterion_group!(benches, bench_refine);
criterion_main!(benches);
