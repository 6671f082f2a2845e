//! Simulation of the control law (3), pdot_i = -sum_{j in N_i} P_{g*_ij}(p_i - p_j), i.e. the
//! linear system pdot = -L_B p of eq. (4), with fixed-step RK4 (this module) or adaptive
//! Dormand–Prince 5(4) ([`crate::adaptive`]).
//!
//! - [`BearingOperator`] applies L_B matrix-free: per out-edge, P_g x = x - g (g . x), with the
//!   target bearings stored once per edge; parallel over blocks of agents (rayon) above a size cut.
//!   Agents are renumbered internally for locality ([`AgentOrdering`]: reverse Cuthill–McKee on
//!   the sensing graph by default, measured faster than a Hilbert-curve sort of the target
//!   positions), edges are stored in that order with u32 indices (usize only
//!   when n or m reaches 2^32), and vectors are permuted in once and out when results are handed
//!   back: every public result is in the user's agent order.
//! - For a linear system RK4 is the degree-4 Taylor polynomial R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24
//!   of exp(z) at z = -h L_B. It is applied in Horner form with two work vectors:
//!   y = x - (h/4) L x; y = x - (h/3) L y; y = x - (h/2) L y; x <- x - h L y
//!   (one pass over the edge data per stage, four per step; fusing stages across passes would
//!   need temporal blocking, not done).
//! - Step size ([`choose_step`]): stability from the largest left half-disk inside RK4's stability
//!   region ([`RK4_HALF_DISK_RADIUS`], checked in the tests by a max-modulus argument) and a
//!   block-Gershgorin bound on the spectral radius of L_B; accuracy from the remainder of the
//!   Taylor series and a bound on ||L_B||_2 (see [`StepChoice::error_bound`] for what it guarantees).

use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::kernels::euclidean_norm;
use nalgebra::{DMatrix, Matrix3};
use rayon::prelude::*;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Radius r of a half-disk {|z| <= r, Re z <= 0} that lies inside RK4's stability region
/// {|R(z)| <= 1}. The largest such radius is about 2.6157 (computed in the tests); 2.5 leaves a
/// margin of 4% against rounding in the spectral bound.
pub const RK4_HALF_DISK_RADIUS: f64 = 2.5;

/// Default relative accuracy of a simulation with `dt = None`: ||p_N - p(t_end)|| <= rtol ||p0||.
pub const DEFAULT_SIM_RTOL: f64 = 1e-6;

/// Below this many scalar edge operations per apply, threads cost more than they save.
const PARALLEL_WORK: usize = 16_384;

/// Agents per parallel work item. Partial sums are formed per block and added in block order,
/// so every result is bitwise the same for any number of threads.
const BLOCK: usize = 512;

/// [`AgentOrdering::Auto`] renumbers formations with at least this many agents (below, the
/// vectors fit in cache and the renumbering would only cost time).
pub const REORDER_MIN_AGENTS: usize = 2048;

/// How [`BearingOperator`] numbers the agents internally. The choice changes only the memory
/// access pattern (and the order of floating-point sums, i.e. rounding), never the operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AgentOrdering {
    /// The user's numbering.
    Identity,
    /// Sorted along a Hilbert curve through the bounding box of the target positions
    /// (floor(64 / d) bits per axis), so agents close in space are close in memory; for a
    /// sensing graph of nearby neighbours (k-NN, lattices) neighbour gathers then hit the cache.
    Hilbert,
    /// Reverse Cuthill–McKee on the undirected sensing graph (breadth-first levels from a
    /// low-degree start, neighbours by increasing degree, reversed): bandwidth-reducing, uses the
    /// graph only.
    ReverseCuthillMcKee,
    /// Reverse Cuthill–McKee from [`REORDER_MIN_AGENTS`] agents on, identity below. Measured on
    /// k-NN sensing graphs of random points (n = 1e6, d = 2, 2 threads): an RK4 step took 87 ms
    /// with RCM, 130 ms with Hilbert, 282 ms unordered; a Dormand–Prince evaluation 24 / 47 /
    /// 140 ms. RCM keeps every gather within a band of ~sqrt(n) agents that stays in cache, where
    /// a space-filling curve still jumps at its seams.
    Auto,
}

/// Index type of the stored adjacency (u32 halves the index traffic; usize when n or m >= 2^32).
pub(crate) trait AgentIndex: Copy + Send + Sync + 'static {
    fn get(self) -> usize;
    fn from_usize(v: usize) -> Self;
}
impl AgentIndex for u32 {
    #[inline(always)]
    fn get(self) -> usize {
        self as usize
    }
    fn from_usize(v: usize) -> Self {
        u32::try_from(v).expect("index checked against u32::MAX when the operator was built")
    }
}
impl AgentIndex for usize {
    #[inline(always)]
    fn get(self) -> usize {
        self
    }
    fn from_usize(v: usize) -> Self {
        v
    }
}

/// A raw output pointer shared by threads that write provably disjoint ranges.
struct SharedOut<T>(*mut T);
// SAFETY: only used for disjoint writes (see `BearingOperator::fill`).
unsafe impl<T: Send> Send for SharedOut<T> {}
unsafe impl<T: Send> Sync for SharedOut<T> {}
impl<T> SharedOut<T> {
    /// # Safety
    /// `pos` must be inside the buffer and written by one thread only.
    unsafe fn at(&self, pos: usize) -> *mut T {
        unsafe { self.0.add(pos) }
    }
}

/// Out-edges of internal agent k are `offsets[k]..offsets[k + 1]` in `heads` (and in the
/// operator's `bearings`).
#[derive(Debug, Clone)]
pub(crate) struct Adjacency<I> {
    offsets: Vec<I>,
    heads: Vec<I>,
}

#[derive(Debug, Clone)]
enum Topology {
    Narrow(Adjacency<u32>),
    Wide(Adjacency<usize>),
}

/// How a sweep reads the vector L_B is applied to: y_j for every agent j (own and neighbours).
pub(crate) trait Gather: Sync {
    fn fixed<const D: usize>(&self, j: usize) -> [f64; D];
    /// [`Self::fixed`] without bounds checks.
    ///
    /// # Safety
    /// `(j + 1) * D` must not exceed [`Self::len`].
    unsafe fn fixed_unchecked<const D: usize>(&self, j: usize) -> [f64; D];
    fn dynamic(&self, j: usize, out: &mut [f64]);
    /// Length of the shortest vector read.
    fn len(&self) -> usize;
}

/// y_j = v_j.
pub(crate) struct Plain<'a>(pub &'a [f64]);

impl Gather for Plain<'_> {
    #[inline(always)]
    fn fixed<const D: usize>(&self, j: usize) -> [f64; D] {
        self.0[j * D..(j + 1) * D].try_into().unwrap()
    }
    #[inline(always)]
    unsafe fn fixed_unchecked<const D: usize>(&self, j: usize) -> [f64; D] {
        std::array::from_fn(|a| unsafe { *self.0.get_unchecked(j * D + a) })
    }
    fn dynamic(&self, j: usize, out: &mut [f64]) {
        let d = out.len();
        out.copy_from_slice(&self.0[j * d..(j + 1) * d]);
    }
    fn len(&self) -> usize {
        self.0.len()
    }
}

/// y_j = x_j + c k_j, formed on the fly (saves a pass that would write y out).
pub(crate) struct Axpy<'a> {
    pub x: &'a [f64],
    pub c: f64,
    pub k: &'a [f64],
}

impl Gather for Axpy<'_> {
    #[inline(always)]
    fn fixed<const D: usize>(&self, j: usize) -> [f64; D] {
        let x: &[f64; D] = self.x[j * D..(j + 1) * D].try_into().unwrap();
        let k: &[f64; D] = self.k[j * D..(j + 1) * D].try_into().unwrap();
        std::array::from_fn(|a| x[a] + self.c * k[a])
    }
    #[inline(always)]
    unsafe fn fixed_unchecked<const D: usize>(&self, j: usize) -> [f64; D] {
        std::array::from_fn(|a| unsafe { *self.x.get_unchecked(j * D + a) + self.c * *self.k.get_unchecked(j * D + a) })
    }
    fn dynamic(&self, j: usize, out: &mut [f64]) {
        let d = out.len();
        for a in 0..d {
            out[a] = self.x[j * d + a] + self.c * self.k[j * d + a];
        }
    }
    fn len(&self) -> usize {
        self.x.len().min(self.k.len())
    }
}

/// The bearing Laplacian L_B of a target formation, as an operator (no matrix is formed).
///
/// Vectors passed to the `*_internal` methods, the RK4 stages and [`Self::sweep`] are in the
/// operator's internal agent order ([`Self::to_internal`] / [`Self::to_user`] convert);
/// [`Self::apply`] and [`Self::bearing_error`] take the user's order.
#[derive(Debug, Clone)]
pub struct BearingOperator {
    n: usize,
    d: usize,
    topology: Topology,
    /// Unit bearings g*_ij row-major, in the same order as the heads.
    bearings: Vec<f64>,
    /// order[k] = the user's index of internal agent k (None: identity).
    order: Option<Vec<usize>>,
    ordering: AgentOrdering,
}

/// Bounds on L_B from its d x d blocks (block Gershgorin / Feingold–Varga): every eigenvalue
/// lambda satisfies |lambda - mu| <= deg_i for some agent i and some eigenvalue mu of the PSD
/// diagonal block D_i = sum_j P_ij, hence |lambda| <= ||D_i||_2 + deg_i. The same holds for the
/// block columns with in-degrees (L_B^T has the same spectrum).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaplacianBounds {
    /// max_i (||D_i||_2 + out-degree_i): bounds rho(L_B) and ||L_B||_1-like block sums.
    pub row_bound: f64,
    /// max_j (||D_j||_2 + in-degree_j).
    pub column_bound: f64,
    /// min(row_bound, column_bound) >= spectral radius of L_B.
    pub spectral_radius_bound: f64,
    /// sqrt(row_bound * column_bound) >= ||L_B||_2 (Schur test on the block norms).
    pub norm_bound: f64,
}

