//! Fill-reducing elimination orders of agents from their positions (geometric nested dissection),
//! and from the sensing graph alone (METIS's multilevel nested dissection, `metis_nested_dissection`).
//!
//! The sparse verdicts factor matrices whose graph is the (undirected) sensing graph with d or 2d
//! unknowns per agent. Sensing graphs are geometric: agents see nearby agents. Minimum-degree
//! orderings (AMD) produce far more fill on 3-D geometric graphs than nested dissection, whose
//! factor of an n-vertex 3-D mesh has O(n^{4/3}) entries and O(n^2) flops. Nested dissection needs
//! small vertex separators; for a geometric graph a plane through the median along one axis gives
//! one: the agents on one side that have a neighbour on the other.
//!
//! `nested_dissection` orders: the left part (recursively), the right part (recursively), then the
//! separator, so separators become the dense trailing supernodes and the elimination tree is
//! balanced. The ordering is deterministic: ties on a median plane are broken by the agents'
//! Hilbert-curve labels, and the order does not depend on the number of threads.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::amd;
use faer::sparse::SymbolicSparseColMatRef;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};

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
///
/// The agents are first relabelled along a Hilbert curve of their positions and every part keeps
/// its agents in label order, so the scans of a part read nearby memory (in the input order the
/// neighbour scans of a 10^6-agent formation were cache misses: ~7 s of one core, the larger share
/// of a call). Ties on a median plane are broken by that label. The two halves of a large part
/// are dissected in parallel; the order does not depend on the number of threads.
pub fn nested_dissection(positions: &[f64], d: usize, graph: &AgentGraph) -> Vec<usize> {
    let n = graph.n();
    assert_eq!(positions.len(), n * d, "positions must be n x d");
    let leaf = leaf_agents();
    // A graph that is one leaf keeps its own labels: its AMD order is then the one of the input
    // numbering (small formations' factorizations, and the decisions they give, do not move).
    let agent_at = if n <= leaf {
        (0..n).collect()
    } else {
        crate::dynamics::agent_order::hilbert_order(positions, n, d)
    };
    let mut label = vec![0usize; n];
    for (l, &v) in agent_at.iter().enumerate() {
        label[v] = l;
    }
    let coords: Vec<f64> = (0..d)
        .flat_map(|axis| agent_at.iter().map(move |&v| positions[v * d + axis]))
        .collect();
    let graph = relabelled(graph, &agent_at, &label);
    drop(label);
    let dissection = Dissection {
        n,
        d,
        coords: &coords,
        graph: &graph,
        mark: (0..n).map(|_| AtomicU64::new(0)).collect(),
        stamps: AtomicU64::new(0),
        leaf,
    };
    let order = if d == 0 {
        dissection.order_leaf(&(0..n).collect::<Vec<_>>())
    } else {
        dissection.dissect((0..n).collect())
    };
    order.into_iter().map(|l| agent_at[l]).collect()
}

/// Parts of at least this many agents dissect their two halves in parallel (`rayon::join`);
/// below it a task would cost more than it saves.
const PARALLEL_AGENTS: usize = 1 << 14;

/// `graph` in the labels `label[agent]` (`agent_at` is the inverse), each list sorted.
fn relabelled(graph: &AgentGraph, agent_at: &[usize], label: &[usize]) -> AgentGraph {
    let n = graph.n();
    let mut ptr = vec![0usize; n + 1];
    for (l, &v) in agent_at.iter().enumerate() {
        ptr[l + 1] = ptr[l] + graph.neighbours(v).len();
    }
    let mut adj = vec![0usize; ptr[n]];
    let chunks = crate::assembly::row_chunks_mut(&mut adj, &ptr);
    chunks.into_par_iter().for_each(|(labels, out)| {
        let mut at = 0;
        for l in labels {
            let neighbours = graph.neighbours(agent_at[l]);
            let row = &mut out[at..at + neighbours.len()];
            for (x, &w) in row.iter_mut().zip(neighbours) {
                *x = label[w];
            }
            row.sort_unstable();
            at += neighbours.len();
        }
    });
    AgentGraph { ptr, adj }
}

/// One nested dissection in labels. `mark[v]` holds the stamp of the part (or separator, or
/// leaf) that v was last assigned to; each stamp is used by one task only, so concurrent tasks on
/// disjoint parts never mistake each other's agents for their own (relaxed atomics: the marks are
/// only compared for equality with the reader's own stamp).
struct Dissection<'a> {
    n: usize,
    d: usize,
    /// Axis-major coordinates: `coords[axis * n + label]`.
    coords: &'a [f64],
    graph: &'a AgentGraph,
    mark: Vec<AtomicU64>,
    stamps: AtomicU64,
    leaf: usize,
}

