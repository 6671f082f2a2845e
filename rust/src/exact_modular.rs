//! Multi-modular characteristic polynomials for the exact certificates ([`crate::exact`]).
//!
//! # What is computed
//! For an integer matrix M (N x N) and positive integer row scales Delta = diag(delta_r), the
//! integer polynomial
//!
//! F(x) = det(x Delta - M) = det(Delta) det(x I - Delta^{-1} M),
//!
//! whose roots are the eigenvalues of Delta^{-1} M. For a bearing Laplacian, row block i of L_B
//! is a sum of projections P_k = I - w_k w_k^T / |w_k|^2 over the out-edges k of agent i, so
//! with delta = lcm of those |w_k|^2 the matrix M = Delta L_B is an integer matrix whose entries
//! are far smaller than those of D L_B with one global D = lcm over all edges (for float
//! positions: a few hundred bits per row instead of thousands), and so are F's coefficients
//! (N times smaller in bits than those of det(x I - D L_B)).
//!
//! # How, and why it is a proof
//! - Bound: expanding det(x Delta - M) row by row, the coefficient of x^k is
//!   sum_{|S| = k} prod_{r in S} delta_r det(-M[S^c, S^c]); by Hadamard's inequality each
//!   principal minor is at most prod_{r not in S} |M_r|_2 (Euclidean norm of the whole row r).
//!   So |F_k| <= [x^k] prod_r (delta_r x + h_r) with integers h_r >= |M_r|_2: a rigorous bound
//!   B, computed exactly in big integers before any modular work.
//! - Modular images: for word-size primes p (62 bits) that divide no delta_r, Delta is
//!   invertible mod p and F mod p = det(Delta) charpoly(Delta^{-1} M mod p); the characteristic
//!   polynomial mod p comes from a reduction to upper Hessenberg form by similarity
//!   (O(N^3) operations mod p) and the classical Hessenberg recurrence (O(N^3)).
//! - Reconstruction: Chinese remaindering (Garner, incremental) until the product P of the
//!   primes used exceeds 2 B; the unique representative of each coefficient in (-P/2, P/2) is
//!   then the integer coefficient itself. No probabilistic step: the number of primes follows
//!   from the proven bound, and the result is additionally checked against the two coefficients
//!   known in closed form (F_N = det Delta, F_{N-1} = -sum_r M_rr prod_{s != r} delta_s).
//!
//! Cost: (bits(B) / 61) primes, each O(N^3) word operations plus the reduction of M's entries;
//! for dn = 48 this is milliseconds, against Berkowitz's O(N^4) big-integer products (seconds
//! to minutes). Each prime is one step of the `progress` callback (the seam for progress bars
//! and Ctrl-C: returning an error stops the computation).

use crate::error::{BearingError, Result};
use crate::exact::IntMatrix;
use num_bigint::{BigInt, BigUint, Sign};
use num_traits::{One, ToPrimitive, Zero};
use std::sync::Mutex;

/// Per-step callback: (steps done, steps in total). An `Err` aborts the computation and is
/// returned as is (the binding layer uses it for `KeyboardInterrupt`).
pub type Progress<'a> = &'a mut dyn FnMut(usize, usize) -> Result<()>;

/// A callback that does nothing.
pub fn no_progress(_: usize, _: usize) -> Result<()> {
    Ok(())
}

// ------------------------------------------------------------------------------------------
// Word-size primes and arithmetic mod p
// ------------------------------------------------------------------------------------------

#[inline]
fn mul_mod(a: u64, b: u64, p: u64) -> u64 {
    ((a as u128 * b as u128) % p as u128) as u64
}

#[inline]
fn add_mod(a: u64, b: u64, p: u64) -> u64 {
    let s = a + b; // a, b < p < 2^62: no overflow
    if s >= p {
        s - p
    } else {
        s
    }
}

