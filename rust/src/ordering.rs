//! Fill-reducing elimination orders of agents from their positions (geometric nested dissection).
//!
//! The sparse verdicts factor matrices whose graph is the (undirected) sensing graph with d or 2d
//! unknowns per agent. Sensing graphs are geometric: agents see nearby agents. Minimum-degree
//! orderings (AMD) produce far more fill on 3-D geometric graphs than nested dissection, whose
//! factor of an n-vertex 3-D mesh has O(n^{4/3}) entries and O(n^2) flops. Nested dissection needs
//! small vertex separators; for a geometric graph a plane through the median of the longest extent
//! gives one: the agents on one side that have a neighbour on the other.
//!
//! `nested_dissection` orders: the left part (recursively), the right part (recursively), then the
//! separator, so separators become the dense trailing supernodes and the elimination tree is
//! balanced. The ordering is deterministic (ties are broken by agent index).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::amd;
use faer::sparse::SymbolicSparseColMatRef;
use rayon::prelude::*;

/// Parts at or below this many agents are not split further: AMD orders them (minimum degree is
/// at least as good as dissection on small parts, and better at their fringes).
pub const LEAF_AGENTS: usize = 256;

/// Undirected adjacency of agents (no self loops, no duplicates), CSR.
#[derive(Debug, Clone)]
pub struct AgentGraph {
    pub ptr: Vec<usize>,
    pub adj: Vec<usize>,
}

impl AgentGraph {
    /// From directed or undirected edges (i, j) on n agents; self loops are ignored.
    pub fn from_edges(n: usize, edges: &[[usize; 2]]) -> Self {
        let mut deg = vec![0usize; n + 1];
        for &[i, j] in edges {
            if i != j {
                deg[i + 1] += 1;
                deg[j + 1] += 1;
            }
        }
        for v in 0..n {
            deg[v + 1] += deg[v];
        }
        let mut fill = deg.clone();
        let mut adj = vec![0usize; deg[n]];
        for &[i, j] in edges {
            if i != j {
                adj[fill[i]] = j;
                fill[i] += 1;
                adj[fill[j]] = i;
                fill[j] += 1;
            }
        }
        // Sort and deduplicate each list (both (i, j) and (j, i) may be edges).
        let lists: Vec<Vec<usize>> = (0..n)
            .into_par_iter()
            .map(|v| {
                let mut l = adj[deg[v]..deg[v + 1]].to_vec();
                l.sort_unstable();
                l.dedup();
                l
            })
            .collect();
        let mut ptr = Vec::with_capacity(n + 1);
        ptr.push(0);
        let mut out = Vec::with_capacity(adj.len());
        for l in lists {
            out.extend_from_slice(&l);
            ptr.push(out.len());
        }
        AgentGraph { ptr, adj: out }
    }

    pub fn n(&self) -> usize {
        self.ptr.len() - 1
    }

    pub fn neighbours(&self, v: usize) -> &[usize] {
        &self.adj[self.ptr[v]..self.ptr[v + 1]]
    }
}

/// Elimination order of the agents (`order[position] = agent`), a permutation of 0..n, by
/// recursive coordinate bisection; each separator is a minimum vertex cover of the edges crossing
/// the median plane (König's theorem on the bipartite crossing graph), parts of at most
/// `LEAF_AGENTS` agents and the separators are ordered by AMD. `positions` is row-major n x d.
pub fn nested_dissection(positions: &[f64], d: usize, graph: &AgentGraph) -> Vec<usize> {
    let n = graph.n();
    assert_eq!(positions.len(), n * d, "positions must be n x d");
    let mut ids: Vec<usize> = (0..n).collect();
    let mut ws = Workspace {
        mark: vec![0; n],
        stamp: 0,
        local: vec![usize::MAX; n],
        leaf: leaf_agents(),
    };
    let mut order = Vec::with_capacity(n);
    dissect(&mut ids, positions, d, graph, &mut ws, &mut order);
    order
}

/// Scratch shared by the recursion: `mark` tags agents with per-call stamps (so no clearing is
/// needed), `local` maps agents to indices of the current subproblem.
struct Workspace {
    mark: Vec<u32>,
    stamp: u32,
    local: Vec<usize>,
    leaf: usize,
}

impl Workspace {
    /// Fresh pair of marks (left, right); all marks are reset when the counter wraps.
    fn fresh_marks(&mut self) -> (u32, u32) {
        self.stamp = self.stamp.wrapping_add(2);
        if self.stamp < 2 {
            self.mark.iter_mut().for_each(|m| *m = 0);
            self.stamp = 2;
        }
        (self.stamp - 1, self.stamp)
    }
}

