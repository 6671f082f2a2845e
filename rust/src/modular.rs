//! Arithmetic modulo an odd prime p < 2^62 (Montgomery form) and the dense, blocked rank mod p
//! that finishes a sparse elimination once its active rows have filled in.
//!
//! Why a dense finish: on expander-like graphs (random Henneberg graphs) every elimination order
//! leaves a dense core whose size grows linearly with the graph (about 5000 x 5000 at 10^5 agents
//! in R^2). Merging sorted sparse rows costs ~5 ns per entry there; the blocked dense update below
//! accumulates sixteen products in one 128-bit sum before each reduction, and runs on all cores
//! (benches/results/generic-ranks, "Session 28").

use crate::error::Result;
use rayon::prelude::*;

/// Montgomery arithmetic modulo an odd p < 2^62 (R = 2^64): residues are kept as x R mod p so a
/// product costs three machine multiplications instead of a 128-bit division.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Montgomery {
    p: u64,
    neg_p_inv: u64,
    r2: u64,
    /// floor((2^64 - 1) / p), for the Barrett step of `redc_wide`.
    p_recip: u64,
}

impl Montgomery {
    pub(crate) fn new(p: u64) -> Self {
        debug_assert!(p % 2 == 1 && p < (1 << 62));
        let mut inv = p; // correct to 3 bits for odd p; each Newton step doubles the bits
        for _ in 0..5 {
            inv = inv.wrapping_mul(2u64.wrapping_sub(p.wrapping_mul(inv)));
        }
        let r1 = ((1u128 << 64) % p as u128) as u64;
        let r2 = ((r1 as u128 * r1 as u128) % p as u128) as u64;
        Montgomery {
            p,
            neg_p_inv: inv.wrapping_neg(),
            r2,
            p_recip: u64::MAX / p,
        }
    }
    /// t R^-1 mod p, for t < p R (e.g. one product of residues). Branchless: the operands are
    /// random residues, so a data-dependent branch would be mispredicted half of the time.
    #[inline(always)]
    pub(crate) fn redc(&self, t: u128) -> u64 {
        let m = (t as u64).wrapping_mul(self.neg_p_inv);
        // t + m p < 2 p R < 2^127: no overflow; u < 2p
        let u = ((t + m as u128 * self.p as u128) >> 64) as u64;
        u.min(u.wrapping_sub(self.p))
    }
    /// t R^-1 mod p for any t < 2^128 (e.g. a sum of up to 16 products of residues, < 16 p^2 <
    /// 2^128 as p < 2^62): the high word is first reduced mod p by a Barrett step, which leaves
    /// t' = (h mod p) R + l < p R with t' = t mod p.
    #[inline(always)]
    pub(crate) fn redc_wide(&self, t: u128) -> u64 {
        let h = (t >> 64) as u64;
        let k = ((h as u128 * self.p_recip as u128) >> 64) as u64; // floor(h/p) or one less
        let r = h.wrapping_sub(k.wrapping_mul(self.p)); // < 2p
        let r = r.min(r.wrapping_sub(self.p));
        self.redc(((r as u128) << 64) | (t as u64 as u128))
    }
    #[inline(always)]
    pub(crate) fn mul(&self, a: u64, b: u64) -> u64 {
        self.redc(a as u128 * b as u128)
    }
    pub(crate) fn encode(&self, x: u64) -> u64 {
        self.mul(x % self.p, self.r2)
    }
    /// Signed integer into Montgomery form.
    pub(crate) fn encode_i64(&self, x: i64) -> u64 {
        let r = x.rem_euclid(self.p as i64) as u64;
        self.encode(r)
    }
    #[inline(always)]
    pub(crate) fn add(&self, a: u64, b: u64) -> u64 {
        let s = a + b; // < 2p < 2^63
        s.min(s.wrapping_sub(self.p))
    }
    #[inline(always)]
    pub(crate) fn sub(&self, a: u64, b: u64) -> u64 {
        // a >= b: a - b < p; otherwise a - b wraps above 2^64 - p > p and a - b + p is the answer
        let d = a.wrapping_sub(b);
        d.min(d.wrapping_add(self.p))
    }
    fn pow(&self, mut a: u64, mut e: u64) -> u64 {
        let mut r = self.encode(1);
        while e > 0 {
            if e & 1 == 1 {
                r = self.mul(r, a);
            }
            a = self.mul(a, a);
            e >>= 1;
        }
        r
    }
    pub(crate) fn inv(&self, a: u64) -> u64 {
        self.pow(a, self.p - 2)
    }
}

