//! A validated formation G(p) (paper, Section II): n agents in R^d and a directed edge list,
//! edge (i, j) meaning agent i measures agent j. Construction checks everything the later
//! computations rely on, so no other module has to: finite coordinates, indices in range, no
//! self-loops, no duplicate edges, and distinct endpoints on every edge (else g_ij is undefined).

use crate::error::{BearingError, Result};
use crate::kernels::{euclidean_norm, project_orthogonal_to_unit};
use rayon::prelude::*;
use std::sync::OnceLock;

/// Edges per rayon task: below this the thread hand-off costs more than the work.
pub(crate) const PARALLEL_CHUNK: usize = 4096;

#[derive(Debug, Clone)]
pub struct Formation {
    n: usize,
    d: usize,
    positions: Vec<f64>,
    edges: Vec<[usize; 2]>,
    edge_lengths: Vec<f64>,
    /// e_k and g_k are derived on first use (from `positions`, with the same arithmetic as the
    /// eager version): the assembly and simulation kernels recompute e_k from the positions in
    /// registers, and not storing 2 d m doubles up front halves the constructor's memory traffic.
    edge_vectors: OnceLock<Vec<f64>>,
    bearings: OnceLock<Vec<f64>>,
    /// Out-edges grouped by tail agent: edges `out_order[out_offsets[i]..out_offsets[i+1]]`
    /// leave agent i, sorted by head agent.
    out_offsets: Vec<usize>,
    out_order: Vec<usize>,
}

/// e = p_j - p_i written into `out` (length d).
#[inline(always)]
pub(crate) fn edge_vector_into(positions: &[f64], d: usize, [i, j]: [usize; 2], out: &mut [f64]) {
    let (pi, pj) = (
        &positions[i * d..(i + 1) * d],
        &positions[j * d..(j + 1) * d],
    );
    for ((o, a), b) in out.iter_mut().zip(pj).zip(pi) {
        *o = a - b;
    }
}

impl Formation {
    /// Validates and builds a formation. `positions` is row-major (n, d); `edges` holds m pairs
    /// flattened, as signed integers so that negative indices can be reported instead of wrapping.
    pub fn new(positions: Vec<f64>, d: usize, edges: &[i64]) -> Result<Self> {
        let n = agent_count(positions.len(), d)?;
        if let Some(k) = first_index_where(&positions, 4 * PARALLEL_CHUNK, |v| !v.is_finite()) {
            return Err(BearingError::invalid(format!(
                "position of agent {} has a non-finite coordinate (axis {}): {}",
                k / d,
                k % d,
                positions[k]
            )));
        }
        let grouped = group_edges(edges, n)?;
        let pairs = grouped.pairs;
        let m = pairs.len();

        // One pass over the edges: |e_k|, and the first edge whose endpoints coincide in
        // floating point (closer than a few ulps of their coordinates: the bearing would be
        // rounding noise), found in parallel but reported in edge order.
        let mut edge_lengths = large_vec(0.0f64, m);
        let first_degenerate = match d {
            2 => edge_lengths_fixed::<2>(&positions, &pairs, &mut edge_lengths),
            3 => edge_lengths_fixed::<3>(&positions, &pairs, &mut edge_lengths),
            _ => edge_lengths_dynamic(&positions, d, &pairs, &mut edge_lengths),
        };
        if let Some(k) = grouped.first_duplicate {
            let [i, j] = pairs[k.0];
            return Err(BearingError::invalid(format!(
                "edges {} and {} are both ({i}, {j}): duplicate edges are rejected (list each measurement once)",
                k.0, k.1
            )));
        }
        if let Some(k) = first_degenerate {
            let [i, j] = pairs[k];
            return Err(BearingError::invalid(if edge_lengths[k].is_finite() {
                format!(
                    "edge {k} = ({i}, {j}): agents {i} and {j} are at the same point, so the bearing g_{i}{j} is undefined"
                )
            } else {
                format!("edge {k} = ({i}, {j}): the edge vector overflows (coordinates too large)")
            }));
        }

        Ok(Formation {
            n,
            d,
            positions,
            edges: pairs,
            edge_lengths,
            edge_vectors: OnceLock::new(),
            bearings: OnceLock::new(),
            out_offsets: grouped.offsets,
            out_order: grouped.order,
        })
    }