fn coordinate_cmp(
    positions: &[f64],
    d: usize,
    axis: usize,
) -> impl Fn(&usize, &usize) -> std::cmp::Ordering + '_ {
    move |&a, &b| {
        positions[a * d + axis]
            .total_cmp(&positions[b * d + axis])
            .then(a.cmp(&b))
    }
}

/// Median split of `ids` along `axis` (reorders `ids`: the first half is the left side) and a
/// minimum vertex cover of the crossing edges: returns the cover (the separator).
fn median_split_separator(
    ids: &mut [usize],
    positions: &[f64],
    d: usize,
    axis: usize,
    graph: &AgentGraph,
    ws: &mut Workspace,
) -> Vec<usize> {
    let mid = ids.len() / 2;
    ids.select_nth_unstable_by(mid, coordinate_cmp(positions, d, axis));
    let (left_mark, right_mark) = ws.fresh_marks();
    for &v in &ids[..mid] {
        ws.mark[v] = left_mark;
    }
    for &v in &ids[mid..] {
        ws.mark[v] = right_mark;
    }
    // Bipartite crossing graph: left boundary agents (local 0..nl) -> right boundary agents.
    let mark = &ws.mark;
    let left_b: Vec<usize> = ids[..mid]
        .iter()
        .copied()
        .filter(|&v| graph.neighbours(v).iter().any(|&w| mark[w] == right_mark))
        .collect();
    let right_b: Vec<usize> = ids[mid..]
        .iter()
        .copied()
        .filter(|&v| graph.neighbours(v).iter().any(|&w| mark[w] == left_mark))
        .collect();
    for (i, &v) in right_b.iter().enumerate() {
        ws.local[v] = i;
    }
    let mark = &ws.mark;
    let adj: Vec<Vec<usize>> = left_b
        .iter()
        .map(|&v| {
            graph
                .neighbours(v)
                .iter()
                .filter(|&&w| mark[w] == right_mark)
                .map(|&w| ws.local[w])
                .collect()
        })
        .collect();
    let (in_left, in_right) = minimum_vertex_cover(&adj, right_b.len());
    let mut cover: Vec<usize> = left_b
        .iter()
        .zip(&in_left)
        .filter(|x| *x.1)
        .map(|x| *x.0)
        .collect();
    cover.extend(right_b.iter().zip(&in_right).filter(|x| *x.1).map(|x| *x.0));
    cover
}

/// Minimum vertex cover of a bipartite graph (`adj[u]` = right neighbours of left vertex u) by
/// König's theorem: a maximum matching (augmenting paths), then the vertices reachable from
/// unmatched left vertices by alternating paths, Z; the cover is (left \ Z) ∪ (right ∩ Z).
fn minimum_vertex_cover(adj: &[Vec<usize>], n_right: usize) -> (Vec<bool>, Vec<bool>) {
    let n_left = adj.len();
    let mut match_left = vec![usize::MAX; n_left];
    let mut match_right = vec![usize::MAX; n_right];
    let mut seen = vec![usize::MAX; n_right];
    for root in 0..n_left {
        // Iterative DFS for an augmenting path from `root`; `seen[r] == root` marks this search.
        let mut stack: Vec<(usize, usize)> = vec![(root, 0)];
        let mut parent_right: Vec<(usize, usize)> = Vec::new(); // (left vertex, right vertex) along the path
        let mut found = false;
        while let Some(&mut (u, ref mut next)) = stack.last_mut() {
            if *next >= adj[u].len() {
                stack.pop();
                parent_right.pop();
                continue;
            }
            let r = adj[u][*next];
            *next += 1;
            if seen[r] == root {
                continue;
            }
            seen[r] = root;
            parent_right.push((u, r));
            if match_right[r] == usize::MAX {
                found = true;
                break;
            }
            stack.push((match_right[r], 0));
        }
        if found {
            // parent_right holds one (left, right) pair per stack level: flip the path.
            for &(u, r) in &parent_right {
                match_left[u] = r;
                match_right[r] = u;
            }
        }
    }
    // Alternating reachability from unmatched left vertices.
    let (mut z_left, mut z_right) = (vec![false; n_left], vec![false; n_right]);
    let mut queue: Vec<usize> = (0..n_left)
        .filter(|&u| match_left[u] == usize::MAX)
        .collect();
    for &u in &queue {
        z_left[u] = true;
    }
    while let Some(u) = queue.pop() {
        for &r in &adj[u] {
            if !z_right[r] {
                z_right[r] = true;
                let w = match_right[r];
                if w != usize::MAX && !z_left[w] {
                    z_left[w] = true;
                    queue.push(w);
                }
            }
        }
    }
    (z_left.iter().map(|&z| !z).collect(), z_right)
}

