//! The bearing Laplacian L_B of a target formation as a matrix-free operator, in the internal
//! agent order of [`super::agent_order`].
//!
//! Per out-edge, P_g x = x - g (g . x), with the target bearings stored once per edge; parallel
//! over blocks of agents (rayon) above a size cut. Edges are stored in the internal order with
//! u32 indices (usize only when n or m reaches 2^32), and vectors are permuted in once and out
//! when results are handed back: every public result is in the user's agent order.
//!
//! The d = 2, 3 sweeps are instruction-bound (as fast per agent from DRAM at 10^6 agents as from
//! the cache at 10^5 before session 21's changes), so their per-agent loop does no checks that
//! can be made once per block, and on x86_64 CPUs with AVX they run an AVX build of the same
//! kernel, which gives the same bits (benches/results/rk4/README.md).

use super::agent_order::{
    hilbert_order, rcm_fits_u32, reverse_cuthill_mckee, reverse_cuthill_mckee_as, AgentOrdering,
    REORDER_MIN_AGENTS,
};
use crate::formation::Formation;
use crate::kernels::euclidean_norm;
use nalgebra::{DMatrix, Matrix3};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// Below this many scalar edge operations per apply, threads cost more than they save.
const PARALLEL_WORK: usize = 16_384;

/// Whether the running CPU has AVX (x86_64; detected once, then a cached flag).
#[inline]
pub(crate) fn cpu_has_avx() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Agents per parallel work item. Partial sums are formed per block and added in block order,
/// so every result is bitwise the same for any number of threads.
const BLOCK: usize = 512;

/// Index type of the stored adjacency (u32 halves the index traffic; usize when n or m >= 2^32).
pub(crate) trait AgentIndex: Copy + Ord + std::fmt::Debug + Send + Sync + 'static {
    fn get(self) -> usize;
    /// `v` as this type; panics (never wraps) when it does not fit: callers check [`Self::fits`]
    /// (or the operator's width) first.
    fn from_usize(v: usize) -> Self;
    /// Whether `v` is representable.
    fn fits(v: usize) -> bool;
}
impl AgentIndex for u32 {
    #[inline(always)]
    fn get(self) -> usize {
        self as usize
    }
    #[inline(always)]
    fn from_usize(v: usize) -> Self {
        u32::try_from(v).expect("index checked against u32::MAX when the operator was built")
    }
    fn fits(v: usize) -> bool {
        v <= u32::MAX as usize
    }
}
impl AgentIndex for usize {
    #[inline(always)]
    fn get(self) -> usize {
        self
    }
    #[inline(always)]
    fn from_usize(v: usize) -> Self {
        v
    }
    fn fits(_: usize) -> bool {
        true
    }
}

/// The internal agent numbering: order[k] = the user's index of internal agent k, rank[i] = the
/// internal index of the user's agent i. u32 unless the operator is wide (n or m >= 2^32).
#[derive(Debug, Clone)]
enum Renumbering {
    Identity,
    Narrow { order: Vec<u32>, rank: Vec<u32> },
    Wide { order: Vec<usize>, rank: Vec<usize> },
}

impl Renumbering {
    fn inverse<I: AgentIndex>(order: &[I]) -> Vec<I> {
        let mut rank = vec![I::from_usize(0); order.len()];
        for (k, &i) in order.iter().enumerate() {
            rank[i.get()] = I::from_usize(k);
        }
        rank
    }

    fn narrow(order: Vec<u32>) -> Self {
        let rank = Self::inverse(&order);
        Renumbering::Narrow { order, rank }
    }

    /// `order` (a permutation of 0..n) stored narrow unless `wide`.
    fn from_usize(order: Vec<usize>, wide: bool) -> Self {
        if wide {
            let rank = Self::inverse(&order);
            Renumbering::Wide { order, rank }
        } else {
            Self::narrow(order.into_iter().map(u32::from_usize).collect())
        }
    }

    fn is_identity(&self) -> bool {
        matches!(self, Renumbering::Identity)
    }

    /// The user's index of internal agent k.
    #[inline(always)]
    fn user(&self, k: usize) -> usize {
        match self {
            Renumbering::Identity => k,
            Renumbering::Narrow { order, .. } => order[k] as usize,
            Renumbering::Wide { order, .. } => order[k],
        }
    }

