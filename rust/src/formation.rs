//! A validated formation G(p) (paper, Section II): n agents in R^d and a directed edge list,
//! edge (i, j) meaning agent i measures agent j. Construction checks everything the later
//! computations rely on, so no other module has to: finite coordinates, indices in range, no
//! self-loops, no duplicate edges, and distinct endpoints on every edge (else g_ij is undefined).

use crate::error::{BearingError, Result};
use crate::kernels::{euclidean_norm, project_orthogonal_to_unit};
use rayon::prelude::*;

/// Edges per rayon task: below this the thread hand-off costs more than the work.
pub(crate) const PARALLEL_CHUNK: usize = 4096;

#[derive(Debug, Clone)]
pub struct Formation {
    n: usize,
    d: usize,
    positions: Vec<f64>,
    edges: Vec<[usize; 2]>,
    edge_vectors: Vec<f64>,
    edge_lengths: Vec<f64>,
    bearings: Vec<f64>,
    /// Out-edges grouped by tail agent: edges `out_order[out_offsets[i]..out_offsets[i+1]]`
    /// leave agent i, sorted by head agent.
    out_offsets: Vec<usize>,
    out_order: Vec<usize>,
}

impl Formation {
    /// Validates and builds a formation. `positions` is row-major (n, d); `edges` holds m pairs
    /// flattened, as signed integers so that negative indices can be reported instead of wrapping.
    pub fn new(positions: Vec<f64>, d: usize, edges: &[i64]) -> Result<Self> {
        let n = agent_count(positions.len(), d)?;
        if let Some(k) = positions.iter().position(|v| !v.is_finite()) {
            return Err(BearingError::invalid(format!(
                "position of agent {} has a non-finite coordinate (axis {}): {}",
                k / d,
                k % d,
                positions[k]
            )));
        }
        let (pairs, out_order) = validate_edges(edges, n)?;
        let m = pairs.len();
        let mut out_offsets = vec![0usize; n + 1];
        for p in &pairs {
            out_offsets[p[0] + 1] += 1;
        }
        for i in 0..n {
            out_offsets[i + 1] += out_offsets[i];
        }

        let mut edge_vectors = vec![0.0; m * d];
        edge_vectors
            .par_chunks_mut(d)
            .with_min_len(PARALLEL_CHUNK)
            .zip(pairs.par_iter())
            .for_each(|(e, &[i, j])| {
                for a in 0..d {
                    e[a] = positions[j * d + a] - positions[i * d + a];
                }
            });
        let edge_lengths: Vec<f64> = edge_vectors
            .par_chunks(d)
            .with_min_len(PARALLEL_CHUNK)
            .map(euclidean_norm)
            .collect();
        // Agents closer than a few ulps of their coordinates are the same point in floating
        // point: the bearing would be rounding noise. (The first offending edge is reported.)
        let degenerate = |k: usize| {
            let [i, j] = pairs[k];
            let scale = positions[i * d..(i + 1) * d]
                .iter()
                .chain(&positions[j * d..(j + 1) * d])
                .fold(0.0f64, |s, v| s.max(v.abs()));
            let len = edge_lengths[k];
            !len.is_finite() || len == 0.0 || len <= 8.0 * f64::EPSILON * scale
        };
        if let Some(k) = (0..m).into_par_iter().with_min_len(PARALLEL_CHUNK).find_first(|&k| degenerate(k)) {
            let [i, j] = pairs[k];
            return Err(BearingError::invalid(if edge_lengths[k].is_finite() {
                format!(
                    "edge {k} = ({i}, {j}): agents {i} and {j} are at the same point, so the bearing g_{i}{j} is undefined"
                )
            } else {
                format!("edge {k} = ({i}, {j}): the edge vector overflows (coordinates too large)")
            }));
        }
        let mut bearings = edge_vectors.clone();
        bearings
            .par_chunks_mut(d)
            .with_min_len(PARALLEL_CHUNK)
            .zip(edge_lengths.par_iter())
            .for_each(|(g, &len)| g.iter_mut().for_each(|v| *v /= len));

        Ok(Formation {
            n,
            d,
            positions,
            edges: pairs,
            edge_vectors,
            edge_lengths,
            bearings,
            out_offsets,
            out_order,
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
    /// e_ij = p_j - p_i per edge, row-major (m, d).
    pub fn edge_vectors(&self) -> &[f64] {
        &self.edge_vectors
    }
    pub fn edge_lengths(&self) -> &[f64] {
        &self.edge_lengths
    }
    /// g_ij = e_ij / |e_ij| per edge, row-major (m, d).
    pub fn bearings(&self) -> &[f64] {
        &self.bearings
    }
    pub fn bearing(&self, k: usize) -> &[f64] {
        &self.bearings[k * self.d..(k + 1) * self.d]
    }
    /// Indices of the edges leaving agent i, sorted by head agent.
    pub fn out_edges(&self, i: usize) -> &[usize] {
        &self.out_order[self.out_offsets[i]..self.out_offsets[i + 1]]
    }
    pub fn out_degree(&self, i: usize) -> usize {
        self.out_offsets[i + 1] - self.out_offsets[i]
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

/// Number of agents of a row-major (n, d) coordinate list, checking d >= 2 and n >= 2 (the
/// paper's standing assumptions, Section II).
pub(crate) fn agent_count(values: usize, d: usize) -> Result<usize> {
    if d < 2 {
        return Err(BearingError::invalid(format!(
            "agents must live in R^d with d >= 2 (bearings in R^1 are only signs); got d = {d}"
        )));
    }
    if values % d != 0 {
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
    if edges.len() % 2 != 0 {
        return Err(BearingError::invalid("edges must be pairs (i, j)"));
    }
    let m = edges.len() / 2;
    let mut pairs = Vec::with_capacity(m);
    for k in 0..m {
        let (i, j) = (edges[2 * k], edges[2 * k + 1]);
        for agent in [i, j] {
            if agent < 0 || agent as u64 >= n as u64 {
                return Err(BearingError::invalid(format!(
                    "edge {k} = ({i}, {j}) refers to agent {agent}, outside 0..{n} (n = {n} agents, 0-based)"
                )));
            }
        }
        if i == j {
            return Err(BearingError::invalid(format!(
                "edge {k} = ({i}, {j}) is a self-loop: an agent cannot measure its own bearing"
            )));
        }
        pairs.push([i as usize, j as usize]);
    }
    // Counting sort by tail (O(n + m)), then each agent's few out-edges by head.
    let mut start = vec![0usize; n + 1];
    for p in &pairs {
        start[p[0] + 1] += 1;
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut order = vec![0usize; m];
    for (k, p) in pairs.iter().enumerate() {
        order[fill[p[0]]] = k;
        fill[p[0]] += 1;
    }
    order
        .par_chunk_by_mut(|&a, &b| pairs[a][0] == pairs[b][0])
        .for_each(|bucket| bucket.sort_unstable_by_key(|&k| (pairs[k][1], k)));
    for w in order.windows(2) {
        if pairs[w[0]] == pairs[w[1]] {
            let [i, j] = pairs[w[0]];
            return Err(BearingError::invalid(format!(
                "edges {} and {} are both ({i}, {j}): duplicate edges are rejected (list each measurement once)",
                w[0], w[1]
            )));
        }
    }
    Ok((pairs, order))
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
    fn empty_edge_list_is_valid() {
        let f = Formation::new(square(), 2, &[]).unwrap();
        assert_eq!(f.m(), 0);
    }

    #[test]
    fn projected_errors_vanish_on_scaled_translated_copy() {
        let f = Formation::new(square(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap();
        let q: Vec<f64> = square().iter().enumerate().map(|(k, v)| -3.0 * v + k as f64 % 2.0).collect();
        assert!(f.projected_edge_errors(&q).unwrap().iter().all(|e| e.abs() < 1e-14));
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
