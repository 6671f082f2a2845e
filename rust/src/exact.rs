//! Exact certificates for formations with rational coordinates: ranks of R_B and L_B over Q
//! (Theorem 2, Definition 3), the characteristic polynomial of L_B, and where its roots lie
//! relative to the imaginary axis (stability of pdot = -L_B p, eq. (3)), with no tolerance.
//!
//! # Why rational arithmetic in Rust (num-bigint / num-rational)
//! - For rational positions every edge direction is a rational vector; scaled by its common
//!   denominator and divided by the gcd of its entries it becomes a primitive integer vector w
//!   with P_g = I - w w^T / (w^T w). So |w|^2 R_B's edge blocks and D L_B (D = lcm of the
//!   |w_k|^2) are integer matrices with the same ranks, and the same eigenvalues up to the
//!   positive factor D: every question we ask is one about integer matrices.
//! - The characteristic polynomial is computed multi-modularly ([`crate::exact_modular`]):
//!   with Delta = diag(delta_r), delta_r = lcm of |w_k|^2 over the out-edges of row r's agent,
//!   M = Delta L_B is an integer matrix with much smaller entries than D L_B (one global D), and
//!   F(x) = det(x Delta - M) = det(Delta) det(x I - L_B) has integer coefficients bounded by a
//!   proven Hadamard-type bound; F is reconstructed by Chinese remaindering from its images mod
//!   enough 62-bit primes (Hessenberg reduction mod p, O(N^3) word operations per prime). That
//!   is a proof (no randomness: the number of primes follows from the bound). It replaced
//!   Berkowitz's division-free O(N^4) big-integer algorithm (kept as [`IntMatrix::charpoly`],
//!   the reference in tests): dn = 48 at integer positions went from 28 s to well under a second,
//!   12 agents at float positions from 99 s to a fraction of a second (benches/results/exact).
//!   Ranks stay on Bareiss fraction-free elimination (O(N^3) big-integer operations, every
//!   intermediate an exact minor). num-bigint and num-rational were already in the dependency
//!   tree (via nalgebra), so they add no new crates, and the code stays in the Rust core so the
//!   explorer can certify its cases inside its parallel loop.
//! - Cost control: [`estimate_cost`] predicts the time from bit sizes alone and
//!   [`certify_with_budget`] refuses (`TooLarge`, with the estimate and what to do) above a
//!   limit; [`certify_with_progress`] reports progress per prime (the Ctrl-C seam).
//! - Root location uses exact polynomial arithmetic over Q: a Routh array on q(-s) (q = the
//!   characteristic polynomial with its zero roots divided out) gives the classical Hurwitz
//!   certificate and, when non-degenerate, the number of roots with negative real part; a
//!   complete count that also covers the degenerate cases (roots on the imaginary axis, roots
//!   symmetric about it) comes from gcd(q(s), q(-s)), the Cauchy index of Re q(iw) / Im q(iw)
//!   by Sturm–Tarski sequences, and Sturm counts of negative real roots. The two are cross-checked.
//!
//! Semisimplicity of the zero eigenvalue is decided as rank(L_B) = rank(L_B^2) over Q.

use crate::error::{BearingError, Result};
use num_bigint::BigInt;
use num_integer::Integer;
use num_rational::BigRational;
use num_traits::{One, Signed, Zero};

/// Largest matrix dimension dn the exact path accepts (the Routh / Sturm steps on polynomials of
/// degree N with coefficients of ~N times the entry size grow quickly beyond it), so larger
/// inputs are refused at once.
pub const EXACT_MAX_DIM: usize = 48;
/// Largest bit length of any coordinate's numerator or denominator (in lowest terms). The
/// exact binary value of any float with exponent in [-64, 64] fits.
pub const EXACT_MAX_COORD_BITS: u64 = 128;

// ------------------------------------------------------------------------------------------
// Integer matrices
// ------------------------------------------------------------------------------------------

/// Dense integer matrix, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct IntMatrix {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<BigInt>,
}

impl IntMatrix {
    pub fn zeros(rows: usize, cols: usize) -> Self {
        IntMatrix {
            rows,
            cols,
            data: vec![BigInt::zero(); rows * cols],
        }
    }

    pub fn from_i64(rows: usize, cols: usize, values: &[i64]) -> Self {
        assert_eq!(
            values.len(),
            rows * cols,
            "IntMatrix::from_i64: wrong number of values"
        );
        IntMatrix {
            rows,
            cols,
            data: values.iter().map(|&v| BigInt::from(v)).collect(),
        }
    }

    pub fn at(&self, r: usize, c: usize) -> &BigInt {
        &self.data[r * self.cols + c]
    }

    fn at_mut(&mut self, r: usize, c: usize) -> &mut BigInt {
        &mut self.data[r * self.cols + c]
    }

    pub fn mul(&self, other: &IntMatrix) -> IntMatrix {
        assert_eq!(self.cols, other.rows, "IntMatrix::mul: shapes do not match");
        let mut out = IntMatrix::zeros(self.rows, other.cols);
        for r in 0..self.rows {
            for k in 0..self.cols {
                let a = self.at(r, k);
                if a.is_zero() {
                    continue;
                }
                for c in 0..other.cols {
                    let b = other.at(k, c);
                    if !b.is_zero() {
                        *out.at_mut(r, c) += a * b;
                    }
                }
            }
        }
        out
    }

    /// Exact rank by Bareiss fraction-free elimination: every intermediate entry is a minor of
    /// the input, so each division is exact (checked).
    pub fn rank(&self) -> Result<usize> {
        let mut a = self.clone();
        let mut prev = BigInt::one();
        let mut rank = 0usize;
        for c in 0..a.cols {
            crate::interrupt::check()?; // Ctrl-C: one elimination step per column
            if rank == a.rows {
                break;
            }
            let Some(p) = (rank..a.rows).find(|&r| !a.at(r, c).is_zero()) else {
                continue;
            };
            if p != rank {
                for k in 0..a.cols {
                    a.data.swap(p * a.cols + k, rank * a.cols + k);
                }
            }
            let pivot = a.at(rank, c).clone();
            for r in rank + 1..a.rows {
                let factor = a.at(r, c).clone();
                for k in c + 1..a.cols {
                    let num = &pivot * a.at(r, k) - &factor * a.at(rank, k);
                    let (q, rem) = num.div_rem(&prev);
                    if !rem.is_zero() {
                        return Err(BearingError::numerical(
                            "Bareiss elimination: inexact division (internal error)",
                        ));
                    }
                    *a.at_mut(r, k) = q;
                }
                *a.at_mut(r, c) = BigInt::zero();
            }
            prev = pivot;
            rank += 1;
        }
        Ok(rank)
    }

    /// Characteristic polynomial det(x I - A), coefficients lowest degree first (monic), by
    /// Berkowitz's division-free algorithm (the independent check of the multi-modular
    /// `exact_modular::pencil_charpoly` in the tests).
    pub fn charpoly(&self) -> Vec<BigInt> {
        assert_eq!(self.rows, self.cols, "charpoly of a non-square matrix");
        let n = self.rows;
        if n == 0 {
            return vec![BigInt::one()];
        }
        // Highest degree first while iterating: start from the trailing 1 x 1 block.
        let mut poly = vec![BigInt::one(), -self.at(n - 1, n - 1).clone()];
        for k in (0..n - 1).rev() {
            let s = n - k - 1; // size of the trailing block A1
                               // Toeplitz column: 1, -a, -R C, -R A1 C, ..., -R A1^{s-1} C.
            let mut col = Vec::with_capacity(s + 2);
            col.push(BigInt::one());
            col.push(-self.at(k, k).clone());
            let mut v: Vec<BigInt> = (k + 1..n).map(|r| self.at(r, k).clone()).collect();
            for t in 0..s {
                let rc: BigInt = (0..s).map(|c| self.at(k, k + 1 + c) * &v[c]).sum();
                col.push(-rc);
                if t + 1 < s {
                    v = (0..s)
                        .map(|r| (0..s).map(|c| self.at(k + 1 + r, k + 1 + c) * &v[c]).sum())
                        .collect();
                }
            }
            let mut next = vec![BigInt::zero(); s + 2];
            for (i, out) in next.iter_mut().enumerate() {
                for j in 0..=i.min(s) {
                    if !col[i - j].is_zero() && !poly[j].is_zero() {
                        *out += &col[i - j] * &poly[j];
                    }
                }
            }
            poly = next;
        }
        poly.reverse();
        poly
    }
}

// ------------------------------------------------------------------------------------------
// Polynomials over Q
// ------------------------------------------------------------------------------------------

/// A polynomial over Q, coefficients lowest degree first, no trailing zeros (zero = empty).
#[derive(Debug, Clone, PartialEq)]
pub struct QPoly(Vec<BigRational>);

fn q(v: i64) -> BigRational {
    BigRational::from_integer(BigInt::from(v))
}

fn sign(x: &BigRational) -> i32 {
    if x.is_positive() {
        1
    } else if x.is_negative() {
        -1
    } else {
        0
    }
}

