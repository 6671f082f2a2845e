//! Arithmetic modulo an odd prime p < 2^62 (Montgomery form) and the dense, blocked rank mod p
//! that finishes a sparse elimination once its active rows have filled in.
//!
//! Why a dense finish: on expander-like graphs (random Henneberg graphs) every elimination order
//! leaves a dense core whose size grows linearly with the graph (about 5000 x 5000 at 10^5 agents
//! in R^2). Merging sorted sparse rows costs ~5 ns per entry there; the blocked dense update below
//! accumulates sixteen products in one 128-bit sum before each reduction, and runs on all cores
//! (benches/results/generic-ranks, "Session 28"). For primes below 2^48 (those of
//! `generic::random_rank_mod_p`) on CPUs with AVX-512 IFMA it multiplies eight 52-bit lanes at a
//! time instead (`ifma`; "Session 29").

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
/// forward-substituted (U = L11^-1 A12) and the rows below updated at once, A22 -= L21 U. For
/// p < 2^48 on a CPU with AVX-512 IFMA the update runs on 52-bit vector multiply-adds
/// (`ifma`), otherwise on 128-bit scalar sums; the rank is exact either way, whatever the number
/// of threads.
pub(crate) fn dense_rank(
    mt: &Montgomery,
    a: &mut [u64],
    rows: usize,
    cols: usize,
    rank_cap: usize,
) -> Result<usize> {
    dense_rank_with(mt, a, rows, cols, rank_cap, Kernel::best(mt))
}

/// How the trailing update multiplies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Kernel {
    /// 128-bit scalar sums of sixteen products, any p < 2^62.
    Scalar,
    /// AVX-512 IFMA, p < 2^48 (`ifma::PRIME_LIMIT`).
    #[cfg(target_arch = "x86_64")]
    Ifma,
}

impl Kernel {
    /// The vector kernel when the prime and the CPU allow it.
    pub(crate) fn best(mt: &Montgomery) -> Kernel {
        #[cfg(target_arch = "x86_64")]
        if mt.p < ifma::PRIME_LIMIT && ifma::available() {
            return Kernel::Ifma;
        }
        let _ = mt;
        Kernel::Scalar
    }
    /// Columns per panel.
    fn panel(self) -> usize {
        match self {
            Kernel::Scalar => PANEL,
            #[cfg(target_arch = "x86_64")]
            Kernel::Ifma => 128,
        }
    }
}

/// [`dense_rank`] with the kernel chosen (tests run both on the same matrices).
pub(crate) fn dense_rank_with(
    mt: &Montgomery,
    a: &mut [u64],
    rows: usize,
    cols: usize,
    rank_cap: usize,
    kernel: Kernel,
) -> Result<usize> {
    assert_eq!(a.len(), rows * cols, "dense_rank: a is rows x cols");
    #[cfg(target_arch = "x86_64")]
    if kernel == Kernel::Ifma {
        assert!(
            mt.p < ifma::PRIME_LIMIT && ifma::available(),
            "dense_rank: no IFMA"
        );
    }
    let limit = rows.min(rank_cap);
    let mut rank = 0; // rows 0..rank hold the pivots of the panels done
    let mut j0 = 0;
    let panel = kernel.panel();
    let mut pivot_cols: Vec<usize> = Vec::with_capacity(panel);
    while j0 < cols && rank < limit {
        crate::interrupt::check()?;
        let panel_end = (j0 + panel).min(cols);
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
            let inv = mt.inv(a[top * cols + j]);
            update_below(kernel, mt, a, top, &[j], Some(inv), cols, j + 1, panel_end);
            pivot_cols.push(j);
        }
        let q = pivot_cols.len();
        if q > 0 && panel_end < cols {
            forward_substitute(kernel, mt, a, rank, &pivot_cols, cols, panel_end);
            update_below(
                kernel,
                mt,
                a,
                rank,
                &pivot_cols,
                None,
                cols,
                panel_end,
                cols,
            );
        }
        rank += q;
        j0 = panel_end;
    }
    Ok(rank.min(rank_cap))
}

