use std::time::Instant;
use stereodnn_runtime::conv::{Conv, Deconv3d, Epilogue};
use stereodnn_runtime::{Isa, Volume};
fn t<F: FnMut()>(mut f: F) -> f64 {
    f();
    let n = 4;
    let s = Instant::now();
    for _ in 0..n {
        f();
    }
    s.elapsed().as_secs_f64() / n as f64
}
fn main() {
    let isa = Isa::detect();
    for &(ci, co, d, h, w, s) in &[
        (16usize, 16usize, 24usize, 84usize, 260usize, 1usize),
        (32, 32, 24, 84, 260, 1),
        (16, 32, 24, 84, 260, 2),
        (64, 64, 6, 21, 65, 1),
    ] {
        let wt = vec![0.01f32; co * ci * 27];
        let conv = Conv::new(isa, "t", (co, ci, 3, 3, 3), &wt, &vec![0.0; co], (s, s), (1, 1));
        let input = Volume::from_planar(&vec![0.5f32; ci * d * h * w], (d, h, w, ci), ci.max(16), 1, 1);
        let mut out = conv.alloc_out(&input, 1, 1);
        let dt = t(|| conv.forward(&input, &mut out, Epilogue::ELU).unwrap());
        println!(
            "conv {ci}->{co} {d}x{h}x{w} s{s}: {:.2} ms, {:.1} GFLOP/s",
            dt * 1e3,
            2.0 * conv.macs(d, h, w) as f64 / dt / 1e9
        );
    }
    for &(ci, co, d, h, w) in
        &[(32usize, 16usize, 12usize, 42usize, 130usize), (64, 32, 6, 21, 65), (64, 32, 12, 42, 130)]
    {
        let wt = vec![0.01f32; co * ci * 27];
        let dc = Deconv3d::new(isa, "t", (ci, co), &wt, &vec![0.0; co]);
        let input = Volume::from_planar(&vec![0.5f32; ci * d * h * w], (d, h, w, ci), ci, 1, 1);
        let mut out = dc.alloc_out(&input);
        let res = dc.alloc_out(&input);
        let dt =
            t(|| dc.forward(&input, &mut out, Epilogue { pre_elu: true, residual: Some(&res) }).unwrap());
        let dt0 = t(|| dc.forward(&input, &mut out, Epilogue::NONE).unwrap());
        println!(
            "deconv {ci}->{co} {d}x{h}x{w}: {:.2} ms {:.1} GFLOP/s (no epilogue {:.2} ms)",
            dt * 1e3,
            2.0 * dc.macs(d, h, w) as f64 / dt / 1e9,
            dt0 * 1e3
        );
    }
}