#[inline]
fn sub_mod(a: u64, b: u64, p: u64) -> u64 {
    if a >= b {
        a - b
    } else {
        a + p - b
    }
}

fn pow_mod(mut a: u64, mut e: u64, p: u64) -> u64 {
    let mut r = 1 % p;
    while e > 0 {
        if e & 1 == 1 {
            r = mul_mod(r, a, p);
        }
        a = mul_mod(a, a, p);
        e >>= 1;
    }
    r
}

/// Inverse mod a prime p of a nonzero a (Fermat).
fn inv_mod(a: u64, p: u64) -> u64 {
    debug_assert!(!a.is_multiple_of(p));
    pow_mod(a, p - 2, p)
}

/// Deterministic Miller–Rabin for n < 2^64 (the first 12 primes as bases suffice).
fn is_prime_u64(n: u64) -> bool {
    const BASES: [u64; 12] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37];
    if n < 2 {
        return false;
    }
    for &b in &BASES {
        if n.is_multiple_of(b) {
            return n == b;
        }
    }
    let s = (n - 1).trailing_zeros();
    let d = (n - 1) >> s;
    'bases: for &a in &BASES {
        let mut x = pow_mod(a, d, n);
        if x == 1 || x == n - 1 {
            continue;
        }
        for _ in 1..s {
            x = mul_mod(x, x, n);
            if x == n - 1 {
                continue 'bases;
            }
        }
        return false;
    }
    true
}

/// Largest prime used (primes are taken downwards from here: all have 62 bits).
const PRIME_START: u64 = (1u64 << 62) - 1;

static PRIMES: Mutex<Vec<u64>> = Mutex::new(Vec::new());

/// The k-th 62-bit prime (downwards from 2^62), cached across calls.
fn prime(k: usize) -> u64 {
    let mut primes = PRIMES.lock().unwrap_or_else(|e| e.into_inner());
    while primes.len() <= k {
        let mut c = primes.last().map_or(PRIME_START, |&p| p - 2);
        while !is_prime_u64(c) {
            c -= 2;
        }
        primes.push(c);
    }
    primes[k]
}

/// A big integer prepared for fast reduction mod word primes: sign and base-2^64 digits.
struct Residuable {
    negative: bool,
    digits: Vec<u64>,
}

impl Residuable {
    fn new(x: &BigInt) -> Self {
        let (sign, digits) = x.to_u64_digits();
        Residuable {
            negative: sign == Sign::Minus,
            digits,
        }
    }
    fn bits(&self) -> u64 {
        match self.digits.last() {
            None => 0,
            Some(&top) => 64 * (self.digits.len() as u64 - 1) + (64 - top.leading_zeros() as u64),
        }
    }
    fn residue(&self, p: u64) -> u64 {
        let mut r = 0u64;
        for &dg in self.digits.iter().rev() {
            r = ((((r as u128) << 64) | dg as u128) % p as u128) as u64;
        }
        if self.negative && r != 0 {
            p - r
        } else {
            r
        }
    }
}

// ------------------------------------------------------------------------------------------
// Characteristic polynomial mod p
// ------------------------------------------------------------------------------------------