    /// The same positions with every listed pair taken in both directions (an undirected
    /// formation as the paper defines it: (i, j) in E <=> (j, i) in E).
    pub fn new_undirected(positions: Vec<f64>, d: usize, pairs: &[i64]) -> Result<Self> {
        let mut both = Vec::with_capacity(pairs.len() * 2);
        for p in pairs.chunks(2) {
            both.extend_from_slice(p);
            if p.len() == 2 {
                both.push(p[1]);
                both.push(p[0]);
            }
        }
        Formation::new(positions, d, &both)
    }

    pub fn n(&self) -> usize {
        self.n
    }
    pub fn d(&self) -> usize {
        self.d
    }
    pub fn m(&self) -> usize {
        self.edges.len()
    }
    pub fn positions(&self) -> &[f64] {
        &self.positions
    }
    pub fn edges(&self) -> &[[usize; 2]] {
        &self.edges
    }
    /// e_ij = p_j - p_i per edge, row-major (m, d) (computed on first call, then kept).
    pub fn edge_vectors(&self) -> &[f64] {
        crate::once::get_or_compute::<Vec<f64>>(&self.edge_vectors, || {
            let d = self.d;
            let mut out = large_vec(0.0, self.m() * d);
            out.par_chunks_mut(d)
                .with_min_len(PARALLEL_CHUNK)
                .zip(self.edges.par_iter())
                .for_each(|(e, &pair)| edge_vector_into(&self.positions, d, pair, e));
            out
        })
    }
    pub fn edge_lengths(&self) -> &[f64] {
        &self.edge_lengths
    }
    /// g_ij = e_ij / |e_ij| per edge, row-major (m, d) (computed on first call, then kept).
    pub fn bearings(&self) -> &[f64] {
        crate::once::get_or_compute::<Vec<f64>>(&self.bearings, || {
            let d = self.d;
            let mut out = large_vec(0.0, self.m() * d);
            out.par_chunks_mut(d)
                .with_min_len(PARALLEL_CHUNK)
                .zip(self.edges.par_iter().zip(self.edge_lengths.par_iter()))
                .for_each(|(g, (&pair, &len))| {
                    edge_vector_into(&self.positions, d, pair, g);
                    g.iter_mut().for_each(|v| *v /= len);
                });
            out
        })
    }
    pub fn bearing(&self, k: usize) -> &[f64] {
        &self.bearings()[k * self.d..(k + 1) * self.d]
    }
    /// True once the (m, d) bearing cache has been filled.
    #[cfg(test)]
    pub(crate) fn bearings_cached(&self) -> bool {
        self.bearings.get().is_some()
    }
    /// g_k written into `out` (length d), the same values as [`Formation::bearing`] without
    /// filling the (m, d) bearing cache when it is not there yet (a caller that copies every
    /// bearing into its own layout would otherwise hold them twice).
    pub(crate) fn bearing_into(&self, k: usize, out: &mut [f64]) {
        if let Some(all) = self.bearings.get() {
            out.copy_from_slice(&all[k * self.d..(k + 1) * self.d]);
            return;
        }
        edge_vector_into(&self.positions, self.d, self.edges[k], out);
        let len = self.edge_lengths[k];
        out.iter_mut().for_each(|v| *v /= len);
    }
    /// Indices of the edges leaving agent i, sorted by head agent.
    pub fn out_edges(&self, i: usize) -> &[usize] {
        &self.out_order[self.out_offsets[i]..self.out_offsets[i + 1]]
    }
    pub fn out_degree(&self, i: usize) -> usize {
        self.out_offsets[i + 1] - self.out_offsets[i]
    }
    /// Number of edges leaving agents 0..i (where agent i's out-edges start in the grouping).
    pub fn out_edge_offset(&self, i: usize) -> usize {
        self.out_offsets[i]
    }