/// The Hilbert-curve index of a point with `bits`-bit integer coordinates (Skilling's
/// transpose algorithm: undo the excess work of the Gray-code walk axis by axis, Gray-encode,
/// then interleave the bits, most significant first). bits * coords.len() <= 64.
pub(crate) fn hilbert_index(coords: &mut [u64], bits: u32) -> u64 {
    let n = coords.len();
    if n == 0 || bits == 0 {
        return 0;
    }
    let top = 1u64 << (bits - 1);
    let mut q = top;
    while q > 1 {
        let p = q - 1;
        for i in 0..n {
            if coords[i] & q != 0 {
                coords[0] ^= p;
            } else {
                let t = (coords[0] ^ coords[i]) & p;
                coords[0] ^= t;
                coords[i] ^= t;
            }
        }
        q >>= 1;
    }
    for i in 1..n {
        coords[i] ^= coords[i - 1];
    }
    let mut t = 0u64;
    let mut q = top;
    while q > 1 {
        if coords[n - 1] & q != 0 {
            t ^= q - 1;
        }
        q >>= 1;
    }
    for c in coords.iter_mut() {
        *c ^= t;
    }
    let mut key = 0u64;
    for b in (0..bits).rev() {
        for c in coords.iter() {
            key = (key << 1) | ((c >> b) & 1);
        }
    }
    key
}

