//! Small d x d kernels on bearings: the orthogonal projection P(x) = I - x x^T / |x|^2 of the
//! paper (Section II) and its action on vectors. d = 2 and 3 take nalgebra fixed-size paths
//! (unrolled, stack-allocated); other d use a plain loop.

use nalgebra::{SMatrix, SVector};

/// Writes P(e) = I_d - g g^T with g = e / |e| into `out` (d x d, row-major; P is symmetric).
/// `e` must be nonzero and finite (the formation constructor guarantees it).
pub fn projection_into(e: &[f64], out: &mut [f64]) {
    debug_assert_eq!(out.len(), e.len() * e.len());
    match e.len() {
        2 => projection_fixed::<2>(e, out),
        3 => projection_fixed::<3>(e, out),
        _ => projection_dynamic(e, out),
    }
}

fn projection_fixed<const D: usize>(e: &[f64], out: &mut [f64]) {
    let p = projection_rows::<D>(e.try_into().expect("e has length D"));
    for (row, p) in out.chunks_exact_mut(D).zip(p) {
        row.copy_from_slice(&p);
    }
}

/// P(e) = I_D - g g^T (g = e / |e|) as D rows, for a dimension known at compile time: the
/// assembly kernels keep it in registers. Same arithmetic as `projection_into`.
#[inline(always)]
pub fn projection_rows<const D: usize>(e: &[f64; D]) -> [[f64; D]; D] {
    let v = SVector::<f64, D>::from_column_slice(e);
    // Scaled by the largest entry first: |e|^2 under- or overflows for coordinates ~1e+-200.
    let v = v / v.amax();
    let g = v / v.norm();
    let p = SMatrix::<f64, D, D>::identity() - g * g.transpose();
    // P is symmetric, so nalgebra's column-major storage reads as rows too.
    std::array::from_fn(|a| std::array::from_fn(|b| p[(a, b)]))
}

fn projection_dynamic(e: &[f64], out: &mut [f64]) {
    let d = e.len();
    let norm = euclidean_norm(e);
    for a in 0..d {
        for b in 0..d {
            let identity = if a == b { 1.0 } else { 0.0 };
            out[a * d + b] = identity - (e[a] / norm) * (e[b] / norm);
        }
    }
}

/// P_g x = x - g (g . x) for a unit vector g, written into `out`. Never forms P.
#[inline]
pub fn project_orthogonal_to_unit(g: &[f64], x: &[f64], out: &mut [f64]) {
    let dot: f64 = g.iter().zip(x).map(|(a, b)| a * b).sum();
    for ((o, &xi), &gi) in out.iter_mut().zip(x).zip(g) {
        *o = xi - gi * dot;
    }
}

/// |x|_2 without intermediate overflow or underflow for very large or small entries.
#[inline]
pub fn euclidean_norm(x: &[f64]) -> f64 {
    let scale = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if scale == 0.0 || !scale.is_finite() {
        return scale;
    }
    // With the largest entry in [2^-500, 2^500] the plain sum of squares can neither overflow
    // (for any d < 2^20) nor lose the result to underflow, and it skips d divisions.
    if (SAFE_NORM_LOW..=SAFE_NORM_HIGH).contains(&scale) && x.len() < 1 << 20 {
        return x.iter().map(|v| v * v).sum::<f64>().sqrt();
    }
    scale
        * x.iter()
            .map(|v| (v / scale) * (v / scale))
            .sum::<f64>()
            .sqrt()
}

const SAFE_NORM_LOW: f64 = 3.054936363499605e-151; // 2^-500
const SAFE_NORM_HIGH: f64 = 3.273390607896142e150; // 2^500

#[cfg(test)]
mod tests {
    use super::*;