    pub(crate) fn check_configuration(&self, p: &[f64], what: &str) -> Result<()> {
        if p.len() != self.n * self.d {
            return Err(BearingError::invalid(format!(
                "{what} must have shape ({}, {}) like the formation; got {} values",
                self.n,
                self.d,
                p.len()
            )));
        }
        if let Some(k) = p.iter().position(|v| !v.is_finite()) {
            return Err(BearingError::invalid(format!(
                "{what}: agent {} has a non-finite coordinate {}",
                k / self.d,
                p[k]
            )));
        }
        Ok(())
    }

    /// |P_{g_k}(p_j - p_i)| for every edge k = (i, j), with g_k this formation's bearings:
    /// the per-edge terms of the bearing error. Zero on every edge iff R_B(p_self) p = 0, i.e.
    /// iff p is bearing equivalent to this formation (paper, Theorem 1).
    pub fn projected_edge_errors(&self, p: &[f64]) -> Result<Vec<f64>> {
        self.check_configuration(p, "configuration")?;
        let d = self.d;
        Ok(self
            .edges
            .par_iter()
            .with_min_len(PARALLEL_CHUNK)
            .enumerate()
            .map(|(k, &[i, j])| {
                let mut e = [0.0f64; 16];
                let mut out = [0.0f64; 16];
                if d <= 16 {
                    for a in 0..d {
                        e[a] = p[j * d + a] - p[i * d + a];
                    }
                    project_orthogonal_to_unit(self.bearing(k), &e[..d], &mut out[..d]);
                    euclidean_norm(&out[..d])
                } else {
                    let e: Vec<f64> = (0..d).map(|a| p[j * d + a] - p[i * d + a]).collect();
                    let mut out = vec![0.0; d];
                    project_orthogonal_to_unit(self.bearing(k), &e, &mut out);
                    euclidean_norm(&out)
                }
            })
            .collect())
    }

    /// Proposition 1's hypothesis (R^2 only): every agent has at most two outgoing edges, and
    /// when it has two their bearings are not collinear (|g_1 x g_2| > `collinear_tol`).
    /// Returns the agents that violate it (empty = the proposition applies). For d != 2 the
    /// proposition says nothing; that is reported as `None`.
    pub fn proposition_1_violations(&self, collinear_tol: f64) -> Option<Vec<usize>> {
        if self.d != 2 {
            return None;
        }
        let violating = (0..self.n)
            .filter(|&i| match self.out_edges(i) {
                [] | [_] => false,
                [a, b] => {
                    let (g, h) = (self.bearing(*a), self.bearing(*b));
                    (g[0] * h[1] - g[1] * h[0]).abs() <= collinear_tol
                }
                _ => true,
            })
            .collect();
        Some(violating)
    }
}

/// `vec![value; len]` for large buffers that are about to be written in full: on Linux the
/// allocation (fresh zero pages from the allocator's mmap) is advised to use transparent huge
/// pages before its first touch, as numpy does for its arrays: first-touch page faults then cost
/// about half, and freeing is ~30x cheaper. The advice is best effort (its result is ignored:
/// without THP the buffer simply keeps 4 KiB pages) and never changes the contents.
pub(crate) fn large_vec<T: Clone>(value: T, len: usize) -> Vec<T> {
    let mut v = vec![value; len];
    advise_huge_pages(&mut v);
    v
}