/// Agents sorted by the Hilbert index of their positions (ties by index).
fn hilbert_order(positions: &[f64], n: usize, d: usize) -> Vec<usize> {
    // Enough cells for ~16 per agent (more bits only cost time), at most 64 bits in the key.
    let wanted = (usize::BITS - n.max(1).leading_zeros()).div_ceil(d.max(1) as u32) + 2;
    let bits = wanted.min(64 / d.max(1) as u32).max(1);
    let (mut lo, mut hi) = (vec![f64::INFINITY; d], vec![f64::NEG_INFINITY; d]);
    for p in positions.chunks_exact(d) {
        for a in 0..d {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let cells = ((1u64 << bits) - 1) as f64;
    let mut keyed: Vec<(u64, usize)> = (0..n)
        .into_par_iter()
        .with_min_len(4096)
        .map(|i| {
            let mut q = [0u64; 64];
            for a in 0..d {
                let span = hi[a] - lo[a];
                if span > 0.0 {
                    q[a] = (((positions[i * d + a] - lo[a]) / span) * cells).clamp(0.0, cells) as u64;
                }
            }
            (hilbert_index(&mut q[..d], bits), i)
        })
        .collect();
    keyed.par_sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Reverse Cuthill–McKee order of the undirected graph underlying `edges` (every component).
fn rcm_order(n: usize, edges: &[[usize; 2]]) -> Vec<usize> {
    let mut degree = vec![0usize; n + 1];
    for &[i, j] in edges {
        degree[i] += 1;
        degree[j] += 1;
    }
    let mut start = vec![0usize; n + 1];
    for i in 0..n {
        start[i + 1] = start[i] + degree[i];
    }
    let mut fill = start.clone();
    let mut adj = vec![0usize; start[n]];
    for &[i, j] in edges {
        adj[fill[i]] = j;
        fill[i] += 1;
        adj[fill[j]] = i;
        fill[j] += 1;
    }
    let mut seeds: Vec<usize> = (0..n).collect();
    seeds.sort_by_key(|&i| (degree[i], i));
    let mut visited = vec![false; n];
    let mut order = Vec::with_capacity(n);
    let mut nbrs = Vec::new();
    for &s in &seeds {
        if visited[s] {
            continue;
        }
        visited[s] = true;
        let mut head = order.len();
        order.push(s);
        while head < order.len() {
            let v = order[head];
            head += 1;
            nbrs.clear();
            nbrs.extend(adj[start[v]..start[v + 1]].iter().copied().filter(|&w| !visited[w]));
            nbrs.sort_by_key(|&w| (degree[w], w));
            nbrs.dedup();
            for &w in &nbrs {
                visited[w] = true;
                order.push(w);
            }
        }
    }
    order.reverse();
    order
}

impl BearingOperator {
    /// The operator with the default agent ordering ([`AgentOrdering::Auto`]).
    pub fn new(f: &Formation) -> Self {
        Self::with_ordering(f, AgentOrdering::Auto)
    }

    pub fn with_ordering(f: &Formation, ordering: AgentOrdering) -> Self {
        let wide = f.n() >= u32::MAX as usize || f.m() >= u32::MAX as usize;
        Self::build(f, ordering, wide)
    }

    fn build(f: &Formation, ordering: AgentOrdering, wide: bool) -> Self {
        let (n, d) = (f.n(), f.d());
        let resolved = match ordering {
            AgentOrdering::Auto if n >= REORDER_MIN_AGENTS => AgentOrdering::ReverseCuthillMcKee,
            AgentOrdering::Auto => AgentOrdering::Identity,
            other => other,
        };
        let order = match resolved {
            AgentOrdering::Identity => None,
            // A 64-bit key has no bits per axis beyond 64 dimensions: order by the graph instead.
            AgentOrdering::Hilbert if d > 64 => Some(rcm_order(n, f.edges())),
            AgentOrdering::Hilbert => Some(hilbert_order(f.positions(), n, d)),
            AgentOrdering::ReverseCuthillMcKee => Some(rcm_order(n, f.edges())),
            AgentOrdering::Auto => unreachable!(),
        };
        let user_of = |k: usize| order.as_ref().map_or(k, |o| o[k]);
        let mut rank = Vec::new();
        if let Some(o) = &order {
            rank = vec![0usize; n];
            for (k, &i) in o.iter().enumerate() {
                rank[i] = k;
            }
        }
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0usize);
        for k in 0..n {
            offsets.push(offsets[k] + f.out_degree(user_of(k)));
        }
        let m = f.m();
        let mut bearings = vec![0.0f64; m * d];
        let topology = if wide {
            Topology::Wide(Self::fill(f, &offsets, &user_of, &rank, &mut bearings))
        } else {
            Topology::Narrow(Self::fill(f, &offsets, &user_of, &rank, &mut bearings))
        };
        BearingOperator {
            n,
            d,
            topology,
            bearings,
            order,
            ordering: resolved,
        }
    }

    /// The bearings as an array of d-vectors (D = d).
    #[inline(always)]
    fn bearings_fixed<const D: usize>(&self) -> &[[f64; D]] {
        let (chunks, rest) = self.bearings.as_chunks::<D>();
        debug_assert!(rest.is_empty());
        chunks
    }

    /// Heads and bearings of every internal agent's out-edges, sorted by internal head index
    /// (monotone gathers), filled in parallel by blocks of agents.
    fn fill<I: AgentIndex>(
        f: &Formation,
        offsets: &[usize],
        user_of: &(dyn Fn(usize) -> usize + Sync),
        rank: &[usize],
        bearings: &mut [f64],
    ) -> Adjacency<I> {
        let (n, d) = (f.n(), f.d());
        let mut heads = vec![I::from_usize(0); offsets[n]];
        assert_eq!(bearings.len(), d * offsets[n]);
        if !rank.is_empty() {
            // Renumbered: read the formation in its own order (sequential) and scatter each
            // agent's block to its internal place (one random write per agent instead of a
            // random read per array).
            let heads_out = SharedOut(heads.as_mut_ptr());
            let bearings_out = SharedOut(bearings.as_mut_ptr());
            (0..n).into_par_iter().with_min_len(1024).for_each_init(Vec::new, |scratch: &mut Vec<(usize, usize)>, i| {
                let k = rank[i];
                scratch.clear();
                scratch.extend(f.out_edges(i).iter().map(|&e| (rank[f.edges()[e][1]], e)));
                scratch.sort_unstable();
                assert_eq!(offsets[k] + scratch.len(), offsets[k + 1]);
                for (slot, &(head, e)) in scratch.iter().enumerate() {
                    let pos = offsets[k] + slot;
                    // SAFETY: rank is a permutation, so the ranges offsets[k]..offsets[k + 1]
                    // written by different i are disjoint, and they lie inside both buffers
                    // (offsets[n] = heads.len(), bearings.len() = d * heads.len(); asserted above).
                    unsafe {
                        *heads_out.at(pos) = I::from_usize(head);
                        std::ptr::copy_nonoverlapping(f.bearing(e).as_ptr(), bearings_out.at(pos * d), d);
                    }
                }
            });
            return Adjacency {
                offsets: offsets.iter().map(|&o| I::from_usize(o)).collect(),
                heads,
            };
        }
        let mut pieces = Vec::with_capacity(n.div_ceil(BLOCK));
        let (mut rest_h, mut rest_b) = (&mut heads[..], &mut bearings[..]);
        for first in (0..n).step_by(BLOCK) {
            let last = (first + BLOCK).min(n);
            let len = offsets[last] - offsets[first];
            let (h, tail_h) = std::mem::take(&mut rest_h).split_at_mut(len);
            let (b, tail_b) = std::mem::take(&mut rest_b).split_at_mut(len * d);
            rest_h = tail_h;
            rest_b = tail_b;
            pieces.push((first, last, h, b));
        }
        pieces.into_par_iter().for_each(|(first, last, h, b)| {
            let mut scratch: Vec<(usize, usize)> = Vec::new();
            let base = offsets[first];
            for k in first..last {
                scratch.clear();
                scratch.extend(f.out_edges(user_of(k)).iter().map(|&e| {
                    let head = f.edges()[e][1];
                    (if rank.is_empty() { head } else { rank[head] }, e)
                }));
                // Out-edges come sorted by head in the user's numbering: only a renumbering
                // needs a sort.
                if !rank.is_empty() {
                    scratch.sort_unstable();
                }
                for (slot, &(head, e)) in scratch.iter().enumerate() {
                    let pos = offsets[k] + slot - base;
                    h[pos] = I::from_usize(head);
                    b[pos * d..(pos + 1) * d].copy_from_slice(f.bearing(e));
                }
            }
        });
        Adjacency {
            offsets: offsets.iter().map(|&o| I::from_usize(o)).collect(),
            heads,
        }
    }

    pub fn n(&self) -> usize {
        self.n
    }
    pub fn d(&self) -> usize {
        self.d
    }
    pub fn m(&self) -> usize {
        self.bearings.len() / self.d.max(1)
    }
    /// The ordering in use (Auto resolved).
    pub fn ordering(&self) -> AgentOrdering {
        self.ordering
    }
    /// Bytes of stored edge data per edge and per agent (index width + bearings): for the
    /// traffic model of the benchmarks.
    pub fn index_bytes(&self) -> usize {
        match self.topology {
            Topology::Narrow(_) => 4,
            Topology::Wide(_) => 8,
        }
    }

    /// A user-ordered vector (n x d row-major) in internal order.
    pub fn to_internal(&self, user: &[f64]) -> Vec<f64> {
        let d = self.d;
        match &self.order {
            None => user.to_vec(),
            Some(o) => {
                let mut out = vec![0.0; user.len()];
                out.par_chunks_mut(d)
                    .with_min_len(4096)
                    .zip(o.par_iter())
                    .for_each(|(row, &i)| row.copy_from_slice(&user[i * d..(i + 1) * d]));
                out
            }
        }
    }

    /// An internal-ordered vector written into `user` in the user's agent order.
    pub fn to_user_into(&self, internal: &[f64], user: &mut [f64]) {
        let d = self.d;
        match &self.order {
            None => user.copy_from_slice(internal),
            Some(o) => {
                for (k, &i) in o.iter().enumerate() {
                    user[i * d..(i + 1) * d].copy_from_slice(&internal[k * d..(k + 1) * d]);
                }
            }
        }
    }

    pub fn to_user(&self, internal: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; internal.len()];
        self.to_user_into(internal, &mut out);
        out
    }

    fn parallel(&self) -> bool {
        (self.m() + self.n) * self.d >= PARALLEL_WORK
    }

    /// One pass over the edge data: for every internal agent i, acc = (L_B y)_i with y read
    /// through `input`, then `epilogue(i, acc, a_i, b_i)` writes the agent's d-blocks of `out_a`
    /// (and `out_b`, unless empty) and returns three numbers that are summed over the agents
    /// (per block of agents, then over the blocks in order: deterministic).
    pub(crate) fn sweep<G, E>(&self, input: &G, out_a: &mut [f64], out_b: &mut [f64], epilogue: E) -> [f64; 3]
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        self.sweep_impl(input, out_a, out_b, &epilogue, self.parallel(), false)
    }

    fn sweep_impl<G, E>(
        &self,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
        parallel: bool,
        force_dynamic: bool,
    ) -> [f64; 3]
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        // Real checks: the fixed-size kernel's unchecked gathers rely on them.
        let len = self.n * self.d;
        assert!(out_a.len() == len && (out_b.is_empty() || out_b.len() == len) && input.len() >= len);
        match &self.topology {
            Topology::Narrow(adj) => self.sweep_on(adj, input, out_a, out_b, epilogue, parallel, force_dynamic),
            Topology::Wide(adj) => self.sweep_on(adj, input, out_a, out_b, epilogue, parallel, force_dynamic),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn sweep_on<I: AgentIndex, G, E>(
        &self,
        adj: &Adjacency<I>,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
        parallel: bool,
        force_dynamic: bool,
    ) -> [f64; 3]
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        match (self.d, force_dynamic) {
            (2, false) => self.blocks(out_a, out_b, parallel, |first, a, b| {
                self.block_fixed::<2, I, G, E>(adj, input, first, a, b, epilogue)
            }),
            (3, false) => self.blocks(out_a, out_b, parallel, |first, a, b| {
                self.block_fixed::<3, I, G, E>(adj, input, first, a, b, epilogue)
            }),
            _ => self.blocks(out_a, out_b, parallel, |first, a, b| {
                self.block_dynamic(adj, input, first, a, b, epilogue)
            }),
        }
    }

    /// Splits the outputs into blocks of BLOCK agents and sums the blocks' results in order.
    fn blocks<F>(&self, out_a: &mut [f64], out_b: &mut [f64], parallel: bool, f: F) -> [f64; 3]
    where
        F: Fn(usize, &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let len = BLOCK * self.d.max(1);
        let partial: Vec<[f64; 3]> = match (parallel, out_b.is_empty()) {
            (true, true) => out_a
                .par_chunks_mut(len)
                .enumerate()
                .map(|(k, a)| f(k * BLOCK, a, &mut []))
                .collect(),
            (true, false) => out_a
                .par_chunks_mut(len)
                .zip(out_b.par_chunks_mut(len))
                .enumerate()
                .map(|(k, (a, b))| f(k * BLOCK, a, b))
                .collect(),
            (false, true) => out_a.chunks_mut(len).enumerate().map(|(k, a)| f(k * BLOCK, a, &mut [])).collect(),
            (false, false) => out_a
                .chunks_mut(len)
                .zip(out_b.chunks_mut(len))
                .enumerate()
                .map(|(k, (a, b))| f(k * BLOCK, a, b))
                .collect(),
        };
        partial.iter().fold([0.0; 3], |s, p| [s[0] + p[0], s[1] + p[1], s[2] + p[2]])
    }

    #[inline(always)]
    fn block_fixed<const D: usize, I: AgentIndex, G: Gather, E>(
        &self,
        adj: &Adjacency<I>,
        input: &G,
        first: usize,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
    ) -> [f64; 3]
    where
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let mut sums = [0.0f64; 3];
        let with_b = !out_b.is_empty();
        for (local, a_i) in out_a.chunks_exact_mut(D).enumerate() {
            let i = first + local;
            let yi = input.fixed::<D>(i);
            let mut acc = [0.0f64; D];
            let (lo, hi) = (adj.offsets[i].get(), adj.offsets[i + 1].get());
            let bearings: &[[f64; D]] = self.bearings_fixed::<D>();
            for (g, head) in bearings[lo..hi].iter().zip(&adj.heads[lo..hi]) {
                // SAFETY: every head is < n (set in `fill` from validated edges) and
                // `sweep_impl` asserted input.len() >= n * D.
                let yj = unsafe { input.fixed_unchecked::<D>(head.get()) };
                // P_g (y_i - y_j) = diff - g (g . diff)
                let mut diff = [0.0f64; D];
                let mut dot = 0.0;
                for a in 0..D {
                    diff[a] = yi[a] - yj[a];
                    dot += g[a] * diff[a];
                }
                for a in 0..D {
                    acc[a] += diff[a] - g[a] * dot;
                }
            }
            let b_i: &mut [f64] = if with_b { &mut out_b[local * D..(local + 1) * D] } else { &mut [] };
            let r = epilogue(i, &acc, a_i, b_i);
            sums[0] += r[0];
            sums[1] += r[1];
            sums[2] += r[2];
        }
        sums
    }

    fn block_dynamic<I: AgentIndex, G: Gather, E>(
        &self,
        adj: &Adjacency<I>,
        input: &G,
        first: usize,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
    ) -> [f64; 3]
    where
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let d = self.d;
        let mut sums = [0.0f64; 3];
        if d == 0 {
            return sums;
        }
        let (mut yi, mut yj, mut acc) = (vec![0.0; d], vec![0.0; d], vec![0.0; d]);
        let with_b = !out_b.is_empty();
        for (local, a_i) in out_a.chunks_exact_mut(d).enumerate() {
            let i = first + local;
            input.dynamic(i, &mut yi);
            acc.iter_mut().for_each(|v| *v = 0.0);
            for e in adj.offsets[i].get()..adj.offsets[i + 1].get() {
                input.dynamic(adj.heads[e].get(), &mut yj);
                let g = &self.bearings[e * d..(e + 1) * d];
                let dot: f64 = (0..d).map(|a| g[a] * (yi[a] - yj[a])).sum();
                for a in 0..d {
                    acc[a] += (yi[a] - yj[a]) - g[a] * dot;
                }
            }
            let b_i: &mut [f64] = if with_b { &mut out_b[local * d..(local + 1) * d] } else { &mut [] };
            let r = epilogue(i, &acc, a_i, b_i);
            sums[0] += r[0];
            sums[1] += r[1];
            sums[2] += r[2];
        }
        sums
    }

    /// out = L_B x, both in internal order. Returns ||L_B x||_2^2.
    pub fn apply_internal(&self, x: &[f64], out: &mut [f64]) -> f64 {
        debug_assert_eq!(x.len(), self.n * self.d);
        self.sweep(&Plain(x), out, &mut [], |_, acc, o, _| {
            o.copy_from_slice(acc);
            [acc.iter().map(|v| v * v).sum(), 0.0, 0.0]
        })[0]
    }

    /// out = L_B x in the user's agent order. Returns ||L_B x||_2^2.
    pub fn apply(&self, x: &[f64], out: &mut [f64]) -> f64 {
        if self.order.is_none() {
            return self.apply_internal(x, out);
        }
        let xi = self.to_internal(x);
        let mut o = vec![0.0; xi.len()];
        let sq = self.apply_internal(&xi, &mut o);
        self.to_user_into(&o, out);
        sq
    }

    /// out = x - c L_B y (one Horner stage), internal order. Returns ||L_B y||_2^2.
    pub fn stage(&self, x: &[f64], y: &[f64], c: f64, out: &mut [f64]) -> f64 {
        self.sweep(&Plain(y), out, &mut [], |i, acc, o, _| {
            // d from acc's length: a compile-time constant once inlined into the fixed-size kernel.
            let d = acc.len();
            let xi = &x[i * d..(i + 1) * d];
            let mut sq = 0.0;
            for a in 0..d {
                o[a] = xi[a] - c * acc[a];
                sq += acc[a] * acc[a];
            }
            [sq, 0.0, 0.0]
        })[0]
    }

    /// First Horner stage ya = x - (h/4) L_B x; returns ||L_B x||_2, the control norm ||pdot||
    /// at x, free of charge. x is untouched, so a caller may stop here.
    pub fn rk4_first_stage(&self, h: f64, x: &[f64], ya: &mut [f64]) -> f64 {
        self.stage(x, x, h / 4.0, ya).sqrt()
    }

    /// Remaining Horner stages after [`Self::rk4_first_stage`]: x <- R(-h L_B) x.
    pub fn rk4_finish_step(&self, h: f64, x: &mut Vec<f64>, ya: &mut [f64], yb: &mut Vec<f64>) {
        self.stage(x, ya, h / 3.0, yb);
        self.stage(x, yb, h / 2.0, ya);
        self.stage(x, ya, h, yb);
        std::mem::swap(x, yb);
    }

    /// One RK4 step x <- R(-h L_B) x, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, in Horner form with
    /// work vectors `ya`, `yb` (internal order). Returns ||L_B x|| at the start of the step.
    pub fn rk4_step(&self, h: f64, x: &mut Vec<f64>, ya: &mut [f64], yb: &mut Vec<f64>) -> f64 {
        let lx = self.rk4_first_stage(h, x, ya);
        self.rk4_finish_step(h, x, ya, yb);
        lx
    }

    /// The bearing error of Figs. 6(d)/7(d), sum over edges of |P_{g*_ij}(p_i - p_j)|, for p in
    /// internal order.
    pub fn bearing_error_internal(&self, p: &[f64]) -> f64 {
        match &self.topology {
            Topology::Narrow(adj) => self.bearing_error_on(adj, p),
            Topology::Wide(adj) => self.bearing_error_on(adj, p),
        }
    }

    /// The bearing error for p in the user's order.
    pub fn bearing_error(&self, p: &[f64]) -> f64 {
        if self.order.is_none() {
            self.bearing_error_internal(p)
        } else {
            self.bearing_error_internal(&self.to_internal(p))
        }
    }

    fn bearing_error_on<I: AgentIndex>(&self, adj: &Adjacency<I>, p: &[f64]) -> f64 {
        let d = self.d;
        let block = |k: usize| -> f64 {
            let mut tmp = vec![0.0f64; d];
            let mut s = 0.0;
            for i in k * BLOCK..((k + 1) * BLOCK).min(self.n) {
                for e in adj.offsets[i].get()..adj.offsets[i + 1].get() {
                    let j = adj.heads[e].get();
                    let g = &self.bearings[e * d..(e + 1) * d];
                    let dot: f64 = (0..d).map(|a| g[a] * (p[i * d + a] - p[j * d + a])).sum();
                    for a in 0..d {
                        tmp[a] = (p[i * d + a] - p[j * d + a]) - g[a] * dot;
                    }
                    s += euclidean_norm(&tmp);
                }
            }
            s
        };
        let blocks = self.n.div_ceil(BLOCK);
        let partial: Vec<f64> = if self.parallel() {
            (0..blocks).into_par_iter().map(block).collect()
        } else {
            (0..blocks).map(block).collect()
        };
        partial.iter().sum()
    }

    /// Block-Gershgorin bounds on the spectrum and norm of L_B (see [`LaplacianBounds`]).
    pub fn bounds(&self) -> LaplacianBounds {
        match &self.topology {
            Topology::Narrow(adj) => self.bounds_on(adj),
            Topology::Wide(adj) => self.bounds_on(adj),
        }
    }

    fn bounds_on<I: AgentIndex>(&self, adj: &Adjacency<I>) -> LaplacianBounds {
        let (n, d) = (self.n, self.d);
        let mut in_degree = vec![0usize; n];
        for &j in &adj.heads {
            in_degree[j.get()] += 1;
        }
        let degree = |i: usize| adj.offsets[i + 1].get() - adj.offsets[i].get();
        let block_norm = |i: usize| -> f64 {
            let deg = degree(i);
            if deg == 0 {
                return 0.0;
            }
            // D_i = deg I - sum g g^T is symmetric PSD: its 2-norm is deg - lambda_min(G),
            // G = sum_j g_j g_j^T (Gram of the out-bearings).
            let range = adj.offsets[i].get()..adj.offsets[i + 1].get();
            let lambda_min = match d {
                2 => {
                    // Closed form: lambda_min = (a + c)/2 - hypot((a - c)/2, b). Its absolute error
                    // is O(eps deg), far below the nudge below since ||D_i|| >= deg / 2 for d = 2.
                    let (mut a, mut b, mut c) = (0.0f64, 0.0f64, 0.0f64);
                    for e in range {
                        let g = &self.bearings[e * 2..e * 2 + 2];
                        a += g[0] * g[0];
                        b += g[0] * g[1];
                        c += g[1] * g[1];
                    }
                    0.5 * (a + c) - (0.5 * (a - c)).hypot(b)
                }
                3 => {
                    let mut gram = Matrix3::<f64>::zeros();
                    for e in range {
                        let g = nalgebra::Vector3::from_column_slice(&self.bearings[e * 3..e * 3 + 3]);
                        gram += g * g.transpose();
                    }
                    gram.symmetric_eigenvalues().min()
                }
                _ => {
                    let mut gram = DMatrix::<f64>::zeros(d, d);
                    for e in range {
                        let g = &self.bearings[e * d..(e + 1) * d];
                        for a in 0..d {
                            for b in 0..d {
                                gram[(a, b)] += g[a] * g[b];
                            }
                        }
                    }
                    gram.symmetric_eigenvalues().iter().copied().fold(f64::INFINITY, f64::min)
                }
            };
            // Rounding can push lambda_min a hair below 0; the norm can never exceed deg.
            let norm = (deg as f64 - lambda_min.max(0.0)).clamp(0.0, deg as f64);
            // A relative nudge keeps the bound a bound despite the O(eps) eigenvalue error.
            (norm * (1.0 + 1e-12) + 1e-15).min(deg as f64)
        };
        let (row_bound, column_bound) = (0..n)
            .into_par_iter()
            .with_min_len(4096)
            .map(|i| {
                let norm = block_norm(i);
                (norm + degree(i) as f64, norm + in_degree[i] as f64)
            })
            .reduce(|| (0.0, 0.0), |a, b| (a.0.max(b.0), a.1.max(b.1)));
        LaplacianBounds {
            row_bound,
            column_bound,
            spectral_radius_bound: row_bound.min(column_bound),
            norm_bound: (row_bound * column_bound).sqrt(),
        }
    }
}