impl QPoly {
    pub fn new(mut coeffs: Vec<BigRational>) -> Self {
        while coeffs.last().is_some_and(|c| c.is_zero()) {
            coeffs.pop();
        }
        QPoly(coeffs)
    }
    pub fn from_i64(coeffs: &[i64]) -> Self {
        QPoly::new(coeffs.iter().map(|&c| q(c)).collect())
    }
    pub fn from_bigint(coeffs: &[BigInt]) -> Self {
        QPoly::new(
            coeffs
                .iter()
                .map(|c| BigRational::from_integer(c.clone()))
                .collect(),
        )
    }
    pub fn coeffs(&self) -> &[BigRational] {
        &self.0
    }
    pub fn is_zero(&self) -> bool {
        self.0.is_empty()
    }
    /// Degree; 0 for the zero polynomial too (callers check `is_zero` where it matters).
    pub fn degree(&self) -> usize {
        self.0.len().saturating_sub(1)
    }
    fn lead(&self) -> &BigRational {
        self.0
            .last()
            .expect("leading coefficient of the zero polynomial")
    }
    fn scale(&self, c: &BigRational) -> Self {
        QPoly::new(self.0.iter().map(|a| a * c).collect())
    }
    fn monic(&self) -> Self {
        if self.is_zero() {
            return self.clone();
        }
        let inv = self.lead().recip();
        self.scale(&inv)
    }
    fn sub(&self, other: &QPoly) -> Self {
        let len = self.0.len().max(other.0.len());
        let zero = BigRational::zero();
        QPoly::new(
            (0..len)
                .map(|k| self.0.get(k).unwrap_or(&zero) - other.0.get(k).unwrap_or(&zero))
                .collect(),
        )
    }
    /// Quotient and remainder of Euclidean division by a nonzero `b`.
    pub fn div_rem(&self, b: &QPoly) -> (QPoly, QPoly) {
        assert!(!b.is_zero(), "polynomial division by zero");
        let mut r = self.0.clone();
        let db = b.degree();
        if self.is_zero() || self.degree() < db {
            return (QPoly(vec![]), self.clone());
        }
        let inv = b.lead().recip();
        let mut quot = vec![BigRational::zero(); self.degree() - db + 1];
        for k in (0..quot.len()).rev() {
            let c = &r[k + db] * &inv;
            if !c.is_zero() {
                for (t, bt) in b.0.iter().enumerate() {
                    r[k + t] -= &c * bt;
                }
            }
            quot[k] = c;
        }
        r.truncate(db);
        (QPoly::new(quot), QPoly::new(r))
    }
    /// Monic greatest common divisor (the zero polynomial only if both are zero).
    pub fn gcd(&self, other: &QPoly) -> QPoly {
        let (mut a, mut b) = (self.monic(), other.monic());
        while !b.is_zero() {
            let r = a.div_rem(&b).1.monic();
            a = b;
            b = r;
        }
        a
    }
    pub fn derivative(&self) -> QPoly {
        QPoly::new(
            self.0
                .iter()
                .enumerate()
                .skip(1)
                .map(|(k, c)| c * q(k as i64))
                .collect(),
        )
    }
    /// f(-s).
    pub fn reflect(&self) -> QPoly {
        QPoly::new(
            self.0
                .iter()
                .enumerate()
                .map(|(k, c)| if k % 2 == 1 { -c } else { c.clone() })
                .collect(),
        )
    }
    /// Exact value at a rational point.
    pub fn eval(&self, x: &BigRational) -> BigRational {
        self.0
            .iter()
            .rev()
            .fold(BigRational::zero(), |acc, c| acc * x + c)
    }
    fn sign_at_pos_inf(&self) -> i32 {
        if self.is_zero() {
            0
        } else {
            sign(self.lead())
        }
    }
    fn sign_at_neg_inf(&self) -> i32 {
        let s = self.sign_at_pos_inf();
        if self.degree() % 2 == 1 {
            -s
        } else {
            s
        }
    }
    fn sign_at_zero(&self) -> i32 {
        self.0.first().map_or(0, sign)
    }
    /// Number of roots at zero (the power of x that divides f); f must be nonzero.
    pub fn zero_root_multiplicity(&self) -> usize {
        self.0.iter().take_while(|c| c.is_zero()).count()
    }
    /// f / x^k for k = the multiplicity of the root 0.
    pub fn without_zero_roots(&self) -> QPoly {
        QPoly(self.0[self.zero_root_multiplicity()..].to_vec())
    }
}

/// Signed remainder (Sturm–Tarski) sequence p, q, -rem(p, q), ..., each term rescaled by a
/// positive constant (which leaves every sign, hence every count, unchanged) to curb growth.
fn signed_remainder_sequence(p: &QPoly, second: &QPoly) -> Result<Vec<QPoly>> {
    let to_qpoly =
        |f: &[BigInt]| QPoly::new(f.iter().cloned().map(BigRational::from_integer).collect());
    Ok(subresultant_sturm_sequence(
        primitive_integer_multiple(p),
        primitive_integer_multiple(second),
    )?
    .iter()
    .map(|f| to_qpoly(f))
    .collect())
}

/// The signed remainder sequence of integer polynomials a, b (lowest degree first) as the
/// subresultant pseudo-remainder sequence with its signs fixed: every term is a positive multiple
/// of the corresponding Sturm term -rem(., .).
///
/// Why: the coefficients grow like those of a primitive sequence (the subresultants are
/// determinants of the inputs' coefficients), but the known divisor g h^delta (Collins;
/// Brown–Traub; Knuth TAOCP 4.6.1 Algorithm C) replaces the content gcd of every term, which
/// dominated the Sturm counts at tens of thousands of bits. The divisor is exact for any signs of
/// the terms (prem(c1 u, c2 v) = c1 c2^(delta+1) prem(u, v)), so it is taken in absolute value.
fn subresultant_sturm_sequence(a: Vec<BigInt>, b: Vec<BigInt>) -> Result<Vec<Vec<BigInt>>> {
    let mut seq = vec![a];
    if b.is_empty() {
        return Ok(seq);
    }
    seq.push(b);
    let (mut g, mut h) = (BigInt::one(), BigInt::one());
    loop {
        crate::interrupt::check()?; // Ctrl-C: one remainder step can take seconds
        let n = seq.len();
        let (u, v) = (&seq[n - 2], &seq[n - 1]);
        if v.len() <= 1 {
            break; // a nonzero constant ends the sequence
        }
        if u.len() < v.len() {
            // only as the first step (deg a < deg b): rem(a, b) = a, and the pair (b, -a) starts
            // a fresh subresultant sequence of two primitive polynomials
            let r = u.iter().map(|x| -x).collect();
            seq.push(r);
            continue;
        }
        let delta = u.len() - v.len();
        let lead = v.last().expect("nonempty").clone();
        let mut r = pseudo_remainder(u, v);
        if r.is_empty() {
            break;
        }
        let divisor = &g * num_traits::pow(h.clone(), delta);
        if !divisor.is_one() {
            r.iter_mut().for_each(|x| *x /= &divisor);
        }
        // prem = lc(v)^(delta+1) rem: its sign decides whether -prem or prem is the Sturm term.
        let flip = !(lead.is_negative() && delta % 2 == 0);
        if flip {
            r.iter_mut().for_each(|x| *x = -&*x);
        }
        g = lead.abs();
        h = if delta == 0 {
            h
        } else {
            num_traits::pow(g.clone(), delta) / num_traits::pow(h, delta - 1)
        };
        seq.push(r);
    }
    Ok(seq)
}

/// prem(u, v) = lc(v)^(deg u - deg v + 1) u mod v over the integers (trailing zeros removed;
/// empty if it is zero). Needs deg u >= deg v >= 0.
fn pseudo_remainder(u: &[BigInt], v: &[BigInt]) -> Vec<BigInt> {
    let dv = v.len() - 1;
    let lead = &v[dv];
    let mut r = u.to_vec();
    // one multiplication by lc(v) per degree step: delta + 1 in all, as prem's definition asks
    while r.len() > dv {
        let k = r.len() - 1 - dv;
        let top = r.pop().expect("nonempty");
        for x in r.iter_mut() {
            *x *= lead;
        }
        if !top.is_zero() {
            for (t, vt) in v[..dv].iter().enumerate() {
                r[k + t] -= &top * vt;
            }
        }
    }
    while r.last().is_some_and(|x| x.is_zero()) {
        r.pop();
    }
    r
}

/// c f with c > 0 rational such that c f has coprime integer coefficients (lowest degree first;
/// empty for the zero polynomial).
fn primitive_integer_multiple(f: &QPoly) -> Vec<BigInt> {
    let lcm = f
        .coeffs()
        .iter()
        .fold(BigInt::one(), |acc, x| acc.lcm(x.denom()));
    let ints: Vec<BigInt> = f
        .coeffs()
        .iter()
        .map(|x| x.numer() * (&lcm / x.denom()))
        .collect();
    divide_by_content(ints)
}

fn divide_by_content(mut f: Vec<BigInt>) -> Vec<BigInt> {
    while f.last().is_some_and(|x| x.is_zero()) {
        f.pop();
    }
    let content = f.iter().fold(BigInt::zero(), |acc, x| acc.gcd(x));
    if !content.is_zero() && !content.is_one() {
        f.iter_mut().for_each(|x| *x /= &content);
    }
    f
}

/// A positive multiple of -rem(a, b) as a primitive integer polynomial (empty if b divides a):
/// the primitive pseudo-remainder step, kept as the tests' oracle of the subresultant sequence.
#[cfg(test)]
/// Each pseudo-division step r <- lc(b) r - lc(r) x^k b is lc(b) times an exact division step,
/// so after e steps r = lc(b)^e rem(a, b): the sign is fixed by sign(lc(b))^e.
fn negated_positive_remainder(a: &[BigInt], b: &[BigInt]) -> Vec<BigInt> {
    let db = b.len() - 1;
    let lead = &b[db];
    let mut r = a.to_vec();
    let mut steps = 0usize;
    while r.len() > db {
        let k = r.len() - 1 - db;
        let top = r.last().cloned().expect("nonempty");
        for x in r.iter_mut() {
            *x *= lead;
        }
        for (t, bt) in b.iter().enumerate() {
            r[k + t] -= &top * bt;
        }
        r.pop(); // the leading coefficient is now zero
        steps += 1;
        r = divide_by_content(r);
    }
    // sign of lc(b)^steps, then the negation of the Sturm sequence.
    let negative = lead.is_negative() && steps % 2 == 1;
    if !negative {
        r.iter_mut().for_each(|x| *x = -&*x);
    }
    r
}

fn variations(signs: impl Iterator<Item = i32>) -> usize {
    let nonzero: Vec<i32> = signs.filter(|&s| s != 0).collect();
    nonzero.windows(2).filter(|w| w[0] != w[1]).count()
}

/// Cauchy index of num/den over the whole real line: (jumps -inf -> +inf) - (jumps +inf -> -inf)
/// at the real poles, by the Sturm–Tarski theorem Ind(num/den) = V(-inf) - V(+inf) of the
/// signed remainder sequence of (den, num).
pub fn cauchy_index(num: &QPoly, den: &QPoly) -> Result<i64> {
    let seq = signed_remainder_sequence(den, num)?;
    Ok(variations(seq.iter().map(QPoly::sign_at_neg_inf)) as i64
        - variations(seq.iter().map(QPoly::sign_at_pos_inf)) as i64)
}

/// Distinct real roots of a nonzero f in (-inf, 0), by Sturm's theorem (f(0) must be nonzero).
pub fn negative_real_roots(f: &QPoly) -> Result<usize> {
    assert!(
        !f.is_zero() && f.sign_at_zero() != 0,
        "negative_real_roots needs f(0) != 0"
    );
    let seq = signed_remainder_sequence(f, &f.derivative())?;
    Ok(variations(seq.iter().map(QPoly::sign_at_neg_inf))
        - variations(seq.iter().map(QPoly::sign_at_zero)))
}

/// Distinct real roots of a nonzero f, by Sturm's theorem.
pub fn real_roots(f: &QPoly) -> Result<usize> {
    let seq = signed_remainder_sequence(f, &f.derivative())?;
    Ok(variations(seq.iter().map(QPoly::sign_at_neg_inf))
        - variations(seq.iter().map(QPoly::sign_at_pos_inf)))
}

/// Square-free decomposition (Yun): f = c * prod a_i^i with a_i square-free, pairwise coprime.
/// Returns (a_i, i) for the non-constant a_i.
pub fn squarefree_decomposition(f: &QPoly) -> Vec<(QPoly, usize)> {
    let f = f.monic();
    let mut out = Vec::new();
    if f.degree() == 0 {
        return out;
    }
    let df = f.derivative();
    let a0 = f.gcd(&df);
    let mut b = f.div_rem(&a0).0;
    let mut c = df.div_rem(&a0).0;
    let mut d = c.sub(&b.derivative());
    let mut i = 1;
    while b.degree() > 0 {
        let a = b.gcd(&d);
        b = b.div_rem(&a).0;
        c = d.div_rem(&a).0;
        d = c.sub(&b.derivative());
        if a.degree() > 0 {
            out.push((a, i));
        }
        i += 1;
    }
    out
}