/// Columns eliminated per panel: the trailing update then sums `PANEL` products per entry.
const PANEL: usize = 32;
/// Trailing columns per tile of the update: the pivot rows' tile (PANEL x TILE residues, 32 KiB)
/// stays in the first-level cache while a block of rows is updated.
const TILE: usize = 128;
/// Rows per parallel task (a task is a few hundred microseconds of work or more).
const ROWS_PER_TASK: usize = 64;

/// Rank mod p of the dense `rows` x `cols` matrix `a` (row-major, residues in `mt`'s Montgomery
/// form), which is overwritten. Stops as soon as the rank reaches `rank_cap` (it is then known to
/// be at least that).
///
/// Right-looking blocked Gaussian elimination with row pivoting (any nonzero pivot: the rank mod p
/// does not depend on which): a panel of `PANEL` columns is eliminated entry by entry, keeping the
/// multipliers in place of the eliminated entries (L); the pivot rows' trailing parts are then
/// forward-substituted (U = L11^-1 A12) and the rows below updated at once, A22 -= L21 U, as a
/// product accumulated in 128 bits. The rank is exact whatever the number of threads.
pub(crate) fn dense_rank(
    mt: &Montgomery,
    a: &mut [u64],
    rows: usize,
    cols: usize,
    rank_cap: usize,
) -> Result<usize> {
    assert_eq!(a.len(), rows * cols, "dense_rank: a is rows x cols");
    let limit = rows.min(rank_cap);
    let mut rank = 0; // rows 0..rank hold the pivots of the panels done
    let mut j0 = 0;
    let mut pivot_cols: Vec<usize> = Vec::with_capacity(PANEL);
    while j0 < cols && rank < limit {
        crate::interrupt::check()?;
        let panel_end = (j0 + PANEL).min(cols);
        pivot_cols.clear();
        for j in j0..panel_end {
            let top = rank + pivot_cols.len();
            if top >= limit {
                break;
            }
            let Some(found) = (top..rows).find(|&r| a[r * cols + j] != 0) else {
                continue; // column j depends on the pivot columns before it
            };
            if found != top {
                let (upper, lower) = a.split_at_mut(found * cols);
                upper[top * cols..(top + 1) * cols].swap_with_slice(&mut lower[..cols]);
            }
            let (upper, below) = a.split_at_mut((top + 1) * cols);
            let pivot_row = &upper[top * cols..];
            let inv = mt.inv(pivot_row[j]);
            let pivot_tail = &pivot_row[j + 1..panel_end];
            below
                .par_chunks_mut(cols * ROWS_PER_TASK)
                .for_each(|chunk| {
                    for row in chunk.chunks_exact_mut(cols) {
                        if row[j] == 0 {
                            continue;
                        }
                        let l = mt.mul(row[j], inv);
                        row[j] = l;
                        for (x, &u) in row[j + 1..panel_end].iter_mut().zip(pivot_tail) {
                            *x = mt.sub(*x, mt.mul(l, u));
                        }
                    }
                });
            pivot_cols.push(j);
        }
        let q = pivot_cols.len();
        if q > 0 && panel_end < cols {
            // U12: row t of the panel's pivots minus its multipliers times the earlier pivot rows
            for t in 1..q {
                let (earlier, current) = a.split_at_mut((rank + t) * cols);
                let current = &mut current[..cols];
                for (s, &js) in pivot_cols[..t].iter().enumerate() {
                    let l = current[js];
                    if l == 0 {
                        continue;
                    }
                    let u = &earlier[(rank + s) * cols + panel_end..(rank + s + 1) * cols];
                    for (x, &v) in current[panel_end..].iter_mut().zip(u) {
                        *x = mt.sub(*x, mt.mul(l, v));
                    }
                }
            }
            let (upper, below) = a.split_at_mut((rank + q) * cols);
            let pivots = &upper[rank * cols..];
            let pivot_cols = &pivot_cols[..];
            below
                .par_chunks_mut(cols * ROWS_PER_TASK)
                .for_each(|chunk| trailing_update(mt, chunk, pivots, pivot_cols, cols, panel_end));
        }
        rank += q;
        j0 = panel_end;
    }
    Ok(rank.min(rank_cap))
}

