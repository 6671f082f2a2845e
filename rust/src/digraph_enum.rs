//! Enumeration of all digraphs on n <= 6 agents up to isomorphism, and the atlas rows of a batch
//! of them (generic rigidity and persistence), for `bearingrs.atlas`.
//!
//! # Masks and canonical forms
//! A digraph on n agents (no self-loops) is a bit mask over the n(n - 1) ordered pairs (i, j),
//! i != j, bit b for the b-th pair in lexicographic order ((0, 1), (0, 2), ..., (n-1, n-2)). The
//! canonical form of a digraph is the smallest mask over all n! relabellings of its agents, so two
//! masks are isomorphic exactly when their canonical forms agree. A relabelling acts on a mask
//! through byte lookup tables (one table of 256 images per byte of the mask and permutation), so an
//! image costs ceil(n(n-1)/8) lookups.
//!
//! # Enumeration
//! [`canonical_digraphs`] tests every mask 0..2^(n(n-1)) for being its own canonical form: the
//! test stops at the first relabelling whose image is smaller (the 15 transpositions are tried
//! first: they reject most masks at once), so only the canonical masks pay for all n! images.
//! For n = 6 that is 2^30 masks and 1 540 944 classes (OEIS A000273). The mask range is cut into
//! fixed blocks processed in parallel (rayon); the classes are returned sorted by (number of
//! edges m, mask), independent of the number of threads.
//!
//! # Atlas rows
//! [`atlas_rows`] computes, for every mask of a batch, the edge count, the generic rigidity and
//! persistence verdicts and nullities of [`crate::generic_persistence::generic_persistence`]
//! (without the repair), the largest out-degree and whether the digraph is acyclic.

use crate::error::{BearingError, Result};
use crate::generic_persistence::generic_persistence;
use rayon::prelude::*;

/// Largest n [`canonical_digraphs`] enumerates (2^30 masks at n = 6; n = 7 has 2^42).
pub const MAX_ENUM_AGENTS: usize = 6;
/// Largest n accepted by [`canonical_mask`] and [`atlas_rows`] (n(n-1) <= 64 bits).
pub const MAX_MASK_AGENTS: usize = 8;

/// The ordered pairs (i, j), i != j, in lexicographic order (bit b of a mask is pair b).
pub fn pairs(n: usize) -> Vec<[usize; 2]> {
    let mut out = Vec::with_capacity(n * n.saturating_sub(1));
    for i in 0..n {
        for j in 0..n {
            if i != j {
                out.push([i, j]);
            }
        }
    }
    out
}

fn check_mask_n(n: usize, limit: usize) -> Result<()> {
    if !(2..=limit).contains(&n) {
        return Err(BearingError::parameter(format!(
            "n must be in 2..={limit}; got {n}"
        )));
    }
    Ok(())
}

fn check_mask(n: usize, mask: u64) -> Result<()> {
    let bits = n * (n - 1);
    if bits < 64 && (mask >> bits) != 0 {
        return Err(BearingError::invalid(format!(
            "mask {mask} has bits beyond the n(n-1) = {bits} ordered pairs of n = {n} agents"
        )));
    }
    Ok(())
}

/// All relabellings of n agents as byte lookup tables: `tables[p][c][v]` is the image of byte
/// value v in byte c of a mask under permutation p (the identity is left out).
struct Relabeller {
    bytes: usize,
    tables: Vec<Vec<[u64; 256]>>,
}

/// The non-identity permutations of 0..n: the transpositions first (they reject most
/// non-canonical masks at once, see the module docs), then the rest in lexicographic order.
fn permutations(n: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut p: Vec<usize> = (0..n).collect();
    loop {
        out.push(p.clone());
        // next permutation in lexicographic order
        let Some(i) = (0..n.saturating_sub(1)).rev().find(|&i| p[i] < p[i + 1]) else {
            break;
        };
        let j = (i + 1..n).rev().find(|&j| p[j] > p[i]).expect("exists");
        p.swap(i, j);
        p[i + 1..].reverse();
    }
    let moved = |q: &Vec<usize>| q.iter().enumerate().filter(|&(k, &v)| k != v).count();
    out.retain(|q| moved(q) > 0);
    out.sort_by_key(|q| (moved(q) != 2, q.clone()));
    out
}

impl Relabeller {
    fn new(n: usize) -> Self {
        let pairs = pairs(n);
        let mut index = vec![0usize; n * n];
        for (b, &[i, j]) in pairs.iter().enumerate() {
            index[i * n + j] = b;
        }
        let bytes = pairs.len().div_ceil(8);
        let tables = permutations(n)
            .into_iter()
            .map(|perm| {
                let target: Vec<usize> = pairs
                    .iter()
                    .map(|&[i, j]| index[perm[i] * n + perm[j]])
                    .collect();
                (0..bytes)
                    .map(|c| {
                        let mut t = [0u64; 256];
                        for (v, slot) in t.iter_mut().enumerate() {
                            for k in 0..8 {
                                let b = 8 * c + k;
                                if b < target.len() && (v >> k) & 1 == 1 {
                                    *slot |= 1u64 << target[b];
                                }
                            }
                        }
                        t
                    })
                    .collect()
            })
            .collect();
        Relabeller { bytes, tables }
    }