/// Where the roots of a polynomial lie, counted with multiplicity.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RootLocation {
    pub degree: usize,
    /// Roots with negative real part.
    pub left: usize,
    /// The root 0.
    pub zero: usize,
    /// Nonzero roots on the imaginary axis.
    pub imaginary: usize,
    /// Roots with positive real part.
    pub right: usize,
}

/// Exact root location of a nonzero polynomial with rational coefficients.
///
/// With q = f / x^k (k = multiplicity of 0) and g = gcd(q(s), q(-s)): q = g f1, where f1 has no
/// root on the imaginary axis, and g is even (g(s) = h(s^2), its roots symmetric under s -> -s).
/// For f1, n_left - n_right follows from the argument principle along the imaginary axis: with
/// A(w) + i B(w) = f1(iw), it is Ind(A/B) for odd degree and -Ind(B/A) for even degree. For g,
/// each negative real root u of h gives the imaginary pair +-i sqrt(-u); every other root of g
/// comes with its mirror image, half left, half right.
pub fn locate_roots(f: &QPoly) -> Result<RootLocation> {
    if f.is_zero() {
        return Err(BearingError::invalid(
            "root location of the zero polynomial",
        ));
    }
    let zero = f.zero_root_multiplicity();
    let qp = f.without_zero_roots();
    let g = qp.gcd(&qp.reflect());
    let f1 = qp.div_rem(&g).0;
    let n1 = f1.degree();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for (k, c) in f1.coeffs().iter().enumerate() {
        // i^k: 1, i, -1, -i.
        let (re, im) = match k % 4 {
            0 => (c.clone(), BigRational::zero()),
            1 => (BigRational::zero(), c.clone()),
            2 => (-c, BigRational::zero()),
            _ => (BigRational::zero(), -c),
        };
        a.push(re);
        b.push(im);
    }
    let (a, b) = (QPoly::new(a), QPoly::new(b));
    let diff = if n1 == 0 {
        0
    } else if n1 % 2 == 1 {
        cauchy_index(&a, &b)?
    } else {
        -cauchy_index(&b, &a)?
    };
    let internal = |what: &str| {
        BearingError::numerical(format!("exact root location: {what} (internal error)"))
    };
    if (n1 as i64 + diff) % 2 != 0 || diff.unsigned_abs() as usize > n1 {
        return Err(internal("Cauchy index inconsistent with the degree"));
    }
    let left1 = ((n1 as i64 + diff) / 2) as usize;
    let right1 = n1 - left1;
    // g(s) = h(s^2).
    if g.coeffs()
        .iter()
        .enumerate()
        .any(|(k, c)| k % 2 == 1 && !c.is_zero())
    {
        return Err(internal("gcd(q(s), q(-s)) is not even"));
    }
    let h = QPoly::new(g.coeffs().iter().step_by(2).cloned().collect());
    let negative: usize = squarefree_decomposition(&h)
        .iter()
        .map(|(a, i)| Ok(i * negative_real_roots(a)?))
        .sum::<Result<usize>>()?;
    let imaginary = 2 * negative;
    let symmetric = g.degree() - imaginary;
    if !symmetric.is_multiple_of(2) {
        return Err(internal("odd number of mirrored roots"));
    }
    Ok(RootLocation {
        degree: f.degree(),
        left: left1 + symmetric / 2,
        zero,
        imaginary,
        right: right1 + symmetric / 2,
    })
}

/// The Routh array's first column for a polynomial r (leading coefficient first).
#[derive(Debug, Clone, PartialEq)]
pub struct RouthArray {
    pub first_column: Vec<BigRational>,
    /// Row index of the first zero in the first column, if any. Then r is not strictly Hurwitz
    /// (it has a root with Re >= 0), and the sign-change count is not available.
    pub degenerate_at: Option<usize>,
    /// Sign changes in the first column = roots of r with positive real part (non-degenerate only).
    pub sign_changes: Option<usize>,
}

impl RouthArray {
    /// All roots of r in the open left half-plane.
    pub fn hurwitz(&self) -> bool {
        self.sign_changes == Some(0)
    }
}

/// Routh array of a nonzero polynomial (coefficients lowest degree first).
///
/// Rows are kept as primitive integer vectors times one positive rational scale each, which is
/// exact: the recurrence row_{t+1} = (a_t row_{t-1}' - a_{t-1} row_t') / a_t is homogeneous, so
/// with row_t = s_t R_t (R_t integer, s_t > 0) it reads
/// row_{t+1} = s_{t-1} / |a_t| * sign(a_t) (A_t R_{t-1}' - A_{t-1} R_t'), A = leading integers;
/// dividing that integer row by its content c gives R_{t+1} and s_{t+1} = s_{t-1} c / |A_t|.
/// Only the first-column entries are formed as rationals (one product per row) instead of every
/// entry: the entries' gcd normalizations were the certificate's dominant cost.
pub fn routh_array(r: &QPoly) -> Result<RouthArray> {
    let n = r.degree();
    let c = r.coeffs();
    // lambda r has integer coefficients (lambda = lcm of the denominators > 0); the array of r
    // is the array of lambda r divided by lambda.
    let lambda = c.iter().fold(BigInt::one(), |acc, x| acc.lcm(x.denom()));
    let ints: Vec<BigInt> = c
        .iter()
        .map(|x| x.numer() * (&lambda / x.denom()))
        .collect();
    let width = n / 2 + 1;
    let row = |start: usize| -> Vec<BigInt> {
        (0..width)
            .map(|t| {
                if start >= 2 * t {
                    ints[start - 2 * t].clone()
                } else {
                    BigInt::zero()
                }
            })
            .collect()
    };
    let mut first_column = vec![c[n].clone()];
    if n == 0 {
        return Ok(RouthArray {
            first_column,
            degenerate_at: None,
            sign_changes: Some(0),
        });
    }
    let unit = BigRational::new(BigInt::one(), lambda);
    let (mut upper, mut upper_scale) = (row(n), unit.clone());
    let (mut lower, mut lower_scale) = (row(n - 1), unit);
    let mut degenerate_at = None;
    for t in 1..=n {
        crate::interrupt::check()?; // Ctrl-C: one row of big integers can take seconds
        first_column.push(BigRational::from_integer(lower[0].clone()) * &lower_scale);
        if lower[0].is_zero() {
            degenerate_at = Some(t);
            break;
        }
        if t == n {
            break;
        }
        let zero = BigInt::zero();
        let mut next: Vec<BigInt> = (0..width)
            .map(|i| {
                let u = upper.get(i + 1).unwrap_or(&zero);
                let l = lower.get(i + 1).unwrap_or(&zero);
                &lower[0] * u - &upper[0] * l
            })
            .collect();
        if lower[0].is_negative() {
            next.iter_mut().for_each(|x| *x = -&*x);
        }
        let content = next.iter().fold(BigInt::zero(), |acc, x| acc.gcd(x));
        let content = if content.is_zero() {
            BigInt::one()
        } else {
            content
        };
        next.iter_mut().for_each(|x| *x /= &content);
        let next_scale = upper_scale * BigRational::new(content, lower[0].abs());
        upper = std::mem::replace(&mut lower, next);
        upper_scale = std::mem::replace(&mut lower_scale, next_scale);
    }
    let sign_changes = if degenerate_at.is_none() {
        Some(variations(first_column.iter().map(sign)))
    } else {
        None
    };
    Ok(RouthArray {
        first_column,
        degenerate_at,
        sign_changes,
    })
}

/// The root location of x^k q(x) from the Routh array of q(-x) (degree `degree` = k + deg q),
/// when the array is non-degenerate: its sign changes count the roots of q(-x) with Re > 0, i.e.
/// the roots of q with Re < 0, and there are none on the imaginary axis. `None` when degenerate.
pub fn routh_root_location(
    routh_of_reflection: &RouthArray,
    k: usize,
    degree: usize,
) -> Option<RootLocation> {
    let left = routh_of_reflection.sign_changes?;
    Some(RootLocation {
        degree,
        left,
        zero: k,
        imaginary: 0,
        right: degree - k - left,
    })
}

// ------------------------------------------------------------------------------------------
// Rational formations
// ------------------------------------------------------------------------------------------

/// Refuses dn > EXACT_MAX_DIM at once (before any big-integer work).
fn check_dim(n: usize, d: usize) -> Result<()> {
    let dim = n.saturating_mul(d);
    if dim > EXACT_MAX_DIM {
        return Err(BearingError::too_large(format!(
            "exact certificates are limited to dn <= {EXACT_MAX_DIM} (the exact root location on \
             degree-dn polynomials grows quickly beyond); this formation has dn = {dim}. Use the floating-point analysis instead"
        )));
    }
    Ok(())
}

/// A formation with rational coordinates (row-major n x d) and directed edges, validated like
/// [`crate::Formation`] but exactly (coincident endpoints are detected without tolerance).
#[derive(Debug, Clone)]
pub struct RationalFormation {
    n: usize,
    d: usize,
    positions: Vec<BigRational>,
    edges: Vec<[usize; 2]>,
    /// Primitive integer direction w_k of each edge (a positive multiple of p_j - p_i).
    directions: Vec<Vec<BigInt>>,
}

impl RationalFormation {
    pub fn new(positions: Vec<BigRational>, d: usize, edges: &[i64]) -> Result<Self> {
        let n = crate::formation::agent_count(positions.len(), d)?;
        check_dim(n, d)?;
        for (k, x) in positions.iter().enumerate() {
            let bits = x.numer().bits().max(x.denom().bits());
            if bits > EXACT_MAX_COORD_BITS {
                return Err(BearingError::too_large(format!(
                    "coordinate {} of agent {} needs {bits} bits (numerator or denominator); exact \
                     certificates accept at most {EXACT_MAX_COORD_BITS}",
                    k % d,
                    k / d
                )));
            }
        }
        let (pairs, _) = crate::formation::validate_edges(edges, n)?;
        let mut directions = Vec::with_capacity(pairs.len());
        for (k, &[i, j]) in pairs.iter().enumerate() {
            let e: Vec<BigRational> = (0..d)
                .map(|a| &positions[j * d + a] - &positions[i * d + a])
                .collect();
            if e.iter().all(Zero::is_zero) {
                return Err(BearingError::invalid(format!(
                    "edge {k} = ({i}, {j}): agents {i} and {j} are at the same point, so the bearing is undefined"
                )));
            }
            let den = e.iter().fold(BigInt::one(), |acc, x| acc.lcm(x.denom()));
            let ints: Vec<BigInt> = e.iter().map(|x| x.numer() * (&den / x.denom())).collect();
            let g = ints.iter().fold(BigInt::zero(), |acc, x| acc.gcd(x));
            directions.push(ints.iter().map(|x| x / &g).collect());
        }
        Ok(RationalFormation {
            n,
            d,
            positions,
            edges: pairs,
            directions,
        })
    }