/// det(x I - A) mod p, lowest degree first (monic, length n + 1), for A row-major n x n with
/// entries in [0, p): Hessenberg reduction by similarity, then the Hessenberg recurrence.
pub fn charpoly_mod_p(a: &mut [u64], n: usize, p: u64) -> Vec<u64> {
    assert_eq!(a.len(), n * n, "charpoly_mod_p: wrong number of entries");
    // Reduce to upper Hessenberg: zero column j below the subdiagonal.
    for j in 0..n.saturating_sub(2) {
        let Some(piv) = (j + 1..n).find(|&i| a[i * n + j] != 0) else {
            continue;
        };
        if piv != j + 1 {
            let r = j + 1;
            for c in 0..n {
                a.swap(piv * n + c, r * n + c);
            }
            for row in 0..n {
                a.swap(row * n + piv, row * n + r);
            }
        }
        let inv = inv_mod(a[(j + 1) * n + j], p);
        for i in j + 2..n {
            let u = mul_mod(a[i * n + j], inv, p);
            if u == 0 {
                continue;
            }
            // row_i -= u row_{j+1}
            for c in j..n {
                let t = mul_mod(u, a[(j + 1) * n + c], p);
                a[i * n + c] = sub_mod(a[i * n + c], t, p);
            }
            // col_{j+1} += u col_i (the inverse transformation on the right)
            for row in 0..n {
                let t = mul_mod(u, a[row * n + i], p);
                a[row * n + j + 1] = add_mod(a[row * n + j + 1], t, p);
            }
        }
    }
    // polys[m] = charpoly of the leading m x m block, lowest degree first.
    let mut polys: Vec<Vec<u64>> = Vec::with_capacity(n + 1);
    polys.push(vec![1 % p]);
    for m in 1..=n {
        let prev = &polys[m - 1];
        let h = a[(m - 1) * n + (m - 1)];
        let mut next = vec![0u64; m + 1];
        // (x - h) prev
        for (k, &c) in prev.iter().enumerate() {
            next[k + 1] = add_mod(next[k + 1], c, p);
            next[k] = sub_mod(next[k], mul_mod(h, c, p), p);
        }
        let mut t = 1 % p;
        for i in 1..m {
            t = mul_mod(t, a[(m - i) * n + (m - i - 1)], p);
            if t == 0 {
                break;
            }
            let coef = mul_mod(t, a[(m - i - 1) * n + (m - 1)], p);
            if coef == 0 {
                continue;
            }
            for (k, &c) in polys[m - i - 1].iter().enumerate() {
                next[k] = sub_mod(next[k], mul_mod(coef, c, p), p);
            }
        }
        polys.push(next);
    }
    polys.pop().expect("n + 1 polynomials")
}

// ------------------------------------------------------------------------------------------
// The pencil polynomial det(x Delta - M) over Z
// ------------------------------------------------------------------------------------------

/// Coefficient bound for det(x Delta - M) (see the module docs): the largest coefficient of
/// prod_r (delta_r x + h_r), h_r = floor(sqrt(|M_r|^2)) + 1 >= |M_r|_2.
pub fn coefficient_bound(m: &IntMatrix, row_scale: &[BigInt]) -> BigInt {
    let n = m.rows;
    let mut poly = vec![BigInt::one()];
    for (r, delta) in row_scale.iter().enumerate().take(n) {
        let norm2: BigInt = (0..n).map(|c| m.at(r, c) * m.at(r, c)).sum();
        let h = norm2.sqrt() + BigInt::one();
        let mut next = vec![BigInt::zero(); poly.len() + 1];
        for (k, c) in poly.iter().enumerate() {
            next[k + 1] += c * delta;
            next[k] += c * &h;
        }
        poly = next;
    }
    poly.into_iter().max().unwrap_or_else(BigInt::one)
}

/// Number of 62-bit primes needed for a bound of `bound_bits` bits: their product must exceed
/// 2 B (each prime is > 2^61.99, so 61 bits per prime is a safe count).
pub fn primes_needed(bound_bits: u64) -> usize {
    (bound_bits + 2).div_ceil(61) as usize
}