    /// The internal index of the user's agent i.
    #[inline(always)]
    fn internal(&self, i: usize) -> usize {
        match self {
            Renumbering::Identity => i,
            Renumbering::Narrow { rank, .. } => rank[i] as usize,
            Renumbering::Wide { rank, .. } => rank[i],
        }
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
pub trait Gather: Sync {
    fn fixed<const D: usize>(&self, j: usize) -> [f64; D];
    /// [`Self::fixed`] without bounds checks.
    ///
    /// # Safety
    /// `(j + 1) * D` must not exceed [`Self::len`].
    unsafe fn fixed_unchecked<const D: usize>(&self, j: usize) -> [f64; D];
    fn dynamic(&self, j: usize, out: &mut [f64]);
    /// Length of the shortest vector read.
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The term one edge e = (i, j) (internal agent indices) adds to agent i's velocity in a
/// nonlinear law swept by [`BearingOperator::sweep_terms`]: `acc += term(y_i, y_j, g*_ij)`.
pub trait EdgeTerm: Sync {
    #[allow(clippy::too_many_arguments)]
    fn add_fixed<const D: usize>(
        &self,
        e: usize,
        i: usize,
        j: usize,
        yi: &[f64; D],
        yj: &[f64; D],
        g: &[f64; D],
        acc: &mut [f64; D],
    );
    #[allow(clippy::too_many_arguments)]
    fn add_dynamic(
        &self,
        e: usize,
        i: usize,
        j: usize,
        yi: &[f64],
        yj: &[f64],
        g: &[f64],
        acc: &mut [f64],
    );
}

/// y_j = v_j.
pub struct Plain<'a>(pub &'a [f64]);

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
pub struct Axpy<'a> {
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
        std::array::from_fn(|a| unsafe {
            *self.x.get_unchecked(j * D + a) + self.c * *self.k.get_unchecked(j * D + a)
        })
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
    /// The internal numbering (order and its inverse).
    perm: Renumbering,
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

impl BearingOperator {
    /// The operator with the default agent ordering ([`AgentOrdering::Auto`]).
    pub fn new(f: &Formation) -> Self {
        Self::with_ordering(f, AgentOrdering::Auto)
    }

    pub fn with_ordering(f: &Formation, ordering: AgentOrdering) -> Self {
        let wide = f.n() >= u32::MAX as usize || f.m() >= u32::MAX as usize;
        Self::build(f, ordering, wide)
    }

    pub(crate) fn build(f: &Formation, ordering: AgentOrdering, wide: bool) -> Self {
        let (n, d) = (f.n(), f.d());
        let resolved = match ordering {
            AgentOrdering::Auto if n >= REORDER_MIN_AGENTS => AgentOrdering::ReverseCuthillMcKee,
            AgentOrdering::Auto => AgentOrdering::Identity,
            other => other,
        };
        // A 64-bit key has no bits per axis beyond 64 dimensions: order by the graph instead.
        let rcm = resolved == AgentOrdering::ReverseCuthillMcKee
            || (resolved == AgentOrdering::Hilbert && d > 64);
        let perm = match resolved {
            AgentOrdering::Identity => Renumbering::Identity,
            _ if rcm && !wide && rcm_fits_u32(n, f.edges().len()) => {
                Renumbering::narrow(reverse_cuthill_mckee_as::<u32>(n, f.edges()))
            }
            _ if rcm => Renumbering::from_usize(reverse_cuthill_mckee(n, f.edges()), wide),
            AgentOrdering::Hilbert => {
                Renumbering::from_usize(hilbert_order(f.positions(), n, d), wide)
            }
            AgentOrdering::ReverseCuthillMcKee | AgentOrdering::Auto => unreachable!(),
        };
        let m = f.m();
        let mut bearings = vec![0.0f64; m * d];
        let topology = if wide {
            Topology::Wide(Self::fill(f, &perm, &mut bearings))
        } else {
            Topology::Narrow(Self::fill(f, &perm, &mut bearings))
        };
        BearingOperator {
            n,
            d,
            topology,
            bearings,
            perm,
            ordering: resolved,
        }
    }

    /// The bearings as an array of d-vectors (D = d).
    #[inline(always)]
    fn bearings_fixed<const D: usize>(&self) -> &[[f64; D]] {
        assert_eq!(self.bearings.len() % D.max(1), 0);
        // SAFETY: [f64; D] has the size and alignment of D consecutive f64, and the length is a
        // multiple of D (checked), so the slice reinterprets exactly the bearings.
        unsafe {
            std::slice::from_raw_parts(
                self.bearings.as_ptr().cast::<[f64; D]>(),
                self.bearings.len() / D.max(1),
            )
        }
    }

    /// Heads and bearings of every internal agent's out-edges, sorted by internal head index
    /// (monotone gathers), filled in parallel by blocks of agents.
    fn fill<I: AgentIndex>(
        f: &Formation,
        perm: &Renumbering,
        bearings: &mut [f64],
    ) -> Adjacency<I> {
        let (n, d) = (f.n(), f.d());
        // Offsets in the stored index type from the start (no usize copy; I holds m).
        let mut offsets: Vec<I> = Vec::with_capacity(n + 1);
        let mut total = 0usize;
        offsets.push(I::from_usize(0));
        for k in 0..n {
            total += f.out_degree(perm.user(k));
            offsets.push(I::from_usize(total));
        }
        let offsets_i = offsets;
        let offsets = |k: usize| offsets_i[k].get();
        let mut heads = vec![I::from_usize(0); offsets(n)];
        assert_eq!(bearings.len(), d * offsets(n));
        if !perm.is_identity() {
            // Renumbered: read the formation in its own order (sequential) and scatter each
            // agent's block to its internal place (one random write per agent instead of a
            // random read per array).
            let heads_out = SharedOut(heads.as_mut_ptr());
            let bearings_out = SharedOut(bearings.as_mut_ptr());
            (0..n).into_par_iter().with_min_len(1024).for_each_init(
                Vec::new,
                |scratch: &mut Vec<(usize, usize)>, i| {
                    let k = perm.internal(i);
                    scratch.clear();
                    scratch.extend(
                        f.out_edges(i)
                            .iter()
                            .map(|&e| (perm.internal(f.edges()[e][1]), e)),
                    );
                    scratch.sort_unstable();
                    assert_eq!(offsets(k) + scratch.len(), offsets(k + 1));
                    for (slot, &(head, e)) in scratch.iter().enumerate() {
                        let pos = offsets(k) + slot;
                        // SAFETY: rank is a permutation, so the ranges offsets[k]..offsets[k + 1]
                        // written by different i are disjoint, and they lie inside both buffers
                        // (offsets[n] = heads.len(), bearings.len() = d * heads.len(); asserted above).
                        unsafe {
                            *heads_out.at(pos) = I::from_usize(head);
                            f.bearing_into(
                                e,
                                std::slice::from_raw_parts_mut(bearings_out.at(pos * d), d),
                            );
                        }
                    }
                },
            );
            return Adjacency {
                offsets: offsets_i,
                heads,
            };
        }
        let mut pieces = Vec::with_capacity(n.div_ceil(BLOCK));
        let (mut rest_h, mut rest_b) = (&mut heads[..], &mut bearings[..]);
        for first in (0..n).step_by(BLOCK) {
            let last = (first + BLOCK).min(n);
            let len = offsets(last) - offsets(first);
            let (h, tail_h) = std::mem::take(&mut rest_h).split_at_mut(len);
            let (b, tail_b) = std::mem::take(&mut rest_b).split_at_mut(len * d);
            rest_h = tail_h;
            rest_b = tail_b;
            pieces.push((first, last, h, b));
        }
        pieces.into_par_iter().for_each(|(first, last, h, b)| {
            let mut scratch: Vec<(usize, usize)> = Vec::new();
            let base = offsets(first);
            for k in first..last {
                // The identity numbering (a renumbering took the branch above): out-edges come
                // sorted by head already.
                scratch.clear();
                scratch.extend(f.out_edges(k).iter().map(|&e| (f.edges()[e][1], e)));
                for (slot, &(head, e)) in scratch.iter().enumerate() {
                    let pos = offsets(k) + slot - base;
                    h[pos] = I::from_usize(head);
                    f.bearing_into(e, &mut b[pos * d..(pos + 1) * d]);
                }
            }
        });
        Adjacency {
            offsets: offsets_i,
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
        if self.perm.is_identity() {
            return user.to_vec();
        }
        let perm = &self.perm;
        let mut out = vec![0.0; user.len()];
        out.par_chunks_mut(d)
            .with_min_len(4096)
            .enumerate()
            .for_each(|(k, row)| {
                let i = perm.user(k);
                row.copy_from_slice(&user[i * d..(i + 1) * d])
            });
        out
    }

    /// An internal-ordered vector written into `user` in the user's agent order.
    pub fn to_user_into(&self, internal: &[f64], user: &mut [f64]) {
        let d = self.d;
        if self.perm.is_identity() {
            user.copy_from_slice(internal);
            return;
        }
        for k in 0..self.n {
            let i = self.perm.user(k);
            user[i * d..(i + 1) * d].copy_from_slice(&internal[k * d..(k + 1) * d]);
        }
    }

    pub fn to_user(&self, internal: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; internal.len()];
        self.to_user_into(internal, &mut out);
        out
    }

    pub(crate) fn parallel(&self) -> bool {
        (self.m() + self.n) * self.d >= PARALLEL_WORK
    }

    /// Appends `internal` (n x d, internal order) to `out` in the user's agent order, in
    /// parallel and without zero-filling first (the records of a run are written this way).
    /// `out` must have capacity for it (reserved by the caller; checked).
    pub(crate) fn append_user_order(&self, internal: &[f64], out: &mut Vec<f64>) {
        let (len, d) = (internal.len(), self.d.max(1));
        assert!(
            out.capacity() - out.len() >= len,
            "records reserved too small"
        );
        let start = out.len();
        let spare: &mut [MaybeUninit<f64>] = &mut out.spare_capacity_mut()[..len];
        let perm = &self.perm;
        spare
            .par_chunks_mut(d * 1024)
            .enumerate()
            .for_each(|(c, chunk)| {
                for (r, row) in chunk.chunks_mut(d).enumerate() {
                    let i = c * 1024 + r;
                    let k = perm.internal(i);
                    for (a, v) in row.iter_mut().enumerate() {
                        v.write(internal[k * d + a]);
                    }
                }
            });
        // SAFETY: the loop above wrote every one of the `len` spare elements (the chunks cover
        // `spare` exactly and every row is written in full).
        unsafe { out.set_len(start + len) };
    }

    /// One pass over the edge data: for every internal agent i, acc = (L_B y)_i with y read
    /// through `input`, then `epilogue(i, acc, a_i, b_i)` writes the agent's d-blocks of `out_a`
    /// (and `out_b`, unless empty) and returns three numbers that are summed over the agents
    /// (per block of agents, then over the blocks in order: deterministic).
    pub(crate) fn sweep<G, E>(
        &self,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: E,
    ) -> [f64; 3]
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let s = self.sweep_impl::<false, false, G, E>(
            input,
            out_a,
            out_b,
            &epilogue,
            self.parallel(),
            false,
        );
        [s[0], s[1], s[2]]
    }

    /// [`Self::sweep`] with acc = -(L_B y)_i, i.e. the vector field f(y) = -L_B y of law (3).
    pub(crate) fn sweep_negated<G, E>(
        &self,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: E,
    ) -> [f64; 3]
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let s = self.sweep_impl::<true, false, G, E>(
            input,
            out_a,
            out_b,
            &epilogue,
            self.parallel(),
            false,
        );
        [s[0], s[1], s[2]]
    }