    /// From integer coordinates.
    pub fn from_integers(positions: &[i64], d: usize, edges: &[i64]) -> Result<Self> {
        RationalFormation::new(positions.iter().map(|&v| q(v)).collect(), d, edges)
    }

    /// From numerator / denominator pairs (how the binding layer receives `fractions.Fraction`s);
    /// a zero denominator is reported, not a panic.
    pub fn from_pairs(pairs: Vec<(BigInt, BigInt)>, d: usize, edges: &[i64]) -> Result<Self> {
        let mut positions = Vec::with_capacity(pairs.len());
        for (k, (num, den)) in pairs.into_iter().enumerate() {
            if den.is_zero() {
                return Err(BearingError::invalid(format!(
                    "coordinate {} of agent {}: zero denominator",
                    k % d.max(1),
                    k / d.max(1)
                )));
            }
            positions.push(BigRational::new(num, den));
        }
        RationalFormation::new(positions, d, edges)
    }

    /// The exact binary values of a floating-point formation's coordinates (`Fraction(0.1)` is
    /// 3602879701896397/36028797018963968): a certificate of the formation as stored.
    pub fn from_formation(f: &crate::Formation) -> Result<Self> {
        check_dim(f.n(), f.d())?;
        let mut positions = Vec::with_capacity(f.positions().len());
        for (k, &x) in f.positions().iter().enumerate() {
            positions.push(BigRational::from_float(x).ok_or_else(|| {
                BearingError::invalid(format!(
                    "coordinate {} of agent {} is not finite",
                    k % f.d(),
                    k / f.d()
                ))
            })?);
        }
        Self::with_edges_of(positions, f)
    }

    /// Exact coordinates supplied for a floating-point formation (with its edges); they must
    /// round to the formation's coordinates, so the certificate is about that formation.
    pub fn for_formation(positions: Vec<BigRational>, f: &crate::Formation) -> Result<Self> {
        use num_traits::ToPrimitive;
        if positions.len() != f.positions().len() {
            return Err(BearingError::invalid(format!(
                "the exact positions have {} coordinates, the formation {} ({} agents in R^{})",
                positions.len(),
                f.positions().len(),
                f.n(),
                f.d()
            )));
        }
        if let Some(k) =
            (0..positions.len()).find(|&k| positions[k].to_f64() != Some(f.positions()[k]))
        {
            return Err(BearingError::invalid(format!(
                "the exact positions do not match the formation's positions (after rounding to float): \
                 agent {}, coordinate {}",
                k / f.d(),
                k % f.d()
            )));
        }
        Self::with_edges_of(positions, f)
    }

    fn with_edges_of(positions: Vec<BigRational>, f: &crate::Formation) -> Result<Self> {
        let edges: Vec<i64> = f
            .edges()
            .iter()
            .flat_map(|&[i, j]| [i as i64, j as i64])
            .collect();
        RationalFormation::new(positions, f.d(), &edges)
    }

    pub fn n(&self) -> usize {
        self.n
    }
    pub fn d(&self) -> usize {
        self.d
    }
    pub fn edges(&self) -> &[[usize; 2]] {
        &self.edges
    }
    pub fn positions(&self) -> &[BigRational] {
        &self.positions
    }
    /// Primitive integer direction of edge k (a positive multiple of e_k = p_j - p_i).
    pub fn direction(&self, k: usize) -> &[BigInt] {
        &self.directions[k]
    }

    /// Floating-point coordinates (nearest doubles), for the numerical path.
    pub fn positions_f64(&self) -> Vec<f64> {
        use num_traits::ToPrimitive;
        self.positions
            .iter()
            .map(|x| x.to_f64().unwrap_or(f64::NAN))
            .collect()
    }

    /// |w|^2 P_g = |w|^2 I - w w^T for edge k.
    fn scaled_projection(&self, k: usize) -> (BigInt, Vec<BigInt>) {
        let w = &self.directions[k];
        let d = self.d;
        let s: BigInt = w.iter().map(|x| x * x).sum();
        let mut p = vec![BigInt::zero(); d * d];
        for a in 0..d {
            for b in 0..d {
                let mut v = -(&w[a] * &w[b]);
                if a == b {
                    v += &s;
                }
                p[a * d + b] = v;
            }
        }
        (s, p)
    }

    /// diag(|w_k|^2 P_k) (H ⊗ I_d): R_B with each edge block scaled by a positive number, hence
    /// of the same rank (Lemma 1(a)).
    pub fn rigidity_matrix_scaled(&self) -> IntMatrix {
        let (d, n) = (self.d, self.n);
        let mut out = IntMatrix::zeros(d * self.edges.len(), d * n);
        for (k, &[i, j]) in self.edges.iter().enumerate() {
            let (_, p) = self.scaled_projection(k);
            for a in 0..d {
                for b in 0..d {
                    *out.at_mut(k * d + a, j * d + b) += &p[a * d + b];
                    *out.at_mut(k * d + a, i * d + b) -= &p[a * d + b];
                }
            }
        }
        out
    }

    /// (D L_B, D) with D = lcm_k |w_k|^2, so D L_B is an integer matrix (eq. (4)).
    pub fn laplacian_scaled(&self) -> (IntMatrix, BigInt) {
        let (d, n) = (self.d, self.n);
        let scaled: Vec<(BigInt, Vec<BigInt>)> = (0..self.edges.len())
            .map(|k| self.scaled_projection(k))
            .collect();
        let lcm = scaled.iter().fold(BigInt::one(), |acc, (s, _)| acc.lcm(s));
        let mut out = IntMatrix::zeros(d * n, d * n);
        for (k, &[i, j]) in self.edges.iter().enumerate() {
            let (s, p) = &scaled[k];
            let factor = &lcm / s;
            for a in 0..d {
                for b in 0..d {
                    let v = &factor * &p[a * d + b];
                    *out.at_mut(i * d + a, i * d + b) += &v;
                    *out.at_mut(i * d + a, j * d + b) -= &v;
                }
            }
        }
        (out, lcm)
    }

    /// (Delta L_B, delta): row block i of L_B scaled by delta_i = lcm of |w_k|^2 over agent i's
    /// out-edges (1 without out-edges), so Delta L_B is an integer matrix with the rank of L_B
    /// and det(x Delta - Delta L_B) = det(Delta) det(x I - L_B). One entry of delta per row.
    pub fn laplacian_row_scaled(&self) -> (IntMatrix, Vec<BigInt>) {
        let (d, n) = (self.d, self.n);
        let scaled: Vec<(BigInt, Vec<BigInt>)> = (0..self.edges.len())
            .map(|k| self.scaled_projection(k))
            .collect();
        let mut agent_scale = vec![BigInt::one(); n];
        for (k, &[i, _]) in self.edges.iter().enumerate() {
            agent_scale[i] = agent_scale[i].lcm(&scaled[k].0);
        }
        let mut out = IntMatrix::zeros(d * n, d * n);
        for (k, &[i, j]) in self.edges.iter().enumerate() {
            let (s, p) = &scaled[k];
            let factor = &agent_scale[i] / s;
            for a in 0..d {
                for b in 0..d {
                    let v = &factor * &p[a * d + b];
                    *out.at_mut(i * d + a, i * d + b) += &v;
                    *out.at_mut(i * d + a, j * d + b) -= &v;
                }
            }
        }
        let rows = (0..n * d).map(|r| agent_scale[r / d].clone()).collect();
        (out, rows)
    }

    /// D = lcm over all edges of |w_k|^2 (D L_B is an integer matrix).
    pub fn laplacian_scale(&self) -> BigInt {
        (0..self.edges.len()).fold(BigInt::one(), |acc, k| {
            let s: BigInt = self.directions[k].iter().map(|x| x * x).sum();
            acc.lcm(&s)
        })
    }

    /// The exact bearing Laplacian L_B, row-major.
    pub fn laplacian(&self) -> Vec<BigRational> {
        let (m, lcm) = self.laplacian_scaled();
        m.data
            .into_iter()
            .map(|v| BigRational::new(v, lcm.clone()))
            .collect()
    }

    /// Proposition 1's hypothesis decided exactly (R^2 only): agents with more than two
    /// out-edges or with two collinear ones (zero cross product of the integer directions).
    pub fn proposition_1_violations(&self) -> Option<Vec<usize>> {
        if self.d != 2 {
            return None;
        }
        let mut out_edges = vec![Vec::new(); self.n];
        for (k, &[i, _]) in self.edges.iter().enumerate() {
            out_edges[i].push(k);
        }
        Some(
            (0..self.n)
                .filter(|&i| match out_edges[i].as_slice() {
                    [] | [_] => false,
                    [a, b] => {
                        let (g, h) = (&self.directions[*a], &self.directions[*b]);
                        (&g[0] * &h[1] - &g[1] * &h[0]).is_zero()
                    }
                    _ => true,
                })
                .collect(),
        )
    }
}

/// The exact stability verdict for pdot = -L_B p.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExactVerdict {
    /// Zero eigenvalue semisimple, every other eigenvalue with positive real part.
    Stable,
    /// An eigenvalue with negative real part, or a defective (non-semisimple) zero eigenvalue.
    Unstable,
    /// No eigenvalue with negative real part but nonzero eigenvalues on the imaginary axis:
    /// trajectories keep oscillating and do not converge. Not stable.
    ImaginaryAxis,
}

impl ExactVerdict {
    pub fn as_str(&self) -> &'static str {
        match self {
            ExactVerdict::Stable => "stable",
            ExactVerdict::Unstable => "unstable",
            ExactVerdict::ImaginaryAxis => "imaginary_axis",
        }
    }
}

/// The exact rank certificate (Theorem 2, Definition 3), and the stability certificate when it
/// was asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct ExactCertificate {
    /// dn.
    pub dim: usize,
    pub rigidity_rank: usize,
    pub laplacian_rank: usize,
    /// dn - d - 1.
    pub rigid_rank: usize,
    pub infinitesimally_rigid: bool,
    pub persistent: bool,
    /// D with D L_B integer; the eigenvalues of D L_B are D times those of L_B.
    pub scale: BigInt,
    /// The characteristic polynomial and root location; None when only ranks were certified.
    pub stability: Option<ExactStability>,
}