/// The rows below the q = `pivot_cols.len()` pivot rows at `first` minus their multipliers (their
/// entries in the pivot columns) times those pivot rows, on columns from..to, in parallel over
/// blocks of rows. With `scale` (a panel's rank-1 step, q = 1) the entries are first turned into
/// multipliers in place: times `scale`, the pivot's inverse.
#[allow(clippy::too_many_arguments)]
fn update_below(
    kernel: Kernel,
    mt: &Montgomery,
    a: &mut [u64],
    first: usize,
    pivot_cols: &[usize],
    scale: Option<u64>,
    cols: usize,
    from: usize,
    to: usize,
) {
    let q = pivot_cols.len();
    let (upper, below) = a.split_at_mut((first + q) * cols);
    let pivots = &upper[first * cols..];
    below
        .par_chunks_mut(cols * ROWS_PER_TASK)
        .for_each(|chunk| {
            if let Some(inv) = scale {
                for row in chunk.chunks_exact_mut(cols) {
                    row[pivot_cols[0]] = mt.mul(row[pivot_cols[0]], inv);
                }
            }
            let multipliers: Vec<u64> = chunk
                .chunks_exact(cols)
                .flat_map(|row| pivot_cols.iter().map(move |&j| row[j]))
                .collect();
            update_rows(kernel, mt, chunk, cols, &multipliers, pivots, from, to);
        });
}

/// U12: row t of the panel's q pivot rows (at `rank`) minus its multipliers times the earlier
/// pivot rows, on the columns from `from` on. The columns are independent: each task copies a
/// chunk of them out of the q rows, solves it, and copies it back.
fn forward_substitute(
    kernel: Kernel,
    mt: &Montgomery,
    a: &mut [u64],
    rank: usize,
    pivot_cols: &[usize],
    cols: usize,
    from: usize,
) {
    let q = pivot_cols.len();
    let panel = &mut a[rank * cols..(rank + q) * cols];
    // multipliers[t q + s] = entry of pivot row t in pivot column s, for s < t
    let multipliers: Vec<u64> = panel
        .chunks_exact(cols)
        .flat_map(|row| pivot_cols.iter().map(move |&j| row[j]))
        .collect();
    let width = cols - from;
    let chunk = width
        .div_ceil(rayon::current_num_threads().max(1) * 4)
        .max(64);
    let mut parts: Vec<Vec<&mut [u64]>> = Vec::new();
    for row in panel.chunks_exact_mut(cols) {
        for (k, part) in row[from..].chunks_mut(chunk).enumerate() {
            if parts.len() <= k {
                parts.push(Vec::with_capacity(q));
            }
            parts[k].push(part);
        }
    }
    parts.par_iter_mut().for_each(|rows| {
        let w = rows[0].len();
        let mut solved: Vec<u64> = rows.iter().flat_map(|r| r.iter().copied()).collect();
        for t in 1..q {
            let (earlier, current) = solved.split_at_mut(t * w);
            let l = &multipliers[t * q..t * q + t];
            update_rows(kernel, mt, &mut current[..w], w, l, earlier, 0, w);
        }
        for (row, src) in rows.iter_mut().zip(solved.chunks_exact(w)) {
            row.copy_from_slice(src);
        }
    });
}

/// One product update of a block of rows: row r, columns from..to, minus sum_s multipliers[r q +
/// s] pivots[s stride + c] mod p (Montgomery form); every row has `stride` entries.
#[derive(Clone, Copy)]
struct Product<'a> {
    stride: usize,
    /// q per row.
    multipliers: &'a [u64],
    q: usize,
    /// q rows of `stride` entries (the last may end at `to`).
    pivots: &'a [u64],
    from: usize,
    to: usize,
}

/// block -= the product (see [`Product`]) by the kernel; q = multipliers per row of the block.
#[allow(clippy::too_many_arguments)]
fn update_rows(
    kernel: Kernel,
    mt: &Montgomery,
    block: &mut [u64],
    stride: usize,
    multipliers: &[u64],
    pivots: &[u64],
    from: usize,
    to: usize,
) {
    let nrows = block.len() / stride;
    if nrows == 0 || from >= to || multipliers.is_empty() {
        return;
    }
    let q = multipliers.len() / nrows;
    assert!(block.len() == nrows * stride && multipliers.len() == nrows * q && to <= stride);
    assert!(
        pivots.len() >= (q - 1) * stride + to,
        "update_rows: q pivot rows"
    );
    let product = Product {
        stride,
        multipliers,
        q,
        pivots,
        from,
        to,
    };
    match kernel {
        Kernel::Scalar => scalar_update(mt, block, &product),
        #[cfg(target_arch = "x86_64")]
        Kernel::Ifma => ifma::update(mt, block, &product),
    }
}