    fn check_projection(e: &[f64]) {
        let d = e.len();
        let mut p = vec![0.0; d * d];
        projection_into(e, &mut p);
        // symmetric, idempotent, kills e, trace d - 1
        for a in 0..d {
            for b in 0..d {
                assert!((p[a * d + b] - p[b * d + a]).abs() < 1e-15);
                let pp: f64 = (0..d).map(|c| p[a * d + c] * p[c * d + b]).sum();
                assert!((pp - p[a * d + b]).abs() < 1e-14);
            }
            let pe: f64 = (0..d).map(|c| p[a * d + c] * e[c]).sum();
            assert!(pe.abs() < 1e-13);
        }
        let trace: f64 = (0..d).map(|a| p[a * d + a]).sum();
        assert!((trace - (d as f64 - 1.0)).abs() < 1e-14);
    }

    #[test]
    fn projection_properties_all_dimensions() {
        check_projection(&[3.0, -4.0]);
        check_projection(&[1.0, 2.0, -2.0]);
        check_projection(&[1.0, 2.0, -2.0, 0.5]);
        check_projection(&[0.0, 0.0, 0.0, 0.0, 7.0]);
    }

    #[test]
    fn projection_closed_form_2d() {
        // e = (3, 4): P = [[16, -12], [-12, 9]] / 25
        let mut p = [0.0; 4];
        projection_into(&[3.0, 4.0], &mut p);
        let expected = [16.0 / 25.0, -12.0 / 25.0, -12.0 / 25.0, 9.0 / 25.0];
        for (a, b) in p.iter().zip(expected) {
            assert!((a - b).abs() < 1e-15);
        }
    }

    #[test]
    fn fixed_and_dynamic_paths_agree() {
        for e in [[0.3, -1.7, 2.2], [1e-3, 5.0, 0.0]] {
            let (mut a, mut b) = ([0.0; 9], [0.0; 9]);
            projection_fixed::<3>(&e, &mut a);
            projection_dynamic(&e, &mut b);
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn fixed_rows_match_projection_into() {
        let e = [0.3, -1.7, 2.2];
        let rows = projection_rows::<3>(&e);
        let mut flat = [0.0; 9];
        projection_dynamic(&e, &mut flat);
        for a in 0..3 {
            for b in 0..3 {
                assert!((rows[a][b] - flat[a * 3 + b]).abs() < 1e-15);
                assert_eq!(rows[a][b], rows[b][a]);
            }
        }
    }

    #[test]
    fn matrix_free_projection_matches_matrix() {
        let g = [0.6, 0.8];
        let x = [2.0, -1.0];
        let mut out = [0.0; 2];
        project_orthogonal_to_unit(&g, &x, &mut out);
        let mut p = [0.0; 4];
        projection_into(&g, &mut p);
        assert!((out[0] - (p[0] * x[0] + p[1] * x[1])).abs() < 1e-15);
        assert!((out[1] - (p[2] * x[0] + p[3] * x[1])).abs() < 1e-15);
    }

    #[test]
    fn norm_fast_and_scaled_paths_agree() {
        assert_eq!(SAFE_NORM_LOW, 2f64.powi(-500));
        assert_eq!(SAFE_NORM_HIGH, 2f64.powi(500));
        // Just inside and just outside the plain-sum range: the same value to rounding.
        for s in [
            SAFE_NORM_LOW,
            SAFE_NORM_LOW / 2.0,
            SAFE_NORM_HIGH,
            SAFE_NORM_HIGH * 2.0,
            1.0,
        ] {
            let x = [0.6 * s, -0.8 * s, 0.0];
            assert!(
                (euclidean_norm(&x) - s).abs() <= 4.0 * f64::EPSILON * s,
                "scale {s}"
            );
        }
        assert_eq!(euclidean_norm(&[3.0, 4.0]), 5.0);
        assert_eq!(euclidean_norm(&[0.0, -0.0]), 0.0);
        assert!(euclidean_norm(&[1.0, f64::INFINITY]).is_infinite());
    }

    #[test]
    fn norm_survives_extreme_scales() {
        assert_eq!(euclidean_norm(&[3e300, 4e300]), 5e300);
        assert!((euclidean_norm(&[3e-300, 4e-300]) - 5e-300).abs() < 1e-310);
    }
}