fn dissect(
    ids: &mut [usize],
    positions: &[f64],
    d: usize,
    graph: &AgentGraph,
    ws: &mut Workspace,
    order: &mut Vec<usize>,
) {
    if ids.len() <= ws.leaf {
        order_leaf(ids, graph, ws, order);
        return;
    }
    // The axis whose median plane needs the smallest separator.
    let best_axis = (0..d)
        .map(|axis| {
            (
                median_split_separator(ids, positions, d, axis, graph, ws).len(),
                axis,
            )
        })
        .min()
        .map(|(_, axis)| axis)
        .unwrap_or(0);
    let mut separator = median_split_separator(ids, positions, d, best_axis, graph, ws);
    // A part that does not shrink (a dense cluster: no small separator) is a leaf.
    if separator.len() * 2 > ids.len() {
        order_leaf(ids, graph, ws, order);
        return;
    }
    let (_, sep_mark) = ws.fresh_marks();
    for &v in &separator {
        ws.mark[v] = sep_mark;
    }
    let mid = ids.len() / 2;
    let mut left: Vec<usize> = ids[..mid]
        .iter()
        .copied()
        .filter(|&v| ws.mark[v] != sep_mark)
        .collect();
    let mut right: Vec<usize> = ids[mid..]
        .iter()
        .copied()
        .filter(|&v| ws.mark[v] != sep_mark)
        .collect();
    dissect(&mut left, positions, d, graph, ws, order);
    dissect(&mut right, positions, d, graph, ws, order);
    // The separator is eliminated last; AMD on its own subgraph orders it.
    order_leaf(&mut separator, graph, ws, order);
}

fn leaf_agents() -> usize {
    std::env::var("BEARINGRS_ND_LEAF")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(LEAF_AGENTS)
}

/// Appends the agents of a part in the AMD order of the subgraph they induce.
fn order_leaf(ids: &mut [usize], graph: &AgentGraph, ws: &mut Workspace, order: &mut Vec<usize>) {
    let k = ids.len();
    if k <= 2 {
        order.extend_from_slice(ids);
        return;
    }
    let (_, leaf_mark) = ws.fresh_marks();
    for (i, &v) in ids.iter().enumerate() {
        ws.mark[v] = leaf_mark;
        ws.local[v] = i;
    }
    // Induced subgraph in local indices (both triangles), CSC with sorted rows.
    let mut col_ptr = Vec::with_capacity(k + 1);
    col_ptr.push(0usize);
    let mut row_idx = Vec::new();
    for &v in ids.iter() {
        let start = row_idx.len();
        row_idx.extend(
            graph
                .neighbours(v)
                .iter()
                .filter(|&&w| ws.mark[w] == leaf_mark)
                .map(|&w| ws.local[w]),
        );
        row_idx[start..].sort_unstable();
        col_ptr.push(row_idx.len());
    }
    match amd_of_pattern(k, &col_ptr, &row_idx) {
        Some(fwd) => order.extend(fwd.iter().map(|&i| ids[i])),
        // AMD only fails for lack of memory: any order is still a valid (if worse) order.
        None => order.extend_from_slice(ids),
    }
}

/// AMD elimination order (`order[position] = agent`) of the whole graph.
pub fn amd_order(graph: &AgentGraph) -> crate::error::Result<Vec<usize>> {
    amd_of_pattern(graph.n(), &graph.ptr, &graph.adj).ok_or_else(|| {
        crate::error::BearingError::too_large("not enough memory for the AMD ordering")
    })
}