impl Dissection<'_> {
    /// A stamp no task has used (marks start at 0, stamps at 1).
    fn stamp(&self) -> u64 {
        self.stamps.fetch_add(1, Ordering::Relaxed) + 1
    }

    fn set(&self, v: usize, stamp: u64) {
        self.mark[v].store(stamp, Ordering::Relaxed);
    }

    fn has(&self, v: usize, stamp: u64) -> bool {
        self.mark[v].load(Ordering::Relaxed) == stamp
    }

    /// (coordinate, label) of v on `axis` is below `median`: v is on the left of the plane.
    fn left_of(&self, axis: usize, v: usize, median: (f64, usize)) -> bool {
        match self.coords[axis * self.n + v].total_cmp(&median.0) {
            std::cmp::Ordering::Less => true,
            std::cmp::Ordering::Greater => false,
            std::cmp::Ordering::Equal => v < median.1,
        }
    }

    /// Order of the part `ids` (ascending labels): left half, right half, separator.
    fn dissect(&self, ids: Vec<usize>) -> Vec<usize> {
        if ids.len() <= self.leaf {
            return self.order_leaf(&ids);
        }
        let member = self.stamp();
        for &v in &ids {
            self.set(v, member);
        }
        // The axis whose median plane needs the smallest separator (ties: the lower axis).
        let (axis, median, separator) = (0..self.d)
            .map(|axis| {
                let (median, separator) = self.median_split(&ids, axis, member);
                (axis, median, separator)
            })
            .min_by_key(|(axis, _, separator)| (separator.len(), *axis))
            .expect("d >= 1");
        // A part that does not shrink (a dense cluster: no small separator) is a leaf.
        if separator.len() * 2 > ids.len() {
            return self.order_leaf(&ids);
        }
        let cut = self.stamp();
        for &v in &separator {
            self.set(v, cut);
        }
        let (mut left, mut right) = (Vec::new(), Vec::new());
        for &v in &ids {
            if !self.has(v, cut) {
                if self.left_of(axis, v, median) {
                    left.push(v);
                } else {
                    right.push(v);
                }
            }
        }
        drop(ids);
        let (mut order, right) = if left.len() + right.len() >= PARALLEL_AGENTS {
            rayon::join(|| self.dissect(left), || self.dissect(right))
        } else {
            (self.dissect(left), self.dissect(right))
        };
        order.extend(right);
        // The separator is eliminated last; AMD on its own subgraph orders it.
        order.extend(self.order_leaf(&separator));
        order
    }

    /// The median (coordinate, label) of the part on `axis` (the left side holds the len / 2
    /// agents below it) and a minimum vertex cover of the edges crossing it, ascending: the
    /// separator. The part's agents carry the stamp `member`.
    fn median_split(&self, ids: &[usize], axis: usize, member: u64) -> ((f64, usize), Vec<usize>) {
        let coords = &self.coords[axis * self.n..(axis + 1) * self.n];
        let mut keyed: Vec<(f64, usize)> = ids.iter().map(|&v| (coords[v], v)).collect();
        let (_, &mut median, _) = keyed.select_nth_unstable_by(ids.len() / 2, |a, b| {
            a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
        });
        drop(keyed);
        let crossing = |v: usize, left: bool| {
            self.graph
                .neighbours(v)
                .iter()
                .filter(move |&&w| self.has(w, member) && self.left_of(axis, w, median) != left)
        };
        // Bipartite crossing graph: left boundary agents -> right boundary agents (local indices
        // by binary search: both lists are ascending, as `ids` is).
        let (mut left_b, mut right_b) = (Vec::new(), Vec::new());
        for &v in ids {
            let left = self.left_of(axis, v, median);
            if crossing(v, left).next().is_some() {
                if left {
                    left_b.push(v);
                } else {
                    right_b.push(v);
                }
            }
        }
        let adj: Vec<Vec<usize>> = left_b
            .iter()
            .map(|&v| {
                crossing(v, true)
                    .map(|w| {
                        right_b
                            .binary_search(w)
                            .expect("a crossing edge's right end crosses")
                    })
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
        cover.sort_unstable();
        (median, cover)
    }

    /// The agents of a part (ascending labels) in the AMD order of the subgraph they induce.
    fn order_leaf(&self, ids: &[usize]) -> Vec<usize> {
        let k = ids.len();
        if k <= 2 {
            return ids.to_vec();
        }
        let leaf = self.stamp();
        for &v in ids {
            self.set(v, leaf);
        }
        // Induced subgraph in local indices (both triangles), CSC; rows come out sorted because
        // the relabelled lists are sorted and the local index is monotone in the label.
        let mut col_ptr = Vec::with_capacity(k + 1);
        col_ptr.push(0usize);
        let mut row_idx = Vec::new();
        for &v in ids {
            row_idx.extend(
                self.graph
                    .neighbours(v)
                    .iter()
                    .filter(|&&w| self.has(w, leaf))
                    .map(|w| ids.binary_search(w).expect("a marked agent is in the part")),
            );
            col_ptr.push(row_idx.len());
        }
        match amd_of_pattern(k, &col_ptr, &row_idx) {
            Some(fwd) => fwd.iter().map(|&i| ids[i]).collect(),
            // AMD only fails for lack of memory: any order is still a valid (if worse) order.
            None => ids.to_vec(),
        }
    }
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

fn leaf_agents() -> usize {
    std::env::var("BEARINGRS_ND_LEAF")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(LEAF_AGENTS)
}

/// Breadth-first order of the agents (`order[position] = agent`), every component from its
/// lowest-index agent, neighbours in index order: a cheap locality order when positions are not
/// known (the neighbours of an agent are in the same or an adjacent level).
pub fn breadth_first_order(graph: &AgentGraph) -> Vec<usize> {
    let n = graph.n();
    let mut seen = vec![false; n];
    let mut order = Vec::with_capacity(n);
    for root in 0..n {
        if seen[root] {
            continue;
        }
        seen[root] = true;
        let mut head = order.len();
        order.push(root);
        while head < order.len() {
            let v = order[head];
            head += 1;
            for &w in graph.neighbours(v) {
                if !seen[w] {
                    seen[w] = true;
                    order.push(w);
                }
            }
        }
    }
    order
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

/// METIS multilevel nested dissection (`METIS_NodeND` of METIS 5, default options) of the
/// agent graph: the elimination order `order[position] = agent`, a permutation of 0..n.
///
/// METIS finds its separators by coarsening the graph and refining a partition of the coarse
/// graph, not from positions, and on 3-D kNN digraphs its separators are much smaller than the
/// median planes' (10^5 agents in R^3: 3x fewer factorization flops for M and J(L_B), see
/// benches/results/sparse-3d). It is deterministic (METIS's fixed default seed) and runs on one
/// core. Errors: the graph is too large for METIS's 32-bit indices, or METIS reports an error
/// (its memory errors are caught inside METIS and returned, never an abort).
pub fn metis_nested_dissection(graph: &AgentGraph) -> crate::error::Result<Vec<usize>> {
    use crate::error::BearingError;
    let n = graph.n();
    if n <= 1 {
        return Ok((0..n).collect());
    }
    let too_large = || {
        BearingError::too_large(format!(
            "the agent graph ({n} agents, {} adjacency entries) exceeds METIS's 32-bit indices",
            graph.adj.len()
        ))
    };
    let index = |v: usize| metis_sys::idx_t::try_from(v).map_err(|_| too_large());
    let mut nvtxs = index(n)?;
    let mut xadj = graph
        .ptr
        .iter()
        .map(|&v| index(v))
        .collect::<crate::error::Result<Vec<_>>>()?;
    let mut adjncy = graph
        .adj
        .iter()
        .map(|&v| index(v))
        .collect::<crate::error::Result<Vec<_>>>()?;
    let mut options = [0 as metis_sys::idx_t; metis_sys::METIS_NOPTIONS as usize];
    let mut perm = vec![0 as metis_sys::idx_t; n];
    let mut iperm = vec![0 as metis_sys::idx_t; n];
    // SAFETY: every array has the length METIS_NodeND reads or writes (xadj n + 1, adjncy
    // xadj[n], options METIS_NOPTIONS, perm and iperm n); a null vwgt means unit weights. The
    // adjacency is symmetric without self loops (`AgentGraph::from_edges`), as METIS requires.
    let status = unsafe {
        metis_sys::METIS_SetDefaultOptions(options.as_mut_ptr());
        metis_sys::METIS_NodeND(
            &mut nvtxs,
            xadj.as_mut_ptr(),
            adjncy.as_mut_ptr(),
            std::ptr::null_mut(),
            options.as_mut_ptr(),
            perm.as_mut_ptr(),
            iperm.as_mut_ptr(),
        )
    };
    if status != metis_sys::rstatus_et_METIS_OK {
        return Err(if status == metis_sys::rstatus_et_METIS_ERROR_MEMORY {
            BearingError::too_large(
                "METIS could not allocate its workspace for the nested dissection",
            )
        } else {
            BearingError::numerical(format!("METIS_NodeND failed (status {status})"))
        });
    }
    // METIS's perm[position] is the vertex at that position (A' = A(perm, perm)).
    let order: Vec<usize> = perm.iter().map(|&v| v as usize).collect();
    let mut seen = vec![false; n];
    if order
        .iter()
        .any(|&v| v >= n || std::mem::replace(&mut seen[v], true))
    {
        return Err(BearingError::numerical(
            "METIS_NodeND returned no permutation",
        ));
    }
    Ok(order)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metis_orders_are_permutations_of_every_agent() {
        assert!(metis_nested_dissection(&AgentGraph::from_edges(0, &[]))
            .unwrap()
            .is_empty());
        assert_eq!(
            metis_nested_dissection(&AgentGraph::from_edges(1, &[])).unwrap(),
            vec![0]
        );
        // Two triangles through a path, repeated and reversed edges, and isolated agents 7, 8.
        // (Which order METIS picks is checked by its flops: sparse_analysis's METIS test.)
        let edges = [
            [0, 1],
            [1, 2],
            [2, 0],
            [2, 3],
            [3, 4],
            [4, 5],
            [5, 6],
            [6, 4],
            [1, 0],
            [4, 4],
        ];
        let order = metis_nested_dissection(&AgentGraph::from_edges(9, &edges)).unwrap();
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..9).collect::<Vec<_>>());
        let (_, grid) = grid(5);
        let order = metis_nested_dissection(&AgentGraph::from_edges(125, &grid)).unwrap();
        let mut sorted = order;
        sorted.sort_unstable();
        assert_eq!(sorted, (0..125).collect::<Vec<_>>());
    }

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

    /// n random points in the unit square (xorshift) and the edges to each point's k nearest
    /// neighbours (brute force within grid cells).
    fn random_geometric(n: usize, k: usize, seed: u64) -> (Vec<f64>, Vec<[usize; 2]>) {
        let mut state = seed;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let p: Vec<f64> = (0..2 * n).map(|_| next()).collect();
        let side = ((n / 4) as f64).sqrt().max(1.0) as usize;
        let cell = |x: f64| ((x * side as f64) as usize).min(side - 1);
        let mut cells = vec![Vec::new(); side * side];
        for i in 0..n {
            cells[cell(p[2 * i]) * side + cell(p[2 * i + 1])].push(i);
        }
        let mut edges = Vec::new();
        for i in 0..n {
            let (cx, cy) = (cell(p[2 * i]) as isize, cell(p[2 * i + 1]) as isize);
            let mut near: Vec<(f64, usize)> = Vec::new();
            for dx in -2..=2 {
                for dy in -2..=2 {
                    let (x, y) = (cx + dx, cy + dy);
                    if x < 0 || y < 0 || x >= side as isize || y >= side as isize {
                        continue;
                    }
                    for &j in &cells[x as usize * side + y as usize] {
                        if j != i {
                            let dist = (p[2 * i] - p[2 * j]).powi(2)
                                + (p[2 * i + 1] - p[2 * j + 1]).powi(2);
                            near.push((dist, j));
                        }
                    }
                }
            }
            near.sort_by(|a, b| a.0.total_cmp(&b.0));
            edges.extend(near.iter().take(k).map(|&(_, j)| [i, j]));
        }
        (p, edges)
    }

    #[test]
    fn nested_dissection_is_the_same_on_any_number_of_threads() {
        // Above PARALLEL_AGENTS the halves are dissected in parallel; the order must not depend
        // on the pool, and it must fill less than the input order (random points).
        let n = 3 * PARALLEL_AGENTS;
        let (p, e) = random_geometric(n, 4, 7);
        let g = AgentGraph::from_edges(n, &e);
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| nested_dissection(&p, 2, &g))
        };
        let one = on(1);
        assert!(is_permutation(&one, n));
        assert_eq!(one, on(2));
        assert_eq!(one, on(3));
        let (_, nd_flops) = factor_counts(&g, &one);
        let (_, input_flops) = factor_counts(&g, &(0..n).collect::<Vec<_>>());
        assert!(
            nd_flops < 0.05 * input_flops,
            "nd {nd_flops:e} input {input_flops:e}"
        );
    }

    #[test]
    fn breadth_first_order_lists_each_component_level_by_level() {
        // Path 3 - 1 - 0 - 2, an isolated 4, and the edge 5 - 6.
        let g = AgentGraph::from_edges(7, &[[3, 1], [1, 0], [0, 2], [6, 5]]);
        assert_eq!(breadth_first_order(&g), vec![0, 1, 2, 3, 4, 5, 6]);
        let g = AgentGraph::from_edges(5, &[[4, 3], [3, 2], [2, 1], [1, 0]]);
        assert_eq!(breadth_first_order(&g), vec![0, 1, 2, 3, 4]);
        let star = AgentGraph::from_edges(4, &[[3, 0], [3, 1], [3, 2]]);
        assert_eq!(breadth_first_order(&star), vec![0, 3, 1, 2]);
    }

    #[test]
    fn graph_symmetrises_and_dedups() {
        let g = AgentGraph::from_edges(3, &[[0, 1], [1, 0], [1, 2], [2, 2]]);
        assert_eq!(g.neighbours(0), &[1]);
        assert_eq!(g.neighbours(1), &[0, 2]);
        assert_eq!(g.neighbours(2), &[1]);
    }
}