    /// [`Self::sweep`] that also returns, fused into the same pass, the bearing error
    /// sum_(i,j) |P_{g*_ij}(y_i - y_j)| of the input (the per-edge terms of acc).
    pub(crate) fn sweep_with_bearing_error<G, E>(
        &self,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: E,
    ) -> ([f64; 3], f64)
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let s = self.sweep_impl::<false, true, G, E>(
            input,
            out_a,
            out_b,
            &epilogue,
            self.parallel(),
            false,
        );
        ([s[0], s[1], s[2]], s[3])
    }

    pub(crate) fn sweep_impl<const NEG: bool, const EDGE: bool, G, E>(
        &self,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
        parallel: bool,
        force_dynamic: bool,
    ) -> [f64; 4]
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        // Real checks: the fixed-size kernel's unchecked gathers rely on them.
        let len = self.n * self.d;
        assert!(
            out_a.len() == len && (out_b.is_empty() || out_b.len() == len) && input.len() >= len
        );
        match &self.topology {
            Topology::Narrow(adj) => self.sweep_on::<NEG, EDGE, _, _, _>(
                adj,
                input,
                out_a,
                out_b,
                epilogue,
                parallel,
                force_dynamic,
            ),
            Topology::Wide(adj) => self.sweep_on::<NEG, EDGE, _, _, _>(
                adj,
                input,
                out_a,
                out_b,
                epilogue,
                parallel,
                force_dynamic,
            ),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn sweep_on<const NEG: bool, const EDGE: bool, I: AgentIndex, G, E>(
        &self,
        adj: &Adjacency<I>,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
        parallel: bool,
        force_dynamic: bool,
    ) -> [f64; 4]
    where
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let avx = cpu_has_avx();
        match (self.d, force_dynamic) {
            (2, false) => self.blocks(out_a, out_b, parallel, |first, a, b| {
                if avx {
                    // SAFETY: `avx` is true only when the running CPU reports AVX.
                    unsafe {
                        self.block_fixed_avx::<2, NEG, EDGE, I, G, E>(
                            adj, input, first, a, b, epilogue,
                        )
                    }
                } else {
                    self.block_fixed::<2, NEG, EDGE, I, G, E>(adj, input, first, a, b, epilogue)
                }
            }),
            (3, false) => self.blocks(out_a, out_b, parallel, |first, a, b| {
                if avx {
                    // SAFETY: `avx` is true only when the running CPU reports AVX.
                    unsafe {
                        self.block_fixed_avx::<3, NEG, EDGE, I, G, E>(
                            adj, input, first, a, b, epilogue,
                        )
                    }
                } else {
                    self.block_fixed::<3, NEG, EDGE, I, G, E>(adj, input, first, a, b, epilogue)
                }
            }),
            _ => self.blocks(out_a, out_b, parallel, |first, a, b| {
                self.block_dynamic::<NEG, EDGE, I, G, E>(adj, input, first, a, b, epilogue)
            }),
        }
    }

    /// Splits the outputs into blocks of BLOCK agents and sums the blocks' results in order.
    fn blocks<F>(&self, out_a: &mut [f64], out_b: &mut [f64], parallel: bool, f: F) -> [f64; 4]
    where
        F: Fn(usize, &mut [f64], &mut [f64]) -> [f64; 4] + Sync,
    {
        let len = BLOCK * self.d.max(1);
        let partial: Vec<[f64; 4]> = match (parallel, out_b.is_empty()) {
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
            (false, true) => out_a
                .chunks_mut(len)
                .enumerate()
                .map(|(k, a)| f(k * BLOCK, a, &mut []))
                .collect(),
            (false, false) => out_a
                .chunks_mut(len)
                .zip(out_b.chunks_mut(len))
                .enumerate()
                .map(|(k, (a, b))| f(k * BLOCK, a, b))
                .collect(),
        };
        partial.iter().fold([0.0; 4], |s, p| {
            [s[0] + p[0], s[1] + p[1], s[2] + p[2], s[3] + p[3]]
        })
    }

    /// For each of the `agents` agents from `first` on: (index of its first out-edge, its edges'
    /// bearings, its edges' heads). The loop-invariant checks run once per block, not per agent:
    /// the fixed-size sweeps are instruction-bound even from DRAM.
    #[inline(always)]
    fn edges_of_block<'a, const D: usize, I: AgentIndex>(
        &'a self,
        adj: &'a Adjacency<I>,
        first: usize,
        agents: usize,
    ) -> impl Iterator<Item = (usize, &'a [[f64; D]], &'a [I])> + 'a {
        let offsets = &adj.offsets[first..first + agents + 1];
        let bearings: &[[f64; D]] = self.bearings_fixed::<D>();
        let heads: &[I] = &adj.heads;
        assert!(bearings.len() == heads.len() && offsets[agents].get() <= heads.len());
        offsets.windows(2).map(move |range| {
            let (lo, hi) = (range[0].get(), range[1].get());
            // SAFETY: `fill` builds the offsets as prefix sums (nondecreasing), so lo <= hi <=
            // offsets[agents] <= heads.len() == bearings.len() (asserted above).
            unsafe {
                (
                    lo,
                    bearings.get_unchecked(lo..hi),
                    heads.get_unchecked(lo..hi),
                )
            }
        })
    }

    /// [`Self::block_fixed`] compiled for AVX on x86_64 (elsewhere the baseline itself). The
    /// fixed-size sweeps are instruction-bound, and AVX's three-operand encoding saves the
    /// register copies of the SSE2 baseline. No FMA is enabled (and Rust never contracts
    /// a * b + c by itself), so both builds perform the same IEEE operations in the same order
    /// and give the same bits (`the_avx_kernels_give_the_bits_of_the_baseline`).
    ///
    /// # Safety
    /// On x86_64 the running CPU must support AVX ([`cpu_has_avx`]).
    #[allow(clippy::too_many_arguments)]
    #[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx"))]
    unsafe fn block_fixed_avx<
        const D: usize,
        const NEG: bool,
        const EDGE: bool,
        I: AgentIndex,
        G: Gather,
        E,
    >(
        &self,
        adj: &Adjacency<I>,
        input: &G,
        first: usize,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
    ) -> [f64; 4]
    where
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        self.block_fixed::<D, NEG, EDGE, I, G, E>(adj, input, first, out_a, out_b, epilogue)
    }

    #[inline(always)]
    fn block_fixed<const D: usize, const NEG: bool, const EDGE: bool, I: AgentIndex, G: Gather, E>(
        &self,
        adj: &Adjacency<I>,
        input: &G,
        first: usize,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
    ) -> [f64; 4]
    where
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let mut sums = [0.0f64; 4];
        let with_b = !out_b.is_empty();
        let agents = out_a.len() / D;
        // Once per block, so that the unchecked gathers below rely on nothing outside this function.
        assert!(first + agents <= self.n && input.len() >= self.n * D);
        for (local, (a_i, (_, edge_bearings, edge_heads))) in out_a
            .chunks_exact_mut(D)
            .zip(self.edges_of_block::<D, I>(adj, first, agents))
            .enumerate()
        {
            let i = first + local;
            // SAFETY: i < first + agents <= n and input.len() >= n * D (asserted above).
            let yi = unsafe { input.fixed_unchecked::<D>(i) };
            let mut acc = [0.0f64; D];
            for (g, head) in edge_bearings.iter().zip(edge_heads) {
                // SAFETY: every head is < n (set in `fill` from validated edges) and
                // input.len() >= n * D (asserted above).
                let yj = unsafe { input.fixed_unchecked::<D>(head.get()) };
                // P_g (y_i - y_j) = diff - g (g . diff); the dot product starts from its first
                // term, not from 0.0 (which only changes the sign of a zero).
                let diff: [f64; D] = std::array::from_fn(|a| yi[a] - yj[a]);
                let mut dot = g[0] * diff[0];
                for a in 1..D {
                    dot += g[a] * diff[a];
                }
                let mut sq = 0.0;
                for a in 0..D {
                    let v = diff[a] - g[a] * dot;
                    if NEG {
                        acc[a] -= v;
                    } else {
                        acc[a] += v;
                    }
                    if EDGE {
                        sq += v * v;
                    }
                }
                if EDGE {
                    // Plain sqrt of the sum of squares is exact to rounding unless the
                    // projected difference is beyond 2^±500; then take the scaled norm.
                    let norm = sq.sqrt();
                    sums[3] += if norm.is_finite() && norm > 1e-150 && norm < 1e150 {
                        norm
                    } else {
                        let mut v = [0.0f64; D];
                        for a in 0..D {
                            v[a] = diff[a] - g[a] * dot;
                        }
                        euclidean_norm(&v)
                    };
                }
            }
            let b_i: &mut [f64] = if with_b {
                &mut out_b[local * D..(local + 1) * D]
            } else {
                &mut []
            };
            let r = epilogue(i, &acc, a_i, b_i);
            sums[0] += r[0];
            sums[1] += r[1];
            sums[2] += r[2];
        }
        sums
    }

    fn block_dynamic<const NEG: bool, const EDGE: bool, I: AgentIndex, G: Gather, E>(
        &self,
        adj: &Adjacency<I>,
        input: &G,
        first: usize,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
    ) -> [f64; 4]
    where
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let d = self.d;
        let mut sums = [0.0f64; 4];
        if d == 0 {
            return sums;
        }
        let (mut yi, mut yj, mut acc, mut v) =
            (vec![0.0; d], vec![0.0; d], vec![0.0; d], vec![0.0; d]);
        let with_b = !out_b.is_empty();
        for (local, a_i) in out_a.chunks_exact_mut(d).enumerate() {
            let i = first + local;
            input.dynamic(i, &mut yi);
            acc.iter_mut().for_each(|x| *x = 0.0);
            for e in adj.offsets[i].get()..adj.offsets[i + 1].get() {
                input.dynamic(adj.heads[e].get(), &mut yj);
                let g = &self.bearings[e * d..(e + 1) * d];
                let dot: f64 = (0..d).map(|a| g[a] * (yi[a] - yj[a])).sum();
                for a in 0..d {
                    v[a] = (yi[a] - yj[a]) - g[a] * dot;
                    if NEG {
                        acc[a] -= v[a];
                    } else {
                        acc[a] += v[a];
                    }
                }
                if EDGE {
                    sums[3] += euclidean_norm(&v);
                }
            }
            let b_i: &mut [f64] = if with_b {
                &mut out_b[local * d..(local + 1) * d]
            } else {
                &mut []
            };
            let r = epilogue(i, &acc, a_i, b_i);
            sums[0] += r[0];
            sums[1] += r[1];
            sums[2] += r[2];
        }
        sums
    }

    /// One pass of a general law built from per-edge terms: for every internal agent i,
    /// acc = sum over its out-edges e = (i, j) of `term.add(e, y_i, y_j, g*_ij, acc)` (the term
    /// adds its contribution), then the epilogue exactly as in [`Self::sweep`] (same blocks, same
    /// deterministic summation order for any number of threads).
    pub(crate) fn sweep_terms<T, G, E>(
        &self,
        term: &T,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: E,
    ) -> [f64; 3]
    where
        T: EdgeTerm,
        G: Gather,
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let len = self.n * self.d;
        assert!(
            out_a.len() == len && (out_b.is_empty() || out_b.len() == len) && input.len() >= len
        );
        let parallel = self.parallel();
        let s = match &self.topology {
            Topology::Narrow(adj) => {
                self.terms_on(adj, term, input, out_a, out_b, &epilogue, parallel)
            }
            Topology::Wide(adj) => {
                self.terms_on(adj, term, input, out_a, out_b, &epilogue, parallel)
            }
        };
        [s[0], s[1], s[2]]
    }

    #[allow(clippy::too_many_arguments)]
    fn terms_on<I: AgentIndex, T: EdgeTerm, G: Gather, E>(
        &self,
        adj: &Adjacency<I>,
        term: &T,
        input: &G,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
        parallel: bool,
    ) -> [f64; 4]
    where
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let avx = cpu_has_avx();
        match self.d {
            2 => self.blocks(out_a, out_b, parallel, |first, a, b| {
                if avx {
                    // SAFETY: `avx` is true only when the running CPU reports AVX.
                    unsafe {
                        self.terms_block_fixed_avx::<2, I, T, G, E>(
                            adj, term, input, first, a, b, epilogue,
                        )
                    }
                } else {
                    self.terms_block_fixed::<2, I, T, G, E>(adj, term, input, first, a, b, epilogue)
                }
            }),
            3 => self.blocks(out_a, out_b, parallel, |first, a, b| {
                if avx {
                    // SAFETY: `avx` is true only when the running CPU reports AVX.
                    unsafe {
                        self.terms_block_fixed_avx::<3, I, T, G, E>(
                            adj, term, input, first, a, b, epilogue,
                        )
                    }
                } else {
                    self.terms_block_fixed::<3, I, T, G, E>(adj, term, input, first, a, b, epilogue)
                }
            }),
            _ => self.blocks(out_a, out_b, parallel, |first, a, b| {
                self.terms_block_dynamic(adj, term, input, first, a, b, epilogue)
            }),
        }
    }

    /// [`Self::terms_block_fixed`] compiled for AVX on x86_64, as [`Self::block_fixed_avx`] is
    /// for the linear kernel (same bits as the baseline).
    ///
    /// # Safety
    /// On x86_64 the running CPU must support AVX ([`cpu_has_avx`]).
    #[allow(clippy::too_many_arguments)]
    #[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx"))]
    unsafe fn terms_block_fixed_avx<const D: usize, I: AgentIndex, T: EdgeTerm, G: Gather, E>(
        &self,
        adj: &Adjacency<I>,
        term: &T,
        input: &G,
        first: usize,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
    ) -> [f64; 4]
    where
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        self.terms_block_fixed::<D, I, T, G, E>(adj, term, input, first, out_a, out_b, epilogue)
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn terms_block_fixed<const D: usize, I: AgentIndex, T: EdgeTerm, G: Gather, E>(
        &self,
        adj: &Adjacency<I>,
        term: &T,
        input: &G,
        first: usize,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
    ) -> [f64; 4]
    where
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let mut sums = [0.0f64; 4];
        let with_b = !out_b.is_empty();
        let agents = out_a.len() / D;
        // Once per block, so that the unchecked gathers below rely on nothing outside this function.
        assert!(first + agents <= self.n && input.len() >= self.n * D);
        for (local, (a_i, (lo, edge_bearings, edge_heads))) in out_a
            .chunks_exact_mut(D)
            .zip(self.edges_of_block::<D, I>(adj, first, agents))
            .enumerate()
        {
            let i = first + local;
            // SAFETY: i < first + agents <= n and input.len() >= n * D (asserted above).
            let yi = unsafe { input.fixed_unchecked::<D>(i) };
            let mut acc = [0.0f64; D];
            for (e, (g, head)) in (lo..).zip(edge_bearings.iter().zip(edge_heads)) {
                // SAFETY: every head is < n (set in `fill` from validated edges) and
                // input.len() >= n * D (asserted above).
                let yj = unsafe { input.fixed_unchecked::<D>(head.get()) };
                term.add_fixed::<D>(e, i, head.get(), &yi, &yj, g, &mut acc);
            }
            let b_i: &mut [f64] = if with_b {
                &mut out_b[local * D..(local + 1) * D]
            } else {
                &mut []
            };
            let r = epilogue(i, &acc, a_i, b_i);
            sums[0] += r[0];
            sums[1] += r[1];
            sums[2] += r[2];
        }
        sums
    }

    #[allow(clippy::too_many_arguments)]
    fn terms_block_dynamic<I: AgentIndex, T: EdgeTerm, G: Gather, E>(
        &self,
        adj: &Adjacency<I>,
        term: &T,
        input: &G,
        first: usize,
        out_a: &mut [f64],
        out_b: &mut [f64],
        epilogue: &E,
    ) -> [f64; 4]
    where
        E: Fn(usize, &[f64], &mut [f64], &mut [f64]) -> [f64; 3] + Sync,
    {
        let d = self.d;
        let mut sums = [0.0f64; 4];
        if d == 0 {
            return sums;
        }
        let (mut yi, mut yj, mut acc) = (vec![0.0; d], vec![0.0; d], vec![0.0; d]);
        let with_b = !out_b.is_empty();
        for (local, a_i) in out_a.chunks_exact_mut(d).enumerate() {
            let i = first + local;
            input.dynamic(i, &mut yi);
            acc.iter_mut().for_each(|x| *x = 0.0);
            for e in adj.offsets[i].get()..adj.offsets[i + 1].get() {
                let j = adj.heads[e].get();
                input.dynamic(j, &mut yj);
                let g = &self.bearings[e * d..(e + 1) * d];
                term.add_dynamic(e, i, j, &yi, &yj, g, &mut acc);
            }
            let b_i: &mut [f64] = if with_b {
                &mut out_b[local * d..(local + 1) * d]
            } else {
                &mut []
            };
            let r = epilogue(i, &acc, a_i, b_i);
            sums[0] += r[0];
            sums[1] += r[1];
            sums[2] += r[2];
        }
        sums
    }

    /// Calls `visit(e, i, j, g*_ij)` for every edge in the internal numbering (serial).
    pub(crate) fn for_each_edge(&self, mut visit: impl FnMut(usize, usize, usize, &[f64])) {
        let d = self.d;
        match &self.topology {
            Topology::Narrow(adj) => {
                for i in 0..self.n {
                    for e in adj.offsets[i].get()..adj.offsets[i + 1].get() {
                        visit(e, i, adj.heads[e].get(), &self.bearings[e * d..(e + 1) * d]);
                    }
                }
            }
            Topology::Wide(adj) => {
                for i in 0..self.n {
                    for e in adj.offsets[i].get()..adj.offsets[i + 1].get() {
                        visit(e, i, adj.heads[e].get(), &self.bearings[e * d..(e + 1) * d]);
                    }
                }
            }
        }
    }

    /// The user's index of internal agent k.
    pub fn user_index(&self, k: usize) -> usize {
        self.perm.user(k)
    }

    /// The internal index of the user's agent i.
    pub fn internal_index(&self, i: usize) -> usize {
        self.perm.internal(i)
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
        if self.perm.is_identity() {
            return self.apply_internal(x, out);
        }
        let xi = self.to_internal(x);
        let mut o = vec![0.0; xi.len()];
        let sq = self.apply_internal(&xi, &mut o);
        self.to_user_into(&o, out);
        sq
    }

    /// out = x - c L_B y (one Horner stage), internal order. Returns (||L_B y||_2^2, ||out||_2^2);
    /// a sum the stage is not asked for (`LY_SQ`, `OUT_SQ`) is not formed and returned as 0.
    pub(crate) fn stage<const LY_SQ: bool, const OUT_SQ: bool>(
        &self,
        x: &[f64],
        y: &[f64],
        c: f64,
        out: &mut [f64],
    ) -> (f64, f64) {
        let s = self.sweep(&Plain(y), out, &mut [], |i, acc, o, _| {
            // d from acc's length: a compile-time constant once inlined into the fixed-size kernel.
            let d = acc.len();
            let xi = &x[i * d..(i + 1) * d];
            let (mut sq, mut out_sq) = (0.0, 0.0);
            for a in 0..d {
                o[a] = xi[a] - c * acc[a];
                if LY_SQ {
                    sq += acc[a] * acc[a];
                }
                if OUT_SQ {
                    out_sq += o[a] * o[a];
                }
            }
            [sq, out_sq, 0.0]
        });
        (s[0], s[1])
    }

    /// First Horner stage ya = x - (h/4) L_B x; returns ||L_B x||_2, the control norm ||pdot||
    /// at x, free of charge, and (when `bearing_error`) the bearing error of x fused into the
    /// same pass. x is untouched, so a caller may stop here.
    pub(crate) fn rk4_first_stage(
        &self,
        h: f64,
        x: &[f64],
        ya: &mut [f64],
        bearing_error: bool,
    ) -> (f64, Option<f64>) {
        if !bearing_error {
            return (self.stage::<true, false>(x, x, h / 4.0, ya).0.sqrt(), None);
        }
        let c = h / 4.0;
        let (s, be) = self.sweep_with_bearing_error(&Plain(x), ya, &mut [], |i, acc, o, _| {
            let d = acc.len();
            let xi = &x[i * d..(i + 1) * d];
            let mut sq = 0.0;
            for a in 0..d {
                o[a] = xi[a] - c * acc[a];
                sq += acc[a] * acc[a];
            }
            [sq, 0.0, 0.0]
        });
        (s[0].sqrt(), Some(be))
    }

    /// Remaining Horner stages after [`Self::rk4_first_stage`]: x <- R(-h L_B) x; the previous
    /// x is left in `yb`. Returns ||x_new||_2^2 (fused into the last stage).
    pub(crate) fn rk4_finish_step(
        &self,
        h: f64,
        x: &mut Vec<f64>,
        ya: &mut [f64],
        yb: &mut Vec<f64>,
    ) -> f64 {
        self.stage::<false, false>(x, ya, h / 3.0, yb);
        self.stage::<false, false>(x, yb, h / 2.0, ya);
        let (_, new_sq) = self.stage::<false, true>(x, ya, h, yb);
        std::mem::swap(x, yb);
        new_sq
    }

    /// One RK4 step x <- R(-h L_B) x, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, in Horner form with
    /// work vectors `ya`, `yb` (internal order). Returns ||L_B x|| at the start of the step.
    pub fn rk4_step(&self, h: f64, x: &mut Vec<f64>, ya: &mut [f64], yb: &mut Vec<f64>) -> f64 {
        let (lx, _) = self.rk4_first_stage(h, x, ya, false);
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
        if self.perm.is_identity() {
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
                        let g =
                            nalgebra::Vector3::from_column_slice(&self.bearings[e * 3..e * 3 + 3]);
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
                    gram.symmetric_eigenvalues()
                        .iter()
                        .copied()
                        .fold(f64::INFINITY, f64::min)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::csr_to_dense;
    use crate::assembly::bearing_laplacian;
    use crate::dynamics::test_support::{
        dist, fig4a, fig5a, norm, random_formation, ring_with_chords, Lcg,
    };

    #[test]
    fn operator_build_leaves_the_bearing_cache_empty_and_matches_it_bitwise() {
        for (n, d, undirected) in [(6, 2, false), (300, 2, true), (250, 3, false)] {
            let fresh = random_formation(&mut Lcg(11), n, d, 3.0 / n as f64, undirected);
            let cached = random_formation(&mut Lcg(11), n, d, 3.0 / n as f64, undirected);
            let _ = cached.bearings();
            for ordering in [AgentOrdering::Identity, AgentOrdering::ReverseCuthillMcKee] {
                for wide in [false, true] {
                    let a = BearingOperator::build(&fresh, ordering, wide);
                    let b = BearingOperator::build(&cached, ordering, wide);
                    assert!(
                        !fresh.bearings_cached(),
                        "the build filled the formation's cache"
                    );
                    let bits = |op: &BearingOperator| {
                        op.bearings.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                    };
                    assert_eq!(bits(&a), bits(&b));
                    let mut g = vec![0.0; d];
                    a.for_each_edge(|_, i, j, bearing| {
                        let (ui, uj) = (a.user_index(i), a.user_index(j));
                        let k = cached
                            .out_edges(ui)
                            .iter()
                            .copied()
                            .find(|&e| cached.edges()[e][1] == uj)
                            .unwrap();
                        fresh.bearing_into(k, &mut g);
                        assert_eq!(bearing, cached.bearing(k));
                        assert_eq!(&g[..], cached.bearing(k));
                    });
                }
            }
        }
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
            let s = op.sweep_impl::<false, false, _, _>(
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

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx_kernels_give_the_bits_of_the_baseline() {
        if !cpu_has_avx() {
            eprintln!("no AVX on this CPU: only the baseline kernels run here");
            return;
        }
        /// A nonlinear term with a division and a square root, like the bearing-only law's.
        struct Normalised;
        impl EdgeTerm for Normalised {
            fn add_fixed<const D: usize>(
                &self,
                e: usize,
                _: usize,
                _: usize,
                yi: &[f64; D],
                yj: &[f64; D],
                g: &[f64; D],
                acc: &mut [f64; D],
            ) {
                let sq: f64 = (0..D).map(|a| (yj[a] - yi[a]).powi(2)).sum();
                let inv = 1.0 / (sq.sqrt() + e as f64 * 1e-3);
                for a in 0..D {
                    acc[a] += (yj[a] - yi[a]) * inv - g[a];
                }
            }
            fn add_dynamic(
                &self,
                _: usize,
                _: usize,
                _: usize,
                _: &[f64],
                _: &[f64],
                _: &[f64],
                _: &mut [f64],
            ) {
                unreachable!("the fixed-size kernels only")
            }
        }
        fn both<const D: usize, const NEG: bool, const EDGE: bool>(
            op: &BearingOperator,
            x: &[f64],
        ) {
            let Topology::Narrow(adj) = &op.topology else {
                panic!("a small operator is narrow");
            };
            let epilogue = |i: usize, acc: &[f64], o: &mut [f64], b: &mut [f64]| {
                let mut sq = 0.0;
                for a in 0..acc.len() {
                    o[a] = x[i * acc.len() + a] - 0.37 * acc[a];
                    b[a] = acc[a];
                    sq += o[a] * o[a];
                }
                [sq, acc[0], i as f64]
            };
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let run = |avx: bool, linear: bool| {
                let (mut a, mut b) = (vec![0.0; x.len()], vec![0.0; x.len()]);
                let input = Plain(x);
                // SAFETY (avx): cpu_has_avx() was checked above.
                let sums = match (avx, linear) {
                    (false, true) => op.block_fixed::<D, NEG, EDGE, _, _, _>(
                        adj, &input, 0, &mut a, &mut b, &epilogue,
                    ),
                    (true, true) => unsafe {
                        op.block_fixed_avx::<D, NEG, EDGE, _, _, _>(
                            adj, &input, 0, &mut a, &mut b, &epilogue,
                        )
                    },
                    (false, false) => op.terms_block_fixed::<D, _, _, _, _>(
                        adj,
                        &Normalised,
                        &input,
                        0,
                        &mut a,
                        &mut b,
                        &epilogue,
                    ),
                    (true, false) => unsafe {
                        op.terms_block_fixed_avx::<D, _, _, _, _>(
                            adj,
                            &Normalised,
                            &input,
                            0,
                            &mut a,
                            &mut b,
                            &epilogue,
                        )
                    },
                };
                (bits(&a), bits(&b), bits(&sums))
            };
            for linear in [true, false] {
                let (baseline, avx) = (run(false, linear), run(true, linear));
                assert!(baseline.2[0] != 0, "the sweep did some work");
                assert_eq!(
                    baseline, avx,
                    "d = {D}, NEG = {NEG}, EDGE = {EDGE}, linear = {linear}"
                );
            }
        }
        let mut rng = Lcg(23);
        for (n, d, undirected) in [
            (400, 2, false),
            (300, 2, true),
            (350, 3, false),
            (200, 3, true),
        ] {
            let f = random_formation(&mut rng, n, d, 4.0 / n as f64, undirected);
            let op = BearingOperator::with_ordering(&f, AgentOrdering::Identity);
            // Magnitudes over many binades, so rounding differences would show.
            let x: Vec<f64> = (0..n * d)
                .map(|k| rng.next() * 10f64.powi((k % 9) as i32 - 4))
                .collect();
            if d == 2 {
                both::<2, false, false>(&op, &x);
                both::<2, true, false>(&op, &x);
                both::<2, false, true>(&op, &x);
            } else {
                both::<3, false, false>(&op, &x);
                both::<3, true, false>(&op, &x);
                both::<3, false, true>(&op, &x);
            }
        }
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
            let axpy = Axpy {
                x: &x,
                c: 0.3,
                k: &k,
            };
            let (mut a1, mut b1, mut a2, mut b2) = (
                vec![0.0; 7 * d],
                vec![0.0; 7 * d],
                vec![0.0; 7 * d],
                vec![0.0; 7 * d],
            );
            let s1 =
                op.sweep_impl::<false, false, _, _>(&axpy, &mut a1, &mut b1, &epi, false, false);
            let s2 =
                op.sweep_impl::<false, false, _, _>(&axpy, &mut a2, &mut b2, &epi, false, true);
            assert!(dist(&a1, &a2) < 1e-15 && dist(&b1, &b2) < 1e-14);
            assert!((s1[0] - s2[0]).abs() < 1e-15 && (s1[1] - s2[1]).abs() < 1e-15);
            // And the on-the-fly x + c k gather is L_B applied to that vector.
            let y: Vec<f64> = x.iter().zip(&k).map(|(a, b)| a + 0.3 * b).collect();
            let expected = bearing_laplacian(&f).matvec(&y);
            assert!(dist(&a1, &expected) < 1e-13 * (1.0 + norm(&expected)));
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
                    let order: Vec<usize> = (0..n).map(|k| op.user_index(k)).collect();
                    assert!((0..n).all(|k| op.internal_index(order[k]) == k));
                    assert_eq!(
                        matches!(op.perm, Renumbering::Wide { .. }),
                        wide && ordering != AgentOrdering::Identity
                    );
                    let mut sorted = order.clone();
                    sorted.sort_unstable();
                    assert_eq!(
                        sorted,
                        (0..n).collect::<Vec<_>>(),
                        "{ordering:?} is a permutation"
                    );
                    let mut out = vec![0.0; n * d];
                    let sq = op.apply(&x, &mut out);
                    assert!(
                        dist(&out, &expected) < 1e-13 * norm(&expected),
                        "{ordering:?} wide={wide}"
                    );
                    assert!((sq.sqrt() - norm(&expected)).abs() < 1e-12 * norm(&expected));
                    assert!((op.bearing_error(&x) - be_expected).abs() < 1e-11 * be_expected);
                    assert_eq!(op.to_user(&op.to_internal(&x)), x);
                    assert_eq!(
                        op.bounds(),
                        BearingOperator::build(&f, AgentOrdering::Identity, false).bounds()
                    );
                }
            }
        }
        // Small formations keep the user's order under Auto.
        assert_eq!(
            BearingOperator::new(&fig4a()).ordering(),
            AgentOrdering::Identity
        );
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
                        edges.extend_from_slice(&[
                            perm[gx * side + gy] as i64,
                            perm[hx as usize * side + hy as usize] as i64,
                        ]);
                    }
                }
            }
        }
        let f = Formation::new(p, d, &edges).unwrap();
        let spread = |ordering| {
            let op = BearingOperator::with_ordering(&f, ordering);
            let Topology::Narrow(adj) = &op.topology else {
                panic!("u32 indices expected")
            };
            let gaps: Vec<usize> = (0..n)
                .flat_map(|k| {
                    (adj.offsets[k] as usize..adj.offsets[k + 1] as usize).map(move |e| (k, e))
                })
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
        assert!(
            identity < 0.05 && hilbert > 0.6 && rcm > 0.2,
            "{identity} {hilbert} {rcm}"
        );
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
            assert!(
                rho <= b.spectral_radius_bound * (1.0 + 1e-12),
                "rho {rho} > {b:?}"
            );
            assert!(
                norm2 <= b.norm_bound * (1.0 + 1e-12),
                "||L|| {norm2} > {b:?}"
            );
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
        let expected: Vec<f64> = (0..8)
            .map(|r| (0..5).map(|k| coef[k] * powers[k][r]).sum())
            .collect();
        let (mut x, mut ya, mut yb) = (x0.clone(), vec![0.0; 8], vec![0.0; 8]);
        let lx = op.rk4_step(h, &mut x, &mut ya, &mut yb);
        assert!(dist(&x, &expected) < 1e-15 * 8.0);
        assert!((lx - norm(&powers[1])).abs() < 1e-15);
    }

    #[test]
    fn fused_bearing_error_and_negated_sweeps_agree_with_the_separate_passes() {
        let mut rng = Lcg(19);
        for (n, d) in [(3000usize, 2usize), (2600, 3), (40, 5)] {
            let f = ring_with_chords(&mut rng, n, d);
            let op = BearingOperator::new(&f);
            let x: Vec<f64> = (0..n * d).map(|_| rng.next()).collect();
            let xi = op.to_internal(&x);
            let (mut plain, mut neg) = (vec![0.0; n * d], vec![0.0; n * d]);
            let copy = |_: usize, acc: &[f64], o: &mut [f64], _: &mut [f64]| {
                o.copy_from_slice(acc);
                [acc.iter().map(|v| v * v).sum(), 0.0, 0.0]
            };
            let (s, be) = op.sweep_with_bearing_error(&Plain(&xi), &mut plain, &mut [], copy);
            let sn = op.sweep_negated(&Plain(&xi), &mut neg, &mut [], copy);
            assert_eq!(s, sn);
            assert!(plain.iter().zip(&neg).all(|(a, b)| *a == -*b));
            let separate = op.bearing_error_internal(&xi);
            assert!(
                (be - separate).abs() <= 1e-13 * separate,
                "{be} vs {separate}"
            );
            let reference: f64 = f.projected_edge_errors(&x).unwrap().iter().sum();
            assert!((be - reference).abs() <= 1e-11 * reference);
            // The first RK4 stage reports the same two numbers.
            let mut ya = vec![0.0; n * d];
            let (cn, fused) = op.rk4_first_stage(0.01, &xi, &mut ya, true);
            assert_eq!(fused, Some(be));
            assert_eq!(cn, s[0].sqrt());
        }
    }

    #[test]
    fn records_are_appended_in_the_users_order_without_a_zero_fill() {
        let mut rng = Lcg(37);
        let n = 2500;
        let f = ring_with_chords(&mut rng, n, 2);
        let op = BearingOperator::new(&f);
        assert_ne!(op.ordering(), AgentOrdering::Identity);
        let x: Vec<f64> = (0..n * 2).map(|_| rng.next()).collect();
        let mut out = Vec::with_capacity(3 * n * 2);
        out.extend_from_slice(&[7.0; 4]);
        op.append_user_order(&op.to_internal(&x), &mut out);
        assert_eq!(&out[..4], &[7.0; 4]);
        assert_eq!(&out[4..], &x[..]);
    }
}
