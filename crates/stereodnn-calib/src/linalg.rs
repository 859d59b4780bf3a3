//! Small fixed-size linear algebra: 3-vectors, 3×3 matrices, and Rodrigues' rotation formula in
//! both directions as OpenCV's `cv::Rodrigues` computes it (the rectification's results depend
//! on its small-angle and orthogonalization rules).

/// A 3-vector.
pub type Vec3 = [f64; 3];
/// A 3×3 matrix, row-major (`m[row][col]`).
pub type Mat3 = [[f64; 3]; 3];
/// A 3×4 projection matrix, row-major.
pub type Mat34 = [[f64; 4]; 3];
/// A 4×4 matrix, row-major.
pub type Mat4 = [[f64; 4]; 4];

/// The identity matrix.
pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// `a · b`.
pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

/// `m · v`.
pub fn mat_vec(m: &Mat3, v: &Vec3) -> Vec3 {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// `mᵀ`.
pub fn transpose(m: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in m.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            out[j][i] = *v;
        }
    }
    out
}

/// The determinant.
pub fn det(m: &Mat3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// The inverse by the adjugate; `None` when the matrix is singular (or not finite).
pub fn inverse(m: &Mat3) -> Option<Mat3> {
    let d = det(m);
    if d == 0.0 || !d.is_finite() {
        return None;
    }
    let c = |r0: usize, c0: usize, r1: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    let adj = [
        [c(1, 1, 2, 2), -c(0, 1, 2, 2), c(0, 1, 1, 2)],
        [-c(1, 0, 2, 2), c(0, 0, 2, 2), -c(0, 0, 1, 2)],
        [c(1, 0, 2, 1), -c(0, 0, 2, 1), c(0, 0, 1, 1)],
    ];
    Some(adj.map(|row| row.map(|v| v / d)))
}

/// `a × b`.
pub fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// The Euclidean norm.
pub fn norm(v: &Vec3) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The rotation matrix of a rotation vector (axis × angle in radians), as `cv::Rodrigues`:
/// `R = cos θ · I + (1 − cos θ) · r rᵀ + sin θ · [r]ₓ` with `r` the unit axis.
pub fn rotation_from_vector(rvec: &Vec3) -> Mat3 {
    let theta = norm(rvec);
    // OpenCV's threshold: below it the rotation is the identity exactly.
    if theta < f64::EPSILON {
        return IDENTITY;
    }
    let (s, c) = theta.sin_cos();
    let c1 = 1.0 - c;
    let r = rvec.map(|v| v / theta);
    let mut out = [[0.0; 3]; 3];
    let skew = [[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]];
    for i in 0..3 {
        for j in 0..3 {
            let eye = if i == j { 1.0 } else { 0.0 };
            out[i][j] = c * eye + c1 * r[i] * r[j] + s * skew[i][j];
        }
    }
    out
}

/// The nearest orthogonal matrix (the orthogonal factor of the polar decomposition, `U Vᵀ` of the
/// SVD `U Σ Vᵀ`, which `cv::Rodrigues` takes before reading the angle), by Newton's iteration
/// `X ← (X + X⁻ᵀ) / 2`, which converges quadratically to it for any non-singular matrix.
pub fn nearest_orthogonal(m: &Mat3) -> Option<Mat3> {
    let mut x = *m;
    for _ in 0..100 {
        let inv_t = transpose(&inverse(&x)?);
        let mut next = [[0.0; 3]; 3];
        let mut change = 0.0f64;
        for i in 0..3 {
            for j in 0..3 {
                next[i][j] = 0.5 * (x[i][j] + inv_t[i][j]);
                change = change.max((next[i][j] - x[i][j]).abs());
            }
        }
        x = next;
        if change < 1e-15 {
            break;
        }
    }
    Some(x)
}

/// The rotation vector of a rotation matrix, as `cv::Rodrigues`: the matrix is first made
/// orthogonal; angles whose sine is below 1e-5 read as zero (or as 180° about the axis found
/// from the diagonal). `None` if the matrix is singular.
pub fn vector_from_rotation(m: &Mat3) -> Option<Vec3> {
    let r = nearest_orthogonal(m)?;
    let mut v = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    let s = ((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) * 0.25).sqrt();
    let c = ((r[0][0] + r[1][1] + r[2][2] - 1.0) * 0.5).clamp(-1.0, 1.0);
    let theta = c.acos();
    if s < 1e-5 {
        if c > 0.0 {
            return Some([0.0; 3]);
        }
        // A half turn: the axis from the diagonal, its signs from the off-diagonal terms.
        let axis = |d: f64| ((d + 1.0) * 0.5).max(0.0).sqrt();
        v[0] = axis(r[0][0]);
        v[1] = axis(r[1][1]) * if r[0][1] < 0.0 { -1.0 } else { 1.0 };
        v[2] = axis(r[2][2]) * if r[0][2] < 0.0 { -1.0 } else { 1.0 };
        if v[0].abs() < v[1].abs() && v[0].abs() < v[2].abs() && (r[1][2] > 0.0) != (v[1] * v[2] > 0.0) {
            v[2] = -v[2];
        }
        let n = norm(&v);
        return Some(v.map(|x| x * theta / n));
    }
    let scale = theta / (2.0 * s);
    Some(v.map(|x| x * scale))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The matrix exponential of the skew matrix of `rvec`, by its power series: the naive
    /// reference of Rodrigues' formula.
    fn exp_series(rvec: &Vec3) -> Mat3 {
        let k = [[0.0, -rvec[2], rvec[1]], [rvec[2], 0.0, -rvec[0]], [-rvec[1], rvec[0], 0.0]];
        let mut sum = IDENTITY;
        let mut term = IDENTITY;
        for n in 1..40 {
            term = mat_mul(&term, &k).map(|row| row.map(|v| v / n as f64));
            for i in 0..3 {
                for j in 0..3 {
                    sum[i][j] += term[i][j];
                }
            }
        }
        sum
    }

    fn max_diff(a: &Mat3, b: &Mat3) -> f64 {
        let mut m = 0.0f64;
        for i in 0..3 {
            for j in 0..3 {
                m = m.max((a[i][j] - b[i][j]).abs());
            }
        }
        m
    }

    const VECTORS: [Vec3; 5] =
        [[0.01, -0.02, 0.03], [0.3, 0.1, -0.2], [-1.0, 0.5, 0.25], [0.0, 0.0, 2.5], [1e-4, 0.0, 0.0]];

    #[test]
    fn rodrigues_matches_the_exponential_series() {
        for v in VECTORS {
            let diff = max_diff(&rotation_from_vector(&v), &exp_series(&v));
            assert!(diff < 1e-13, "{v:?}: {diff}");
        }
        assert_eq!(rotation_from_vector(&[0.0; 3]), IDENTITY);
    }

    #[test]
    fn rotation_vector_round_trips() {
        for v in VECTORS {
            let back = vector_from_rotation(&rotation_from_vector(&v)).unwrap();
            for k in 0..3 {
                assert!((back[k] - v[k]).abs() < 1e-12, "{v:?} → {back:?}");
            }
        }
        // Below OpenCV's 1e-5 sine threshold the angle reads as zero.
        assert_eq!(vector_from_rotation(&rotation_from_vector(&[1e-6, 0.0, 0.0])).unwrap(), [0.0; 3]);
        // A half turn about z.
        let half = vector_from_rotation(&rotation_from_vector(&[0.0, 0.0, std::f64::consts::PI])).unwrap();
        assert!((half[2].abs() - std::f64::consts::PI).abs() < 1e-9 && half[0].abs() < 1e-9, "{half:?}");
    }

    #[test]
    fn nearest_orthogonal_removes_noise_and_inverse_inverts() {
        let r = rotation_from_vector(&[0.2, -0.1, 0.4]);
        let noisy = r.map(|row| row.map(|v| v * 1.001 + 1e-4));
        let o = nearest_orthogonal(&noisy).unwrap();
        assert!(max_diff(&mat_mul(&o, &transpose(&o)), &IDENTITY) < 1e-14);
        assert!(max_diff(&o, &r) < 1e-3);
        let m = [[2.0, 1.0, 0.5], [0.0, 3.0, 1.0], [1.0, 0.0, 1.0]];
        assert!(max_diff(&mat_mul(&m, &inverse(&m).unwrap()), &IDENTITY) < 1e-15);
        assert!(inverse(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]).is_none());
        assert_eq!(cross(&[1.0, 0.0, 0.0], &[0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
    }
}