/// [`update_rows`] on 128-bit scalar sums, two entries at a time (`dot2`).
fn scalar_update(mt: &Montgomery, block: &mut [u64], product: &Product) {
    let Product {
        stride,
        multipliers,
        q,
        pivots,
        from,
        to,
    } = *product;
    // The pivot rows' tile, transposed (entry j of pivot s at [j - tile][s]): each updated entry
    // reads its q values contiguously.
    let mut tile_t = vec![0u64; TILE * q];
    for tile in (from..to).step_by(TILE) {
        let tile_end = (tile + TILE).min(to);
        for s in 0..q {
            for (k, &v) in pivots[s * stride + tile..s * stride + tile_end]
                .iter()
                .enumerate()
            {
                tile_t[k * q + s] = v;
            }
        }
        for (row, l) in block
            .chunks_exact_mut(stride)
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

/// The trailing update on AVX-512 IFMA (`vpmadd52luq`/`vpmadd52huq`: the low and high 52 bits of
/// a 52 x 52-bit product added to a 64-bit lane), eight columns per vector.
///
/// With p < 2^48 a product of residues is < 2^96: its high part (bits 52 and up) is < 2^44 and
/// its low part < 2^52, so up to 128 products are summed per lane without overflow (low sums
/// < 2^59, high sums < 2^51). The sum V = h 2^52 + l is then reduced by two Montgomery steps with
/// R = 2^52: the first leaves t < h + p + 1 < 2^52 (a valid 52-bit operand), the second t' <= p;
/// the factor R^-2 is paid for by multiplying the multipliers by 2^104 mod p beforehand. The
/// residues stay in the scalar code's Montgomery form (R = 2^64) throughout.
#[cfg(target_arch = "x86_64")]
mod ifma {
    use super::{Montgomery, Product};
    use std::arch::x86_64::*;

    /// Primes below 2^48 can use this kernel.
    pub(super) const PRIME_LIMIT: u64 = 1 << 48;
    /// Products summed per lane before a reduction.
    const MAX_TERMS: usize = 128;
    const LOW_52: u64 = (1 << 52) - 1;
    /// Rows per register block: 4 rows x 16 columns, a low and a high sum each (16 registers).
    const BLOCK_ROWS: usize = 4;
    /// Trailing columns per tile: the pivot rows' tile (up to 128 x 512 residues, 512 KiB) stays
    /// in the second-level cache while a block of rows is updated. Measured on a 4096 x 4096
    /// rank (Zen 5): 128 columns 1.18-1.27 s, 512 1.12-1.18 s, 1024 1.05-1.12 s.
    const TILE_COLUMNS: usize = 512;

    pub(super) fn available() -> bool {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512ifma")
    }

    /// The constants of the reduction, one per lane.
    #[derive(Clone, Copy)]
    struct Lanes {
        p: __m512i,
        /// -p^-1 mod 2^52.
        neg_p_inv: __m512i,
        low_52: __m512i,
        one: __m512i,
        zero: __m512i,
    }

    /// [`super::update_rows`] (checked there) on the vector unit; needs `available()`, p <
    /// `PRIME_LIMIT` and q <= `MAX_TERMS` (asserted).
    pub(super) fn update(mt: &Montgomery, block: &mut [u64], product: &Product) {
        let Product {
            stride,
            multipliers,
            q,
            pivots,
            to,
            ..
        } = *product;
        assert!(q <= MAX_TERMS && mt.p < PRIME_LIMIT && available());
        let nrows = block.len() / stride;
        assert!(multipliers.len() == nrows * q && to <= stride);
        assert!(q >= 1 && pivots.len() >= (q - 1) * stride + to);
        // multipliers times 2^104 (the two 52-bit reductions' R^2), in Montgomery form
        let r104 = ((1u128 << 104) % mt.p as u128) as u64;
        let scaled: Vec<u64> = multipliers.iter().map(|&x| mt.mul(x, r104)).collect();
        let scaled = Product {
            multipliers: &scaled,
            ..*product
        };
        // SAFETY: the CPU has AVX-512F and IFMA; the bounds are asserted above.
        unsafe { update_unchecked(mt, block, &scaled) }
    }

    /// `update` with the multipliers scaled.
    #[target_feature(enable = "avx512f,avx512ifma")]
    unsafe fn update_unchecked(mt: &Montgomery, block: &mut [u64], product: &Product) {
        let Product {
            stride,
            multipliers: scaled,
            q,
            pivots,
            from,
            to,
        } = *product;
        let lanes = Lanes {
            p: _mm512_set1_epi64(mt.p as i64),
            neg_p_inv: _mm512_set1_epi64((mt.neg_p_inv & LOW_52) as i64),
            low_52: _mm512_set1_epi64(LOW_52 as i64),
            one: _mm512_set1_epi64(1),
            zero: _mm512_setzero_si512(),
        };
        let nrows = block.len() / stride;
        let a = block.as_mut_ptr();
        for tile in (from..to).step_by(TILE_COLUMNS) {
            let tile_end = (tile + TILE_COLUMNS).min(to);
            let mut r = 0;
            while r < nrows {
                let take = BLOCK_ROWS.min(nrows - r);
                let mut j = tile;
                while j < tile_end {
                    let w = (tile_end - j).min(16);
                    let masks = [lane_mask(w), lane_mask(w.saturating_sub(8))];
                    // SAFETY: rows r..r + take of the block, columns j..j + w (masked) of them and
                    // of the q pivot rows, multipliers r..r + take: all in bounds.
                    unsafe {
                        let (ar, lr) = (a.add(r * stride + j), scaled.as_ptr().add(r * q));
                        let u = pivots.as_ptr().add(j);
                        if take == BLOCK_ROWS {
                            strip::<BLOCK_ROWS>(&lanes, ar, lr, u, q, stride, masks);
                        } else {
                            for k in 0..take {
                                let (ak, lk) = (ar.add(k * stride), lr.add(k * q));
                                strip::<1>(&lanes, ak, lk, u, q, stride, masks);
                            }
                        }
                    }
                    j += w;
                }
                r += take;
            }
        }
    }

    /// The first `w` (<= 8) lanes.
    fn lane_mask(w: usize) -> __mmask8 {
        if w >= 8 {
            0xFF
        } else {
            ((1u16 << w) - 1) as __mmask8
        }
    }

    /// a[k][c] -= sum_s l[k q + s] u[s cols + c] mod p for k < R rows (stride cols) and the 16
    /// columns c of the two lane masks.
    #[target_feature(enable = "avx512f,avx512ifma")]
    #[inline]
    unsafe fn strip<const R: usize>(
        lanes: &Lanes,
        a: *mut u64,
        l: *const u64,
        u: *const u64,
        q: usize,
        cols: usize,
        masks: [__mmask8; 2],
    ) {
        let mut low = [[lanes.zero; 2]; R];
        let mut high = [[lanes.zero; 2]; R];
        for s in 0..q {
            // SAFETY (all loads here): in bounds by the caller's contract; masked lanes are
            // not read.
            let u0 = unsafe { _mm512_maskz_loadu_epi64(masks[0], u.add(s * cols) as *const i64) };
            let u1 =
                unsafe { _mm512_maskz_loadu_epi64(masks[1], u.add(s * cols + 8) as *const i64) };
            for k in 0..R {
                let m = _mm512_set1_epi64(unsafe { *l.add(k * q + s) } as i64);
                low[k][0] = _mm512_madd52lo_epu64(low[k][0], m, u0);
                high[k][0] = _mm512_madd52hi_epu64(high[k][0], m, u0);
                low[k][1] = _mm512_madd52lo_epu64(low[k][1], m, u1);
                high[k][1] = _mm512_madd52hi_epu64(high[k][1], m, u1);
            }
        }
        for k in 0..R {
            for v in 0..2 {
                let t = reduce(lanes, low[k][v], high[k][v]);
                let at = unsafe { a.add(k * cols + 8 * v) } as *mut i64;
                let x = unsafe { _mm512_maskz_loadu_epi64(masks[v], at) };
                // x - t mod p, both < p: a wrapped difference plus p is the answer
                let d = _mm512_sub_epi64(x, t);
                let d = _mm512_min_epu64(d, _mm512_add_epi64(d, lanes.p));
                unsafe { _mm512_mask_storeu_epi64(at, masks[v], d) };
            }
        }
    }

    /// (high 2^52 + low) 2^-104 mod p, fully reduced, for high < 2^51 and any low.
    #[target_feature(enable = "avx512f,avx512ifma")]
    #[inline]
    fn reduce(lanes: &Lanes, low: __m512i, high: __m512i) -> __m512i {
        let l = _mm512_and_si512(low, lanes.low_52);
        let h = _mm512_add_epi64(high, _mm512_srli_epi64::<52>(low));
        let t = redc52(lanes, h, l); // < h + p + 1 < 2^52
        let t = redc52(lanes, lanes.zero, t); // <= p
        _mm512_min_epu64(t, _mm512_sub_epi64(t, lanes.p))
    }

    /// (h 2^52 + l + m p) / 2^52 with m = l (-p^-1) mod 2^52, for l < 2^52: the low halves sum to
    /// 0 (l = 0) or exactly 2^52 (a carry of one).
    #[target_feature(enable = "avx512f,avx512ifma")]
    #[inline]
    fn redc52(lanes: &Lanes, h: __m512i, l: __m512i) -> __m512i {
        let m = _mm512_madd52lo_epu64(lanes.zero, l, lanes.neg_p_inv);
        let t = _mm512_madd52hi_epu64(h, m, lanes.p);
        let carry = _mm512_test_epi64_mask(l, l);
        _mm512_mask_add_epi64(t, carry, t, lanes.one)
    }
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
    fn low_rank(rng: &mut SplitMix64, rows: usize, cols: usize, inner: usize, p: u64) -> Vec<u64> {
        let x: Vec<u64> = (0..rows * inner).map(|_| rng.next_u64() % p).collect();
        let y: Vec<u64> = (0..inner * cols).map(|_| rng.next_u64() % p).collect();
        let mut a = vec![0u64; rows * cols];
        for r in 0..rows {
            for c in 0..cols {
                a[r * cols + c] = (0..inner).fold(0, |s, k| {
                    (s + mul_mod(x[r * inner + k], y[k * cols + c], p)) % p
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

    /// A prime below 2^48 (`ifma::PRIME_LIMIT`), near it: the vector kernel's bounds are tightest.
    const P48: u64 = (1 << 48) - 59;

    /// The kernels this machine runs for p (the vector kernel only with IFMA and p < 2^48).
    fn kernels(p: u64) -> Vec<Kernel> {
        let mut k = vec![Kernel::Scalar];
        let best = Kernel::best(&Montgomery::new(p));
        if best != Kernel::Scalar {
            k.push(best);
        } else if p < 1 << 48 {
            eprintln!("no AVX-512 IFMA here: the vector kernel is not tested");
        }
        k
    }

    #[test]
    fn p48_is_prime() {
        assert!(crate::generic::is_prime_u64(P48) && P48 < 1 << 48 && P48 > (1 << 47));
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn vector_update_matches_scalar() {
        if !ifma::available() {
            eprintln!("no AVX-512 IFMA here: the vector kernel is not tested");
            return;
        }
        let mt = Montgomery::new(P48);
        let mut rng = SplitMix64::new(9);
        // residues, a third of them the largest, p - 1 (the sums' bounds are then reached)
        let residue = |rng: &mut SplitMix64| {
            if rng.next_u64().is_multiple_of(3) {
                P48 - 1
            } else {
                rng.next_u64() % P48
            }
        };
        for &(nrows, stride, q) in &[
            (1, 2, 1),
            (4, 17, 1),
            (5, 40, 8),
            (7, 200, 32),
            (9, 150, 128),
            (64, 300, 32),
            (3, 129, 64),
            (6, 70, 127),
            (5, 1100, 16), // three tiles of columns
            (2, 1030, 128),
        ] {
            let to = stride - (rng.next_u64() % 2) as usize;
            let from = (rng.next_u64() % (to as u64 / 2 + 1)) as usize;
            let pivots: Vec<u64> = (0..q * stride).map(|_| residue(&mut rng)).collect();
            let mut multipliers: Vec<u64> = (0..nrows * q).map(|_| residue(&mut rng)).collect();
            multipliers[..q].iter_mut().for_each(|x| *x = 0); // a row left alone
            let block: Vec<u64> = (0..nrows * stride).map(|_| residue(&mut rng)).collect();
            let update = |kernel| {
                let mut b = block.clone();
                update_rows(kernel, &mt, &mut b, stride, &multipliers, &pivots, from, to);
                b
            };
            let (want, got) = (update(Kernel::Scalar), update(Kernel::Ifma));
            let shape = format!("{nrows} rows of {stride}, columns {from}..{to}, q = {q}");
            assert_eq!(got, want, "{shape}");
            // the oracle: one product at a time in u128
            for r in 0..nrows {
                for c in 0..stride {
                    let mut x = block[r * stride + c];
                    if (from..to).contains(&c) {
                        for s in 0..q {
                            let v = mt.mul(multipliers[r * q + s], pivots[s * stride + c]);
                            x = (x + P48 - v) % P48;
                        }
                    }
                    assert_eq!(want[r * stride + c], x, "{shape}: ({r}, {c})");
                }
            }
        }
    }

    #[test]
    fn blocked_rank_matches_plain_elimination() {
        for p in [P, P48] {
            for kernel in kernels(p) {
                blocked_rank_matches_plain_elimination_at(p, kernel);
            }
        }
    }

    fn blocked_rank_matches_plain_elimination_at(p: u64, kernel: Kernel) {
        let mt = Montgomery::new(p);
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
            (300, 280, 150), // several 128-column panels, missing pivots inside them
            (260, 300, 259),
        ];
        for &(rows, cols, inner) in &shapes {
            let a = low_rank(&mut rng, rows, cols, inner, p);
            let want = reference_rank(a.clone(), rows, cols, p);
            let mut m: Vec<u64> = a.iter().map(|&x| mt.encode(x)).collect();
            let got = dense_rank_with(&mt, &mut m, rows, cols, usize::MAX, kernel).unwrap();
            assert_eq!(
                got, want,
                "{rows} x {cols}, inner {inner}, p {p}, {kernel:?}"
            );
            // the cap stops early at the capped rank
            let mut m: Vec<u64> = a.iter().map(|&x| mt.encode(x)).collect();
            let cap = want / 2;
            assert_eq!(
                dense_rank_with(&mt, &mut m, rows, cols, cap, kernel).unwrap(),
                cap
            );
        }
    }

    #[test]
    fn closed_form_ranks() {
        for p in [P, P48] {
            for kernel in kernels(p) {
                closed_form_ranks_at(p, kernel);
            }
        }
    }

    fn closed_form_ranks_at(p: u64, kernel: Kernel) {
        let mt = Montgomery::new(p);
        let rank = |a: &mut Vec<u64>, rows, cols| {
            dense_rank_with(&mt, a, rows, cols, usize::MAX, kernel).unwrap()
        };
        // Vandermonde with distinct nodes 1..=n: nonsingular, rank n (panels of 32 crossed)
        let n = 75;
        let mut a = vec![0u64; n * n];
        for r in 0..n {
            let mut v = 1u64;
            for c in 0..n {
                a[r * n + c] = mt.encode(v);
                v = mul_mod(v, r as u64 + 1, p);
            }
        }
        assert_eq!(rank(&mut a, n, n), n);
        // all zero: rank 0; the all-ones matrix: rank 1
        let mut z = vec![0u64; 40 * 50];
        assert_eq!(rank(&mut z, 40, 50), 0);
        let mut ones = vec![mt.encode(1); 40 * 50];
        assert_eq!(rank(&mut ones, 40, 50), 1);
        // the 2 x 2 minors of [[1, 2], [2, 4]] vanish mod any p: rank 1
        let mut m = [1, 2, 2, 4].map(|x| mt.encode(x)).to_vec();
        assert_eq!(rank(&mut m, 2, 2), 1);
        // the matrix of (i + j) mod p has rank 2 (rows are combinations of 1 and j)
        let mut h: Vec<u64> = (0..60 * 90)
            .map(|k| mt.encode((k / 90 + k % 90) as u64))
            .collect();
        assert_eq!(rank(&mut h, 60, 90), 2);
    }
}