pub fn rk4_amplification(re: f64, im: f64) -> f64 {
    // Horner in complex arithmetic.
    let coeffs = [1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0];
    let (mut a, mut b) = (0.0f64, 0.0f64);
    for c in coeffs {
        let (na, nb) = (a * re - b * im + c, a * im + b * re);
        a = na;
        b = nb;
    }
    a.hypot(b)
}

/// sum_{k >= 5} x^k / k!, the remainder of exp after RK4's Taylor polynomial (x >= 0), without
/// cancellation.
pub fn rk4_remainder(x: f64) -> f64 {
    let mut term = x.powi(5) / 120.0;
    let mut sum = 0.0;
    let mut k = 5.0;
    while term > sum * 1e-17 && term > 0.0 && sum.is_finite() {
        sum += term;
        k += 1.0;
        term *= x / k;
    }
    sum
}

/// The step a simulation uses and what it guarantees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepChoice {
    pub dt: f64,
    pub steps: usize,
    /// RK4_HALF_DISK_RADIUS / spectral_radius_bound: every larger step is rejected.
    pub max_stable_dt: f64,
    /// Largest step meeting `rtol` by the a-priori bound (infinite when L_B = 0).
    pub accuracy_dt: f64,
    pub rtol: f64,
    /// A-priori bound on ||p_N - p(t_end)|| / ||p0||: steps * rk4_remainder(dt * norm_bound).
    /// It follows from e_N = sum_k R^(N-1-k) (R - E) E^k p0 with E = exp(-dt L_B) and
    /// ||R - E|| <= rk4_remainder(dt ||L_B||), and is rigorous when ||R^j|| and ||E^k|| <= 1, which
    /// holds for undirected formations (symmetric PSD L_B with dt <= max_stable_dt). For directed
    /// formations it is an estimate: it may be exceeded by the transient growth factor
    /// sup_t ||exp(-t L_B)||.
    pub error_bound: f64,
    pub bounds: LaplacianBounds,
}