/// F = det(x Delta - M), lowest degree first (length N + 1, leading coefficient det Delta), by
/// Chinese remaindering of its images mod enough 62-bit primes (see the module docs). The
/// `row_scale` entries must be positive. `progress(k, total)` is called after each prime.
pub fn pencil_charpoly(
    m: &IntMatrix,
    row_scale: &[BigInt],
    progress: Progress<'_>,
) -> Result<Vec<BigInt>> {
    let n = m.rows;
    if m.cols != n || row_scale.len() != n {
        return Err(BearingError::invalid(format!(
            "pencil_charpoly: M is {} x {}, {} row scales",
            m.rows,
            m.cols,
            row_scale.len()
        )));
    }
    if row_scale.iter().any(|s| s.sign() != Sign::Plus) {
        return Err(BearingError::invalid(
            "pencil_charpoly: row scales must be positive",
        ));
    }
    let bound = coefficient_bound(m, row_scale);
    let needed = primes_needed(bound.bits());
    let entries: Vec<Residuable> = m.data.iter().map(Residuable::new).collect();
    let scales: Vec<Residuable> = row_scale.iter().map(Residuable::new).collect();
    // Garner's incremental CRT on nonnegative representatives.
    let mut values = vec![BigUint::zero(); n + 1];
    let mut modulus = BigUint::one();
    let mut used = 0usize;
    let mut k = 0usize;
    let mut work = vec![0u64; n * n];
    while used < needed {
        let p = prime(k);
        k += 1;
        let scale_res: Vec<u64> = scales.iter().map(|s| s.residue(p)).collect();
        if scale_res.contains(&0) {
            continue; // p divides a row scale: Delta is singular mod p
        }
        let det_scale = scale_res.iter().fold(1 % p, |acc, &s| mul_mod(acc, s, p));
        for r in 0..n {
            let inv = inv_mod(scale_res[r], p);
            for c in 0..n {
                work[r * n + c] = mul_mod(entries[r * n + c].residue(p), inv, p);
            }
        }
        let chi = charpoly_mod_p(&mut work, n, p);
        let image: Vec<u64> = chi.iter().map(|&c| mul_mod(c, det_scale, p)).collect();
        if used == 0 {
            for (v, &r) in values.iter_mut().zip(&image) {
                *v = BigUint::from(r);
            }
        } else {
            let m_inv = inv_mod((&modulus % p).to_u64().expect("residue < p"), p);
            for (v, &r) in values.iter_mut().zip(&image) {
                let cur = (&*v % p).to_u64().expect("residue < p");
                let t = mul_mod(sub_mod(r, cur, p), m_inv, p);
                if t != 0 {
                    *v += &modulus * t;
                }
            }
        }
        modulus *= p;
        used += 1;
        progress(used, needed)?;
    }
    // Symmetric representatives: |F_k| <= B < P / 2.
    let half = &modulus >> 1u32;
    let modulus = BigInt::from(modulus);
    let coeffs: Vec<BigInt> = values
        .into_iter()
        .map(|v| {
            if v > half {
                BigInt::from(v) - &modulus
            } else {
                BigInt::from(v)
            }
        })
        .collect();
    // Closed-form checks of the two leading coefficients (guards against an internal error).
    let det_scale: BigInt = row_scale.iter().product();
    let trace_term: BigInt = (0..n)
        .map(|r| {
            let others: BigInt = (0..n).filter(|&s| s != r).map(|s| &row_scale[s]).product();
            m.at(r, r) * others
        })
        .sum();
    if coeffs[n] != det_scale || (n > 0 && coeffs[n - 1] != -trace_term) {
        return Err(BearingError::numerical(
            "multi-modular characteristic polynomial failed its closed-form check (internal error)",
        ));
    }
    Ok(coeffs)
}

/// Bit size of the coefficient bound and the number of primes for det(x Delta - M), without
/// computing it (cost estimate).
pub fn pencil_size(m: &IntMatrix, row_scale: &[BigInt]) -> (u64, usize) {
    let bits = coefficient_bound(m, row_scale).bits();
    (bits, primes_needed(bits))
}