/// Exact stability of pdot = -L_B p: characteristic polynomial, root location, verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct ExactStability {
    pub laplacian_squared_rank: usize,
    /// det(x I - L_B), lowest degree first, monic.
    pub charpoly: Vec<BigRational>,
    pub zero_algebraic_multiplicity: usize,
    pub zero_geometric_multiplicity: usize,
    pub zero_semisimple: bool,
    /// Routh array of q(-s), q = det(x I - D L_B) / x^k (k = zero_algebraic_multiplicity; the
    /// roots of q are D > 0 times those of L_B, so their location is the same): q(-s) is Hurwitz
    /// iff every nonzero eigenvalue of L_B has Re > 0. None when L_B is symmetric (undirected
    /// formations): the spectral theorem then locates the roots, see [`certify_with`].
    pub routh: Option<RouthArray>,
    /// L_B is exactly symmetric: its spectrum is real and, L_B being PSD, >= 0.
    pub symmetric: bool,
    pub roots: RootLocation,
    /// Distinct real negative eigenvalues (Sturm).
    pub real_negative_eigenvalues: usize,
    pub verdict: ExactVerdict,
    pub reason: String,
}

impl ExactCertificate {
    /// The stability part, or `InvalidParameter` when the certificate was made with
    /// `stability = false`.
    pub fn exact_stability(&self) -> Result<&ExactStability> {
        self.stability.as_ref().ok_or_else(|| {
            BearingError::parameter(
                "this certificate holds exact ranks only (made with stability=False)",
            )
        })
    }
}

/// Ranks over Q only (rigidity and persistence without the characteristic polynomial).
pub fn exact_ranks(f: &RationalFormation) -> Result<(usize, usize)> {
    let rb = f.rigidity_matrix_scaled().rank()?;
    let lb = f.laplacian_row_scaled().0.rank()?;
    Ok((rb, lb))
}

/// Certificates whose estimated cost ([`estimate_cost`]) exceeds this many seconds are refused
/// up front by [`certify_with`] (a `TooLarge` error with the estimate and what to do instead);
/// [`certify_with_budget`] takes another limit.
pub const EXACT_MAX_SECONDS: f64 = 600.0;

/// Up-front cost estimate of a certificate, from bit sizes only (no elimination).
#[derive(Debug, Clone, PartialEq)]
pub struct CostEstimate {
    pub dim: usize,
    /// Bits of the proven bound on the coefficients of det(x Delta - Delta L_B).
    pub coefficient_bits: u64,
    /// 62-bit primes the multi-modular reconstruction needs for that bound.
    pub primes: usize,
    /// Estimated wall time in seconds (release build, one core of this project's machine class).
    pub seconds: f64,
}

/// Estimates what a certificate will cost from the bit sizes of Delta L_B (see
/// [`crate::exact_modular`]): the ranks (Bareiss, O(N^3) products of numbers of about N
/// times the entry size), the modular images (primes x N^3 word operations), the Chinese
/// remaindering (N primes^2 word operations) and, for directed formations, the root location
/// on coefficients of `coefficient_bits` bits (Routh array, gcd(q(s), q(-s)), Sturm–Tarski
/// sequences: about N^2 polynomial steps on numbers of up to N times that size).
pub fn estimate_cost(f: &RationalFormation, stability: bool) -> CostEstimate {
    let (m, row_scale) = f.laplacian_row_scaled();
    let dim = m.rows;
    let (bits, primes) = crate::exact_modular::pencil_size(&m, &row_scale);
    let entry = crate::exact_modular::max_entry_bits(&m).max(1) as f64;
    let n = dim as f64;
    // Fitted constants (see benches/results/exact/README.md); products of b-bit numbers cost
    // ~ b^1.6 (Karatsuba) above a few hundred bits.
    let mul = |b: f64| 2e-9 * (b / 64.0).max(1.0).powf(1.6);
    let ranks = 2.0 * n * n * n * mul(n * entry);
    let mut seconds = ranks;
    if stability {
        let symmetric = {
            let rs = &row_scale;
            (0..dim).all(|r| (0..r).all(|c| m.at(r, c) * &rs[c] == m.at(c, r) * &rs[r]))
        };
        let p = primes as f64;
        seconds += p * (3.0 * n * n * n * 4e-8 + n * n * (entry / 64.0 + 1.0) * 1e-8);
        seconds += n * p * p * 1e-8;
        if !symmetric {
            seconds += 4.0 * n * n * n * mul(bits as f64);
            // The fraction-free Routh array: about n^2 / 2 entries whose integers grow to about
            // n bits / 2 bits, each normalized by a content gcd (quadratic in the size). Fitted
            // to directed float formations (issue 14: without this term dn = 40 was estimated
            // at 3 s and took 124 s, dn = 48 6 s against 324 s; dev build, loaded machine).
            let limbs = n * bits as f64 / 2.0 / 64.0;
            seconds += 20.0 * n * n / 2.0 * limbs * limbs * 1e-9;
        }
    }
    CostEstimate {
        dim,
        coefficient_bits: bits,
        primes,
        seconds,
    }
}

/// [`certify_with_progress`] refusing (`TooLarge`) when [`estimate_cost`] exceeds
/// `max_seconds` (use `f64::INFINITY` for no limit).
pub fn certify_with_budget(
    f: &RationalFormation,
    stability: bool,
    max_seconds: f64,
    progress: crate::exact_modular::Progress<'_>,
) -> Result<ExactCertificate> {
    let est = estimate_cost(f, stability);
    if est.seconds > max_seconds {
        return Err(BearingError::too_large(format!(
            "this exact certificate is estimated to take about {:.0} s (dn = {}, characteristic polynomial \
             coefficients up to {} bits, {} primes), above the limit of {:.0} s. The cost grows with the bit \
             size of the coordinates: round the positions to rationals with fewer bits (e.g. \
             Fraction(x).limit_denominator(2**16) for each coordinate, or integers on a grid) and certify \
             that formation, certify with stability=False (ranks only), raise max_seconds, or use the \
             floating-point analysis",
            est.seconds, est.dim, est.coefficient_bits, est.primes, max_seconds
        )));
    }
    certify_with_progress(f, stability, progress)
}

/// Full certificate: ranks, characteristic polynomial, root location, verdict.
pub fn certify(f: &RationalFormation) -> Result<ExactCertificate> {
    certify_with(f, true)
}

/// Exact ranks and verdicts of Theorem 2 / Definition 3; with `stability` also the
/// characteristic polynomial of L_B and the stability verdict (see [`certify_with_progress`]);
/// refused above [`EXACT_MAX_SECONDS`] of estimated cost.
pub fn certify_with(f: &RationalFormation, stability: bool) -> Result<ExactCertificate> {
    certify_with_budget(
        f,
        stability,
        EXACT_MAX_SECONDS,
        &mut crate::exact_modular::no_progress,
    )
}

/// [`certify_with`] with a progress callback `progress(done, total)`: one step per prime of
/// the multi-modular characteristic polynomial and one for the root location (an `Err` from
/// the callback stops the computation and is returned).
///
/// The ranks of R_B (edge blocks scaled by |w_k|^2) and of Delta L_B (row block i scaled by
/// delta_i = lcm of |w_k|^2 over agent i's out-edges: an integer matrix, same rank) come from
/// Bareiss elimination; the characteristic polynomial from
/// [`crate::exact_modular::pencil_charpoly`] (F(x) = det(x Delta - Delta L_B) =
/// det(Delta) det(x I - L_B), reconstructed from enough primes for a proven Hadamard bound).
pub fn certify_with_progress(
    f: &RationalFormation,
    stability: bool,
    progress: crate::exact_modular::Progress<'_>,
) -> Result<ExactCertificate> {
    let (n, d) = (f.n(), f.d());
    let dim = n * d;
    let rigid_rank = dim - d - 1;
    let rigidity_rank = f.rigidity_matrix_scaled().rank()?;
    let (m, row_scale) = f.laplacian_row_scaled();
    let laplacian_rank = m.rank()?;
    let scale = f.laplacian_scale();
    let stability = if stability {
        Some(certify_stability_general(
            &m,
            &row_scale,
            &BigInt::one(),
            laplacian_rank,
            progress,
        )?)
    } else {
        None
    };
    Ok(ExactCertificate {
        dim,
        rigidity_rank,
        laplacian_rank,
        rigid_rank,
        infinitesimally_rigid: rigidity_rank == rigid_rank,
        persistent: laplacian_rank == rigidity_rank,
        scale,
        stability,
    })
}

/// Stability certificate of L_B = m / scale (m = D L_B integer, rank `laplacian_rank`).
pub(crate) fn certify_stability(
    m: &IntMatrix,
    scale: &BigInt,
    laplacian_rank: usize,
) -> Result<ExactStability> {
    let ones = vec![BigInt::one(); m.rows];
    certify_stability_general(
        m,
        &ones,
        scale,
        laplacian_rank,
        &mut crate::exact_modular::no_progress,
    )
}