/// Chooses the RK4 step for a run of length `t_end` (see [`StepChoice`]). With `dt = Some(h)`,
/// h must be positive and at most `max_stable_dt` (else the error names the largest safe step);
/// the run then takes N = ceil(t_end / h) equal steps of t_end / N <= h, so it ends exactly at t_end.
pub fn choose_step(op: &BearingOperator, t_end: f64, dt: Option<f64>, rtol: f64) -> Result<StepChoice> {
    if !(t_end.is_finite() && t_end > 0.0) {
        return Err(BearingError::invalid(format!(
            "t_end must be finite and > 0; got {t_end}"
        )));
    }
    if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
        return Err(BearingError::invalid(format!("rtol must be in (0, 1); got {rtol}")));
    }
    let bounds = op.bounds();
    let rho = bounds.spectral_radius_bound;
    let nu = bounds.norm_bound;
    let max_stable_dt = if rho > 0.0 {
        RK4_HALF_DISK_RADIUS / rho
    } else {
        f64::INFINITY
    };
    // Accuracy: the smallest N with N * remainder((t_end / N) nu) <= rtol. The left side
    // decreases in N, so bisect on N (in floating point, N up to 2^53).
    let accuracy_dt = if nu > 0.0 {
        let total = |steps: f64| steps * rk4_remainder(t_end / steps * nu);
        let (mut lo, mut hi) = (1.0f64, 1.0f64);
        while total(hi) > rtol && hi < 9.0e15 {
            hi *= 2.0;
        }
        while hi - lo > 1.0 {
            let mid = ((lo + hi) / 2.0).floor();
            if total(mid) > rtol {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let steps = if total(lo) <= rtol { lo } else { hi };
        t_end / steps
    } else {
        f64::INFINITY
    };
    let requested = match dt {
        None => accuracy_dt.min(max_stable_dt).min(t_end),
        Some(h) => {
            if !(h.is_finite() && h > 0.0) {
                return Err(BearingError::invalid(format!("dt must be finite and > 0; got {h}")));
            }
            if h > max_stable_dt {
                return Err(BearingError::invalid(format!(
                    "dt = {h} is too large for RK4 on this formation: the largest safe step is {max_stable_dt:.6e} \
                     (= {RK4_HALF_DISK_RADIUS} / {rho:.6e}, the stability half-disk radius over the \
                     Gershgorin bound on the spectral radius of L_B)"
                )));
            }
            h
        }
    };
    let steps_f = (t_end / requested * (1.0 - 1e-14)).ceil().max(1.0);
    if steps_f > 1e15 {
        return Err(BearingError::invalid(format!(
            "t_end / dt = {steps_f:.3e} steps is more than this integrator runs; use a larger dt or a shorter t_end"
        )));
    }
    let steps = steps_f as usize;
    let dt = t_end / steps as f64;
    let error_bound = steps as f64 * rk4_remainder(dt * nu);
    Ok(StepChoice {
        dt,
        steps,
        max_stable_dt,
        accuracy_dt,
        rtol,
        error_bound,
        bounds,
    })
}

/// What a simulation records, and when it stops.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    pub t_end: f64,
    pub dt: Option<f64>,
    pub rtol: f64,
    /// Record every k-th step (k >= 1); t = 0 and the last step are always recorded.
    pub record_every: usize,
    /// false: record only t, control_norm and bearing_error (memory O(records) instead of
    /// O(records * n * d)).
    pub record_positions: bool,
    /// Stop as soon as ||L_B p(t)|| <= this (checked every step).
    pub control_tol: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    EndTime,
    Converged,
    /// The state overflowed (possible only when L_B has eigenvalues with negative real part).
    Diverged,
    /// The adaptive step fell below 16 eps |t| without meeting the tolerance (the solution is
    /// blowing up, or rtol/atol ask for more than double precision gives).
    StepSizeUnderflow,
}