    #[inline]
    fn image(&self, p: usize, mask: u64) -> u64 {
        let t = &self.tables[p];
        let mut out = 0u64;
        for (c, table) in t.iter().enumerate().take(self.bytes) {
            out |= table[(mask >> (8 * c)) as usize & 0xff];
        }
        out
    }

    /// Whether no relabelling maps `mask` to a smaller mask.
    #[inline]
    fn is_canonical(&self, mask: u64) -> bool {
        (0..self.tables.len()).all(|p| self.image(p, mask) >= mask)
    }

    fn canonical(&self, mask: u64) -> u64 {
        (0..self.tables.len()).fold(mask, |best, p| best.min(self.image(p, mask)))
    }
}

/// The canonical form (smallest mask over all relabellings) of a digraph mask on n <= 8 agents.
pub fn canonical_mask(n: usize, mask: u64) -> Result<u64> {
    check_mask_n(n, MAX_MASK_AGENTS)?;
    check_mask(n, mask)?;
    if n > 6 {
        // 8! = 40320 tables of 7 bytes are too many to build for one mask: permute directly.
        let pairs = pairs(n);
        let mut index = vec![0usize; n * n];
        for (b, &[i, j]) in pairs.iter().enumerate() {
            index[i * n + j] = b;
        }
        return Ok(permutations(n).iter().fold(mask, |best, perm| {
            let img = pairs
                .iter()
                .enumerate()
                .filter(|&(b, _)| (mask >> b) & 1 == 1)
                .fold(0u64, |acc, (_, &[i, j])| {
                    acc | (1u64 << index[perm[i] * n + perm[j]])
                });
            best.min(img)
        }));
    }
    Ok(Relabeller::new(n).canonical(mask))
}

/// Masks per parallel block of [`canonical_digraphs`].
const BLOCK: u64 = 1 << 16;
/// Blocks per interruptible step of [`canonical_digraphs`] (2^22 masks: well under 0.1 s of
/// work on two cores in a release build).
const BLOCKS_PER_STEP: u64 = 64;

/// The canonical masks of all digraphs on n agents (2 <= n <= 6) up to isomorphism, sorted by
/// (number of edges, mask). Counts 3, 16, 218, 9 608, 1 540 944 for n = 2..6 (OEIS A000273).
/// Interruptible ([`crate::interrupt::check`] between steps of [`BLOCKS_PER_STEP`] blocks).
pub fn canonical_digraphs(n: usize) -> Result<Vec<u64>> {
    check_mask_n(n, MAX_ENUM_AGENTS)?;
    let total = 1u64 << (n * (n - 1));
    let relabeller = Relabeller::new(n);
    let blocks = total.div_ceil(BLOCK);
    let mut classes: Vec<u64> = Vec::new();
    let mut first = 0;
    while first < blocks {
        crate::interrupt::check()?;
        let last = (first + BLOCKS_PER_STEP).min(blocks);
        let step: Vec<u64> = (first..last)
            .into_par_iter()
            .map(|b| {
                let lo = b * BLOCK;
                let hi = (lo + BLOCK).min(total);
                (lo..hi)
                    .filter(|&mask| relabeller.is_canonical(mask))
                    .collect::<Vec<u64>>()
            })
            .flatten_iter()
            .collect();
        classes.extend(step);
        first = last;
    }
    // the blocks arrive in order, so `classes` is ascending: a stable sort by m gives (m, mask)
    classes.sort_by_key(|&mask| mask.count_ones());
    Ok(classes)
}

/// One row of the atlas (see [`atlas_rows`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AtlasRow {
    /// Number of directed edges.
    pub m: usize,
    pub generically_rigid: bool,
    /// True is proved; False holds with probability >= 1 - the failure bound of
    /// [`generic_persistence`] (tiny with the defaults).
    pub generically_persistent: bool,
    pub max_out_degree: usize,
    /// Generic dim Null(R_B).
    pub rigidity_nullity: usize,
    /// Generic dim Null(L_B) (a modular lower bound on the rank: see `generic_persistence`).
    pub laplacian_nullity: usize,
    pub acyclic: bool,
}

/// The edge list of a mask (pairs in lexicographic order).
pub fn mask_edges(n: usize, mask: u64) -> Vec<[usize; 2]> {
    pairs(n)
        .into_iter()
        .enumerate()
        .filter(|&(b, _)| (mask >> b) & 1 == 1)
        .map(|(_, e)| e)
        .collect()
}

fn is_acyclic(n: usize, edges: &[[usize; 2]]) -> bool {
    let mut indeg = vec![0usize; n];
    for &[_, j] in edges {
        indeg[j] += 1;
    }
    let mut ready: Vec<usize> = (0..n).filter(|&v| indeg[v] == 0).collect();
    let mut seen = 0;
    while let Some(v) = ready.pop() {
        seen += 1;
        for &[i, j] in edges {
            if i == v {
                indeg[j] -= 1;
                if indeg[j] == 0 {
                    ready.push(j);
                }
            }
        }
    }
    seen == n
}