/// faer's AMD on a symmetric pattern (both triangles, sorted rows, CSC); None when its
/// workspace cannot be allocated (its only failure).
fn amd_of_pattern(k: usize, col_ptr: &[usize], row_idx: &[usize]) -> Option<Vec<usize>> {
    let pattern = SymbolicSparseColMatRef::new_checked(k, k, col_ptr, None, row_idx);
    let (mut fwd, mut inv) = (vec![0usize; k], vec![0usize; k]);
    let mut mem = MemBuffer::try_new(amd::order_scratch::<usize>(k, row_idx.len())).ok()?;
    amd::order(
        &mut fwd,
        &mut inv,
        pattern,
        amd::Control::default(),
        MemStack::new(&mut mem),
    )
    .ok()?;
    Some(fwd)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(side: usize) -> (Vec<f64>, Vec<[usize; 2]>) {
        let id = |x: usize, y: usize, z: usize| (x * side + y) * side + z;
        let mut p = Vec::new();
        let mut e = Vec::new();
        for x in 0..side {
            for y in 0..side {
                for z in 0..side {
                    p.extend([x as f64, y as f64, z as f64]);
                    if x + 1 < side {
                        e.push([id(x, y, z), id(x + 1, y, z)]);
                    }
                    if y + 1 < side {
                        e.push([id(x, y, z), id(x, y + 1, z)]);
                    }
                    if z + 1 < side {
                        e.push([id(x, y, z), id(x, y, z + 1)]);
                    }
                }
            }
        }
        (p, e)
    }

    /// Nonzeros of the Cholesky factor (diagonal included) of a matrix with this graph in a given
    /// elimination order: row k of L is the union of the elimination-tree paths from each earlier
    /// neighbour of k up to k.
    pub(super) fn factor_nonzeros(graph: &AgentGraph, order: &[usize]) -> usize {
        factor_counts(graph, order).0
    }

    /// (nonzeros of L, multiply-adds of the factorization = sum over columns of c_j (c_j + 1) / 2).
    pub(super) fn factor_counts(graph: &AgentGraph, order: &[usize]) -> (usize, f64) {
        let n = graph.n();
        let mut pos = vec![0usize; n];
        for (i, &v) in order.iter().enumerate() {
            pos[v] = i;
        }
        let mut parent = vec![usize::MAX; n];
        let mut visited = vec![usize::MAX; n];
        let mut count = n;
        let mut col = vec![0usize; n];
        for k in 0..n {
            visited[k] = k;
            for &w in graph.neighbours(order[k]) {
                let mut i = pos[w];
                if i >= k {
                    continue;
                }
                while visited[i] != k {
                    if parent[i] == usize::MAX {
                        parent[i] = k;
                    }
                    visited[i] = k;
                    count += 1;
                    col[i] += 1;
                    i = parent[i];
                }
            }
        }
        (count, col.iter().map(|&c| (c * (c + 1)) as f64 / 2.0).sum())
    }

    fn is_permutation(order: &[usize], n: usize) -> bool {
        let mut seen = order.to_vec();
        seen.sort_unstable();
        seen == (0..n).collect::<Vec<_>>()
    }

    #[test]
    fn orders_are_permutations_including_dense_clusters_and_isolated_agents() {
        let (p, e) = grid(9);
        let g = AgentGraph::from_edges(729, &e);
        assert!(is_permutation(&nested_dissection(&p, 3, &g), 729));
        // A complete graph on 200 agents (no small separator) and 50 isolated agents.
        let n = 250;
        let mut state = 5u64;
        let mut pts = Vec::new();
        for _ in 0..2 * n {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            pts.push((state >> 11) as f64 / (1u64 << 53) as f64);
        }
        let mut edges = Vec::new();
        for i in 0..200 {
            for j in i + 1..200 {
                edges.push([i, j]);
            }
        }
        let g = AgentGraph::from_edges(n, &edges);
        assert!(is_permutation(&nested_dissection(&pts, 2, &g), n));
    }

    #[test]
    fn nested_dissection_fills_less_than_the_natural_order_on_a_3d_grid() {
        // 16^3 grid: the natural (banded) order fills ~n * side^2 / ... entries; nested dissection
        // stays well below. The numbers are the exact symbolic counts of both orders.
        let side = 16;
        let (p, e) = grid(side);
        let n = side * side * side;
        let g = AgentGraph::from_edges(n, &e);
        let nd = factor_nonzeros(&g, &nested_dissection(&p, 3, &g));
        let natural = factor_nonzeros(&g, &(0..n).collect::<Vec<_>>());
        assert!(natural > n * side * side / 2, "natural {natural}");
        assert!(
            (nd as f64) < 0.5 * natural as f64,
            "nd {nd} natural {natural}"
        );
    }

    #[test]
    fn vertex_cover_is_minimum_on_random_bipartite_graphs() {
        // Brute force over all subsets (6 + 6 vertices): the König cover covers every edge and
        // has the minimum size.
        let mut state = 11u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..200 {
            let (nl, nr) = (1 + (next() % 6) as usize, 1 + (next() % 6) as usize);
            let adj: Vec<Vec<usize>> = (0..nl)
                .map(|_| (0..nr).filter(|_| next() % 3 == 0).collect())
                .collect();
            let (cl, cr) = minimum_vertex_cover(&adj, nr);
            assert!(adj
                .iter()
                .enumerate()
                .all(|(u, rs)| rs.iter().all(|&r| cl[u] || cr[r])));
            let size = cl.iter().chain(&cr).filter(|&&c| c).count();
            let best = (0u32..1 << (nl + nr))
                .filter(|mask| {
                    adj.iter().enumerate().all(|(u, rs)| {
                        rs.iter()
                            .all(|&r| mask & (1 << u) != 0 || mask & (1 << (nl + r)) != 0)
                    })
                })
                .map(|mask| mask.count_ones() as usize)
                .min()
                .unwrap();
            assert_eq!(size, best, "{adj:?}");
        }
    }

    #[test]
    fn graph_symmetrises_and_dedups() {
        let g = AgentGraph::from_edges(3, &[[0, 1], [1, 0], [1, 2], [2, 2]]);
        assert_eq!(g.neighbours(0), &[1]);
        assert_eq!(g.neighbours(1), &[0, 2]);
        assert_eq!(g.neighbours(2), &[1]);
    }
}