/// Stability certificate of L = Delta^{-1} m / s: m integer (N x N, rank `laplacian_rank`),
/// Delta = diag(`row_scale`) and s = `scale` positive. The roots of
/// F(x) = det(x Delta - m) are s times the eigenvalues of L, so F (made primitive) carries the
/// root location; det(x I - L) has coefficients F_k / (det(Delta) s^{N-k}).
pub(crate) fn certify_stability_general(
    m: &IntMatrix,
    row_scale: &[BigInt],
    scale: &BigInt,
    laplacian_rank: usize,
    progress: crate::exact_modular::Progress<'_>,
) -> Result<ExactStability> {
    let dim = m.rows;
    // Undirected formations: L_B = sum of PSD blocks, exactly symmetric, so diagonalisable with
    // a real nonnegative spectrum: rank L^2 = rank L and the roots need no Routh / Sturm work.
    // L symmetric <=> m_rc / delta_r = m_cr / delta_c.
    let symmetric =
        (0..dim).all(|r| (0..r).all(|c| m.at(r, c) * &row_scale[c] == m.at(c, r) * &row_scale[r]));
    // Progress steps: one per prime, then the Routh array, the root location, Sturm.
    let mut steps = 0usize;
    let f_poly = crate::exact_modular::pencil_charpoly(m, row_scale, &mut |k, t| {
        steps = t + 3;
        progress(k, t + 3)
    })?;
    let det_scale = f_poly[dim].clone();
    // det(xI - L): coefficient k is F_k / (det Delta s^{N-k}).
    let mut charpoly = vec![BigRational::zero(); dim + 1];
    let mut den = det_scale.clone();
    for k in (0..=dim).rev() {
        charpoly[k] = BigRational::new(f_poly[k].clone(), den.clone());
        den *= scale;
    }
    let zero_algebraic_multiplicity = f_poly.iter().take_while(|c| c.is_zero()).count();
    let zero_geometric_multiplicity = dim - laplacian_rank;
    // The zero eigenvalue is semisimple iff its algebraic and geometric multiplicities agree,
    // and then Null(L^2) = Null(L). Otherwise rank(L^2) = rank(m Delta^{-1} m) is computed
    // exactly (Bareiss on m diag(E / delta) m, E = lcm of the delta_r).
    let zero_semisimple = zero_algebraic_multiplicity == zero_geometric_multiplicity;
    if zero_algebraic_multiplicity < zero_geometric_multiplicity {
        return Err(BearingError::numerical(
            "exact certificate: algebraic multiplicity of 0 below the geometric one (internal error)",
        ));
    }
    let laplacian_squared_rank = if zero_semisimple {
        laplacian_rank
    } else {
        let lcm = row_scale.iter().fold(BigInt::one(), |acc, x| acc.lcm(x));
        let mut right = m.clone();
        for (r, delta) in row_scale.iter().enumerate().take(dim) {
            let factor = &lcm / delta;
            for c in 0..dim {
                *right.at_mut(r, c) *= &factor;
            }
        }
        let r2 = m.mul(&right).rank()?;
        if r2 >= laplacian_rank {
            return Err(BearingError::numerical(
                "exact certificate: rank(L^2) test and multiplicity count disagree (internal error)",
            ));
        }
        r2
    };
    // Root location on the primitive part of F (same roots as s L, hence the same location).
    let content = f_poly.iter().fold(BigInt::zero(), |acc, c| acc.gcd(c));
    let primitive: Vec<BigInt> = f_poly.iter().map(|c| c / &content).collect();
    let char_m = QPoly::from_bigint(&primitive);
    let qpoly = char_m.without_zero_roots();
    let (routh, roots, real_negative_eigenvalues) = if symmetric {
        let k = zero_algebraic_multiplicity;
        (
            None,
            RootLocation {
                degree: dim,
                left: 0,
                zero: k,
                imaginary: 0,
                right: dim - k,
            },
            0,
        )
    } else {
        let routh = routh_array(&qpoly.reflect())?;
        progress(steps - 2, steps)?;
        // A non-degenerate Routh array is a complete count (Routh-Hurwitz): no root on the
        // imaginary axis, its sign changes are the roots with Re < 0. Only a degenerate array
        // needs the Cauchy-index / Sturm location, the costly step for large coefficients.
        // (The two are checked against each other in the tests.)
        let roots = match routh_root_location(&routh, zero_algebraic_multiplicity, dim) {
            Some(roots) => roots,
            None => locate_roots(&char_m)?,
        };
        progress(steps - 1, steps)?;
        // Sturm count of the negative real eigenvalues: only needed (and only nonzero) when some
        // eigenvalue has Re < 0; it is the costliest step for large coefficients.
        let real_negative = if roots.left > 0 {
            negative_real_roots(&qpoly)?
        } else {
            0
        };
        (Some(routh), roots, real_negative)
    };
    progress(steps, steps)?;
    let (verdict, reason) = if roots.left > 0 {
        let real = if real_negative_eigenvalues > 0 {
            format!(", {real_negative_eigenvalues} of them real (Sturm)")
        } else {
            String::new()
        };
        (
            ExactVerdict::Unstable,
            format!(
                "L_B has {} eigenvalue(s) with negative real part{real}",
                roots.left
            ),
        )
    } else if !zero_semisimple {
        (
            ExactVerdict::Unstable,
            format!(
                "the zero eigenvalue is not semisimple: algebraic multiplicity {zero_algebraic_multiplicity} > \
                 geometric {zero_geometric_multiplicity} (rank L_B = {laplacian_rank} > rank L_B^2 = \
                 {laplacian_squared_rank}), so p(t) grows polynomially"
            ),
        )
    } else if roots.imaginary > 0 {
        (
            ExactVerdict::ImaginaryAxis,
            format!(
                "{} nonzero eigenvalue(s) on the imaginary axis (Routh array of q(-s) has a zero in its \
                 first column: not strictly Hurwitz); no eigenvalue has negative real part",
                roots.imaginary
            ),
        )
    } else {
        (
            ExactVerdict::Stable,
            format!(
                "zero eigenvalue semisimple (multiplicity {zero_algebraic_multiplicity}); q(-s) is Hurwitz by \
                 the Routh array, so the other {} eigenvalues have positive real part",
                dim - zero_algebraic_multiplicity
            ),
        )
    };
    Ok(ExactStability {
        laplacian_squared_rank,
        charpoly,
        zero_algebraic_multiplicity,
        zero_geometric_multiplicity,
        zero_semisimple,
        routh,
        symmetric,
        roots,
        real_negative_eigenvalues,
        verdict,
        reason,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poly_from_roots_int(roots: &[i64]) -> QPoly {
        // prod (x - r)
        let mut c = vec![BigInt::one()];
        for &r in roots {
            let mut next = vec![BigInt::zero(); c.len() + 1];
            for (k, a) in c.iter().enumerate() {
                next[k + 1] += a;
                next[k] -= a * BigInt::from(r);
            }
            c = next;
        }
        QPoly::from_bigint(&c)
    }

    fn mul(a: &QPoly, b: &QPoly) -> QPoly {
        let mut out = vec![BigRational::zero(); a.coeffs().len() + b.coeffs().len() - 1];
        for (i, x) in a.coeffs().iter().enumerate() {
            for (j, y) in b.coeffs().iter().enumerate() {
                out[i + j] += x * y;
            }
        }
        QPoly::new(out)
    }

    fn loc(left: usize, zero: usize, imaginary: usize, right: usize) -> RootLocation {
        RootLocation {
            degree: left + zero + imaginary + right,
            left,
            zero,
            imaginary,
            right,
        }
    }

    #[test]
    fn bareiss_rank_known_matrices() {
        let a = IntMatrix::from_i64(3, 3, &[1, 2, 3, 2, 4, 6, 1, 0, 1]);
        assert_eq!(a.rank().unwrap(), 2);
        assert_eq!(IntMatrix::zeros(3, 4).rank().unwrap(), 0);
        let id = IntMatrix::from_i64(2, 2, &[1, 0, 0, 1]);
        assert_eq!(id.rank().unwrap(), 2);
        // A column without pivot between pivot columns.
        let b = IntMatrix::from_i64(3, 4, &[0, 2, 5, 1, 0, 4, 10, 3, 0, 6, 15, 7]);
        assert_eq!(b.rank().unwrap(), 2);
        // Products of random-ish integer factors: rank = inner dimension.
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) % 21) as i64 - 10
        };
        for inner in 1..5 {
            let u: Vec<i64> = (0..6 * inner).map(|_| next()).collect();
            let v: Vec<i64> = (0..inner * 7).map(|_| next()).collect();
            let p = IntMatrix::from_i64(6, inner, &u).mul(&IntMatrix::from_i64(inner, 7, &v));
            let expected = IntMatrix::from_i64(6, inner, &u)
                .rank()
                .unwrap()
                .min(IntMatrix::from_i64(inner, 7, &v).rank().unwrap());
            assert!(p.rank().unwrap() <= expected);
            assert_eq!(
                p.rank().unwrap(),
                inner,
                "generic product has full inner rank"
            );
        }
    }

    #[test]
    fn berkowitz_charpoly_known() {
        // [[2, 1], [1, 2]]: x^2 - 4x + 3.
        let a = IntMatrix::from_i64(2, 2, &[2, 1, 1, 2]);
        assert_eq!(
            a.charpoly(),
            vec![3, -4, 1]
                .into_iter()
                .map(BigInt::from)
                .collect::<Vec<_>>()
        );
        // Companion matrix of x^3 - 6x^2 + 11x - 6 (roots 1, 2, 3).
        let c = IntMatrix::from_i64(3, 3, &[0, 0, 6, 1, 0, -11, 0, 1, 6]);
        assert_eq!(
            c.charpoly(),
            vec![-6, 11, -6, 1]
                .into_iter()
                .map(BigInt::from)
                .collect::<Vec<_>>()
        );
        // Nilpotent Jordan block: x^3.
        let j = IntMatrix::from_i64(3, 3, &[0, 1, 0, 0, 0, 1, 0, 0, 0]);
        assert_eq!(
            j.charpoly(),
            vec![0, 0, 0, 1]
                .into_iter()
                .map(BigInt::from)
                .collect::<Vec<_>>()
        );
        // Trace and determinant of a 4 x 4 matrix.
        let m = IntMatrix::from_i64(4, 4, &[3, 1, 4, 1, 5, 9, 2, 6, 5, 3, 5, 8, 9, 7, 9, 3]);
        let p = m.charpoly();
        assert_eq!(p[3], BigInt::from(-20)); // -trace
        assert_eq!(p[0], BigInt::from(98)); // det (even size: + det)
    }

    #[test]
    fn polynomial_division_and_gcd() {
        let a = poly_from_roots_int(&[1, 2, 3]);
        let b = poly_from_roots_int(&[2, 5]);
        assert_eq!(a.gcd(&b), poly_from_roots_int(&[2]));
        let (quot, rem) = a.div_rem(&poly_from_roots_int(&[3]));
        assert_eq!((quot, rem.is_zero()), (poly_from_roots_int(&[1, 2]), true));
        assert_eq!(
            a.reflect(),
            poly_from_roots_int(&[-1, -2, -3]).scale(&q(-1))
        );
    }

    #[test]
    fn sturm_counts_real_roots() {
        let f = poly_from_roots_int(&[-3, -1, 2, 2, 5]);
        assert_eq!(real_roots(&f).unwrap(), 4); // distinct
        assert_eq!(negative_real_roots(&f).unwrap(), 2);
        let no_real = QPoly::from_i64(&[1, 0, 1]); // x^2 + 1
        assert_eq!(real_roots(&no_real).unwrap(), 0);
    }

    /// The primitive pseudo-remainder sequence (the previous implementation): the oracle.
    fn primitive_sturm_sequence(a: &QPoly, b: &QPoly) -> Vec<Vec<BigInt>> {
        let mut seq = vec![primitive_integer_multiple(a)];
        if !b.is_zero() {
            seq.push(primitive_integer_multiple(b));
            loop {
                let n = seq.len();
                let r = negated_positive_remainder(&seq[n - 2], &seq[n - 1]);
                if r.is_empty() {
                    break;
                }
                seq.push(r);
            }
        }
        seq
    }

    #[test]
    fn subresultant_sequence_is_a_positive_multiple_of_the_primitive_one() {
        // Term by term, the primitive part (content > 0) of each subresultant term must equal
        // the primitive sequence's term: same polynomial up to a positive factor, so every
        // Sturm / Cauchy-index count agrees. Random integer and rational polynomials, degree
        // gaps > 1 (sparse ones), repeated roots (the sequence ends at a gcd) and both signs.
        let mut rng = crate::rng::SplitMix64::new(11);
        for trial in 0..300 {
            let deg = 1 + (rng.next_u64() % 9) as usize;
            let mut coeffs: Vec<BigRational> = (0..=deg)
                .map(|i| {
                    let zero = trial % 3 == 1 && i % 2 == 1; // gaps in the degrees
                    let num = if zero {
                        0
                    } else {
                        (rng.next_u64() % 41) as i64 - 20
                    };
                    BigRational::new(
                        BigInt::from(num),
                        BigInt::from(1 + (rng.next_u64() % 5) as i64),
                    )
                })
                .collect();
            if coeffs[deg].is_zero() {
                coeffs[deg] = q(if trial % 2 == 0 { 3 } else { -7 });
            }
            let mut f = QPoly::new(coeffs);
            if trial % 4 == 3 {
                f = mul(&f, &f); // repeated roots
            }
            let second = if trial % 5 == 0 {
                QPoly::from_i64(&[(trial % 7) as i64 - 3, 1, -2])
            } else {
                f.derivative()
            };
            if second.is_zero() || second.degree() > f.degree() {
                continue;
            }
            let fast = subresultant_sturm_sequence(
                primitive_integer_multiple(&f),
                primitive_integer_multiple(&second),
            )
            .unwrap();
            let oracle = primitive_sturm_sequence(&f, &second);
            assert_eq!(fast.len(), oracle.len(), "trial {trial}");
            for (i, (a, b)) in fast.iter().zip(&oracle).enumerate() {
                assert_eq!(&divide_by_content(a.clone()), b, "trial {trial}, term {i}");
            }
        }
    }

    #[test]
    fn sturm_counts_on_random_products_with_known_roots() {
        // Integer roots (repeated, both signs, never 0) times irreducible quadratics, with a
        // random rational (possibly negative) leading factor: the pseudo-remainder sequence must
        // count exactly the distinct negative and the distinct real roots.
        let mut rng = crate::rng::SplitMix64::new(5);
        for trial in 0..200 {
            let mut roots: Vec<i64> = (0..1 + trial % 6)
                .map(|_| {
                    let r = (rng.next_u64() % 11) as i64 - 5;
                    if r == 0 {
                        3
                    } else {
                        r
                    }
                })
                .collect();
            let mut f = poly_from_roots_int(&roots);
            for _ in 0..trial % 3 {
                let b = (rng.next_u64() % 5) as i64 - 2;
                f = mul(
                    &f,
                    &QPoly::from_i64(&[b * b + 1 + (rng.next_u64() % 3) as i64, 2 * b, 1]),
                );
            }
            let scale = BigRational::new(
                BigInt::from((rng.next_u64() % 7) as i64 - 3).max(BigInt::one())
                    * if trial % 2 == 0 { 1 } else { -1 },
                BigInt::from(1 + (rng.next_u64() % 4) as i64),
            );
            let f = f.scale(&scale);
            roots.sort();
            roots.dedup();
            let negative = roots.iter().filter(|&&r| r < 0).count();
            assert_eq!(negative_real_roots(&f).unwrap(), negative, "trial {trial}");
            assert_eq!(real_roots(&f).unwrap(), roots.len(), "trial {trial}");
        }
    }

    #[test]
    fn squarefree_decomposition_multiplicities() {
        let f = mul(
            &poly_from_roots_int(&[1, 1, 1, -2]),
            &QPoly::from_i64(&[1, 0, 1]),
        );
        let mut parts: Vec<(usize, usize)> = squarefree_decomposition(&f)
            .iter()
            .map(|(a, i)| (a.degree(), *i))
            .collect();
        parts.sort();
        assert_eq!(parts, vec![(1, 3), (3, 1)]);
    }

    #[test]
    fn cauchy_index_sign_convention() {
        let x = QPoly::from_i64(&[0, 1]);
        let one = QPoly::from_i64(&[1]);
        assert_eq!(cauchy_index(&one, &x).unwrap(), 1); // 1/x jumps -inf -> +inf
        assert_eq!(cauchy_index(&one.scale(&q(-1)), &x).unwrap(), -1);
        assert_eq!(cauchy_index(&x, &one).unwrap(), 0);
    }

    #[test]
    fn root_location_known_polynomials() {
        assert_eq!(
            locate_roots(&poly_from_roots_int(&[-1])).unwrap(),
            loc(1, 0, 0, 0)
        );
        assert_eq!(
            locate_roots(&poly_from_roots_int(&[1])).unwrap(),
            loc(0, 0, 0, 1)
        );
        assert_eq!(
            locate_roots(&poly_from_roots_int(&[-1, -2, 3, 0, 0])).unwrap(),
            loc(2, 2, 0, 1)
        );
        // (s^2 + 2s + 5) roots -1 +- 2i; (s^2 - 2s + 5) roots 1 +- 2i.
        let stable_pair = QPoly::from_i64(&[5, 2, 1]);
        let unstable_pair = QPoly::from_i64(&[5, -2, 1]);
        assert_eq!(locate_roots(&stable_pair).unwrap(), loc(2, 0, 0, 0));
        assert_eq!(locate_roots(&unstable_pair).unwrap(), loc(0, 0, 0, 2));
        // Mirror pairs and the imaginary axis: (s^2 + 4)^2 (s - 1)(s + 1)(s^2 - 2s + 5)(s^2 + 2s + 5) s.
        let mut f = mul(&QPoly::from_i64(&[4, 0, 1]), &QPoly::from_i64(&[4, 0, 1]));
        f = mul(&f, &poly_from_roots_int(&[1, -1, 0]));
        f = mul(&f, &stable_pair);
        f = mul(&f, &unstable_pair);
        assert_eq!(locate_roots(&f).unwrap(), loc(3, 1, 4, 3));
        // Odd-degree with imaginary pair: (s + 2)(s^2 + 1)
        let g = mul(&poly_from_roots_int(&[-2]), &QPoly::from_i64(&[1, 0, 1]));
        assert_eq!(locate_roots(&g).unwrap(), loc(1, 0, 2, 0));
        // Repeated complex roots: (s^2 - 2s + 5)^2 (s + 3)^3
        let h = mul(
            &mul(&unstable_pair, &unstable_pair),
            &poly_from_roots_int(&[-3, -3, -3]),
        );
        assert_eq!(locate_roots(&h).unwrap(), loc(3, 0, 0, 4));
    }

    #[test]
    fn routh_array_known_cases() {
        // (s + 1)(s + 2)(s + 3): Hurwitz.
        let r = routh_array(&poly_from_roots_int(&[-1, -2, -3])).unwrap();
        assert!(r.hurwitz() && r.degenerate_at.is_none());
        // (s - 1)(s + 2)(s^2 + 2s + 5): one RHP root.
        let f = mul(&poly_from_roots_int(&[1, -2]), &QPoly::from_i64(&[5, 2, 1]));
        assert_eq!(routh_array(&f).unwrap().sign_changes, Some(1));
        // (s^2 - 2s + 5)(s + 1): two RHP roots.
        let g = mul(&QPoly::from_i64(&[5, -2, 1]), &poly_from_roots_int(&[-1]));
        assert_eq!(routh_array(&g).unwrap().sign_changes, Some(2));
        // (s^2 + 1)(s + 1) = s^3 + s^2 + s + 1: zero row -> degenerate, not strictly Hurwitz.
        let h = mul(&QPoly::from_i64(&[1, 0, 1]), &poly_from_roots_int(&[-1]));
        let rh = routh_array(&h).unwrap();
        assert_eq!(rh.degenerate_at, Some(2));
        assert!(!rh.hurwitz());
        // s^4 + s^3 + 2 s^2 + 2 s + 3: zero first element (not a zero row); 2 RHP roots.
        let z = QPoly::from_i64(&[3, 2, 2, 1, 1]);
        assert_eq!(routh_array(&z).unwrap().degenerate_at, Some(2));
        assert_eq!(locate_roots(&z).unwrap(), loc(2, 0, 0, 2));
    }

    /// The textbook Routh array on rationals (the oracle of the fraction-free one).
    fn routh_array_rational(r: &QPoly) -> RouthArray {
        let n = r.degree();
        let c = r.coeffs();
        let width = n / 2 + 1;
        let row = |start: usize| -> Vec<BigRational> {
            (0..width)
                .map(|t| {
                    if start >= 2 * t {
                        c[start - 2 * t].clone()
                    } else {
                        BigRational::zero()
                    }
                })
                .collect()
        };
        let mut first_column = vec![c[n].clone()];
        if n == 0 {
            return RouthArray {
                first_column,
                degenerate_at: None,
                sign_changes: Some(0),
            };
        }
        let mut upper = row(n);
        let mut lower = row(n - 1);
        let mut degenerate_at = None;
        for t in 1..=n {
            first_column.push(lower[0].clone());
            if lower[0].is_zero() {
                degenerate_at = Some(t);
                break;
            }
            if t == n {
                break;
            }
            let next: Vec<BigRational> = (0..width)
                .map(|i| {
                    let u = upper.get(i + 1).cloned().unwrap_or_else(BigRational::zero);
                    let l = lower.get(i + 1).cloned().unwrap_or_else(BigRational::zero);
                    (&lower[0] * u - &upper[0] * l) / &lower[0]
                })
                .collect();
            upper = lower;
            lower = next;
        }
        let sign_changes = if degenerate_at.is_none() {
            Some(variations(first_column.iter().map(sign)))
        } else {
            None
        };
        RouthArray {
            first_column,
            degenerate_at,
            sign_changes,
        }
    }

    #[test]
    fn fraction_free_routh_array_equals_the_rational_one() {
        // Rational coefficients (non-integer, both signs), degenerate and non-degenerate arrays.
        let mut rng = crate::rng::SplitMix64::new(11);
        for trial in 0..300 {
            let deg = 1 + trial % 9;
            let coeffs: Vec<BigRational> = (0..=deg)
                .map(|k| {
                    let num = (rng.next_u64() % 13) as i64 - 6;
                    let den = 1 + (rng.next_u64() % 5) as i64;
                    let v = if k == deg && num == 0 { 1 } else { num };
                    BigRational::new(BigInt::from(v), BigInt::from(den))
                })
                .collect();
            let f = QPoly::new(coeffs);
            assert_eq!(
                routh_array(&f).unwrap(),
                routh_array_rational(&f),
                "trial {trial}"
            );
        }
    }

    #[test]
    fn routh_location_agrees_with_the_cauchy_index_location() {
        // Products of known factors (real roots, complex pairs on both sides, imaginary pairs,
        // zero roots): wherever the Routh array of q(-x) is non-degenerate its count must equal
        // the gcd / Cauchy-index / Sturm location, which the certificate then skips.
        let factors = [
            QPoly::from_i64(&[1, 1]),     // x + 1
            QPoly::from_i64(&[-2, 1]),    // x - 2
            QPoly::from_i64(&[5, 2, 1]),  // roots -1 +- 2i
            QPoly::from_i64(&[5, -2, 1]), // roots 1 +- 2i
            QPoly::from_i64(&[3, 1]),     // x + 3
            QPoly::from_i64(&[1, 0, 1]),  // +- i
            QPoly::from_i64(&[0, 1]),     // x
        ];
        let (mut non_degenerate, mut degenerate) = (0, 0);
        for mask in 1u32..(1 << factors.len()) {
            let mut f = QPoly::from_i64(&[1]);
            for (b, g) in factors.iter().enumerate() {
                if mask & (1 << b) != 0 {
                    f = mul(&f, g);
                }
            }
            let k = f.zero_root_multiplicity();
            let routh = routh_array(&f.without_zero_roots().reflect()).unwrap();
            let full = locate_roots(&f).unwrap();
            match routh_root_location(&routh, k, f.degree()) {
                Some(fast) => {
                    assert_eq!(fast, full, "mask {mask:b}");
                    non_degenerate += 1;
                }
                None => degenerate += 1,
            }
        }
        // Both branches are exercised (the imaginary pair always degenerates the array).
        assert!(
            non_degenerate > 10 && degenerate > 10,
            "{non_degenerate} {degenerate}"
        );
    }

    fn square_formation(edges: &[i64]) -> RationalFormation {
        RationalFormation::from_integers(&[-1, 1, 1, 1, 1, -1, -1, -1], 2, edges).unwrap()
    }

    #[test]
    fn paper_fig4a_fig5a_exact_ranks() {
        let c = certify(&square_formation(&[0, 3, 0, 1, 1, 2, 2, 3, 1, 3])).unwrap();
        assert_eq!((c.rigidity_rank, c.laplacian_rank), (5, 5));
        assert!(c.infinitesimally_rigid && c.persistent);
        // Fig. 4(a) is acyclic: eigenvalues of the diagonal blocks, all >= 0.
        let s = c.exact_stability().unwrap();
        assert_eq!(s.roots.left, 0);
        assert_eq!(s.verdict, ExactVerdict::Stable);
        let c5 = certify(&square_formation(&[0, 3, 1, 0, 1, 2, 2, 3, 1, 3])).unwrap();
        assert_eq!((c5.rigidity_rank, c5.laplacian_rank), (5, 4));
        assert!(c5.infinitesimally_rigid && !c5.persistent);
    }

    #[test]
    fn exact_laplacian_entries_match_float() {
        let f = RationalFormation::new(
            vec![
                q(0),
                q(0),
                BigRational::new(1.into(), 3.into()),
                q(2),
                q(-1),
                BigRational::new(5.into(), 7.into()),
            ],
            2,
            &[0, 1, 1, 2, 2, 0, 0, 2],
        )
        .unwrap();
        let exact = f.laplacian();
        let ff = crate::Formation::new(f.positions_f64(), 2, &[0, 1, 1, 2, 2, 0, 0, 2]).unwrap();
        let float = crate::assembly::bearing_laplacian(&ff).to_dense();
        use num_traits::ToPrimitive;
        for (a, b) in exact.iter().zip(&float) {
            assert!((a.to_f64().unwrap() - b).abs() < 1e-14);
        }
    }

    #[test]
    fn charpoly_scaling_gives_laplacian_trace() {
        // trace L_B = sum over edges of trace P = m (d - 1).
        let f = square_formation(&[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]);
        let c = certify(&f).unwrap();
        let s = c.exact_stability().unwrap();
        assert_eq!(s.charpoly[c.dim - 1], q(-5));
        assert_eq!(s.charpoly[c.dim], q(1));
        // Ranks only: the same ranks, no stability part.
        let r = certify_with(&f, false).unwrap();
        assert_eq!(
            (r.rigidity_rank, r.laplacian_rank, r.persistent),
            (c.rigidity_rank, c.laplacian_rank, c.persistent)
        );
        assert!(
            r.stability.is_none()
                && matches!(r.exact_stability(), Err(BearingError::InvalidParameter(_)))
        );
    }

    #[test]
    fn semisimple_and_defective_zero_eigenvalues() {
        // 0 <-> 1 along the x-axis: L = [[P, -P], [-P, P]], P = diag(0, 1): eigenvalues 0, 0, 0, 2,
        // zero semisimple.
        let f = RationalFormation::from_integers(&[0, 0, 1, 0], 2, &[0, 1, 1, 0]).unwrap();
        let c = certify(&f).unwrap();
        let s = c.exact_stability().unwrap();
        assert_eq!(
            (s.zero_algebraic_multiplicity, s.zero_geometric_multiplicity),
            (3, 3)
        );
        assert!(s.zero_semisimple && s.verdict == ExactVerdict::Stable);
        // A rigid, persistent formation found by the explorer (tests/data/defective_zero_rigid_persistent.json)
        // with a Jordan block at 0: rank L = 7 > rank L^2 = 6.
        let f = RationalFormation::from_integers(
            &[-9, -2, -10, -1, 1, -5, -10, 6, 5, 5],
            2,
            &[0, 2, 0, 3, 1, 2, 1, 4, 2, 4, 2, 3, 3, 1, 3, 0, 4, 2],
        )
        .unwrap();
        let c = certify(&f).unwrap();
        assert!(c.infinitesimally_rigid && c.persistent);
        let s = c.exact_stability().unwrap();
        assert_eq!((c.laplacian_rank, s.laplacian_squared_rank), (7, 6));
        assert_eq!(
            (s.zero_algebraic_multiplicity, s.zero_geometric_multiplicity),
            (4, 3)
        );
        assert_eq!((s.roots.left, s.verdict), (0, ExactVerdict::Unstable));
        // Matrix-level check of the rank(L^2) criterion on a Jordan block.
        let j = IntMatrix::from_i64(2, 2, &[0, 1, 0, 0]);
        assert_eq!((j.rank().unwrap(), j.mul(&j).rank().unwrap()), (1, 0));
    }

    #[test]
    fn rejects_bad_rational_input() {
        let err = |r: Result<RationalFormation>| match r {
            Err(BearingError::InvalidInput(m)) => m,
            other => panic!("expected InvalidInput, got {other:?}"),
        };
        assert!(
            err(RationalFormation::from_integers(&[0, 0, 0, 0], 2, &[0, 1])).contains("same point")
        );
        assert!(
            err(RationalFormation::from_integers(&[0, 0, 1, 0], 2, &[0, 2])).contains("agent 2")
        );
        assert!(err(RationalFormation::from_integers(
            &[0, 0, 1, 0],
            2,
            &[0, 1, 0, 1]
        ))
        .contains("duplicate"));
        let limit = |r: Result<RationalFormation>| match r {
            Err(BearingError::TooLarge(m)) => m,
            other => panic!("expected TooLarge, got {other:?}"),
        };
        assert!(
            limit(RationalFormation::from_integers(&vec![1; 50], 2, &[0, 1])).contains("dn <= 48")
        );
        let int = |s: &str| s.parse::<BigInt>().unwrap();
        let huge = vec![
            (int(&"1".repeat(60)), int("1")),
            (int("0"), int("1")),
            (int("1"), int("1")),
            (int("0"), int("1")),
        ];
        assert!(limit(RationalFormation::from_pairs(huge, 2, &[0, 1])).contains("bits"));
        let zero_den = vec![
            (int("1"), int("1")),
            (int("0"), int("0")),
            (int("1"), int("1")),
            (int("1"), int("1")),
        ];
        assert!(
            err(RationalFormation::from_pairs(zero_den, 2, &[0, 1])).contains("zero denominator")
        );
    }

    #[test]
    fn symmetric_shortcut_agrees_with_the_full_root_location() {
        // Undirected (every edge both ways): the spectral-theorem counts and rank(L^2) = rank L
        // must equal what Routh / Cauchy index / Bareiss give on the same matrix.
        let p = [0, 0, 3, 1, 1, 4, -2, 2, 5, -3];
        let pairs = [0, 1, 1, 2, 2, 3, 3, 0, 0, 2, 1, 4, 4, 3];
        let both: Vec<i64> = pairs
            .chunks(2)
            .flat_map(|e| [e[0], e[1], e[1], e[0]])
            .collect();
        let f = RationalFormation::from_integers(&p, 2, &both).unwrap();
        let c = certify(&f).unwrap();
        let s = c.exact_stability().unwrap();
        assert!(s.symmetric && s.routh.is_none() && s.verdict == ExactVerdict::Stable);
        let (m, _) = f.laplacian_scaled();
        assert_eq!(
            locate_roots(&QPoly::from_bigint(&m.charpoly())).unwrap(),
            s.roots
        );
        assert_eq!(m.mul(&m).rank().unwrap(), s.laplacian_squared_rank);
        assert!(routh_array(
            &QPoly::from_bigint(&m.charpoly())
                .without_zero_roots()
                .reflect()
        )
        .unwrap()
        .hurwitz());
        // A directed formation is not symmetric and gets the full treatment.
        let d = certify(&square_formation(&[0, 1, 1, 2, 2, 3, 3, 0, 0, 2])).unwrap();
        assert!(
            !d.exact_stability().unwrap().symmetric && d.exact_stability().unwrap().routh.is_some()
        );
    }

    #[test]
    fn exact_proposition_1() {
        let f = square_formation(&[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]);
        assert_eq!(f.proposition_1_violations(), Some(vec![]));
        let collinear =
            RationalFormation::from_integers(&[0, 0, -1, 0, 2, 0], 2, &[0, 1, 0, 2]).unwrap();
        assert_eq!(collinear.proposition_1_violations(), Some(vec![0]));
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use std::time::Instant;

    /// `cargo test --release --no-default-features --lib -- --ignored exact::timing --nocapture`:
    /// certificate of a triangulated 4 x 4 grid at 6-digit integer positions (undirected: the
    /// symmetric shortcut; dev build about 4 s). The directed version's Routh / Cauchy-index /
    /// Sturm steps took 75 s / 55 s / 330 s (dev build) on coefficients of ~28 000 bits.
    #[test]
    #[ignore]
    fn timing_grid() {
        let p = [
            121077, 143512, 148052, 214340, 105717, 330157, 133376, 438876, 232131, 135803, 245763,
            245769, 246329, 343019, 236050, 445911, 300653, 101329, 339882, 221862, 337409, 324247,
            345087, 403257, 433681, 100281, 407403, 241531, 414626, 349165, 417426, 439230,
        ];
        let pairs = [
            0, 1, 0, 4, 0, 5, 1, 2, 1, 5, 1, 6, 2, 3, 2, 6, 2, 7, 3, 7, 4, 5, 4, 8, 4, 9, 5, 6, 5,
            9, 5, 10, 6, 7, 6, 10, 6, 11, 7, 11, 8, 9, 8, 12, 8, 13, 9, 10, 9, 13, 9, 14, 10, 11,
            10, 14, 10, 15, 11, 15, 12, 13, 13, 14, 14, 15,
        ];
        let both: Vec<i64> = pairs
            .chunks(2)
            .flat_map(|e| [e[0], e[1], e[1], e[0]])
            .collect();
        let f = RationalFormation::from_integers(&p, 2, &both).unwrap();
        let t = Instant::now();
        let c = certify(&f).unwrap();
        let s = c.exact_stability().unwrap();
        println!(
            "undirected grid: {:?}, verdict {:?}, roots {:?}",
            t.elapsed(),
            s.verdict,
            s.roots
        );
        assert!(s.symmetric && s.verdict == ExactVerdict::Stable);
    }
}