/// The atlas row of one digraph mask on n agents in R^d.
pub fn atlas_row(
    n: usize,
    d: usize,
    mask: u64,
    seed: u64,
    bound: u64,
    trials: u32,
) -> Result<AtlasRow> {
    check_mask_n(n, MAX_MASK_AGENTS)?;
    check_mask(n, mask)?;
    let edges = mask_edges(n, mask);
    let g = generic_persistence(n, &edges, d, seed, bound, trials, false)?;
    let mut out = vec![0usize; n];
    for &[i, _] in &edges {
        out[i] += 1;
    }
    Ok(AtlasRow {
        m: edges.len(),
        generically_rigid: g.rigid,
        generically_persistent: g.persistent,
        max_out_degree: out.into_iter().max().unwrap_or(0),
        rigidity_nullity: g.rigidity_nullity,
        laplacian_nullity: g.laplacian_nullity,
        acyclic: is_acyclic(n, &edges),
    })
}

/// Rows per interruptible step of [`atlas_rows`].
const ROWS_PER_STEP: usize = 256;

/// The atlas rows of a batch of masks (same order), in parallel when `parallel` (rayon), else on
/// the calling thread (one thread per Dask worker). Every row uses the same (seed, bound, trials)
/// as `bearingrs.generic_persistence`'s defaults when given 0, 2^40, 4. Interruptible
/// ([`crate::interrupt::check`] between steps of [`ROWS_PER_STEP`] rows).
pub fn atlas_rows(
    n: usize,
    d: usize,
    masks: &[u64],
    seed: u64,
    bound: u64,
    trials: u32,
    parallel: bool,
) -> Result<Vec<AtlasRow>> {
    check_mask_n(n, MAX_MASK_AGENTS)?;
    for &mask in masks {
        check_mask(n, mask)?;
    }
    let row = |&mask: &u64| atlas_row(n, d, mask, seed, bound, trials);
    let mut out = Vec::with_capacity(masks.len());
    for chunk in masks.chunks(ROWS_PER_STEP) {
        crate::interrupt::check()?;
        if parallel {
            out.extend(chunk.par_iter().map(row).collect::<Result<Vec<_>>>()?);
        } else {
            for mask in chunk {
                out.push(row(mask)?);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_counts_match_oeis_a000273() {
        let counts: Vec<usize> = (2..=5)
            .map(|n| canonical_digraphs(n).unwrap().len())
            .collect();
        assert_eq!(counts, vec![3, 16, 218, 9608]);
    }

    #[test]
    fn canonical_forms_are_invariant_and_minimal() {
        let classes = canonical_digraphs(4).unwrap();
        let set: std::collections::HashSet<u64> = classes.iter().copied().collect();
        for mask in (0..1u64 << 12).step_by(7) {
            let c = canonical_mask(4, mask).unwrap();
            assert!(c <= mask && set.contains(&c));
            assert_eq!(c.count_ones(), mask.count_ones());
        }
        // sorted by (m, mask)
        assert!(classes
            .windows(2)
            .all(|w| (w[0].count_ones(), w[0]) < (w[1].count_ones(), w[1])));
        // the direct path (n > 6): a directed path and its reversal are isomorphic
        let path = [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6]];
        let idx = |e: [usize; 2]| pairs(7).iter().position(|&p| p == e).unwrap();
        let fwd: u64 = path.iter().map(|&e| 1u64 << idx(e)).sum();
        let rev: u64 = path.iter().map(|&[i, j]| 1u64 << idx([6 - i, 6 - j])).sum();
        assert_eq!(
            canonical_mask(7, fwd).unwrap(),
            canonical_mask(7, rev).unwrap()
        );
    }

    #[test]
    fn rows_of_small_cases() {
        // the directed triangle in R^2: rigid, persistent, a cycle
        let tri: u64 = [[0, 1], [1, 2], [2, 0]]
            .iter()
            .map(|&e| 1u64 << pairs(3).iter().position(|&p| p == e).unwrap())
            .sum();
        let r = atlas_row(3, 2, tri, 0, 1 << 40, 4).unwrap();
        assert_eq!(r.m, 3);
        assert!(r.generically_rigid && r.generically_persistent && !r.acyclic);
        assert_eq!((r.max_out_degree, r.rigidity_nullity), (1, 3));
        let empty = atlas_row(3, 2, 0, 0, 1 << 40, 4).unwrap();
        assert_eq!(
            (empty.m, empty.rigidity_nullity, empty.acyclic),
            (0, 6, true)
        );
        let batch = atlas_rows(3, 2, &[0, tri], 0, 1 << 40, 4, true).unwrap();
        assert_eq!(batch, vec![empty, r]);
        assert!(atlas_rows(3, 2, &[1 << 6], 0, 1 << 40, 4, false).is_err());
        assert!(canonical_digraphs(7).is_err() && canonical_mask(1, 0).is_err());
    }
}