#[cfg(target_os = "linux")]
pub(crate) fn advise_huge_pages<T>(v: &mut [T]) {
    extern "C" {
        fn madvise(addr: *mut std::ffi::c_void, len: usize, advice: i32) -> i32;
    }
    const MADV_HUGEPAGE: i32 = 14;
    const HUGE: usize = 1 << 21;
    let bytes = std::mem::size_of_val(v);
    if bytes < 2 * HUGE {
        return;
    }
    let start = v.as_mut_ptr() as usize;
    let (first, last) = (
        (start + HUGE - 1) & !(HUGE - 1),
        (start + bytes) & !(HUGE - 1),
    );
    if last > first {
        // SAFETY: [first, last) lies inside the live allocation `v`; MADV_HUGEPAGE only
        // changes how the kernel backs the range, never its contents.
        unsafe {
            madvise(first as *mut std::ffi::c_void, last - first, MADV_HUGEPAGE);
        }
    }
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn advise_huge_pages<T>(_v: &mut [T]) {}

/// Lowest index whose item satisfies `bad`, scanning chunks in parallel and each chunk
/// sequentially (rayon's find_first pays an atomic check per item).
fn first_index_where<T: Sync>(
    items: &[T],
    chunk: usize,
    bad: impl Fn(&T) -> bool + Sync,
) -> Option<usize> {
    items
        .par_chunks(chunk)
        .enumerate()
        .filter_map(|(c, part)| part.iter().position(&bad).map(|t| c * chunk + t))
        .min()
}

/// Agents closer than a few ulps of their coordinates are the same point in floating point.
#[inline(always)]
fn coincident(pi: &[f64], pj: &[f64], len: f64) -> bool {
    let scale = pi.iter().chain(pj).fold(0.0f64, |s, v| s.max(v.abs()));
    !len.is_finite() || len == 0.0 || len <= 8.0 * f64::EPSILON * scale
}

/// Writes |e_k| for every edge; returns the first edge with coincident endpoints.
fn edge_lengths_fixed<const D: usize>(
    positions: &[f64],
    pairs: &[[usize; 2]],
    lengths: &mut [f64],
) -> Option<usize> {
    lengths
        .par_chunks_mut(PARALLEL_CHUNK)
        .enumerate()
        .filter_map(|(c, part)| {
            let mut first = None;
            for (t, len) in part.iter_mut().enumerate() {
                let k = c * PARALLEL_CHUNK + t;
                let [i, j] = pairs[k];
                let (pi, pj) = (
                    &positions[i * D..(i + 1) * D],
                    &positions[j * D..(j + 1) * D],
                );
                let e: [f64; D] = std::array::from_fn(|a| pj[a] - pi[a]);
                *len = euclidean_norm(&e);
                if first.is_none() && coincident(pi, pj, *len) {
                    first = Some(k);
                }
            }
            first
        })
        .min()
}

fn edge_lengths_dynamic(
    positions: &[f64],
    d: usize,
    pairs: &[[usize; 2]],
    lengths: &mut [f64],
) -> Option<usize> {
    lengths
        .par_chunks_mut(PARALLEL_CHUNK)
        .enumerate()
        .filter_map(|(c, part)| {
            let mut e = vec![0.0f64; d];
            let mut first = None;
            for (t, len) in part.iter_mut().enumerate() {
                let k = c * PARALLEL_CHUNK + t;
                let [i, j] = pairs[k];
                edge_vector_into(positions, d, pairs[k], &mut e);
                *len = euclidean_norm(&e);
                if first.is_none()
                    && coincident(
                        &positions[i * d..(i + 1) * d],
                        &positions[j * d..(j + 1) * d],
                        *len,
                    )
                {
                    first = Some(k);
                }
            }
            first
        })
        .min()
}

/// Number of agents of a row-major (n, d) coordinate list, checking d >= 2 and n >= 2 (the
/// paper's standing assumptions, Section II).
pub(crate) fn agent_count(values: usize, d: usize) -> Result<usize> {
    if d < 2 {
        return Err(BearingError::invalid(format!(
            "agents must live in R^d with d >= 2 (bearings in R^1 are only signs); got d = {d}"
        )));
    }
    if !values.is_multiple_of(d) {
        return Err(BearingError::invalid(format!(
            "positions has {values} values, not a multiple of d = {d}"
        )));
    }
    let n = values / d;
    if n < 2 {
        return Err(BearingError::invalid(format!(
            "a formation needs at least n = 2 agents; got n = {n}"
        )));
    }
    Ok(n)
}

/// Checks a flattened directed edge list over agents 0..n (pairs, indices in range, no
/// self-loops, no duplicates) and returns the pairs and their order sorted by (tail, head).
pub(crate) fn validate_edges(edges: &[i64], n: usize) -> Result<(Vec<[usize; 2]>, Vec<usize>)> {
    let grouped = group_edges(edges, n)?;
    if let Some((a, b)) = grouped.first_duplicate {
        let [i, j] = grouped.pairs[a];
        return Err(BearingError::invalid(format!(
            "edges {a} and {b} are both ({i}, {j}): duplicate edges are rejected (list each measurement once)"
        )));
    }
    Ok((grouped.pairs, grouped.order))
}

/// Edges checked for range and self-loops and grouped by tail agent; duplicates are found
/// (the first pair in (tail, head) order) but left for the caller to report, so that it can
/// overlap its own per-edge pass with the check.
pub(crate) struct GroupedEdges {
    pub pairs: Vec<[usize; 2]>,
    /// Edges leaving agent i: `order[offsets[i]..offsets[i + 1]]`, sorted by head.
    pub offsets: Vec<usize>,
    pub order: Vec<usize>,
    pub first_duplicate: Option<(usize, usize)>,
}

pub(crate) fn group_edges(edges: &[i64], n: usize) -> Result<GroupedEdges> {
    if !edges.len().is_multiple_of(2) {
        return Err(BearingError::invalid("edges must be pairs (i, j)"));
    }
    let m = edges.len() / 2;
    let out_of_range = |a: i64| a < 0 || a as u64 >= n as u64;
    // Convert and check in one parallel pass; the first bad edge (in input order) is reported.
    let mut pairs = large_vec([0usize; 2], m);
    let first_bad = pairs
        .par_chunks_mut(PARALLEL_CHUNK)
        .zip(edges.par_chunks(2 * PARALLEL_CHUNK))
        .enumerate()
        .filter_map(|(c, (out, input))| {
            let mut first = None;
            for (t, (o, p)) in out.iter_mut().zip(input.chunks_exact(2)).enumerate() {
                let (i, j) = (p[0], p[1]);
                if first.is_none() && (out_of_range(i) || out_of_range(j) || i == j) {
                    first = Some(c * PARALLEL_CHUNK + t);
                }
                *o = [i as usize, j as usize];
            }
            first
        })
        .min();
    if let Some(k) = first_bad {
        let (i, j) = (edges[2 * k], edges[2 * k + 1]);
        for agent in [i, j] {
            if out_of_range(agent) {
                return Err(BearingError::invalid(format!(
                    "edge {k} = ({i}, {j}) refers to agent {agent}, outside 0..{} (n = {n} agents, 0-based)",
                    n.saturating_sub(1)
                )));
            }
        }
        return Err(BearingError::invalid(format!(
            "edge {k} = ({i}, {j}) is a self-loop: an agent cannot measure its own bearing"
        )));
    }

    // Group by tail. Sensing graphs usually arrive sorted by tail (one agent's measurements
    // together): then the grouping is the identity and the offsets are found in parallel.
    // Otherwise a counting sort, O(n + m).
    let sorted_by_tail = pairs
        .par_windows(2)
        .with_min_len(PARALLEL_CHUNK)
        .all(|w| w[0][0] <= w[1][0]);
    let mut offsets = large_vec(0usize, n + 1);
    let mut order: Vec<usize>;
    if sorted_by_tail {
        order = large_vec(0usize, m);
        order
            .par_iter_mut()
            .with_min_len(PARALLEL_CHUNK)
            .enumerate()
            .for_each(|(k, o)| *o = k);
        // offsets[i] = number of edges with tail < i, in chunks of agents with a moving cursor.
        offsets
            .par_chunks_mut(PARALLEL_CHUNK)
            .enumerate()
            .for_each(|(c, chunk)| {
                let first_agent = c * PARALLEL_CHUNK;
                let mut k = pairs.partition_point(|p| p[0] < first_agent);
                for (t, o) in chunk.iter_mut().enumerate() {
                    while k < m && pairs[k][0] < first_agent + t {
                        k += 1;
                    }
                    *o = k;
                }
            });
    } else {
        for p in &pairs {
            offsets[p[0] + 1] += 1;
        }
        for i in 0..n {
            offsets[i + 1] += offsets[i];
        }
        let mut fill = offsets.clone();
        order = large_vec(0usize, m);
        for (k, p) in pairs.iter().enumerate() {
            order[fill[p[0]]] = k;
            fill[p[0]] += 1;
        }
    }
    // Each agent's few out-edges by head (ties by edge index); a duplicate is then adjacent.
    // Parallel over chunks of agents, each owning its contiguous part of `order`.
    let mut tasks = Vec::with_capacity(n.div_ceil(PARALLEL_CHUNK));
    let mut rest = order.as_mut_slice();
    for lo in (0..n).step_by(PARALLEL_CHUNK) {
        let hi = (lo + PARALLEL_CHUNK).min(n);
        let (part, tail) = std::mem::take(&mut rest).split_at_mut(offsets[hi] - offsets[lo]);
        tasks.push((lo..hi, part));
        rest = tail;
    }
    let first_duplicate = tasks
        .into_par_iter()
        .filter_map(|(agents, part)| {
            let base = offsets[agents.start];
            let mut found = None;
            for i in agents {
                let bucket = &mut part[offsets[i] - base..offsets[i + 1] - base];
                sort_by_head(bucket, &pairs);
                if found.is_none() {
                    found = bucket
                        .windows(2)
                        .find(|w| pairs[w[0]][1] == pairs[w[1]][1])
                        .map(|w| (w[0], w[1]));
                }
            }
            found
        })
        .min_by_key(|&(a, _)| (pairs[a], a));
    Ok(GroupedEdges {
        pairs,
        offsets,
        order,
        first_duplicate,
    })
}

/// Insertion sort of a few edge indices by (head, index): out-degrees are small.
fn sort_by_head(bucket: &mut [usize], pairs: &[[usize; 2]]) {
    if bucket.len() > 32 {
        bucket.sort_unstable_by_key(|&k| (pairs[k][1], k));
        return;
    }
    for t in 1..bucket.len() {
        let k = bucket[t];
        let key = (pairs[k][1], k);
        let mut s = t;
        while s > 0 && (pairs[bucket[s - 1]][1], bucket[s - 1]) > key {
            bucket[s] = bucket[s - 1];
            s -= 1;
        }
        bucket[s] = k;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Vec<f64> {
        vec![-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0]
    }

    fn err(r: Result<Formation>) -> String {
        match r {
            Err(BearingError::InvalidInput(m)) => m,
            other => panic!("expected InvalidInput, got {other:?}"),
        }
    }

    #[test]
    fn edge_vectors_and_bearings() {
        let f = Formation::new(square(), 2, &[0, 1, 1, 2, 0, 2]).unwrap();
        assert_eq!((f.n(), f.d(), f.m()), (4, 2, 3));
        assert_eq!(&f.edge_vectors()[0..2], &[2.0, 0.0]);
        assert_eq!(&f.edge_vectors()[2..4], &[0.0, -2.0]);
        let s = 1.0 / 2f64.sqrt();
        assert!((f.bearing(2)[0] - s).abs() < 1e-15 && (f.bearing(2)[1] + s).abs() < 1e-15);
        assert_eq!(f.out_edges(0), &[0, 2]);
        assert_eq!(f.out_degree(3), 0);
    }

    #[test]
    fn rejects_bad_input_naming_the_culprit() {
        assert!(err(Formation::new(vec![0.0; 4], 1, &[])).contains("d >= 2"));
        assert!(err(Formation::new(vec![0.0, 1.0], 2, &[])).contains("n = 2"));
        let mut p = square();
        p[5] = f64::NAN;
        assert!(err(Formation::new(p, 2, &[0, 1])).contains("agent 2"));
        assert!(err(Formation::new(square(), 2, &[0, 4])).contains("agent 4"));
        assert!(err(Formation::new(square(), 2, &[-1, 2])).contains("agent -1"));
        assert!(err(Formation::new(square(), 2, &[1, 1])).contains("self-loop"));
        assert!(err(Formation::new(square(), 2, &[0, 1, 2, 3, 0, 1])).contains("edges 0 and 2"));
        let mut p = square();
        p[2] = -1.0; // agent 1 onto agent 0
        assert!(err(Formation::new(p, 2, &[1, 0])).contains("same point"));
    }

    #[test]
    fn undirected_takes_both_directions() {
        let f = Formation::new_undirected(square(), 2, &[0, 1, 1, 2]).unwrap();
        assert_eq!(f.edges(), &[[0, 1], [1, 0], [1, 2], [2, 1]]);
        assert!(err(Formation::new_undirected(square(), 2, &[0, 1, 1, 0])).contains("duplicate"));
    }

    #[test]
    fn grouping_is_the_same_for_sorted_and_scrambled_input() {
        // More agents than one parallel chunk, agents without out-edges, heads out of order.
        let n = 3 * PARALLEL_CHUNK + 17;
        let p: Vec<f64> = (0..2 * n)
            .map(|k| (k as f64) * 0.5 + if k % 2 == 0 { 0.0 } else { (k % 13) as f64 })
            .collect();
        let mut sorted = Vec::new();
        for i in (0..n).filter(|i| i % 7 != 3) {
            for s in [5, 1, 2] {
                sorted.push([i as i64, ((i + s) % n) as i64]);
            }
        }
        let m = sorted.len();
        let scrambled: Vec<[i64; 2]> = (0..m).map(|k| sorted[(k * 7919) % m]).collect();
        assert_eq!(gcd(7919, m), 1);
        let a = Formation::new(p.clone(), 2, &sorted.concat()).unwrap();
        let b = Formation::new(p, 2, &scrambled.concat()).unwrap();
        for i in 0..n {
            let heads = |f: &Formation| {
                f.out_edges(i)
                    .iter()
                    .map(|&k| f.edges()[k])
                    .collect::<Vec<_>>()
            };
            assert_eq!(heads(&a), heads(&b), "agent {i}");
            assert!(
                heads(&a).windows(2).all(|w| w[0][1] < w[1][1])
                    && heads(&a).iter().all(|e| e[0] == i)
            );
            assert_eq!(a.out_edge_offset(i), b.out_edge_offset(i));
        }
        assert_eq!(a.out_edge_offset(n), m);
    }

    fn gcd(a: usize, b: usize) -> usize {
        if b == 0 {
            a
        } else {
            gcd(b, a % b)
        }
    }

    #[test]
    fn first_error_in_input_order_whatever_the_chunking() {
        // Bad edges far apart: the first one is reported, whichever parallel chunk finds it.
        let n = 2 * PARALLEL_CHUNK;
        let p: Vec<f64> = (0..2 * n).map(|k| k as f64).collect();
        let mut e: Vec<i64> = (0..n as i64 - 1).flat_map(|i| [i, i + 1]).collect();
        let late = 2 * (n - 10);
        e[late + 1] = e[late]; // self-loop late
        let early = 2 * 100;
        e[early + 1] = n as i64 + 5; // out of range early
        assert!(
            err(Formation::new(p.clone(), 2, &e)).contains(&format!("edge 100 = (100, {})", n + 5))
        );
        // Duplicates: the first in (tail, head) order, named by both edge indices.
        let mut e: Vec<i64> = (0..n as i64 - 1).flat_map(|i| [i, i + 1]).collect();
        e.extend_from_slice(&[8000, 8001, 50, 51]);
        let msg = err(Formation::new(p.clone(), 2, &e));
        assert!(msg.contains("edges 50 and 8192 are both (50, 51)"), "{msg}");
        // A duplicate is reported before a coincident pair, as validation order promises.
        let mut q = p.clone();
        q[2 * 7] = q[2 * 6];
        q[2 * 7 + 1] = q[2 * 6 + 1];
        assert!(err(Formation::new(q.clone(), 2, &e)).contains("duplicate"));
        e.truncate(e.len() - 4);
        assert!(err(Formation::new(q, 2, &e))
            .contains("edge 6 = (6, 7): agents 6 and 7 are at the same point"));
    }

    #[test]
    fn lazy_edge_data_matches_the_definition() {
        let f = Formation::new(square(), 2, &[0, 1, 1, 2, 0, 2, 3, 1]).unwrap();
        for (k, &[i, j]) in f.edges().iter().enumerate() {
            for a in 0..2 {
                let e = f.positions()[j * 2 + a] - f.positions()[i * 2 + a];
                assert_eq!(f.edge_vectors()[k * 2 + a], e);
                assert_eq!(f.bearing(k)[a], e / f.edge_lengths()[k]);
            }
        }
        let g = f.clone();
        assert_eq!(g.bearings(), f.bearings());
    }

    #[test]
    fn large_buffers_hold_their_value() {
        let v = large_vec(0.0f64, 3 << 20);
        assert!(v.len() == 3 << 20 && v.iter().all(|&x| x == 0.0));
        let w = large_vec(7u32, 5);
        assert_eq!(w, vec![7; 5]);
    }

    #[test]
    fn empty_edge_list_is_valid() {
        let f = Formation::new(square(), 2, &[]).unwrap();
        assert_eq!(f.m(), 0);
    }

    #[test]
    fn projected_errors_vanish_on_scaled_translated_copy() {
        let f = Formation::new(square(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap();
        let q: Vec<f64> = square()
            .iter()
            .enumerate()
            .map(|(k, v)| -3.0 * v + k as f64 % 2.0)
            .collect();
        assert!(f
            .projected_edge_errors(&q)
            .unwrap()
            .iter()
            .all(|e| e.abs() < 1e-14));
        let mut r = square();
        r[0] += 0.5; // move agent 0 sideways: edge (0, 1) keeps its bearing, (3, 0) and (0, 2) do not
        let errors = f.projected_edge_errors(&r).unwrap();
        assert!(errors[0].abs() < 1e-15 && errors[3] > 0.1 && errors[4] > 0.1);
    }

    #[test]
    fn proposition_1_hypothesis() {
        // Fig. 4(a): out-edges 1->{2,4}, 2->{3,4}, 3->{4}: satisfied.
        let f = Formation::new(square(), 2, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]).unwrap();
        assert_eq!(f.proposition_1_violations(1e-9), Some(vec![]));
        // Fig. 5(a): agent 2 (index 1) has three out-edges.
        let f = Formation::new(square(), 2, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]).unwrap();
        assert_eq!(f.proposition_1_violations(1e-9), Some(vec![1]));
        // Collinear pair: agent in the middle of a segment.
        let p = vec![0.0, 0.0, -1.0, 0.0, 1.0, 0.0];
        let f = Formation::new(p, 2, &[0, 1, 0, 2]).unwrap();
        assert_eq!(f.proposition_1_violations(1e-9), Some(vec![0]));
        let f3 = Formation::new(vec![0.0, 0.0, 1.0, 1.0, 0.0, 0.0], 3, &[0, 1]).unwrap();
        assert_eq!(f3.proposition_1_violations(1e-9), None);
    }
}