impl StopReason {
    pub fn as_str(&self) -> &'static str {
        match self {
            StopReason::EndTime => "t_end",
            StopReason::Converged => "converged",
            StopReason::Diverged => "diverged",
            StopReason::StepSizeUnderflow => "step_size_underflow",
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Records {
    pub t: Vec<f64>,
    pub steps: Vec<usize>,
    /// (records, n, d) row-major, empty unless positions are recorded.
    pub positions: Vec<f64>,
    pub control_norm: Vec<f64>,
    pub bearing_error: Vec<f64>,
}

impl Records {
    /// Appends one record; `positions` in the user's agent order.
    pub fn push(&mut self, t: f64, step: usize, control_norm: f64, bearing_error: f64, positions: Option<&[f64]>) {
        self.t.push(t);
        self.steps.push(step);
        self.control_norm.push(control_norm);
        self.bearing_error.push(bearing_error);
        if let Some(p) = positions {
            self.positions.extend_from_slice(p);
        }
    }
}

/// A resumable RK4 run: [`Simulator::advance`] integrates in chunks, so a caller can report
/// progress or stop between chunks; the records so far stay valid at every point.
#[derive(Debug, Clone)]
pub struct Simulator {
    op: BearingOperator,
    /// The state in the operator's internal agent order.
    x: Vec<f64>,
    /// x in the user's order, made on demand (reset whenever x changes).
    user_state: OnceLock<Vec<f64>>,
    ya: Vec<f64>,
    yb: Vec<f64>,
    choice: StepChoice,
    options: SimOptions,
    step: usize,
    last_recorded: Option<usize>,
    stop: Option<StopReason>,
    records: Records,
}

impl Simulator {
    pub fn new(target: &Formation, p0: &[f64], options: SimOptions) -> Result<Self> {
        Self::with_ordering(target, p0, options, AgentOrdering::Auto)
    }

    /// [`Self::new`] with an explicit internal agent ordering (results differ only by rounding).
    pub fn with_ordering(target: &Formation, p0: &[f64], options: SimOptions, ordering: AgentOrdering) -> Result<Self> {
        target.check_configuration(p0, "p0 (initial configuration)")?;
        if options.record_every == 0 {
            return Err(BearingError::invalid("record_every must be >= 1"));
        }
        if let Some(tol) = options.control_tol {
            if !(tol.is_finite() && tol >= 0.0) {
                return Err(BearingError::invalid(format!(
                    "control_tol must be finite and >= 0; got {tol}"
                )));
            }
        }
        let op = BearingOperator::with_ordering(target, ordering);
        let choice = choose_step(&op, options.t_end, options.dt, options.rtol)?;
        let len = p0.len();
        let x = op.to_internal(p0);
        let mut sim = Simulator {
            op,
            x,
            user_state: OnceLock::new(),
            ya: vec![0.0; len],
            yb: vec![0.0; len],
            choice,
            options,
            step: 0,
            last_recorded: None,
            stop: None,
            records: Records::default(),
        };
        sim.record(None);
        Ok(sim)
    }

    pub fn choice(&self) -> &StepChoice {
        &self.choice
    }
    pub fn step(&self) -> usize {
        self.step
    }
    pub fn time(&self) -> f64 {
        self.time_of(self.step)
    }
    fn time_of(&self, step: usize) -> f64 {
        if step == self.choice.steps {
            self.options.t_end
        } else {
            step as f64 * self.choice.dt
        }
    }
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.stop
    }
    pub fn finished(&self) -> bool {
        self.stop.is_some()
    }
    /// The current state in the user's agent order.
    pub fn state(&self) -> &[f64] {
        if self.op.ordering() == AgentOrdering::Identity {
            return &self.x;
        }
        self.user_state.get_or_init(|| self.op.to_user(&self.x))
    }
    pub fn records(&self) -> &Records {
        &self.records
    }
    pub fn into_records(self) -> Records {
        self.records
    }
    pub fn operator(&self) -> &BearingOperator {
        &self.op
    }

    /// Records the current state (once per step index). `control_norm` may be passed when known.
    fn record(&mut self, control_norm: Option<f64>) {
        if self.last_recorded == Some(self.step) {
            return;
        }
        let cn = match control_norm {
            Some(c) => c,
            None => self.op.apply_internal(&self.x, &mut self.ya).sqrt(),
        };
        let be = self.op.bearing_error_internal(&self.x);
        let t = self.time();
        // Field-level borrows (not self.state()) so that the records can be pushed to.
        let (op, x, cache) = (&self.op, &self.x, &self.user_state);
        let positions = self.options.record_positions.then(|| -> &[f64] {
            if op.ordering() == AgentOrdering::Identity {
                x
            } else {
                cache.get_or_init(|| op.to_user(x))
            }
        });
        self.records.push(t, self.step, cn, be, positions);
        self.last_recorded = Some(self.step);
    }

    /// Makes sure the current state is the last record (for a run cut short from outside).
    pub fn record_current(&mut self) {
        self.record(None);
    }

    /// Integrates up to `max_steps` more steps, or until `budget` of wall time has passed
    /// (checked every 64 steps). Returns true when the run is finished.
    pub fn advance(&mut self, max_steps: usize, budget: Option<Duration>) -> bool {
        let start = Instant::now();
        let mut done = 0usize;
        while self.stop.is_none() && done < max_steps {
            if self.step >= self.choice.steps {
                self.stop = Some(StopReason::EndTime);
                self.record(None);
                break;
            }
            let h = self.choice.dt;
            let control_norm = self.op.rk4_first_stage(h, &self.x, &mut self.ya);
            if !control_norm.is_finite() {
                // Only reachable when L_B has eigenvalues with negative real part.
                self.stop = Some(StopReason::Diverged);
                break;
            }
            if let Some(tol) = self.options.control_tol {
                if control_norm <= tol {
                    self.stop = Some(StopReason::Converged);
                    self.record(Some(control_norm));
                    break;
                }
            }
            self.op.rk4_finish_step(h, &mut self.x, &mut self.ya, &mut self.yb);
            self.user_state = OnceLock::new();
            self.step += 1;
            done += 1;
            if self.step % self.options.record_every == 0 || self.step == self.choice.steps {
                self.record(None);
            }
            if self.step == self.choice.steps {
                self.stop = Some(StopReason::EndTime);
                break;
            }
            if done % 64 == 0 {
                if let Some(b) = budget {
                    if start.elapsed() >= b {
                        break;
                    }
                }
            }
        }
        self.stop.is_some()
    }

    /// Runs to the end, calling `progress(step, total_steps)` between chunks of `chunk` steps;
    /// `progress` returning false stops the run early (records so far kept).
    pub fn run(&mut self, chunk: usize, mut progress: impl FnMut(usize, usize) -> bool) -> Option<StopReason> {
        let chunk = chunk.max(1);
        while !self.advance(chunk, None) {
            if !progress(self.step, self.choice.steps) {
                self.record_current();
                return None;
            }
        }
        progress(self.step, self.choice.steps);
        self.stop
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::analysis::csr_to_dense;
    use crate::assembly::bearing_laplacian;
    use faer::Mat;

    /// Deterministic pseudo-random numbers in [-1, 1) (tests only; no rand dependency).
    pub(crate) struct Lcg(pub u64);
    impl Lcg {
        pub(crate) fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    pub(crate) fn square() -> Vec<f64> {
        vec![-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0]
    }
    pub(crate) fn fig4a() -> Formation {
        Formation::new(square(), 2, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]).unwrap()
    }
    pub(crate) fn fig5a() -> Formation {
        Formation::new(square(), 2, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]).unwrap()
    }

    /// Random formation: n agents in R^d, each ordered pair an edge with probability `density`
    /// (both directions when `undirected`).
    pub(crate) fn random_formation(rng: &mut Lcg, n: usize, d: usize, density: f64, undirected: bool) -> Formation {
        let p: Vec<f64> = (0..n * d).map(|_| 2.0 * rng.next()).collect();
        let mut edges = vec![];
        for i in 0..n {
            for j in 0..n {
                if i == j || (undirected && j < i) {
                    continue;
                }
                if (rng.next() + 1.0) / 2.0 < density {
                    edges.extend_from_slice(&[i as i64, j as i64]);
                }
            }
        }
        if undirected {
            Formation::new_undirected(p, d, &edges).unwrap()
        } else {
            Formation::new(p, d, &edges).unwrap()
        }
    }

    /// exp(a) by scaling and squaring with a degree-30 Taylor polynomial (tests only; accurate to
    /// ~1e-15 relative for the small matrices used here).
    pub(crate) fn expm(a: &Mat<f64>) -> Mat<f64> {
        let n = a.nrows();
        let norm1 = (0..n)
            .map(|c| (0..n).map(|r| a[(r, c)].abs()).sum::<f64>())
            .fold(0.0, f64::max);
        let mut s = 0;
        while norm1 / 2f64.powi(s) > 0.25 {
            s += 1;
        }
        let scaled = a * faer::Scale(1.0 / 2f64.powi(s));
        let mut result = Mat::<f64>::identity(n, n);
        let mut term = Mat::<f64>::identity(n, n);
        for k in 1..=30 {
            term = &term * &scaled * faer::Scale(1.0 / k as f64);
            result = &result + &term;
        }
        for _ in 0..s {
            result = &result * &result;
        }
        result
    }

    pub(crate) fn exact_solution(f: &Formation, p0: &[f64], t: f64) -> Vec<f64> {
        let l = csr_to_dense(&bearing_laplacian(f)).unwrap();
        let e = expm(&(&l * faer::Scale(-t)));
        let x = Mat::from_fn(p0.len(), 1, |r, _| p0[r]);
        let y = &e * &x;
        (0..p0.len()).map(|r| y[(r, 0)]).collect()
    }

    fn dist(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
    }
    fn norm(a: &[f64]) -> f64 {
        a.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    fn options(t_end: f64, dt: Option<f64>) -> SimOptions {
        SimOptions {
            t_end,
            dt,
            rtol: DEFAULT_SIM_RTOL,
            record_every: 1,
            record_positions: true,
            control_tol: None,
        }
    }

    pub(crate) fn run_to_end(f: &Formation, p0: &[f64], opts: SimOptions) -> Simulator {
        let mut sim = Simulator::new(f, p0, opts).unwrap();
        while !sim.advance(usize::MAX, None) {}
        sim
    }

    #[test]
    fn matrix_free_apply_matches_assembled_laplacian() {
        let mut rng = Lcg(7);
        for (n, d, undirected) in [(6, 2, false), (7, 3, true), (5, 4, false), (4, 17, false)] {
            let f = random_formation(&mut rng, n, d, 0.5, undirected);
            let op = BearingOperator::new(&f);
            let x: Vec<f64> = (0..n * d).map(|_| rng.next()).collect();
            let mut out = vec![0.0; n * d];
            let sq = op.apply(&x, &mut out);
            let expected = bearing_laplacian(&f).matvec(&x);
            assert!(dist(&out, &expected) < 1e-13 * (1.0 + norm(&expected)));
            assert!((sq.sqrt() - norm(&expected)).abs() < 1e-13 * (1.0 + norm(&expected)));
            // The bearing error agrees with the formation's own per-edge computation.
            let reference = f.projected_edge_errors(&x).unwrap();
            assert!((op.bearing_error(&x) - reference.iter().sum::<f64>()).abs() < 1e-12);
        }
    }

    /// A ring with chords (n agents in R^d, edges i -> i+1, i+7), large enough for the parallel
    /// path and for reordering; positions random so the user's order has no locality.
    pub(crate) fn ring_with_chords(rng: &mut Lcg, n: usize, d: usize) -> Formation {
        let p: Vec<f64> = (0..n * d).map(|_| rng.next()).collect();
        let mut edges = vec![];
        for i in 0..n {
            for s in [1, 7] {
                edges.extend_from_slice(&[i as i64, ((i + s) % n) as i64]);
            }
        }
        Formation::new(p, d, &edges).unwrap()
    }

    #[test]
    fn parallel_and_serial_paths_agree_bitwise() {
        let mut rng = Lcg(3);
        let n = 5000;
        let f = ring_with_chords(&mut rng, n, 3);
        let op = BearingOperator::new(&f);
        assert!(op.parallel());
        let x: Vec<f64> = (0..n * 3).map(|_| rng.next()).collect();
        let run = |parallel: bool| {
            let mut out = vec![0.0; n * 3];
            let s = op.sweep_impl(
                &Plain(&x),
                &mut out,
                &mut [],
                &|_, acc: &[f64], o: &mut [f64], _: &mut [f64]| {
                    o.copy_from_slice(acc);
                    [acc.iter().map(|v| v * v).sum(), 1.0, 2.0]
                },
                parallel,
                false,
            );
            (out, s)
        };
        let (par, s_par) = run(true);
        let (ser, s_ser) = run(false);
        assert_eq!(par, ser, "each agent's row is computed by one thread");
        assert_eq!(s_par, s_ser, "block sums are added in block order");
        assert_eq!(s_par[1], n as f64);
    }

    #[test]
    fn fixed_size_and_dynamic_rows_agree() {
        let mut rng = Lcg(17);
        for d in [2, 3] {
            let f = random_formation(&mut rng, 7, d, 0.5, false);
            let op = BearingOperator::new(&f);
            let x: Vec<f64> = (0..7 * d).map(|_| rng.next()).collect();
            let k: Vec<f64> = (0..7 * d).map(|_| rng.next()).collect();
            let epi = |i: usize, acc: &[f64], o: &mut [f64], b: &mut [f64]| {
                o.copy_from_slice(acc);
                b.iter_mut().zip(acc).for_each(|(v, a)| *v = a + i as f64);
                [acc[0], acc[d - 1], 0.0]
            };
            let axpy = Axpy { x: &x, c: 0.3, k: &k };
            let (mut a1, mut b1, mut a2, mut b2) = (vec![0.0; 7 * d], vec![0.0; 7 * d], vec![0.0; 7 * d], vec![0.0; 7 * d]);
            let s1 = op.sweep_impl(&axpy, &mut a1, &mut b1, &epi, false, false);
            let s2 = op.sweep_impl(&axpy, &mut a2, &mut b2, &epi, false, true);
            assert!(dist(&a1, &a2) < 1e-15 && dist(&b1, &b2) < 1e-14);
            assert!((s1[0] - s2[0]).abs() < 1e-15 && (s1[1] - s2[1]).abs() < 1e-15);
            // And the on-the-fly x + c k gather is L_B applied to that vector.
            let y: Vec<f64> = x.iter().zip(&k).map(|(a, b)| a + 0.3 * b).collect();
            let expected = bearing_laplacian(&f).matvec(&y);
            assert!(dist(&a1, &expected) < 1e-13 * (1.0 + norm(&expected)));
        }
    }

    #[test]
    fn hilbert_index_walks_a_continuous_curve() {
        // Consecutive Hilbert indices are grid neighbours (one unit step along one axis), and the
        // index is a bijection of the grid: the defining properties the locality relies on.
        for (d, bits) in [(2usize, 4u32), (3, 3)] {
            let side = 1u64 << bits;
            let cells = side.pow(d as u32) as usize;
            let mut at = vec![None; cells];
            for c in 0..cells as u64 {
                let coords: Vec<u64> = (0..d).map(|a| (c / side.pow(a as u32)) % side).collect();
                let key = hilbert_index(&mut coords.clone(), bits) as usize;
                assert!(at[key].is_none(), "index {key} hit twice");
                at[key] = Some(coords);
            }
            for w in at.windows(2) {
                let (a, b) = (w[0].as_ref().unwrap(), w[1].as_ref().unwrap());
                let step: u64 = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).sum();
                assert_eq!(step, 1, "{a:?} -> {b:?}");
            }
        }
    }

    #[test]
    fn every_ordering_is_the_same_operator_in_the_users_order() {
        let mut rng = Lcg(23);
        for d in [2, 3, 4] {
            let n = 3000;
            let f = ring_with_chords(&mut rng, n, d);
            let x: Vec<f64> = (0..n * d).map(|_| rng.next()).collect();
            let expected = bearing_laplacian(&f).matvec(&x);
            let be_expected: f64 = f.projected_edge_errors(&x).unwrap().iter().sum();
            for ordering in [
                AgentOrdering::Identity,
                AgentOrdering::Hilbert,
                AgentOrdering::ReverseCuthillMcKee,
                AgentOrdering::Auto,
            ] {
                for wide in [false, true] {
                    let op = BearingOperator::build(&f, ordering, wide);
                    if ordering == AgentOrdering::Auto {
                        assert_eq!(op.ordering(), AgentOrdering::ReverseCuthillMcKee);
                    }
                    let order = op.order.clone().unwrap_or_else(|| (0..n).collect());
                    let mut sorted = order.clone();
                    sorted.sort_unstable();
                    assert_eq!(sorted, (0..n).collect::<Vec<_>>(), "{ordering:?} is a permutation");
                    let mut out = vec![0.0; n * d];
                    let sq = op.apply(&x, &mut out);
                    assert!(dist(&out, &expected) < 1e-13 * norm(&expected), "{ordering:?} wide={wide}");
                    assert!((sq.sqrt() - norm(&expected)).abs() < 1e-12 * norm(&expected));
                    assert!((op.bearing_error(&x) - be_expected).abs() < 1e-11 * be_expected);
                    assert_eq!(op.to_user(&op.to_internal(&x)), x);
                    assert_eq!(op.bounds(), BearingOperator::build(&f, AgentOrdering::Identity, false).bounds());
                }
            }
        }
        // Small formations keep the user's order under Auto.
        assert_eq!(BearingOperator::new(&fig4a()).ordering(), AgentOrdering::Identity);
    }

    #[test]
    fn hilbert_ordering_shortens_the_gathers_of_a_geometric_graph() {
        // A k-nearest-neighbour-like graph (each agent -> the 4 nearest on a jittered grid),
        // agents shuffled: after reordering most gathers are near the agent's own row.
        let (side, d) = (64usize, 2usize);
        let n = side * side;
        let mut rng = Lcg(29);
        let mut perm: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            let j = ((rng.next() + 1.0) / 2.0 * (i + 1) as f64) as usize % (i + 1);
            perm.swap(i, j);
        }
        let mut p = vec![0.0; n * d];
        for gx in 0..side {
            for gy in 0..side {
                let i = perm[gx * side + gy];
                p[i * 2] = gx as f64 + 0.1 * rng.next();
                p[i * 2 + 1] = gy as f64 + 0.1 * rng.next();
            }
        }
        let mut edges = vec![];
        for gx in 0..side {
            for gy in 0..side {
                for (dx, dy) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                    let (hx, hy) = (gx as i64 + dx, gy as i64 + dy);
                    if (0..side as i64).contains(&hx) && (0..side as i64).contains(&hy) {
                        edges.extend_from_slice(&[perm[gx * side + gy] as i64, perm[hx as usize * side + hy as usize] as i64]);
                    }
                }
            }
        }
        let f = Formation::new(p, d, &edges).unwrap();
        let spread = |ordering| {
            let op = BearingOperator::with_ordering(&f, ordering);
            let Topology::Narrow(adj) = &op.topology else { panic!("u32 indices expected") };
            let gaps: Vec<usize> = (0..n)
                .flat_map(|k| (adj.offsets[k] as usize..adj.offsets[k + 1] as usize).map(move |e| (k, e)))
                .map(|(k, e)| k.abs_diff(adj.heads[e] as usize))
                .collect();
            // Fraction of gathers within 32 agents (a few cache lines) of the row.
            gaps.iter().filter(|&&g| g <= 32).count() as f64 / gaps.len() as f64
        };
        let (identity, hilbert, rcm) = (
            spread(AgentOrdering::Identity),
            spread(AgentOrdering::Hilbert),
            spread(AgentOrdering::ReverseCuthillMcKee),
        );
        assert!(identity < 0.05 && hilbert > 0.6 && rcm > 0.2, "{identity} {hilbert} {rcm}");
    }

    #[test]
    fn simulations_agree_across_orderings_and_report_the_users_order() {
        let mut rng = Lcg(31);
        let n = 2500;
        let f = ring_with_chords(&mut rng, n, 2);
        let p0: Vec<f64> = f.positions().iter().map(|v| v + 0.2 * rng.next()).collect();
        let mut opts = options(0.5, Some(0.05));
        opts.record_every = 4;
        let runs: Vec<Simulator> = [AgentOrdering::Identity, AgentOrdering::Hilbert, AgentOrdering::ReverseCuthillMcKee]
            .into_iter()
            .map(|o| {
                let mut sim = Simulator::with_ordering(&f, &p0, opts.clone(), o).unwrap();
                while !sim.advance(usize::MAX, None) {}
                sim
            })
            .collect();
        let base = &runs[0];
        assert_eq!(base.operator().ordering(), AgentOrdering::Identity);
        for sim in &runs[1..] {
            assert_ne!(sim.operator().ordering(), AgentOrdering::Identity);
            assert!(dist(sim.state(), base.state()) < 1e-13 * norm(base.state()));
            let (a, b) = (sim.records(), base.records());
            assert_eq!(a.t, b.t);
            assert_eq!(a.steps, b.steps);
            assert!(dist(&a.positions, &b.positions) < 1e-13 * norm(&b.positions));
            for (x, y) in a.control_norm.iter().zip(&b.control_norm).chain(a.bearing_error.iter().zip(&b.bearing_error)) {
                assert!((x - y).abs() <= 1e-12 * y.abs());
            }
            assert_eq!(&a.positions[..n * 2], &p0[..], "records are in the user's order");
        }
    }

    #[test]
    fn horner_step_is_the_degree_4_taylor_polynomial() {
        // R(-hL) x = x - hLx + h^2/2 L^2 x - h^3/6 L^3 x + h^4/24 L^4 x, term by term.
        let f = fig5a();
        let op = BearingOperator::new(&f);
        let x0: Vec<f64> = vec![0.3, -1.2, 2.0, 0.7, -0.4, 1.1, 0.9, -2.2];
        let h = 0.17f64;
        let mut powers = vec![x0.clone()];
        for k in 0..4 {
            let mut out = vec![0.0; 8];
            op.apply(&powers[k], &mut out);
            powers.push(out);
        }
        let coef = [1.0, -h, h * h / 2.0, -h * h * h / 6.0, h.powi(4) / 24.0];
        let expected: Vec<f64> = (0..8).map(|r| (0..5).map(|k| coef[k] * powers[k][r]).sum()).collect();
        let (mut x, mut ya, mut yb) = (x0.clone(), vec![0.0; 8], vec![0.0; 8]);
        let lx = op.rk4_step(h, &mut x, &mut ya, &mut yb);
        assert!(dist(&x, &expected) < 1e-15 * 8.0);
        assert!((lx - norm(&powers[1])).abs() < 1e-15);
    }

    #[test]
    fn half_disk_radius_is_inside_the_rk4_stability_region() {
        // Max modulus principle: R is a polynomial, so |R| <= 1 on the boundary of the half-disk
        // {|z| <= r, Re z <= 0} implies it inside. Boundary part 1, the imaginary segment:
        // |R(iy)|^2 = 1 - y^6/72 + y^8/576 <= 1 iff y^2 <= 8, and r^2 = 6.25 <= 8.
        let r = RK4_HALF_DISK_RADIUS;
        assert!(r * r <= 8.0);
        for k in 0..=1000 {
            let y = r * k as f64 / 1000.0;
            let closed = (1.0 - y.powi(6) / 72.0 + y.powi(8) / 576.0).sqrt();
            assert!((rk4_amplification(0.0, y) - closed).abs() < 1e-13);
        }
        // Part 2, the arc z = r e^{i theta}, theta in [pi/2, 3pi/2]: sample with spacing delta;
        // |d/dtheta R(r e^{i theta})| <= r (1 + r + r^2/2 + r^3/6) = lip, so between samples
        // |R| exceeds the sampled maximum by at most lip * delta / 2.
        let lip = r * (1.0 + r + r * r / 2.0 + r.powi(3) / 6.0);
        let samples = 200_000;
        let delta = std::f64::consts::PI / samples as f64;
        let max_sampled = (0..=samples)
            .map(|k| {
                let th = std::f64::consts::FRAC_PI_2 + k as f64 * delta;
                rk4_amplification(r * th.cos(), r * th.sin())
            })
            .fold(0.0, f64::max);
        assert!(
            max_sampled + lip * delta / 2.0 + 1e-12 < 1.0,
            "max |R| on the arc = {max_sampled}"
        );
        // The largest admissible radius, for the record: about 2.6157 (so 2.5 has a 4% margin),
        // and just beyond it |R| > 1 somewhere on the arc.
        let arc_max = |rad: f64| {
            (0..=20_000)
                .map(|k| {
                    let th = std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::PI / 20_000.0;
                    rk4_amplification(rad * th.cos(), rad * th.sin())
                })
                .fold(0.0, f64::max)
        };
        assert!(arc_max(2.61) <= 1.0 && arc_max(2.62) > 1.0);
    }

    #[test]
    fn gershgorin_bounds_hold_on_random_directed_formations() {
        let mut rng = Lcg(11);
        for trial in 0..30 {
            let (n, d) = (3 + trial % 6, 2 + trial % 3);
            let f = random_formation(&mut rng, n, d, 0.6, trial % 4 == 0);
            let b = BearingOperator::new(&f).bounds();
            let l = csr_to_dense(&bearing_laplacian(&f)).unwrap();
            let rho = l
                .eigenvalues()
                .unwrap()
                .iter()
                .map(|z| z.re.hypot(z.im))
                .fold(0.0, f64::max);
            let norm2 = l.singular_values().unwrap().first().copied().unwrap_or(0.0);
            assert!(rho <= b.spectral_radius_bound * (1.0 + 1e-12), "rho {rho} > {b:?}");
            assert!(norm2 <= b.norm_bound * (1.0 + 1e-12), "||L|| {norm2} > {b:?}");
            let max_out = (0..n).map(|i| f.out_degree(i)).max().unwrap() as f64;
            assert!(b.row_bound <= 2.0 * max_out);
        }
        // Fig. 4(a): agent 0 sees bearings e_x and -e_y: block P_x + P_y = I (norm 1, degree 2).
        // Agent 1 sees (0,-1) and (-1,-1)/sqrt2: Gram [[.5,.5],[.5,1.5]], lambda_min = 1 - 1/sqrt2,
        // block norm 1 + 1/sqrt2, row sum 3 + 1/sqrt2 - 1. Agent 3 has in-degree 3 and no block.
        let b = BearingOperator::new(&fig4a()).bounds();
        let r2 = std::f64::consts::FRAC_1_SQRT_2;
        assert!((b.row_bound - (2.0 + 1.0 + r2)).abs() < 1e-9, "{b:?}");
        assert!((b.column_bound - 3.0).abs() < 1e-9, "{b:?}");
        assert_eq!(b.spectral_radius_bound, b.column_bound);
    }

    #[test]
    fn rk4_converges_with_order_four_to_the_exact_solution() {
        let f = fig5a();
        let p0 = vec![0.3, -1.2, 2.0, 0.7, -0.4, 1.1, 0.9, -2.2];
        let t = 2.0;
        let exact = exact_solution(&f, &p0, t);
        let mut errors = vec![];
        for dt in [0.2, 0.1, 0.05, 0.025] {
            let sim = run_to_end(&f, &p0, options(t, Some(dt)));
            errors.push(dist(sim.state(), &exact));
        }
        for w in errors.windows(2) {
            let order = (w[0] / w[1]).log2();
            assert!((order - 4.0).abs() < 0.15, "observed order {order}, errors {errors:?}");
        }
    }

    #[test]
    fn default_step_meets_rtol_on_the_paper_examples_and_undirected_ones() {
        let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
        let undirected = Formation::new_undirected(square(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap();
        for f in [fig4a(), fig5a(), undirected] {
            for (t_end, rtol) in [(10.0, 1e-6), (30.0, 1e-9)] {
                let mut opts = options(t_end, None);
                opts.rtol = rtol;
                let sim = run_to_end(&f, &p0, opts);
                let c = sim.choice();
                assert!(c.dt <= c.max_stable_dt && c.error_bound <= rtol * (1.0 + 1e-9));
                let rel = dist(sim.state(), &exact_solution(&f, &p0, t_end)) / norm(&p0);
                assert!(rel <= rtol, "relative error {rel:e} > rtol {rtol:e} (dt {})", c.dt);
                assert_eq!(sim.stop_reason(), Some(StopReason::EndTime));
                assert_eq!(*sim.records().t.last().unwrap(), t_end);
            }
        }
    }

    #[test]
    fn too_large_dt_is_rejected_naming_the_safe_step() {
        let op = BearingOperator::new(&fig4a());
        let safe = choose_step(&op, 1.0, None, 1e-6).unwrap().max_stable_dt;
        assert!((safe - RK4_HALF_DISK_RADIUS / op.bounds().spectral_radius_bound).abs() < 1e-15);
        match choose_step(&op, 1.0, Some(safe * 1.01), 1e-6) {
            Err(BearingError::InvalidInput(m)) => assert!(m.contains(&format!("{safe:.6e}")), "{m}"),
            other => panic!("expected rejection, got {other:?}"),
        }
        assert!(choose_step(&op, 1.0, Some(safe), 1e-6).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(choose_step(&op, 1.0, Some(bad), 1e-6).is_err());
            assert!(choose_step(&op, bad, None, 1e-6).is_err());
        }
        assert!(choose_step(&op, 1.0, None, 0.0).is_err());
    }

    #[test]
    fn records_include_start_and_end_and_respect_decimation() {
        let f = fig4a();
        let p0 = square().iter().map(|v| v * 1.3 + 0.1).collect::<Vec<_>>();
        let mut opts = options(1.0, Some(0.03));
        opts.record_every = 7;
        let sim = run_to_end(&f, &p0, opts.clone());
        let steps = sim.choice().steps;
        assert_eq!(steps, 34);
        let rec = sim.records();
        assert_eq!(rec.steps, vec![0, 7, 14, 21, 28, 34]);
        assert_eq!(rec.t[0], 0.0);
        assert_eq!(*rec.t.last().unwrap(), 1.0);
        assert_eq!(rec.positions.len(), 6 * 8);
        assert_eq!(&rec.positions[..8], &p0[..]);
        assert_eq!(&rec.positions[40..], sim.state());
        // Metrics-only recording keeps the same times and values, no positions.
        opts.record_positions = false;
        let lean = run_to_end(&f, &p0, opts);
        assert!(lean.records().positions.is_empty());
        assert_eq!(lean.records().control_norm, rec.control_norm);
        assert_eq!(lean.records().bearing_error, rec.bearing_error);
        // The recorded metrics are the definitions evaluated at the recorded positions.
        let op = BearingOperator::new(&f);
        for (k, _) in rec.t.iter().enumerate() {
            let p = &rec.positions[k * 8..(k + 1) * 8];
            let mut lp = vec![0.0; 8];
            op.apply(p, &mut lp);
            assert!((rec.control_norm[k] - norm(&lp)).abs() < 1e-14);
            assert!((rec.bearing_error[k] - f.projected_edge_errors(p).unwrap().iter().sum::<f64>()).abs() < 1e-13);
        }
    }

    #[test]
    fn control_tolerance_stops_early_and_chunks_resume_exactly() {
        let f = fig4a();
        let p0 = vec![-1.6, 0.3, 0.4, 1.8, 1.9, -0.2, -0.3, -1.5];
        let mut opts = options(50.0, None);
        opts.control_tol = Some(1e-6);
        opts.record_every = 1000;
        let sim = run_to_end(&f, &p0, opts.clone());
        assert_eq!(sim.stop_reason(), Some(StopReason::Converged));
        assert!(sim.step() < sim.choice().steps);
        let cn = sim.records().control_norm.clone();
        assert!(*cn.last().unwrap() <= 1e-6);
        assert!(cn[..cn.len() - 1].iter().all(|&c| c > 1e-6));
        // Running in small chunks gives bitwise the same result as one go.
        let mut chunked = Simulator::new(&f, &p0, opts).unwrap();
        let mut calls = 0;
        chunked.run(37, |_, _| {
            calls += 1;
            true
        });
        assert!(calls > 10);
        assert_eq!(chunked.state(), sim.state());
        assert_eq!(chunked.records(), sim.records());
    }

    #[test]
    fn stopping_from_the_callback_keeps_the_current_state_recorded() {
        let f = fig4a();
        let mut opts = options(10.0, None);
        opts.record_every = 1_000_000;
        let mut sim = Simulator::new(&f, &square(), opts).unwrap();
        let stop = sim.run(100, |step, _| step < 300);
        assert_eq!(stop, None);
        assert_eq!(*sim.records().steps.last().unwrap(), 300);
        assert_eq!(sim.records().steps.len(), 2);
    }

    #[test]
    fn undirected_runs_keep_the_centroid_and_decrease_the_energy() {
        let mut rng = Lcg(5);
        for _ in 0..5 {
            let f = random_formation(&mut rng, 6, 3, 0.6, true);
            let p0: Vec<f64> = (0..18).map(|_| 3.0 * rng.next()).collect();
            let sim = run_to_end(&f, &p0, options(5.0, None));
            let centroid = |p: &[f64]| {
                (0..3)
                    .map(|a| (0..6).map(|i| p[i * 3 + a]).sum::<f64>() / 6.0)
                    .collect::<Vec<_>>()
            };
            assert!(dist(&centroid(sim.state()), &centroid(&p0)) < 1e-12);
            // p^T L_B p = (1/2) sum over directed edges |P(p_i - p_j)|^2 is nonincreasing.
            let rec = sim.records();
            let energy: Vec<f64> = (0..rec.t.len())
                .map(|k| {
                    f.projected_edge_errors(&rec.positions[k * 18..(k + 1) * 18])
                        .unwrap()
                        .iter()
                        .map(|e| e * e)
                        .sum()
                })
                .collect();
            assert!(energy.windows(2).all(|w| w[1] <= w[0] * (1.0 + 1e-12) + 1e-300));
        }
    }

    #[test]
    fn empty_edge_set_leaves_agents_in_place() {
        let f = Formation::new(square(), 2, &[]).unwrap();
        let sim = run_to_end(&f, &square(), options(3.0, None));
        assert_eq!(sim.choice().steps, 1);
        assert_eq!(sim.state(), &square()[..]);
        assert_eq!(sim.choice().error_bound, 0.0);
    }

    #[test]
    fn rejects_bad_options_and_shapes() {
        let f = fig4a();
        assert!(Simulator::new(&f, &[0.0; 6], options(1.0, None)).is_err());
        assert!(Simulator::new(&f, &[f64::NAN; 8], options(1.0, None)).is_err());
        let mut o = options(1.0, None);
        o.record_every = 0;
        assert!(Simulator::new(&f, &square(), o).is_err());
        let mut o = options(1.0, None);
        o.control_tol = Some(-1.0);
        assert!(Simulator::new(&f, &square(), o).is_err());
    }

    #[test]
    fn remainder_series_matches_direct_formula() {
        for x in [1e-3f64, 0.1, 0.5, 1.0, 2.5] {
            // Independent evaluation: terms summed from the smallest up, factorials as products.
            let expected: f64 = (5..40)
                .rev()
                .map(|k| x.powi(k) / (1..=k).map(|j| j as f64).product::<f64>())
                .sum();
            assert!((rk4_remainder(x) - expected).abs() <= 1e-14 * expected, "{x}");
            // And the closed form where it does not cancel.
            if x >= 1.0 {
                let direct = x.exp() - (1.0 + x + x * x / 2.0 + x.powi(3) / 6.0 + x.powi(4) / 24.0);
                assert!((rk4_remainder(x) - direct).abs() <= 1e-12 * direct);
            }
        }
        assert_eq!(rk4_remainder(0.0), 0.0);
    }
}