/// Largest entry of an integer matrix, in bits (for cost estimates).
pub fn max_entry_bits(m: &IntMatrix) -> u64 {
    m.data
        .iter()
        .map(|x| Residuable::new(x).bits())
        .max()
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primes_are_62_bit_primes() {
        for k in 0..5 {
            let p = prime(k);
            assert!(is_prime_u64(p) && p >> 61 == 1);
        }
        assert!(prime(0) > prime(1));
        assert!(is_prime_u64((1 << 61) - 1) && !is_prime_u64(561) && !is_prime_u64(1 << 40));
    }

    fn lcg(seed: &mut u64) -> i64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 33) % 2001) as i64 - 1000
    }

    #[test]
    fn modular_charpoly_matches_berkowitz() {
        let mut seed = 99u64;
        for n in [1usize, 2, 3, 5, 8, 13] {
            let vals: Vec<i64> = (0..n * n).map(|_| lcg(&mut seed)).collect();
            let m = IntMatrix::from_i64(n, n, &vals);
            let ones = vec![BigInt::one(); n];
            let f = pencil_charpoly(&m, &ones, &mut no_progress).unwrap();
            assert_eq!(f, m.charpoly(), "n = {n}");
        }
        // Structured: nilpotent, zero rows (Hessenberg pivots missing), a companion matrix.
        let j = IntMatrix::from_i64(3, 3, &[0, 1, 0, 0, 0, 1, 0, 0, 0]);
        let ones = vec![BigInt::one(); 3];
        assert_eq!(
            pencil_charpoly(&j, &ones, &mut no_progress).unwrap(),
            j.charpoly()
        );
        let z = IntMatrix::from_i64(4, 4, &[0, 0, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0, 1, 2, 3, 4]);
        let ones = vec![BigInt::one(); 4];
        assert_eq!(
            pencil_charpoly(&z, &ones, &mut no_progress).unwrap(),
            z.charpoly()
        );
    }

    #[test]
    fn pencil_with_row_scales_and_huge_entries() {
        // det(x Delta - M) = det(Delta) det(x I - Delta^{-1} M): compare with Berkowitz on
        // E Delta^{-1} M (E = prod delta): F(x) = det(Delta) E^{-N} chi(E x) coefficientwise.
        let mut seed = 7u64;
        let n = 6;
        let big = BigInt::from(10).pow(40);
        let vals: Vec<BigInt> = (0..n * n)
            .map(|_| BigInt::from(lcg(&mut seed)) * &big + lcg(&mut seed))
            .collect();
        let scales: Vec<BigInt> = (0..n)
            .map(|r| BigInt::from(3 + 2 * r as i64).pow(7))
            .collect();
        let m = IntMatrix {
            rows: n,
            cols: n,
            data: vals,
        };
        let f = pencil_charpoly(&m, &scales, &mut no_progress).unwrap();
        let e: BigInt = scales.iter().product();
        let mut scaled = m.clone();
        for (r, scale) in scales.iter().enumerate() {
            let factor = &e / scale;
            for c in 0..n {
                scaled.data[r * n + c] = &m.data[r * n + c] * &factor;
            }
        }
        let chi = scaled.charpoly(); // det(x I - E Delta^{-1} M)
                                     // F_k = det(Delta) E^{k - N} chi_k with det(Delta) = E.
        for k in 0..=n {
            assert_eq!(&f[k] * e.pow((n - k) as u32), &chi[k] * &e, "k = {k}");
        }
        assert!(f.iter().map(|c| c.bits()).max().unwrap() > 200);
    }

    #[test]
    fn progress_counts_primes_and_can_abort() {
        let m = IntMatrix::from_i64(2, 2, &[1, 2, 3, 4]);
        let ones = vec![BigInt::one(); 2];
        let mut seen = Vec::new();
        pencil_charpoly(&m, &ones, &mut |k, t| {
            seen.push((k, t));
            Ok(())
        })
        .unwrap();
        assert_eq!(seen, vec![(1, 1)]);
        let err = pencil_charpoly(&m, &ones, &mut |_, _| Err(BearingError::numerical("stop")));
        assert!(matches!(err, Err(BearingError::Numerical(s)) if s == "stop"));
        assert!(pencil_charpoly(&m, &[BigInt::one(), BigInt::zero()], &mut no_progress).is_err());
    }
}