/// rows[.., from..] -= L U for a block of rows: L = each row's multipliers (its entries in the
/// pivot columns), U = the q pivot rows' trailing parts, two entries at a time (`dot2`).
fn trailing_update(
    mt: &Montgomery,
    block: &mut [u64],
    pivots: &[u64],
    pivot_cols: &[usize],
    cols: usize,
    from: usize,
) {
    let q = pivot_cols.len();
    let nrows = block.len() / cols;
    let mut multipliers = vec![0u64; nrows * q];
    for (row, l) in block
        .chunks_exact(cols)
        .zip(multipliers.chunks_exact_mut(q))
    {
        for (x, &j) in l.iter_mut().zip(pivot_cols) {
            *x = row[j];
        }
    }
    // The pivot rows' tile, transposed (entry j of pivot s at [j - tile][s]): each updated entry
    // reads its q values contiguously.
    let mut tile_t = vec![0u64; TILE * q];
    for tile in (from..cols).step_by(TILE) {
        let tile_end = (tile + TILE).min(cols);
        for s in 0..q {
            for (k, &v) in pivots[s * cols + tile..s * cols + tile_end]
                .iter()
                .enumerate()
            {
                tile_t[k * q + s] = v;
            }
        }
        for (row, l) in block
            .chunks_exact_mut(cols)
            .zip(multipliers.chunks_exact(q))
        {
            if l.iter().all(|&x| x == 0) {
                continue;
            }
            // two entries at a time share the loads of the multipliers
            let mut pairs = row[tile..tile_end].chunks_exact_mut(2);
            let mut u_pairs = tile_t.chunks_exact(2 * q);
            for (x, u) in (&mut pairs).zip(&mut u_pairs) {
                let (a, b) = dot2(mt, l, &u[..q], &u[q..]);
                x[0] = mt.sub(x[0], a);
                x[1] = mt.sub(x[1], b);
            }
            if let [x] = pairs.into_remainder() {
                let k = (tile_end - tile) - 1;
                *x = mt.sub(*x, dot(mt, l, &tile_t[k * q..(k + 1) * q]));
            }
        }
    }
}

/// sum l[s] u[s] mod p (Montgomery form): sixteen products per 128-bit sum (< 16 p^2 < 2^128),
/// one reduction each.
#[inline(always)]
fn dot(mt: &Montgomery, l: &[u64], u: &[u64]) -> u64 {
    l.chunks(16).zip(u.chunks(16)).fold(0, |sum, (l16, u16)| {
        let t: u128 = l16
            .iter()
            .zip(u16)
            .map(|(&a, &b)| a as u128 * b as u128)
            .sum();
        mt.add(sum, mt.redc_wide(t))
    })
}

/// (`dot`(l, u), `dot`(l, w)) in one pass over l.
#[inline(always)]
fn dot2(mt: &Montgomery, l: &[u64], u: &[u64], w: &[u64]) -> (u64, u64) {
    let (mut su, mut sw) = (0u64, 0u64);
    for ((l16, u16), w16) in l.chunks(16).zip(u.chunks(16)).zip(w.chunks(16)) {
        let (mut tu, mut tw) = (0u128, 0u128);
        for ((&a, &b), &c) in l16.iter().zip(u16).zip(w16) {
            tu += a as u128 * b as u128;
            tw += a as u128 * c as u128;
        }
        su = mt.add(su, mt.redc_wide(tu));
        sw = mt.add(sw, mt.redc_wide(tw));
    }
    (su, sw)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// 2^61 - 1, a Mersenne prime in the range `random_rank_mod_p` draws from.
    const P: u64 = (1 << 61) - 1;

    fn mul_mod(a: u64, b: u64, p: u64) -> u64 {
        ((a as u128 * b as u128) % p as u128) as u64
    }

    #[test]
    fn montgomery_matches_u128() {
        let mt = Montgomery::new(P);
        let mut rng = SplitMix64::new(11);
        let from_mont = |x: u64| mt.mul(x, 1);
        for _ in 0..1000 {
            let (a, b) = (rng.next_u64() % P, rng.next_u64() % P);
            assert_eq!(
                from_mont(mt.mul(mt.encode(a), mt.encode(b))),
                mul_mod(a, b, P)
            );
            if a != 0 {
                assert_eq!(from_mont(mt.mul(mt.inv(mt.encode(a)), mt.encode(a))), 1);
            }
            // four products in one reduction, as the trailing update sums them
            let c: Vec<u64> = (0..8).map(|_| rng.next_u64() % P).collect();
            let want = (0..4).fold(0, |s, k| (s + mul_mod(c[2 * k], c[2 * k + 1], P)) % P);
            let t: u128 = (0..4)
                .map(|k| mt.encode(c[2 * k]) as u128 * mt.encode(c[2 * k + 1]) as u128)
                .sum();
            assert_eq!(from_mont(mt.redc(t)), want);
            // sixteen products, the largest residues included: one wide reduction
            let c: Vec<u64> = (0..32)
                .map(|k| {
                    if k % 5 == 0 {
                        P - 1
                    } else {
                        rng.next_u64() % P
                    }
                })
                .collect();
            let want = (0..16).fold(0, |s, k| (s + mul_mod(c[2 * k], c[2 * k + 1], P)) % P);
            let t: u128 = (0..16)
                .map(|k| mt.encode(c[2 * k]) as u128 * mt.encode(c[2 * k + 1]) as u128)
                .sum();
            assert_eq!(from_mont(mt.redc_wide(t)), want);
            // any 128-bit value: the same as reducing it mod p first
            for t in [
                u128::MAX,
                (P as u128 - 1).pow(2) * 16,
                t,
                t >> 3,
                rng.next_u64() as u128,
            ] {
                assert_eq!(mt.redc_wide(t), mt.redc(t % P as u128), "{t}");
            }
        }
        assert_eq!(from_mont(mt.encode_i64(-5)), P - 5);
    }

    /// Plain Gaussian elimination mod p, one entry at a time (the oracle).
    fn reference_rank(mut a: Vec<u64>, rows: usize, cols: usize, p: u64) -> usize {
        let inv = |x: u64| {
            let (mut r, mut b, mut e) = (1u64, x, p - 2);
            while e > 0 {
                if e & 1 == 1 {
                    r = mul_mod(r, b, p);
                }
                b = mul_mod(b, b, p);
                e >>= 1;
            }
            r
        };
        let mut rank = 0;
        for j in 0..cols {
            let Some(r) = (rank..rows).find(|&r| a[r * cols + j] != 0) else {
                continue;
            };
            for c in 0..cols {
                a.swap(r * cols + c, rank * cols + c);
            }
            let f = inv(a[rank * cols + j]);
            for r in rank + 1..rows {
                let l = mul_mod(a[r * cols + j], f, p);
                for c in j..cols {
                    let v = mul_mod(l, a[rank * cols + c], p);
                    a[r * cols + c] = (a[r * cols + c] + p - v) % p;
                }
            }
            rank += 1;
        }
        rank
    }

    /// A rows x cols matrix of rank <= inner (X Y with random X, Y), some columns and rows zeroed
    /// or repeated so that pivots are missing inside panels.
    fn low_rank(rng: &mut SplitMix64, rows: usize, cols: usize, inner: usize) -> Vec<u64> {
        let x: Vec<u64> = (0..rows * inner).map(|_| rng.next_u64() % P).collect();
        let y: Vec<u64> = (0..inner * cols).map(|_| rng.next_u64() % P).collect();
        let mut a = vec![0u64; rows * cols];
        for r in 0..rows {
            for c in 0..cols {
                a[r * cols + c] = (0..inner).fold(0, |s, k| {
                    (s + mul_mod(x[r * inner + k], y[k * cols + c], P)) % P
                });
            }
        }
        for _ in 0..(cols / 7) {
            let c = (rng.next_u64() % cols as u64) as usize;
            (0..rows).for_each(|r| a[r * cols + c] = 0);
        }
        if rows > 2 {
            let (src, dst) = (0, rows - 1);
            for c in 0..cols {
                a[dst * cols + c] = a[src * cols + c];
            }
        }
        a
    }

    #[test]
    fn blocked_rank_matches_plain_elimination() {
        let mt = Montgomery::new(P);
        let mut rng = SplitMix64::new(5);
        let shapes = [
            (1, 1, 1),
            (5, 3, 2),
            (31, 33, 40),
            (70, 70, 70),
            (70, 70, 45),
            (100, 40, 40),
            (40, 100, 33),
            (97, 130, 64),
            (130, 97, 20),
        ];
        for &(rows, cols, inner) in &shapes {
            let a = low_rank(&mut rng, rows, cols, inner);
            let want = reference_rank(a.clone(), rows, cols, P);
            let mut m: Vec<u64> = a.iter().map(|&x| mt.encode(x)).collect();
            let got = dense_rank(&mt, &mut m, rows, cols, usize::MAX).unwrap();
            assert_eq!(got, want, "{rows} x {cols}, inner {inner}");
            // the cap stops early at the capped rank
            let mut m: Vec<u64> = a.iter().map(|&x| mt.encode(x)).collect();
            let cap = want / 2;
            assert_eq!(dense_rank(&mt, &mut m, rows, cols, cap).unwrap(), cap);
        }
    }

    #[test]
    fn closed_form_ranks() {
        let mt = Montgomery::new(P);
        // Vandermonde with distinct nodes 1..=n: nonsingular, rank n (panels of 32 crossed)
        let n = 75;
        let mut a = vec![0u64; n * n];
        for r in 0..n {
            let mut v = 1u64;
            for c in 0..n {
                a[r * n + c] = mt.encode(v);
                v = mul_mod(v, r as u64 + 1, P);
            }
        }
        assert_eq!(dense_rank(&mt, &mut a, n, n, usize::MAX).unwrap(), n);
        // all zero: rank 0; the all-ones matrix: rank 1
        let mut z = vec![0u64; 40 * 50];
        assert_eq!(dense_rank(&mt, &mut z, 40, 50, usize::MAX).unwrap(), 0);
        let mut ones = vec![mt.encode(1); 40 * 50];
        assert_eq!(dense_rank(&mt, &mut ones, 40, 50, usize::MAX).unwrap(), 1);
        // the 2 x 2 minors of [[1, 2], [2, 4]] vanish mod any p: rank 1
        let mut m = [1, 2, 2, 4].map(|x| mt.encode(x)).to_vec();
        assert_eq!(dense_rank(&mt, &mut m, 2, 2, usize::MAX).unwrap(), 1);
    }
}
