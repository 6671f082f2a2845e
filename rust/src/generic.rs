//! Generic (combinatorial) bearing rigidity: does a graph admit an infinitesimally bearing rigid
//! realization (Zhao & Zelazo, CDC 2015, Definition 2 / Theorem 2: rank R_B = dn - d - 1)?
//!
//! Bearing rigidity is a generic property (the rank of R_B, Lemma 1(a), is the same for almost all
//! positions), and it is the classical *parallel rigidity*. Whiteley's theorem for parallel
//! redrawings: take every edge d - 1 times; the generic rank of R_B is the rank of the
//! (k, l) = (d, d + 1) count matroid of that multigraph, i.e. the size of its largest sub-multigraph
//! D with |D'| <= d |V(D')| - (d + 1) for every nonempty D' ⊆ D. In R^2 this is Laman's (2, 3) count.
//!
//! Two independent methods:
//! - [`generic_rigidity`]: a Lee–Streinu (k, l) pebble game with component detection on the
//!   multigraph (exact, deterministic; O(n) per pebble search in the worst case; an edge with an
//!   end of accepted degree < k is accepted in O(1) without a search, searches are breadth-first
//!   so they stop at the nearest free pebble; a rigid graph is decided by the rank-only game, its
//!   one component being all of V, and only for a flexible graph are the components of the final
//!   accepted edges grown, each once, from the tight closure of one of its edges through an
//!   incrementally maintained reverse adjacency ([`PebbleGame::final_components`]);
//!   [`is_generically_rigid`] plays the rank-only game ([`PebbleGame::rank_only`]);
//! - [`random_rank_mod_p`]: the exact rank, modulo a random 48-bit prime, of a bearing rigidity
//!   matrix at a random integer realization (Monte Carlo, one-sided error; see its docs), by
//!   sparse Gaussian elimination with Markowitz pivoting ([`sparse_rank_mod_p`]), first on the
//!   rows of the pebble game's basis (which prove rigidity alone when they reach d n - d - 1);
//!   once the active rows have filled in (expander-like graphs), the rest is gathered into a
//!   dense matrix and finished by blocked dense elimination mod p (`modular::dense_rank`).
//!
//! Edge direction is ignored: the rows of R_B for (i, j) and (j, i) are negatives of each other,
//! so a graph is treated as a set of unordered vertex pairs; repeated or opposite edges collapse to
//! one pair (the later copies are reported as redundant).

use crate::error::{try_vec, BearingError, Result};
use crate::modular::Montgomery;
pub use crate::rng::SplitMix64;

#[cfg(test)]
#[path = "generic_reference.rs"]
mod reference;

/// Largest ambient dimension accepted: the algorithms are polynomial in d, this bound only keeps
/// an accidental huge `d` from allocating d·n columns.
pub const MAX_DIMENSION: usize = 256;

// ---------------------------------------------------------------------------------------------
// Input validation
// ---------------------------------------------------------------------------------------------

/// Bytes per agent the pebble game keeps (pebbles, out-lists, component lists, search marks,
/// parents, the reverse-adjacency offsets) plus one singleton component per isolated agent.
const PEBBLE_BYTES_PER_AGENT: usize = 8 + 24 + 24 + 8 + 8 + 2 * 8 + 32;
/// Bytes per matrix column (d per agent) of the modular rank: pivot slot, accumulator,
/// the realization, and the RCM order's per-agent arrays amortised over d >= 2 columns.
const MODULAR_BYTES_PER_COLUMN: usize = 24 + 8 + 8 + 40;

/// Checks the counts: n >= 2 and 2 <= d <= MAX_DIMENSION (`InvalidParameter`), and that the
/// per-agent memory of the algorithms is addressable at all (`InvalidParameter`: such an n is
/// impossible on any machine) and fits in the memory available now (`TooLarge`). This runs
/// before any allocation, so a huge n is refused at once instead of aborting the process or
/// waking the out-of-memory killer (allocations that merely look possible can still be
/// overcommitted and fail only when touched).
pub fn check_counts(n: usize, d: usize) -> Result<()> {
    if n < 2 {
        return Err(BearingError::parameter(format!(
            "n must be >= 2 (generic rigidity of at least two agents); got n = {n}"
        )));
    }
    if !(2..=MAX_DIMENSION).contains(&d) {
        return Err(BearingError::parameter(format!(
            "d must be in 2..={MAX_DIMENSION}; got d = {d}"
        )));
    }
    let bytes = n
        .checked_mul(PEBBLE_BYTES_PER_AGENT)
        .zip(
            d.checked_mul(n)
                .and_then(|c| c.checked_mul(MODULAR_BYTES_PER_COLUMN)),
        )
        .map(|(a, b)| a.max(b))
        .filter(|&b| b <= isize::MAX as usize);
    let Some(bytes) = bytes else {
        return Err(BearingError::parameter(format!(
            "n = {n} agents in R^{d} is impossible: the per-agent arrays alone would exceed the address space"
        )));
    };
    check_working_memory(&format!("n = {n} agents in R^{d}"), bytes as f64)
}

/// Refuses (`TooLarge`, a `ResourceLimitError` in Python) working memory of `bytes` for `what`
/// when it exceeds [`available_memory_bytes`]: a factorization whose factor cannot fit is
/// refused before it is allocated (an over-committed allocation would otherwise be killed by
/// the OOM killer, or abort the process, when its pages are touched).
pub(crate) fn check_working_memory(what: &str, bytes: f64) -> Result<()> {
    check_working_memory_against(what, bytes, available_memory_bytes())
}

/// [`check_working_memory`] against a given number of available bytes (None: unknown, accept).
pub(crate) fn check_working_memory_against(
    what: &str,
    bytes: f64,
    available: Option<u64>,
) -> Result<()> {
    match available {
        Some(a) if bytes.is_nan() || bytes > a as f64 => Err(BearingError::too_large(format!(
            "{what} needs about {bytes:.3e} bytes of working memory; {:.3e} bytes are available",
            a as f64
        ))),
        _ => Ok(()),
    }
}

/// MemAvailable of /proc/meminfo (Linux), None elsewhere or when unreadable.
pub(crate) fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// Checks the counts ([`check_counts`]), endpoints in 0..n and no self-loops.
pub fn validate_graph(n: usize, edges: &[[usize; 2]], d: usize) -> Result<()> {
    check_counts(n, d)?;
    for (k, &[i, j]) in edges.iter().enumerate() {
        if i >= n || j >= n {
            return Err(BearingError::invalid(format!(
                "edge {k} = ({i}, {j}) refers to an agent outside 0..{} (n = {n} agents, 0-based)",
                n.saturating_sub(1)
            )));
        }
        if i == j {
            return Err(BearingError::invalid(format!(
                "edge {k} = ({i}, {j}) is a self-loop"
            )));
        }
    }
    Ok(())
}

/// The unordered pairs of `edges` in first-occurrence order, and for every input edge the index
/// of its pair and whether it is the first occurrence of that pair.
pub(crate) fn collapse_pairs(edges: &[[usize; 2]]) -> (Vec<[usize; 2]>, Vec<(usize, bool)>) {
    let mut seen: std::collections::HashMap<(usize, usize), usize> =
        std::collections::HashMap::new();
    let mut pairs = Vec::new();
    let mut of_edge = Vec::with_capacity(edges.len());
    for &[i, j] in edges {
        let key = (i.min(j), i.max(j));
        match seen.get(&key) {
            Some(&p) => of_edge.push((p, false)),
            None => {
                seen.insert(key, pairs.len());
                of_edge.push((pairs.len(), true));
                pairs.push([key.0, key.1]);
            }
        }
    }
    (pairs, of_edge)
}

// ---------------------------------------------------------------------------------------------
// (k, l) pebble game with components (Lee & Streinu, "Pebble game algorithms and sparse graphs",
// Discrete Math. 2008), for k <= l < 2k on multigraphs without loops.
// ---------------------------------------------------------------------------------------------

/// `against_t` of [`PebbleGame::meets_a_found_component_again`] before T exists (stamps count up
/// from 1 and never reach it).
const NO_T: u64 = u64::MAX;

/// Incremental (k, l)-sparsity tester. Every vertex starts with k pebbles; an accepted edge is
/// oriented and covered by one pebble of its tail, so out-degree + free pebbles = k at every
/// vertex. An edge uv is independent iff l + 1 pebbles can be gathered on {u, v}.
///
/// Components are the maximal *tight* vertex sets (spanning k|V'| - l accepted edges). For
/// k < l < 2k two of them share at most one vertex and the accepted edges inside a component span
/// every further edge between its vertices, so an edge with both ends in one component is
/// rejected without a search.
///
/// Two modes. [`PebbleGame::new`] maintains the exact components: after an accepted edge whose
/// closure is tight, the maximal tight set is grown *locally* from that closure through the
/// incrementally maintained reverse adjacency (a vertex joins when no free pebble is reachable from
/// it), so a detection costs about the size of the new component and its boundary, not Θ(n + m).
/// [`PebbleGame::rank_only`] (the rank and the accepted copies only, as needed by
/// [`is_generically_rigid`]) skips component detection: it remembers the tight closure of every
/// *rejected* edge in a union-find of tight sets (two tight sets sharing two vertices have a tight
/// union), grows those sets by every vertex with k accepted edges into one of them
/// ([`PebbleGame::join_known_tight_sets`]), and so rejects later edges inside them without a
/// search. Both modes accept exactly the
/// same edges (the greedy basis of the count matroid in insertion order).
///
/// Two speed-ups keep the game near-linear on Laman-type graphs (measured: 10^5 Henneberg agents
/// in the benches' README, "Session 8"): an edge with an end u of accepted degree < k is accepted
/// without a search and oriented out of u (proof at `shortcut_end`; which edges are accepted
/// does not depend on the orientation, so the basis is unchanged), and the pebble search is
/// breadth-first, so it stops at the nearest free pebble and reverses a shortest path.
pub struct PebbleGame {
    k: usize,
    l: usize,
    pebbles: Vec<usize>,
    /// Heads of the oriented accepted edges leaving each vertex (length k - pebbles[v]).
    out: Vec<Vec<usize>>,
    /// Tails of the oriented accepted edges entering each vertex (maintained incrementally).
    inn: Vec<Vec<usize>>,
    /// Exact components maintained (`new`) or rank only (`rank_only`).
    track_components: bool,
    /// Alive component ids of each vertex.
    vertex_components: Vec<Vec<usize>>,
    /// Sorted vertex lists; `None` once absorbed into a larger component.
    components: Vec<Option<Vec<usize>>>,
    /// Rank-only mode: union-find node of a known tight set containing each vertex (or MAX).
    label: Vec<usize>,
    /// Rank-only mode: union-find parents of the tight-set nodes.
    tight_parent: Vec<usize>,
    /// Rank-only mode: vertices to test for joining a known tight set (vertex, root).
    joiners: Vec<(usize, usize)>,
    accepted: usize,
    /// Vertices visited by all pebble searches and closures so far (the game's work).
    work: u64,
    // Scratch space for the searches.
    mark: Vec<u64>,
    visit: Vec<u64>,
    bad: Vec<u64>,
    component_mark: Vec<u64>,
    /// [`PebbleGame::final_components`]: the accepted edges are final, so a tight set through a
    /// pair outside every found component meets each found one in at most one vertex.
    final_pass: bool,
    /// Final pass: found components met by the current closure or growth search, and by T.
    component_seen: Vec<u64>,
    component_in_t: Vec<u64>,
    stamp: u64,
    parent: Vec<usize>,
    stack: Vec<usize>,
    members: Vec<usize>,
    trail: Vec<usize>,
}

impl PebbleGame {
    /// A game on `n` vertices for the (k, l) count with exact components; requires
    /// 1 <= k <= l < 2k.
    pub fn new(n: usize, k: usize, l: usize) -> Result<Self> {
        Self::with_mode(n, k, l, true)
    }

    /// A game that tracks the rank (and which edges are accepted) but not the components.
    pub fn rank_only(n: usize, k: usize, l: usize) -> Result<Self> {
        Self::with_mode(n, k, l, false)
    }

    fn with_mode(n: usize, k: usize, l: usize, track_components: bool) -> Result<Self> {
        if !(k >= 1 && k <= l && l < 2 * k) {
            return Err(BearingError::invalid(format!(
                "the pebble game with components needs 1 <= k <= l < 2k; got k = {k}, l = {l}"
            )));
        }
        let what = "pebble game";
        Ok(PebbleGame {
            k,
            l,
            pebbles: try_vec(k, n, what)?,
            out: try_vec(Vec::new(), n, what)?,
            inn: try_vec(Vec::new(), n, what)?,
            track_components,
            vertex_components: try_vec(Vec::new(), if track_components { n } else { 0 }, what)?,
            components: Vec::new(),
            label: try_vec(usize::MAX, if track_components { 0 } else { n }, what)?,
            tight_parent: Vec::new(),
            joiners: Vec::new(),
            accepted: 0,
            work: 0,
            mark: try_vec(0, n, what)?,
            visit: try_vec(0, n, what)?,
            bad: try_vec(0, n, what)?,
            component_mark: Vec::new(),
            final_pass: false,
            component_seen: Vec::new(),
            component_in_t: Vec::new(),
            stamp: 0,
            parent: try_vec(usize::MAX, n, what)?,
            stack: Vec::new(),
            members: Vec::new(),
            trail: Vec::new(),
        })
    }

    pub fn n(&self) -> usize {
        self.pebbles.len()
    }

    /// Number of accepted (independent) edges so far: the rank of the count matroid.
    pub fn accepted(&self) -> usize {
        self.accepted
    }

    /// Vertices visited by the game's searches so far (pebble searches and closures).
    pub fn work(&self) -> u64 {
        self.work
    }

    fn next_stamp(&mut self) -> u64 {
        self.stamp += 1;
        self.stamp
    }

    fn tight_root(&mut self, mut x: usize) -> usize {
        while self.tight_parent[x] != x {
            let up = self.tight_parent[self.tight_parent[x]];
            self.tight_parent[x] = up;
            x = up;
        }
        x
    }

    /// Do u and v lie in a common known tight set? With components tracked this is exact (a
    /// common component); in rank-only mode it may miss (the search then decides).
    pub fn same_component(&mut self, u: usize, v: usize) -> bool {
        if !self.track_components {
            let (a, b) = (self.label[u], self.label[v]);
            return a != usize::MAX && b != usize::MAX && self.tight_root(a) == self.tight_root(b);
        }
        let (a, b) = if self.vertex_components[u].len() <= self.vertex_components[v].len() {
            (u, v)
        } else {
            (v, u)
        };
        self.vertex_components[a].iter().any(|&c| {
            self.components[c]
                .as_ref()
                .is_some_and(|vs| vs.binary_search(&b).is_ok())
        })
    }

    /// Reverses the oriented edge p -> z (both adjacency lists).
    fn reverse_edge(&mut self, p: usize, z: usize) {
        let pos = self.out[p]
            .iter()
            .position(|&h| h == z)
            .expect("path edge exists");
        self.out[p].swap_remove(pos);
        self.out[z].push(p);
        let pos = self.inn[z]
            .iter()
            .position(|&t| t == p)
            .expect("reverse edge exists");
        self.inn[z].swap_remove(pos);
        self.inn[p].push(z);
    }

    /// Moves one free pebble to `start` from a vertex reachable along oriented edges, never from
    /// `blocked`, reversing the path. Returns false if there is none.
    fn fetch_pebble(&mut self, start: usize, blocked: usize) -> bool {
        let s = self.next_stamp();
        self.mark[start] = s;
        self.mark[blocked] = s;
        self.stack.clear();
        self.stack.push(start);
        let mut found = usize::MAX;
        // Breadth-first: the nearest free pebble, so the search stays near `start` when free
        // pebbles lie close (and the reversed path is a shortest one).
        let mut head = 0;
        'search: while head < self.stack.len() {
            let x = self.stack[head];
            head += 1;
            for t in 0..self.out[x].len() {
                let y = self.out[x][t];
                if self.mark[y] == s {
                    continue;
                }
                self.mark[y] = s;
                self.parent[y] = x;
                if self.pebbles[y] > 0 {
                    found = y;
                    break 'search;
                }
                self.stack.push(y);
            }
        }
        self.work += head as u64;
        if found == usize::MAX {
            return false;
        }
        // Reverse every edge parent[z] -> z on the path: z now covers it with the pebble that
        // travels backwards, and `start` ends up with one more free pebble.
        let mut z = found;
        while z != start {
            let p = self.parent[z];
            self.reverse_edge(p, z);
            z = p;
        }
        self.pebbles[found] -= 1;
        self.pebbles[start] += 1;
        true
    }

    /// Moves free pebbles onto u and v (never more than k on one) until they hold `want`;
    /// returns whether they do. For `want` <= l this always succeeds on a sparse graph; a failure
    /// for l + 1 means u and v lie in a common tight set (Lee & Streinu).
    fn gather(&mut self, u: usize, v: usize, want: usize) -> bool {
        while self.pebbles[u] + self.pebbles[v] < want {
            if self.pebbles[u] < self.k && self.fetch_pebble(u, v) {
                continue;
            }
            if self.pebbles[v] < self.k && self.fetch_pebble(v, u) {
                continue;
            }
            return false;
        }
        true
    }

    /// Tries to add the edge uv; returns whether it is independent of the accepted edges
    /// (`TooLarge` if the bookkeeping of a new component cannot be allocated).
    ///
    /// # Panics
    /// If u == v or either is out of range (callers validate first, see [`validate_graph`]).
    pub fn insert(&mut self, u: usize, v: usize) -> Result<bool> {
        assert!(
            u != v && u < self.n() && v < self.n(),
            "insert needs two distinct vertices in range"
        );
        // O(1) acceptance (see `shortcut_end`): orient the edge out of its low-degree end.
        if let Some((low, other)) = self.shortcut_end(u, v) {
            self.out[low]
                .try_reserve(1)
                .and_then(|_| self.inn[other].try_reserve(1))
                .map_err(|_| BearingError::too_large("pebble game: out of memory"))?;
            self.pebbles[low] -= 1;
            self.out[low].push(other);
            self.inn[other].push(low);
            self.accepted += 1;
            self.after_shortcut(low, other)?;
            return Ok(true);
        }
        if self.same_component(u, v) {
            return Ok(false);
        }
        if !self.gather(u, v, self.l + 1) {
            if !self.track_components {
                self.remember_tight_closure(u, v);
            }
            return Ok(false);
        }
        let (tail, head) = if self.pebbles[u] > 0 { (u, v) } else { (v, u) };
        self.pebbles[tail] -= 1;
        self.out[tail]
            .try_reserve(1)
            .and_then(|_| self.inn[head].try_reserve(1))
            .map_err(|_| BearingError::too_large("pebble game: out of memory"))?;
        self.out[tail].push(head);
        self.inn[head].push(tail);
        self.accepted += 1;
        if self.track_components {
            self.detect_component(u, v)?;
        } else {
            self.join_known_tight_sets(u, v);
        }
        Ok(true)
    }

    /// Accepted degree of v (edges of either orientation).
    fn degree(&self, v: usize) -> usize {
        self.out[v].len() + self.inn[v].len()
    }

    /// Accepted copies of the pair uw, counted from u's lists (callers pass a low-degree u).
    fn multiplicity(&self, u: usize, w: usize) -> usize {
        self.out[u]
            .iter()
            .chain(&self.inn[u])
            .filter(|&&x| x == w)
            .count()
    }

    /// The O(1) acceptance rule: if an endpoint u of the new edge uw has accepted degree
    /// deg(u) <= k - 1 and the pair uw has fewer than 2k - l accepted copies, the edge is
    /// independent. Proof: a dependent uw lies in a tight set H (k|H| - l accepted edges) with
    /// u, w in H. If |H| = 2, H = {u, w} spans only the copies of uw, fewer than 2k - l = k|H| - l.
    /// If |H| >= 3, H - u spans at least k|H| - l - deg(u) >= k|H - u| - l + 1 > 0 accepted
    /// edges on |H - u| >= 2 vertices, against the sparsity of the accepted edges. The edge is
    /// oriented out of u, which has a free pebble (out-degree <= deg(u) <= k - 1); the game's
    /// invariants (out-degree + free pebbles = k everywhere, accepted edges (k, l)-sparse) hold for
    /// any such orientation, so later searches stay exact. Returns (u, w) with u the low end.
    fn shortcut_end(&self, u: usize, v: usize) -> Option<(usize, usize)> {
        let limit = 2 * self.k - self.l;
        [(u, v), (v, u)]
            .into_iter()
            .find(|&(a, b)| self.degree(a) < self.k && self.multiplicity(a, b) < limit)
    }

    /// Bookkeeping after an edge uw accepted by [`Self::shortcut_end`] (u the low end, now of
    /// degree <= k). A tight set H containing u and w that did not exist before is either
    /// H = {u, w} (the pair now has 2k - l copies) or, for |H| >= 3, has H - u tight with all
    /// k edges of u inside H (H - u spans >= k|H| - l - deg(u) edges, at most k|H - u| - l by
    /// sparsity, so deg(u) = k). So while deg(u) < k only the pair can become tight; once
    /// deg(u) = k, with components tracked l pebbles are gathered on {u, w} and the general
    /// detection runs. In rank-only mode the known tight sets grow by
    /// [`Self::join_known_tight_sets`] (which covers u with all k edges into one known set).
    fn after_shortcut(&mut self, u: usize, w: usize) -> Result<()> {
        let deg = self.degree(u);
        if self.track_components {
            if deg < self.k {
                if self.multiplicity(u, w) == 2 * self.k - self.l {
                    self.add_component(vec![u.min(w), u.max(w)]);
                }
                return Ok(());
            }
            // The detection needs the l free pebbles of a tight set through u and w on u and w
            // (the ordinary game leaves them there after gathering l + 1): gather them first.
            self.gather(u, w, self.l);
            return self.detect_component(u, w);
        }
        self.join_known_tight_sets(u, w);
        Ok(())
    }

    /// Rank-only mode, after an accepted edge xy: grows the known tight sets by the
    /// vertex-addition rule. A vertex z outside a known tight set S with at least k accepted edge
    /// copies into S makes S + z tight (it spans k|S| - l + k = k|S + z| - l edges, the most the
    /// sparsity allows), so z joins S, and z's unlabelled neighbours are tested against S in turn.
    /// A rigid cluster growing one vertex at a time (a shuffled edge list of a triangulated grid)
    /// is then known at once, and later edges inside it are rejected without a search (a failed
    /// search walks the whole closure of the edge's ends). Exact: only tight sets are recorded.
    fn join_known_tight_sets(&mut self, x: usize, y: usize) {
        for (a, b) in [(x, y), (y, x)] {
            if self.label[a] == usize::MAX && self.label[b] != usize::MAX {
                let root = self.tight_root(self.label[b]);
                self.joiners.push((a, root));
            }
        }
        self.drain_joiners();
    }

    /// Tests the queued (vertex, root) pairs of [`Self::join_known_tight_sets`].
    fn drain_joiners(&mut self) {
        while let Some((z, root)) = self.joiners.pop() {
            if self.label[z] != usize::MAX {
                continue;
            }
            let deg = self.degree(z);
            self.work += deg as u64;
            let mut inside = 0;
            for t in 0..deg {
                let w = self.neighbour(z, t);
                if self.label[w] != usize::MAX && self.tight_root(self.label[w]) == root {
                    inside += 1;
                }
            }
            if inside < self.k {
                continue;
            }
            self.label[z] = root;
            self.queue_unlabelled_neighbours(z, root);
        }
    }

    /// Queues z's unlabelled neighbours to be tested against the known tight set `root`.
    fn queue_unlabelled_neighbours(&mut self, z: usize, root: usize) {
        for t in 0..self.degree(z) {
            let w = self.neighbour(z, t);
            if self.label[w] == usize::MAX {
                self.joiners.push((w, root));
            }
        }
    }

    /// The t-th accepted neighbour of z (out-list first, then in-list; one entry per copy).
    fn neighbour(&self, z: usize, t: usize) -> usize {
        let outs = self.out[z].len();
        if t < outs {
            self.out[z][t]
        } else {
            self.inn[z][t - outs]
        }
    }

    /// Final pass: stamps y's found components with `stamp` (in `component_seen`); returns whether
    /// one of them already carried it, or already meets T (`component_in_t` == `against_t`;
    /// [`NO_T`] when there is no T yet).
    fn meets_a_found_component_again(&mut self, y: usize, stamp: u64, against_t: u64) -> bool {
        let mut again = false;
        for t in 0..self.vertex_components[y].len() {
            let c = self.vertex_components[y][t];
            again |= self.component_seen[c] == stamp || self.component_in_t[c] == against_t;
            self.component_seen[c] = stamp;
        }
        again
    }

    /// Final pass: marks y's found components as meeting T.
    fn mark_found_components_in_t(&mut self, y: usize, in_t: u64) {
        for t in 0..self.vertex_components[y].len() {
            let c = self.vertex_components[y][t];
            self.component_in_t[c] = in_t;
        }
    }

    /// Collects into `members` the closure of {u, v} along oriented edges, stamped `s` in `mark`;
    /// returns false (early) if it holds a free pebble outside {u, v}.
    /// In the final pass it also returns false once the closure holds two vertices of one found
    /// component C: a tight T through u, v would contain the closure, and T + C would be tight
    /// (two shared vertices), so C, maximal, would hold both u and v.
    fn closure_is_pebble_free(&mut self, u: usize, v: usize, s: u64) -> bool {
        self.mark[u] = s;
        self.mark[v] = s;
        self.members.clear();
        self.members.extend([u, v]);
        let seen = if self.final_pass {
            let seen = self.next_stamp();
            self.component_seen.resize(self.components.len(), 0);
            self.component_in_t.resize(self.components.len(), 0);
            if self.meets_a_found_component_again(u, seen, NO_T)
                | self.meets_a_found_component_again(v, seen, NO_T)
            {
                return false;
            }
            seen
        } else {
            0
        };
        let mut i = 0;
        while i < self.members.len() {
            let x = self.members[i];
            i += 1;
            for t in 0..self.out[x].len() {
                let y = self.out[x][t];
                if self.mark[y] != s {
                    if self.pebbles[y] > 0 {
                        return false;
                    }
                    if self.final_pass && self.meets_a_found_component_again(y, seen, NO_T) {
                        return false;
                    }
                    self.mark[y] = s;
                    self.members.push(y);
                }
            }
        }
        true
    }

    /// Rank-only mode, after a rejected uv: the closure of {u, v} is tight (it holds at most l
    /// free pebbles, all on u and v); merge it into the union-find of known tight sets.
    fn remember_tight_closure(&mut self, u: usize, v: usize) {
        let s = self.next_stamp();
        let pebble_free = self.closure_is_pebble_free(u, v, s);
        self.work += self.members.len() as u64;
        if !pebble_free {
            return; // cannot happen after a failed gathering; stay conservative
        }
        let node = self.tight_parent.len();
        self.tight_parent.push(node);
        // A known tight set meeting the closure in >= 2 vertices has a tight union with it.
        let seen = self.next_stamp();
        self.component_mark.resize(node + 1, 0);
        for i in 0..self.members.len() {
            let x = self.members[i];
            if self.label[x] == usize::MAX {
                self.label[x] = node;
                continue;
            }
            let r = self.tight_root(self.label[x]);
            let root = self.tight_root(node);
            if r == root {
                continue;
            }
            if self.component_mark[r] == seen {
                // second vertex of r in the closure: r and the closure merge
                self.tight_parent[r] = root;
            } else {
                // (a set met once keeps its label: x stays in a known tight set either way)
                self.component_mark[r] = seen;
            }
        }
        // Unlabelled neighbours of the new set may now have k edges into it.
        let root = self.tight_root(node);
        for i in 0..self.members.len() {
            self.queue_unlabelled_neighbours(self.members[i], root);
        }
        self.drain_joiners();
    }

    /// After accepting uv: if some tight set now contains u and v, record the maximal one.
    fn detect_component(&mut self, u: usize, v: usize) -> Result<()> {
        // Any tight set T containing u, v is closed under oriented edges and holds exactly l free
        // pebbles, all on u and v. So if u, v hold more than l, or the closure of {u, v} has a free
        // pebble elsewhere, nothing new is tight.
        if self.pebbles[u] + self.pebbles[v] > self.l {
            return Ok(());
        }
        let s = self.next_stamp();
        if !self.closure_is_pebble_free(u, v, s) {
            return Ok(());
        }
        // The closure of {u, v} is tight. The maximal tight set T is every vertex that cannot
        // reach a free pebble other than those on u, v (every nonempty closed set holds a free
        // pebble, so such a vertex reaches T). Grow T from the closure: a vertex w with an edge
        // into T joins, with everything it reaches outside T, unless that search meets a free
        // pebble or a vertex already known to reach one (then the search path is marked bad).
        let bad = self.next_stamp();
        // Final pass: T meets every found component in at most one vertex (as in the closure).
        let in_t = if self.final_pass {
            let in_t = self.next_stamp();
            for i in 0..self.members.len() {
                self.mark_found_components_in_t(self.members[i], in_t);
            }
            in_t
        } else {
            0
        };
        let mut i = 0;
        while i < self.members.len() {
            let x = self.members[i];
            i += 1;
            for t in 0..self.inn[x].len() {
                let w = self.inn[x][t];
                if self.mark[w] == s || self.bad[w] == bad {
                    continue;
                }
                self.grow_from(w, s, bad, in_t);
            }
        }
        let mut members = std::mem::take(&mut self.members);
        members.sort_unstable();
        self.add_component(members.clone());
        members.clear();
        self.members = members;
        Ok(())
    }

    /// One step of the growth of T (stamped `s` in `mark`): searches from w along oriented edges
    /// outside T. No free pebble and no bad vertex reached: every vertex visited joins T
    /// (appended to `members`). Otherwise the path from w to the pebble (or bad vertex) is bad.
    ///
    /// In the final pass (`in_t` = the stamp of the found components meeting T) a search that
    /// would bring a second vertex of a found component into T (one already meeting T, or met
    /// twice by the search) cannot end without a hit (T meets every found component in at most
    /// one vertex), so it stops and only w is marked bad.
    fn grow_from(&mut self, w: usize, s: u64, bad: u64, in_t: u64) {
        let seen = self.next_stamp();
        self.trail.clear();
        self.stack.clear();
        self.visit[w] = seen;
        self.parent[w] = usize::MAX;
        self.trail.push(w);
        let check = self.final_pass;
        if check && self.meets_a_found_component_again(w, seen, in_t) {
            self.bad[w] = bad;
            return;
        }
        let mut hit = if self.pebbles[w] > 0 { w } else { usize::MAX };
        if hit == usize::MAX {
            self.stack.push(w);
        }
        'search: while let Some(x) = self.stack.pop() {
            for t in 0..self.out[x].len() {
                let y = self.out[x][t];
                if self.mark[y] == s || self.visit[y] == seen {
                    continue;
                }
                self.visit[y] = seen;
                self.parent[y] = x;
                if self.pebbles[y] > 0 || self.bad[y] == bad {
                    hit = y;
                    break 'search;
                }
                if check && self.meets_a_found_component_again(y, seen, in_t) {
                    self.bad[w] = bad;
                    return;
                }
                self.trail.push(y);
                self.stack.push(y);
            }
        }
        if hit == usize::MAX {
            for i in 0..self.trail.len() {
                let y = self.trail[i];
                self.mark[y] = s;
                if check {
                    self.mark_found_components_in_t(y, in_t);
                }
            }
            self.members.extend_from_slice(&self.trail);
        } else {
            let mut z = hit;
            while z != usize::MAX {
                self.bad[z] = bad;
                z = if z == w { usize::MAX } else { self.parent[z] };
            }
        }
    }

    /// Registers a new maximal tight set, absorbing the components it contains.
    fn add_component(&mut self, members: Vec<usize>) {
        let inside = self.next_stamp();
        for &w in &members {
            self.mark[w] = inside;
        }
        let mut absorbed = Vec::new();
        self.component_mark.resize(self.components.len(), 0);
        for &w in &members {
            for &c in &self.vertex_components[w] {
                // test each old component once: a big one is met from each of its vertices
                if self.component_mark[c] == inside {
                    continue;
                }
                self.component_mark[c] = inside;
                if let Some(vs) = &self.components[c] {
                    if vs.iter().all(|&x| self.mark[x] == inside) {
                        absorbed.push(c);
                    }
                }
            }
        }
        for c in absorbed {
            let vs = self.components[c].take().expect("alive component");
            for x in vs {
                self.vertex_components[x].retain(|&cc| cc != c);
            }
        }
        let id = self.components.len();
        for &w in &members {
            self.vertex_components[w].push(id);
        }
        self.components.push(Some(members));
    }

    /// The components (as [`Self::components`]) of the accepted edges, found once at the end of a
    /// game played in either mode: for every accepted pair not yet inside a found component, l
    /// pebbles are gathered on its ends and the maximal tight set through it is grown as after an
    /// accepted edge ([`Self::detect_component`]). The accepted edges, hence their maximal tight
    /// sets, are those of the game with components, so the answer is the same; but each component
    /// is grown once, not again every time it gains a vertex, and since the edges are final, a
    /// closure or growth that reaches a second vertex of a found component stops at once (a
    /// near-rigid 4-NN graph of 10^5 agents, one cluster of 91 224 agents and 2366 components:
    /// 4.7 s, against 18.8 s replayed with components).
    pub fn final_components(&mut self) -> Result<Vec<Vec<usize>>> {
        if !self.track_components {
            self.vertex_components = try_vec(Vec::new(), self.n(), "pebble game")?;
            self.track_components = true;
        }
        let mut pairs = Vec::new();
        pairs
            .try_reserve_exact(self.accepted)
            .map_err(|_| BearingError::too_large("pebble game: out of memory"))?;
        for x in 0..self.n() {
            pairs.extend(self.out[x].iter().map(|&y| (x, y)));
        }
        // The stop rule of the final pass holds only while it runs: an interrupted or failed pass
        // must not leave it on for later edges.
        self.final_pass = true;
        let pass = pairs.into_iter().try_for_each(|(x, y)| {
            if self.same_component(x, y) {
                return Ok(());
            }
            crate::interrupt::check()?;
            self.gather(x, y, self.l);
            self.detect_component(x, y)
        });
        self.final_pass = false;
        pass?;
        self.components()
    }

    /// The current components (each sorted, the list sorted), plus a singleton for every vertex in
    /// no component (a vertex without accepted edges).
    /// `InvalidParameter` for a [`PebbleGame::rank_only`] game (it keeps no components).
    pub fn components(&self) -> Result<Vec<Vec<usize>>> {
        if !self.track_components {
            return Err(BearingError::parameter(
                "a rank-only pebble game keeps no components",
            ));
        }
        let singletons = self
            .vertex_components
            .iter()
            .filter(|c| c.is_empty())
            .count();
        let alive = self.components.iter().flatten().count();
        let mut out: Vec<Vec<usize>> = Vec::new();
        out.try_reserve_exact(alive + singletons).map_err(|_| {
            BearingError::too_large(format!(
                "cannot allocate {} rigid components",
                alive + singletons
            ))
        })?;
        out.extend(self.components.iter().flatten().cloned());
        for w in 0..self.n() {
            if self.vertex_components[w].is_empty() {
                out.push(vec![w]);
            }
        }
        out.sort();
        Ok(out)
    }
}

/// Result of the pebble game for generic bearing rigidity in R^d.
#[derive(Debug, Clone, PartialEq)]
pub struct GenericRigidity {
    pub n: usize,
    pub d: usize,
    /// Generically infinitesimally bearing rigid: `rank == expected_rank`.
    pub rigid: bool,
    /// Generic rank of R_B = number of independent edge copies (rank of the (d, d+1) matroid on the
    /// multigraph with every pair taken d - 1 times).
    pub rank: usize,
    /// d n - d - 1, the rank of a rigid framework (Theorem 2(c) of the paper).
    pub expected_rank: usize,
    /// For every input edge, how many of its d - 1 copies were accepted (edges in input order).
    pub independent_copies: Vec<usize>,
    /// Input edges none of whose copies is independent of the edges before them (in input
    /// order), including repeated or opposite copies of an earlier pair. Removing all of them
    /// leaves the generic rank unchanged.
    pub redundant_edges: Vec<usize>,
    /// Maximal generically rigid vertex sets (sorted); an agent without edges is a singleton.
    /// Two components share at most one agent.
    pub components: Vec<Vec<usize>>,
}

/// Feeds every pair d - 1 times to `game` (pairs in order); returns the accepted copies per pair.
fn play(game: &mut PebbleGame, pairs: &[[usize; 2]], d: usize) -> Result<Vec<usize>> {
    Ok(play_in_order(game, pairs, d, 0..pairs.len(), u64::MAX)?
        .expect("an unlimited budget always finishes"))
}

/// Plays the pairs in `order` (indices into `pairs`), each up to d - 1 copies; returns the
/// accepted copies of each pair (in `pairs` order), or `None` once the game's searches have
/// visited more than `budget` vertices.
fn play_in_order(
    game: &mut PebbleGame,
    pairs: &[[usize; 2]],
    d: usize,
    order: impl IntoIterator<Item = usize>,
    budget: u64,
) -> Result<Option<Vec<usize>>> {
    let mut pair_copies = try_vec(0usize, pairs.len(), "pebble game")?;
    for p in order {
        crate::interrupt::check()?;
        let [i, j] = pairs[p];
        for _ in 0..d - 1 {
            // Once a copy is rejected, i and j lie in a common component (or no l + 1 pebbles
            // can be found), and so does every further copy: stop early.
            if !game.insert(i, j)? {
                break;
            }
            pair_copies[p] += 1;
        }
        if game.work() > budget {
            return Ok(None);
        }
    }
    Ok(Some(pair_copies))
}

/// The pairs in the order the rank-only game plays them when only the rank (or some basis) is
/// needed: by later end, then earlier end, in the vertex numbering. The rank of the count matroid
/// does not depend on the order, but the game's searches do: an edge list shuffled out of a local
/// numbering (a triangulated grid, a Henneberg construction) makes every search cross the
/// rigid clusters built so far (10^5 agents of a shuffled grid: 5.5e8 visited vertices in input
/// order, 4e3 in this one; benches/results/generic-ranks, "Session 10").
fn canonical_pair_order(pairs: &[[usize; 2]]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..pairs.len()).collect();
    order.sort_unstable_by_key(|&q| {
        let [i, j] = pairs[q];
        (i.max(j), i.min(j))
    });
    order
}

/// The rank-only game over `pairs` in [`canonical_pair_order`], stopped once its searches have
/// visited more than `budget` vertices (`None`). Returns the rank and the accepted copies of
/// each pair (in `pairs` order): a basis of the count matroid, not the input-order greedy one.
fn rank_in_canonical_order(
    n: usize,
    pairs: &[[usize; 2]],
    d: usize,
    budget: u64,
) -> Result<Option<(usize, Vec<usize>)>> {
    let mut game = PebbleGame::rank_only(n, d, d + 1)?;
    let copies = play_in_order(&mut game, pairs, d, canonical_pair_order(pairs), budget)?;
    Ok(copies.map(|c| (game.accepted(), c)))
}

/// Runs the (d, d + 1) pebble game on the graph with every pair taken d - 1 times.
pub fn generic_rigidity(n: usize, edges: &[[usize; 2]], d: usize) -> Result<GenericRigidity> {
    validate_graph(n, edges, d)?;
    let (pairs, of_edge) = collapse_pairs(edges);
    let expected_rank = d * n - d - 1;
    // A rigid graph has one component, all of V (V is tight, so it contains every tight set):
    // the rank-only game decides that without any component bookkeeping. Both games accept the
    // same copies, so a flexible graph's components are those of the final accepted edges.
    let mut game = PebbleGame::rank_only(n, d, d + 1)?;
    let pair_copies = play(&mut game, &pairs, d)?;
    let rank = game.accepted();
    let components = if rank == expected_rank {
        vec![(0..n).collect()]
    } else {
        game.final_components()?
    };
    let independent_copies: Vec<usize> = of_edge
        .iter()
        .map(|&(p, first)| if first { pair_copies[p] } else { 0 })
        .collect();
    let redundant_edges = (0..edges.len())
        .filter(|&e| independent_copies[e] == 0)
        .collect();
    Ok(GenericRigidity {
        n,
        d,
        rigid: rank == expected_rank,
        rank,
        expected_rank,
        independent_copies,
        redundant_edges,
        components,
    })
}

/// The generic rank and, for every distinct pair (first-occurrence order of `edges`, as in
/// [`collapse_pairs`]), how many of its d - 1 copies the greedy basis takes: the rank-only
/// pebble game (no component bookkeeping). Validates like [`generic_rigidity`].
pub fn generic_basis(n: usize, edges: &[[usize; 2]], d: usize) -> Result<(usize, Vec<usize>)> {
    validate_graph(n, edges, d)?;
    let (pairs, _) = collapse_pairs(edges);
    let mut game = PebbleGame::rank_only(n, d, d + 1)?;
    let copies = play(&mut game, &pairs, d)?;
    Ok((game.accepted(), copies))
}

/// Whether the graph is generically (infinitesimally) bearing rigid in R^d: the rank-only
/// pebble game, which pays for no component it would not return, played in
/// [`canonical_pair_order`] (the verdict depends on the edge set only; the order only decides
/// how far the searches walk).
pub fn is_generically_rigid(n: usize, edges: &[[usize; 2]], d: usize) -> Result<bool> {
    validate_graph(n, edges, d)?;
    let (pairs, _) = collapse_pairs(edges);
    let (rank, _) = rank_in_canonical_order(n, &pairs, d, u64::MAX)?
        .expect("an unlimited budget always finishes");
    Ok(rank == d * n - d - 1)
}

// ---------------------------------------------------------------------------------------------
// Randomized exact rank modulo a prime
// ---------------------------------------------------------------------------------------------

pub(crate) fn mul_mod_u128(a: u64, b: u64, p: u64) -> u64 {
    ((a as u128 * b as u128) % p as u128) as u64
}

fn pow_mod_u128(mut a: u64, mut e: u64, p: u64) -> u64 {
    let mut r = 1u64 % p;
    a %= p;
    while e > 0 {
        if e & 1 == 1 {
            r = mul_mod_u128(r, a, p);
        }
        a = mul_mod_u128(a, a, p);
        e >>= 1;
    }
    r
}

/// Deterministic Miller–Rabin for 64-bit integers (the seven bases of Jim Sinclair).
pub fn is_prime_u64(n: u64) -> bool {
    if n < 2 {
        return false;
    }
    for q in [2u64, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37] {
        if n.is_multiple_of(q) {
            return n == q;
        }
    }
    let s = (n - 1).trailing_zeros();
    let t = (n - 1) >> s;
    'bases: for a in [2u64, 325, 9375, 28178, 450775, 9780504, 1795265022] {
        let a = a % n;
        if a == 0 {
            continue;
        }
        let mut x = pow_mod_u128(a, t, n);
        if x == 1 || x == n - 1 {
            continue;
        }
        for _ in 1..s {
            x = mul_mod_u128(x, x, n);
            if x == n - 1 {
                continue 'bases;
            }
        }
        return false;
    }
    true
}

/// Bits of the prime of [`random_rank_mod_p`]: p in [2^47, 2^48), small enough for the dense
/// finish's 52-bit vector multiply-adds (`modular`, AVX-512 IFMA: ~5x the scalar 64-bit
/// arithmetic), large enough that the prime's share of the failure bound stays below the
/// coordinates' (r log2(2N) / 47 / #primes against r / N; benches/results/generic-ranks,
/// "Session 29").
pub const RANK_PRIME_BITS: u32 = 48;

/// A prime drawn uniformly from [2^(bits-1), 2^bits), 3 <= bits <= 63 (uniform candidates,
/// rejected until prime).
pub fn random_prime(rng: &mut SplitMix64, bits: u32) -> u64 {
    assert!((3..=63).contains(&bits), "random_prime: 3 <= bits <= 63");
    loop {
        let candidate = (1u64 << (bits - 1)) | (rng.next_u64() >> (65 - bits));
        if is_prime_u64(candidate) {
            return candidate;
        }
    }
}

/// A lower bound on the number of primes in [2^(bits-1), 2^bits) (bits >= 6), from Rosser &
/// Schoenfeld (1962): x / ln x < pi(x) (x >= 17) and pi(x) < 1.25506 x / ln x (x > 1).
pub fn prime_count_lower_bound(bits: u32) -> f64 {
    let hi = 2f64.powi(bits as i32);
    let lo = 2f64.powi(bits as i32 - 1);
    hi / hi.ln() - 1.25506 * lo / lo.ln()
}

/// A sparse integer matrix row: (column, value).
pub type SparseRow = Vec<(usize, i64)>;

/// Exact rank modulo the prime p (odd, < 2^62) of the integer matrix with `ncols` columns given by
/// sparse rows. Rows are processed in order of their first column and reduced to semi-echelon
/// form; pivot rows are stored as dense segments from their leading column, so the work is about
/// (rows) × (envelope width)^2 for a banded matrix and never more than dense elimination.
/// `rank_cap` stops early once that rank is reached (it is then known to be the rank).
pub fn rank_mod_p(rows: &[SparseRow], ncols: usize, p: u64, rank_cap: usize) -> Result<usize> {
    let mt = Montgomery::new(p);
    let mut order: Vec<usize> = (0..rows.len()).filter(|&r| !rows[r].is_empty()).collect();
    let first = |r: usize| rows[r].iter().map(|&(c, _)| c).min().unwrap_or(usize::MAX);
    order.sort_by_key(|&r| first(r));
    // pivots[c] = (segment start c, values from c on, leading value 1 in Montgomery form)
    let mut pivots: Vec<Option<Vec<u64>>> = try_vec(None, ncols, "modular rank: pivot rows")?;
    let mut acc = try_vec(0u64, ncols, "modular rank: accumulator")?;
    let mut rank = 0usize;
    for &r in &order {
        crate::interrupt::check()?;
        if rank >= rank_cap {
            break;
        }
        let mut lo = usize::MAX;
        let mut hi = 0usize;
        for &(c, v) in &rows[r] {
            acc[c] = mt.add(acc[c], mt.encode_i64(v));
            lo = lo.min(c);
            hi = hi.max(c);
        }
        let mut c = lo;
        while c <= hi {
            let f = acc[c];
            if f == 0 {
                c += 1;
                continue;
            }
            match &pivots[c] {
                Some(seg) => {
                    let end = c + seg.len();
                    for (a, &s) in acc[c..end].iter_mut().zip(seg.iter()) {
                        *a = mt.sub(*a, mt.mul(f, s));
                    }
                    hi = hi.max(end - 1);
                    c += 1;
                }
                None => {
                    let scale = mt.inv(f);
                    let seg: Vec<u64> = acc[c..=hi].iter().map(|&a| mt.mul(a, scale)).collect();
                    acc[c..=hi].iter_mut().for_each(|a| *a = 0);
                    pivots[c] = Some(seg);
                    rank += 1;
                    break;
                }
            }
        }
    }
    Ok(rank)
}

/// Exact rank modulo the prime p (odd, < 2^62) of the integer matrix with `ncols` columns given by
/// sparse rows, by right-looking sparse Gaussian elimination with Markowitz-style pivoting: the
/// next pivot column is one with the fewest active rows (a lazily updated heap of column counts)
/// and its pivot row the shortest of them, so a column met by one row is eliminated without fill
/// and low-degree agents (e.g. the last agent of a Henneberg construction) peel off for free.
/// Row operations are exact mod p, so the result is the rank of the matrix mod p whatever the
/// pivot order; only the work and the fill depend on it. `rank_cap` stops early once that rank
/// is reached. Repeated columns within a row are summed. When the active rows' density reaches
/// `dense_core_density` with at least `DENSE_CORE_MIN_COLUMNS` columns left (and the dense
/// matrix fits in the available memory), they are finished densely (`modular::dense_rank`).
pub fn sparse_rank_mod_p(
    rows: &[SparseRow],
    ncols: usize,
    p: u64,
    rank_cap: usize,
) -> Result<usize> {
    sparse_rank_mod_p_dense_at(rows, ncols, p, rank_cap, dense_core_density(p))
        .map(|(rank, _)| rank)
}

/// The active rows' density (entries over active rows x columns left) at which
/// [`sparse_rank_mod_p`] gathers them into a dense matrix and finishes with the blocked dense
/// elimination (`modular::dense_rank`): earlier when its vector kernel runs (a larger core, less
/// sparse merging). Measured on random Henneberg graphs in R^2 (a dense core of ~6000-7000
/// columns at 10^5 agents): benches/results/generic-ranks, "Session 28" (scalar, 0.3) and
/// "Session 29" (vector, 0.1).
fn dense_core_density(p: u64) -> f64 {
    match crate::modular::Kernel::best(&Montgomery::new(p)) {
        crate::modular::Kernel::Scalar => 0.3,
        #[cfg(target_arch = "x86_64")]
        crate::modular::Kernel::Ifma => 0.1,
    }
}
/// Smaller cores stay sparse (a few milliseconds either way).
const DENSE_CORE_MIN_COLUMNS: usize = 256;

/// [`sparse_rank_mod_p`] with the dense finish at the given density (`f64::INFINITY`: never,
/// 0: at the first check with at least `DENSE_CORE_MIN_COLUMNS` columns left), and the shape of
/// the dense core when there was one. The rank is the same for every choice (tested); only the
/// time and memory differ.
fn sparse_rank_mod_p_dense_at(
    rows: &[SparseRow],
    ncols: usize,
    p: u64,
    rank_cap: usize,
    dense_at: f64,
) -> Result<(usize, Option<(usize, usize)>)> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    if ncols > u32::MAX as usize || rows.len() > u32::MAX as usize {
        return Err(BearingError::too_large(
            "sparse modular rank: more than 2^32 rows or columns",
        ));
    }
    let mt = Montgomery::new(p);
    let what = "sparse modular rank";
    // Active rows: (column, value in Montgomery form), sorted by column, no zeros.
    let mut active: Vec<Vec<(u32, u64)>> = Vec::new();
    active
        .try_reserve_exact(rows.len())
        .map_err(|_| BearingError::too_large(format!("{what}: rows")))?;
    for row in rows {
        let mut r: Vec<(u32, u64)> = row
            .iter()
            .map(|&(c, v)| (c as u32, mt.encode_i64(v)))
            .collect();
        r.sort_unstable_by_key(|e| e.0);
        let mut merged: Vec<(u32, u64)> = Vec::with_capacity(r.len());
        for (c, v) in r {
            match merged.last_mut() {
                Some(last) if last.0 == c => last.1 = mt.add(last.1, v),
                _ => merged.push((c, v)),
            }
        }
        merged.retain(|e| e.1 != 0);
        active.push(merged);
    }
    let mut alive: Vec<bool> = active.iter().map(|r| !r.is_empty()).collect();
    let mut col_rows: Vec<Vec<u32>> = try_vec(Vec::new(), ncols, what)?;
    let mut count: Vec<u32> = try_vec(0u32, ncols, what)?;
    for (r, row) in active.iter().enumerate() {
        for &(c, _) in row {
            col_rows[c as usize].push(r as u32);
            count[c as usize] += 1;
        }
    }
    let mut done = try_vec(false, ncols, what)?;
    let mut heap: BinaryHeap<Reverse<(u32, u32)>> = (0..ncols)
        .filter(|&c| count[c] > 0)
        .map(|c| Reverse((count[c], c as u32)))
        .collect();
    let mut row_mark = try_vec(0u32, active.len(), what)?;
    let mut stamp = 0u32;
    let mut bucket: Vec<u32> = Vec::new();
    let mut scratch: Vec<(u32, u64)> = Vec::new();
    let mut rank = 0usize;
    let mut popped = 0u64;
    // For the switch to the dense finish: entries of the active rows, active rows, columns left.
    let mut live_entries: usize = active.iter().map(Vec::len).sum();
    let mut rows_alive = alive.iter().filter(|&&a| a).count();
    let mut columns_left = heap.len();
    let mut dense_at = dense_at;
    while let Some(Reverse((cnt, c))) = heap.pop() {
        if rank >= rank_cap {
            break;
        }
        popped += 1;
        if popped.is_multiple_of(256) {
            // Ctrl-C: with fill a pivot step can cost milliseconds (long rows), so check often
            crate::interrupt::check()?;
            if columns_left >= DENSE_CORE_MIN_COLUMNS
                && live_entries as f64 >= dense_at * rows_alive as f64 * columns_left as f64
            {
                match dense_core(&mut active, &alive, ncols)? {
                    Some((mut a, core_rows, core_cols)) => {
                        drop((col_rows, heap));
                        let core_rank = crate::modular::dense_rank(
                            &mt,
                            &mut a,
                            core_rows,
                            core_cols,
                            rank_cap - rank,
                        )?;
                        return Ok((rank + core_rank, Some((core_rows, core_cols))));
                    }
                    None => dense_at = f64::INFINITY, // no memory for it: stay sparse
                }
            }
        }
        let c = c as usize;
        if done[c] {
            continue;
        }
        if cnt != count[c] {
            // Fill only raises counts and pushes nothing (most count changes are fill); a column
            // met below its count goes back in at its count. Every live column keeps an entry at
            // or below its count, so the pivot columns come out in the same order as with a push
            // at every change.
            if cnt < count[c] {
                heap.push(Reverse((count[c], c as u32)));
            }
            continue;
        }
        done[c] = true;
        columns_left -= 1;
        // The active rows holding column c (the list may hold dead or duplicate ids).
        stamp = stamp.wrapping_add(1);
        if stamp == 0 {
            row_mark.iter_mut().for_each(|m| *m = 0);
            stamp = 1;
        }
        bucket.clear();
        for &r in &col_rows[c] {
            let ru = r as usize;
            if alive[ru]
                && row_mark[ru] != stamp
                && active[ru]
                    .binary_search_by_key(&(c as u32), |e| e.0)
                    .is_ok()
            {
                row_mark[ru] = stamp;
                bucket.push(r);
            }
        }
        col_rows[c] = Vec::new();
        if bucket.is_empty() {
            continue;
        }
        let &pivot = bucket
            .iter()
            .min_by_key(|&&r| (active[r as usize].len(), r))
            .expect("nonempty bucket");
        let pivot = pivot as usize;
        let prow = std::mem::take(&mut active[pivot]);
        alive[pivot] = false;
        rows_alive -= 1;
        live_entries -= prow.len();
        let pc = prow
            .binary_search_by_key(&(c as u32), |e| e.0)
            .expect("pivot holds c");
        let inv = mt.inv(prow[pc].1);
        for &(cc, _) in &prow {
            if cc as usize != c {
                count[cc as usize] -= 1;
                heap.push(Reverse((count[cc as usize], cc)));
            }
        }
        rank += 1;
        for &r in &bucket {
            let r = r as usize;
            if r == pivot {
                continue;
            }
            let row = std::mem::take(&mut active[r]);
            let rc = row
                .binary_search_by_key(&(c as u32), |e| e.0)
                .expect("bucket row holds c");
            let f = mt.mul(row[rc].1, inv);
            // row <- row - f * prow, merging the two sorted column lists
            scratch.clear();
            scratch
                .try_reserve(row.len() + prow.len())
                .map_err(|_| BearingError::too_large(format!("{what}: fill")))?;
            let (mut a, mut b) = (0usize, 0usize);
            while a < row.len() || b < prow.len() {
                let ca = row.get(a).map_or(u32::MAX, |e| e.0);
                let cb = prow.get(b).map_or(u32::MAX, |e| e.0);
                if ca < cb {
                    scratch.push(row[a]);
                    a += 1;
                } else if cb < ca {
                    // fill: column cb enters row r
                    if cb as usize != c {
                        let v = mt.sub(0, mt.mul(f, prow[b].1));
                        scratch.push((cb, v));
                        col_rows[cb as usize].push(r as u32);
                        count[cb as usize] += 1;
                    }
                    b += 1;
                } else {
                    let v = mt.sub(row[a].1, mt.mul(f, prow[b].1));
                    if ca as usize != c {
                        if v != 0 {
                            scratch.push((ca, v));
                        } else {
                            count[ca as usize] -= 1;
                            heap.push(Reverse((count[ca as usize], ca)));
                        }
                    }
                    a += 1;
                    b += 1;
                }
            }
            live_entries = live_entries + scratch.len() - row.len();
            if scratch.is_empty() {
                rows_alive -= 1;
                alive[r] = false; // a dependent row
                active[r] = row; // keep the allocation for reuse below
                active[r].clear();
                active[r].shrink_to_fit();
            } else {
                let mut old = row;
                std::mem::swap(&mut old, &mut scratch);
                active[r] = old;
            }
        }
    }
    Ok((rank, None))
}

/// The active rows of a sparse elimination gathered into a dense row-major matrix (their
/// columns in order of first appearance), the rows emptied; None when it cannot be allocated.
fn dense_core(
    active: &mut [Vec<(u32, u64)>],
    alive: &[bool],
    ncols: usize,
) -> Result<Option<(Vec<u64>, usize, usize)>> {
    let live: Vec<usize> = (0..active.len()).filter(|&r| alive[r]).collect();
    let mut position = try_vec(u32::MAX, ncols, "sparse modular rank: dense core")?;
    let mut cols = 0u32;
    for &r in &live {
        for &(c, _) in &active[r] {
            if position[c as usize] == u32::MAX {
                position[c as usize] = cols;
                cols += 1;
            }
        }
    }
    let cols = cols as usize;
    let entries = live.len().saturating_mul(cols);
    let bytes = entries as f64 * std::mem::size_of::<u64>() as f64;
    if check_working_memory("sparse modular rank: dense core", bytes).is_err() {
        return Ok(None);
    }
    let Ok(mut a) = try_vec(0u64, entries, "dense core") else {
        return Ok(None);
    };
    for (i, &r) in live.iter().enumerate() {
        for (c, v) in std::mem::take(&mut active[r]) {
            a[i * cols + position[c as usize] as usize] = v;
        }
    }
    Ok(Some((a, live.len(), cols)))
}

/// The rows of the integer bearing rigidity matrix W(p) used by [`random_rank_mod_p`]: for every
/// pair (i, j) with e = p_j - p_i and every a = 1..d-1 the vector w_a = e_0 δ_a - e_a δ_0 (⊥ e),
/// placed as -w_a on agent i and +w_a on agent j. Agent v's coordinate a sits in column
/// d·slot[v] + a. The row space of W(p) is contained in that of R_B(p) and equal to it when no
/// e_0 vanishes, and every entry is a linear form in p.
pub fn integer_rigidity_rows(
    pairs: &[[usize; 2]],
    positions: &[i64],
    d: usize,
    slot: &[usize],
) -> Vec<SparseRow> {
    let mut rows = Vec::with_capacity(pairs.len() * (d - 1));
    for &[i, j] in pairs {
        let e: Vec<i64> = (0..d)
            .map(|a| positions[j * d + a] - positions[i * d + a])
            .collect();
        let (ci, cj) = (d * slot[i], d * slot[j]);
        for a in 1..d {
            rows.push(vec![
                (ci + a, -e[0]),
                (ci, e[a]),
                (cj + a, e[0]),
                (cj, -e[a]),
            ]);
        }
    }
    rows
}

/// Result of [`random_rank_mod_p`].
#[derive(Debug, Clone, PartialEq)]
pub struct ModularRank {
    pub rank: usize,
    /// d n - d - 1.
    pub expected_rank: usize,
    pub rigid: bool,
    /// The prime p, uniform among the primes in [2^47, 2^48) (derived from the seed).
    pub prime: u64,
    /// Coordinates were drawn uniformly from 1..=bound.
    pub bound: u64,
    /// Upper bound on P(rank < generic rank), clipped to 1; see [`random_rank_mod_p`].
    pub failure_probability_bound: f64,
    /// The integer realization used, row-major n × d.
    pub positions: Vec<i64>,
}

/// Largest coordinate bound accepted (the matrix entries, differences of coordinates, fit in an
/// i64; they are reduced mod p).
pub const MAX_BOUND: u64 = 1 << 60;

/// Rank of a bearing rigidity matrix at a random integer realization, exactly, modulo a random
/// prime p in [2^47, 2^48) ([`RANK_PRIME_BITS`]).
///
/// Coordinates are uniform in 1..=bound (SplitMix64 seeded with `seed`; the prime comes from an
/// independent stream). The matrix W(p) of [`integer_rigidity_rows`] has row space inside that of
/// R_B(p), hence for every outcome
///     rank_p W(p) <= rank_Q W(p) <= rank R_B(p) <= generic rank,
/// and a result equal to d n - d - 1 proves generic rigidity. The error is one-sided: the rank
/// can only come out too low. With r* the generic rank and f a nonzero r*×r* minor of W (a
/// polynomial of degree <= r* in the coordinates), Schwartz–Zippel gives P(f(p) = 0) <= r*/bound;
/// otherwise |f(p)| <= (2(bound-1))^{r*} (Hadamard, each row has norm <= 2(bound-1)) has at most
/// r* log2(2 bound)/47 prime factors >= 2^47, and p is one of them with probability at most that
/// over the number of primes in the range. The reported bound uses r* <= min((d-1)·#pairs,
/// d n - d - 1).
pub fn random_rank_mod_p(
    n: usize,
    edges: &[[usize; 2]],
    d: usize,
    seed: u64,
    bound: u64,
) -> Result<ModularRank> {
    random_rank_mod_p_with_budget(n, edges, d, seed, bound, None)
}

/// Visits per vertex and pair the pebble game may spend choosing the rows of
/// [`random_rank_mod_p`] (measured at 10^5 agents in R^2: a shuffled triangulated grid needs
/// ~0.01, Henneberg graphs ~20-25, 4-NN graphs ~80, while eliminating all 4-NN rows costs about
/// as much as 16 visits per vertex and pair; benches/results/generic-ranks, "Session 10").
const GAME_VISITS_PER_ITEM: u64 = 16;

/// [`random_rank_mod_p`] with the game's budget given (`None`: the default, `GAME_VISITS_PER_ITEM`
/// per vertex and pair); the result does not depend on it, only the time (tested).
fn random_rank_mod_p_with_budget(
    n: usize,
    edges: &[[usize; 2]],
    d: usize,
    seed: u64,
    bound: u64,
    game_budget: Option<u64>,
) -> Result<ModularRank> {
    validate_graph(n, edges, d)?;
    if !(2..=MAX_BOUND).contains(&bound) {
        return Err(BearingError::parameter(format!(
            "bound must be in 2..=2**60 (coordinates are drawn from 1..=bound); got {bound}"
        )));
    }
    let (pairs, _) = collapse_pairs(edges);
    let game_budget =
        game_budget.unwrap_or(GAME_VISITS_PER_ITEM.saturating_mul((n + pairs.len()) as u64));
    let mut rng = SplitMix64::new(seed);
    let mut positions = try_vec(0i64, n * d, "random realization")?;
    positions
        .iter_mut()
        .for_each(|x| *x = rng.uniform_1_to(bound) as i64);
    let mut prime_rng = SplitMix64::new(seed ^ 0xD1B5_4A32_D192_ED03);
    let _ = prime_rng.next_u64();
    let prime = random_prime(&mut prime_rng, RANK_PRIME_BITS);
    let identity: Vec<usize> = (0..n).collect();
    let expected_rank = d * n - d - 1;
    // Fast route: the rows of a basis from the rank-only pebble game (independent generically, so
    // the elimination meets no dependent rows). If they reach d n - d - 1 mod p, that is the rank
    // of the whole matrix (it can be no larger), proven without trusting the game; otherwise
    // eliminate all rows (the exact rank mod p either way). The game only chooses rows, so it
    // gets a budget of a few visits per vertex and pair: past it (large flexible or over-braced
    // clusters, where the searches walk far) all rows are eliminated at once.
    let (generic_rank, copies) =
        rank_in_canonical_order(n, &pairs, d, game_budget)?.unwrap_or((0, Vec::new()));
    let mut rank = 0;
    if generic_rank == expected_rank {
        let basis_pairs: Vec<[usize; 2]> = pairs
            .iter()
            .zip(&copies)
            .filter(|&(_, &c)| c > 0)
            .map(|(&pr, _)| pr)
            .collect();
        let rows = integer_rigidity_rows(&basis_pairs, &positions, d, &identity);
        // keep the first c of the d - 1 rows of a pair with c accepted copies
        let mut kept = Vec::with_capacity(generic_rank);
        let mut it = rows.into_iter();
        for &c in copies.iter().filter(|&&c| c > 0) {
            for a in 0..d - 1 {
                let row = it.next().expect("d - 1 rows per pair");
                if a < c {
                    kept.push(row);
                }
            }
        }
        rank = sparse_rank_mod_p(&kept, d * n, prime, expected_rank)?;
    }
    if rank < expected_rank {
        let rows = integer_rigidity_rows(&pairs, &positions, d, &identity);
        rank = sparse_rank_mod_p(&rows, d * n, prime, expected_rank)?;
    }
    let r_max = ((d - 1) * pairs.len()).min(expected_rank) as f64;
    let sz = r_max / bound as f64;
    let divisor = r_max * (2.0 * bound as f64).log2()
        / (RANK_PRIME_BITS - 1) as f64
        / prime_count_lower_bound(RANK_PRIME_BITS);
    Ok(ModularRank {
        rank,
        expected_rank,
        rigid: rank == expected_rank,
        prime,
        bound,
        failure_probability_bound: (sz + divisor).min(1.0),
        positions,
    })
}

// ---------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    fn complete(n: usize) -> Vec<[usize; 2]> {
        let mut e = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                e.push([i, j]);
            }
        }
        e
    }

    fn cycle(n: usize) -> Vec<[usize; 2]> {
        (0..n).map(|i| [i, (i + 1) % n]).collect()
    }

    fn random_graph(rng: &mut SplitMix64, n: usize, m: usize) -> Vec<[usize; 2]> {
        (0..m)
            .map(|_| {
                let i = (rng.next_u64() % n as u64) as usize;
                let mut j = (rng.next_u64() % (n as u64 - 1)) as usize;
                if j >= i {
                    j += 1;
                }
                [i, j]
            })
            .collect()
    }

    fn modular_rank(n: usize, edges: &[[usize; 2]], d: usize, seed: u64) -> usize {
        random_rank_mod_p(n, edges, d, seed, 1 << 40).unwrap().rank
    }

    /// Dense Gaussian elimination mod p with u128 arithmetic, independent of `rank_mod_p`.
    #[allow(clippy::needless_range_loop)] // textbook index form, kept obvious on purpose
    fn dense_rank(mut a: Vec<Vec<u64>>, p: u64) -> usize {
        let cols = a.first().map_or(0, |r| r.len());
        let mut rank = 0;
        for c in 0..cols {
            let Some(piv) = (rank..a.len()).find(|&r| a[r][c] != 0) else {
                continue;
            };
            a.swap(rank, piv);
            let inv = pow_mod_u128(a[rank][c], p - 2, p);
            for r in 0..a.len() {
                if r != rank && a[r][c] != 0 {
                    let f = mul_mod_u128(a[r][c], inv, p);
                    for cc in 0..cols {
                        let s = mul_mod_u128(f, a[rank][cc], p);
                        a[r][cc] = (a[r][cc] + p - s) % p;
                    }
                }
            }
            rank += 1;
        }
        rank
    }

    /// The |e|^2 I - e e^T form of R~ (row space of P_g, scaled to integers), dense mod p.
    fn projector_form_rank(n: usize, edges: &[[usize; 2]], d: usize, pos: &[i64], p: u64) -> usize {
        let mut rows = Vec::new();
        for &[i, j] in edges {
            // i128: |e|^2 reaches 2^81 for 40-bit coordinates
            let e: Vec<i128> = (0..d)
                .map(|a| (pos[j * d + a] - pos[i * d + a]) as i128)
                .collect();
            let sq: i128 = e.iter().map(|x| x * x).sum();
            for a in 0..d {
                let mut row = vec![0u64; d * n];
                for b in 0..d {
                    let m = if a == b { sq } else { 0 } - e[a] * e[b];
                    let m = m.rem_euclid(p as i128) as u64;
                    row[j * d + b] = m;
                    row[i * d + b] = (p - m) % p;
                }
                rows.push(row);
            }
        }
        dense_rank(rows, p)
    }

    #[test]
    fn validation_messages() {
        assert!(
            matches!(generic_rigidity(1, &[], 2), Err(BearingError::InvalidParameter(m)) if m.contains("n must be >= 2"))
        );
        assert!(
            matches!(generic_rigidity(3, &[[0, 1]], 1), Err(BearingError::InvalidParameter(m)) if m.contains("d"))
        );
        assert!(
            matches!(generic_rigidity(3, &[[0, 3]], 2), Err(BearingError::InvalidInput(m)) if m.contains("edge 0"))
        );
        assert!(
            matches!(generic_rigidity(3, &[[0, 1], [2, 2]], 2), Err(BearingError::InvalidInput(m)) if m.contains("self-loop"))
        );
        assert!(
            matches!(random_rank_mod_p(3, &[[0, 1]], 2, 0, 1), Err(BearingError::InvalidParameter(m)) if m.contains("bound"))
        );
        assert!(PebbleGame::new(3, 2, 4).is_err());
    }

    #[test]
    fn huge_agent_counts_are_refused_before_allocating() {
        // Impossible on any machine: the per-agent arrays overflow the address space.
        for n in [1usize << 62, usize::MAX] {
            assert!(
                matches!(generic_rigidity(n, &[[0, 1]], 2), Err(BearingError::InvalidParameter(m)) if m.contains("impossible"))
            );
            assert!(matches!(
                random_rank_mod_p(n, &[[0, 1]], 2, 0, 10),
                Err(BearingError::InvalidParameter(_))
            ));
        }
        // Addressable but larger than this machine's memory: TooLarge, not an abort.
        let big = 1_000_000_000_000usize;
        assert!(
            matches!(generic_rigidity(big, &[[0, 1]], 2), Err(BearingError::TooLarge(m)) if m.contains("bytes"))
        );
        assert!(matches!(
            random_rank_mod_p(big, &[[0, 1]], 3, 0, 10),
            Err(BearingError::TooLarge(_))
        ));
        // try_vec itself turns an impossible allocation into TooLarge.
        assert!(matches!(
            rank_mod_p(&[], usize::MAX / 2, 7, 1),
            Err(BearingError::TooLarge(_))
        ));
    }

    #[test]
    fn miller_rabin_matches_trial_division() {
        let trial = |n: u64| {
            n >= 2
                && (2..)
                    .take_while(|q| q * q <= n)
                    .all(|q| !n.is_multiple_of(q))
        };
        for n in 0..5000u64 {
            assert_eq!(is_prime_u64(n), trial(n), "n = {n}");
        }
        assert!(is_prime_u64((1 << 61) - 1)); // Mersenne prime
        assert!(!is_prime_u64(((1u64 << 31) - 1) * ((1 << 31) + 11))); // composite, 62-bit
        let mut rng = SplitMix64::new(7);
        for bits in [5, 48, 62, 63] {
            for _ in 0..20 {
                let p = random_prime(&mut rng, bits);
                assert!(p >> (bits - 1) == 1 && is_prime_u64(p), "{p}, {bits} bits");
            }
        }
    }

    /// The game only chooses which rows `random_rank_mod_p` eliminates first: with no budget (the
    /// game always finishes), the default one and none at all (all rows eliminated at once) the
    /// whole result is the same, on rigid, over-braced, flexible and shuffled graphs.
    #[test]
    fn random_rank_mod_p_does_not_depend_on_the_game_budget() {
        let mut rng = SplitMix64::new(99);
        for trial in 0..48u64 {
            let d = [2, 3][(trial % 2) as usize];
            let n = 3 + (rng.next_u64() % 30) as usize;
            let mut edges = henneberg(&mut rng, n);
            match trial % 4 {
                0 => {}
                1 => edges.extend(random_graph(&mut rng, n, n)),
                2 => edges.truncate(edges.len() - 1 - (rng.next_u64() % 3) as usize),
                _ => edges = knn_graph(&mut rng, n, 3),
            }
            shuffle(&mut rng, &mut edges);
            if edges.is_empty() {
                edges.push([0, 1]);
            }
            let runs: Vec<ModularRank> = [Some(u64::MAX), None, Some(0)]
                .into_iter()
                .map(|b| random_rank_mod_p_with_budget(n, &edges, d, trial, 1 << 30, b).unwrap())
                .collect();
            assert_eq!(runs[0], runs[1], "trial {trial}");
            assert_eq!(runs[0], runs[2], "trial {trial}");
            assert_eq!(
                runs[0].rigid,
                is_generically_rigid(n, &edges, d).unwrap(),
                "trial {trial}"
            );
        }
        // a zero budget really stops the game (at the first search)
        let grid = crate::test_graphs::triangulated_grid(6, true);
        let (pairs, _) = collapse_pairs(&grid);
        assert!(rank_in_canonical_order(36, &pairs, 2, 0).unwrap().is_none());
        assert!(rank_in_canonical_order(36, &pairs, 2, u64::MAX)
            .unwrap()
            .is_some());
    }

    #[test]
    fn sparse_rank_matches_dense_rank() {
        let p = random_prime(&mut SplitMix64::new(5), 62);
        let mut rng = SplitMix64::new(17);
        for trial in 0..60 {
            let (nr, nc) = (1 + trial % 9, 1 + (trial * 7) % 11);
            let mut sparse = Vec::new();
            let mut dense = Vec::new();
            for _ in 0..nr {
                let mut row = vec![0i64; nc];
                // small values and few nonzeros so that dependencies actually occur
                for _ in 0..(1 + rng.next_u64() % 3) {
                    row[(rng.next_u64() % nc as u64) as usize] = (rng.next_u64() % 5) as i64 - 2;
                }
                sparse.push(
                    row.iter()
                        .enumerate()
                        .filter(|(_, &v)| v != 0)
                        .map(|(c, &v)| (c, v))
                        .collect(),
                );
                dense.push(row.iter().map(|&v| v.rem_euclid(p as i64) as u64).collect());
            }
            assert_eq!(
                rank_mod_p(&sparse, nc, p, usize::MAX).unwrap(),
                dense_rank(dense, p),
                "trial {trial}"
            );
        }
    }

    /// The Markowitz elimination against the envelope elimination and dense u128 elimination, on
    /// random sparse matrices with many dependent rows and repeated columns within a row.
    #[test]
    fn markowitz_rank_matches_envelope_and_dense_rank() {
        let p = random_prime(&mut SplitMix64::new(6), 62);
        let mut rng = SplitMix64::new(18);
        for trial in 0..200 {
            let (nr, nc) = (1 + trial % 13, 1 + (trial * 7) % 12);
            let mut sparse: Vec<SparseRow> = Vec::new();
            let mut dense = Vec::new();
            for _ in 0..nr {
                let mut row = vec![0i64; nc];
                let mut s: SparseRow = Vec::new();
                for _ in 0..(1 + rng.next_u64() % 4) {
                    let c = (rng.next_u64() % nc as u64) as usize;
                    let v = (rng.next_u64() % 5) as i64 - 2;
                    row[c] += v;
                    s.push((c, v));
                }
                sparse.push(s);
                dense.push(row.iter().map(|&v| v.rem_euclid(p as i64) as u64).collect());
            }
            // a few exact combinations of earlier rows, so that dependencies are certain
            if nr > 2 {
                let mut comb: SparseRow = sparse[0].clone();
                comb.extend(sparse[1].iter().map(|&(c, v)| (c, -3 * v)));
                let drow: Vec<u64> = (0..nc)
                    .map(|c| {
                        let v: i64 = comb.iter().filter(|e| e.0 == c).map(|e| e.1).sum();
                        v.rem_euclid(p as i64) as u64
                    })
                    .collect();
                sparse.push(comb);
                dense.push(drow);
            }
            let want = dense_rank(dense, p);
            assert_eq!(
                sparse_rank_mod_p(&sparse, nc, p, usize::MAX).unwrap(),
                want,
                "trial {trial}"
            );
            assert_eq!(rank_mod_p(&sparse, nc, p, usize::MAX).unwrap(), want);
            if want > 0 {
                assert_eq!(
                    sparse_rank_mod_p(&sparse, nc, p, want - 1).unwrap(),
                    want - 1
                );
            }
        }
    }

    /// The dense finish (forced at the first check, at the default density, never) gives the
    /// rank of the sparse elimination and of the envelope elimination, on rigidity matrices of
    /// rigid, over-braced and flexible graphs in R^2 and R^3 (dependent rows included) and on
    /// random sparse matrices; with a rank cap too.
    #[test]
    fn dense_finish_gives_the_sparse_rank() {
        let mut rng = SplitMix64::new(71);
        // a 62-bit prime (scalar dense kernel) and random_rank_mod_p's 48-bit kind (the vector
        // kernel where the CPU has it)
        let primes = [
            random_prime(&mut rng, 62),
            random_prime(&mut rng, RANK_PRIME_BITS),
            random_prime(&mut rng, RANK_PRIME_BITS),
        ];
        let mut forced_cores = 0;
        for trial in 0..12u64 {
            let p = primes[trial as usize / 4];
            let d = 2 + (trial % 2) as usize;
            let n = 150 + (rng.next_u64() % 250) as usize;
            let mut edges = henneberg(&mut rng, n);
            match trial % 4 {
                1 => edges.truncate(edges.len() - 5), // flexible
                2 => {
                    for _ in 0..n / 3 {
                        let i = (rng.next_u64() % n as u64) as usize;
                        let j = (i + 1 + (rng.next_u64() % (n as u64 - 1)) as usize) % n;
                        edges.push([i, j]);
                    }
                }
                3 => shuffle(&mut rng, &mut edges),
                _ => {}
            }
            let (pairs, _) = collapse_pairs(&edges);
            let positions: Vec<i64> = (0..n * d)
                .map(|_| rng.uniform_1_to(1 << 30) as i64)
                .collect();
            let identity: Vec<usize> = (0..n).collect();
            let rows = integer_rigidity_rows(&pairs, &positions, d, &identity);
            let nc = d * n;
            let (never, core) =
                sparse_rank_mod_p_dense_at(&rows, nc, p, usize::MAX, f64::INFINITY).unwrap();
            assert!(core.is_none());
            let (forced, core) = sparse_rank_mod_p_dense_at(&rows, nc, p, usize::MAX, 0.0).unwrap();
            forced_cores += core.is_some() as usize;
            assert_eq!(forced, never, "trial {trial}");
            assert_eq!(sparse_rank_mod_p(&rows, nc, p, usize::MAX).unwrap(), never);
            assert_eq!(rank_mod_p(&rows, nc, p, usize::MAX).unwrap(), never);
            assert!(never < d * n - d);
            if trial % 4 != 1 {
                assert_eq!(
                    never,
                    d * n - d - 1,
                    "Henneberg graphs are rigid, trial {trial}"
                );
            }
            let cap = never - 7;
            assert_eq!(
                sparse_rank_mod_p_dense_at(&rows, nc, p, cap, 0.0)
                    .unwrap()
                    .0,
                cap
            );
        }
        // random sparse rows with exact dependencies (copies and sums of earlier rows)
        for trial in 0..6u64 {
            let p = primes[trial as usize % 2];
            let nc = 300 + (rng.next_u64() % 200) as usize;
            let nr = nc / 2 + (rng.next_u64() % nc as u64) as usize;
            let mut rows: Vec<SparseRow> = (0..nr)
                .map(|_| {
                    (0..(2 + rng.next_u64() % 6))
                        .map(|_| {
                            let c = (rng.next_u64() % nc as u64) as usize;
                            (c, (rng.next_u64() % 9) as i64 - 4)
                        })
                        .collect()
                })
                .collect();
            for k in 0..nr / 10 {
                let mut comb = rows[k].clone();
                comb.extend(rows[k + 1].iter().map(|&(c, v)| (c, 5 * v)));
                rows.push(comb);
            }
            let want = rank_mod_p(&rows, nc, p, usize::MAX).unwrap();
            let (forced, core) = sparse_rank_mod_p_dense_at(&rows, nc, p, usize::MAX, 0.0).unwrap();
            forced_cores += core.is_some() as usize;
            assert_eq!(forced, want, "random trial {trial}");
            assert_eq!(
                sparse_rank_mod_p_dense_at(&rows, nc, p, usize::MAX, f64::INFINITY)
                    .unwrap()
                    .0,
                want
            );
        }
        // the dense finish did run (else this test would not test it)
        assert!(forced_cores >= 12, "only {forced_cores} dense cores");
    }

    /// `random_rank_mod_p` (basis rows, then all rows) against the envelope elimination of all
    /// rows of W at the same realization and prime, on random graphs and Henneberg graphs.
    #[test]
    fn fast_modular_rank_equals_the_rank_of_all_rows() {
        let mut rng = SplitMix64::new(41);
        for trial in 0..80u64 {
            let d = 2 + (trial % 3) as usize;
            let n = 3 + (rng.next_u64() % 30) as usize;
            let edges = if trial % 2 == 0 {
                let m = (rng.next_u64() % (3 * n as u64)) as usize + 1;
                random_graph(&mut rng, n, m)
            } else {
                henneberg(&mut rng, n)
            };
            for bound in [3u64, 1 << 40] {
                let r = random_rank_mod_p(n, &edges, d, trial, bound).unwrap();
                let (pairs, _) = collapse_pairs(&edges);
                let identity: Vec<usize> = (0..n).collect();
                let rows = integer_rigidity_rows(&pairs, &r.positions, d, &identity);
                let want = rank_mod_p(&rows, d * n, r.prime, usize::MAX).unwrap();
                assert_eq!(
                    r.rank, want,
                    "trial {trial}, n = {n}, d = {d}, bound {bound}"
                );
            }
        }
    }

    /// The rank-only game (used by `is_generically_rigid` and the modular rank) accepts the same
    /// copies as the game with components, on random graphs with many redundant edges.
    /// A vertex with k edges into a known tight set joins it, and so, in turn, does a neighbour
    /// that now has k edges into the grown set: later edges inside are rejected without a search.
    #[test]
    fn vertices_with_k_edges_into_a_known_tight_set_join_it() {
        let mut game = PebbleGame::rank_only(6, 2, 3).unwrap();
        for [u, v] in [[0, 1], [1, 2], [0, 2]] {
            assert!(game.insert(u, v).unwrap());
        }
        // the repeated pair is rejected by a search; its closure, the triangle, becomes known
        assert!(!game.insert(0, 1).unwrap());
        // 4 hangs on 2 and 3 before 3 hangs on the triangle: 3 joins, then 4 (cascade)
        for [u, v] in [[4, 2], [4, 3], [3, 0], [3, 1]] {
            assert!(game.insert(u, v).unwrap());
        }
        for [u, v] in [[3, 2], [4, 0], [4, 1]] {
            assert!(game.same_component(u, v));
            let work = game.work();
            assert!(!game.insert(u, v).unwrap());
            assert_eq!(game.work(), work, "edge {u}-{v} searched");
        }
        // 5 has one edge into the set: not known to be inside, and its second edge is accepted
        assert!(game.insert(5, 0).unwrap());
        assert!(!game.same_component(5, 1));
        assert!(game.insert(5, 1).unwrap());
        assert!(game.same_component(5, 2));
        assert_eq!(game.accepted(), 2 * 6 - 3);
    }

    #[test]
    fn rank_only_game_accepts_the_same_copies() {
        let mut rng = SplitMix64::new(77);
        for trial in 0..200u64 {
            let d = 2 + (trial % 3) as usize;
            let n = 2 + (rng.next_u64() % 40) as usize;
            let m = (rng.next_u64() % (4 * n as u64 + 3)) as usize;
            let edges = random_graph(&mut rng, n, m);
            let g = generic_rigidity(n, &edges, d).unwrap();
            let (rank, copies) = generic_basis(n, &edges, d).unwrap();
            assert_eq!(rank, g.rank, "trial {trial}");
            let (_, of_edge) = collapse_pairs(&edges);
            for (e, &(p, first)) in of_edge.iter().enumerate() {
                if first {
                    assert_eq!(copies[p], g.independent_copies[e], "trial {trial}");
                }
            }
            assert_eq!(is_generically_rigid(n, &edges, d).unwrap(), g.rigid);
        }
        assert!(PebbleGame::rank_only(3, 2, 3)
            .unwrap()
            .components()
            .is_err());
    }

    /// A random Henneberg (type I and II) Laman graph on n >= 2 vertices.
    fn henneberg(rng: &mut SplitMix64, n: usize) -> Vec<[usize; 2]> {
        let mut edges = vec![[0, 1]];
        for v in 2..n {
            let a = (rng.next_u64() % v as u64) as usize;
            let mut b = (rng.next_u64() % (v as u64 - 1)) as usize;
            if b >= a {
                b += 1;
            }
            if v < 3 || rng.next_u64().is_multiple_of(2) {
                edges.extend([[v, a], [v, b]]);
            } else {
                let k = (rng.next_u64() % edges.len() as u64) as usize;
                let [x, y] = edges.swap_remove(k);
                let mut c = (rng.next_u64() % v as u64) as usize;
                while c == x || c == y {
                    c = (c + 1) % v;
                }
                edges.extend([[v, x], [v, y], [v, c]]);
            }
        }
        edges
    }

    fn shuffle(rng: &mut SplitMix64, edges: &mut [[usize; 2]]) {
        for i in (1..edges.len()).rev() {
            let j = (rng.next_u64() % (i as u64 + 1)) as usize;
            edges.swap(i, j);
        }
    }

    /// Each agent joined to its k nearest others (random points in the unit square), as a
    /// kNN sensing graph: rigid, over-braced or flexible depending on k.
    fn knn_graph(rng: &mut SplitMix64, n: usize, k: usize) -> Vec<[usize; 2]> {
        let pts: Vec<(f64, f64)> = (0..n)
            .map(|_| {
                let x = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
                let y = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
                (x, y)
            })
            .collect();
        let mut edges = Vec::new();
        for i in 0..n {
            let mut by: Vec<(f64, usize)> = (0..n)
                .filter(|&j| j != i)
                .map(|j| {
                    (
                        (pts[i].0 - pts[j].0).powi(2) + (pts[i].1 - pts[j].1).powi(2),
                        j,
                    )
                })
                .collect();
            by.sort_by(|a, b| a.partial_cmp(b).unwrap());
            edges.extend(by.iter().take(k).map(|&(_, j)| [i, j]));
        }
        edges
    }

    /// The fast game (acceptance shortcut, breadth-first searches, rank-only game first) gives
    /// exactly the result of the reference game (`generic_reference.rs`, the game before the
    /// shortcut) -- rank, rigid, independent copies, redundant edges and components -- on random
    /// graph families in R^2, R^3 and R^4: Henneberg (construction order and shuffled), Henneberg
    /// with extra braces, Henneberg with edges removed (flexible), kNN graphs, uniform random
    /// graphs, and disjoint unions of rigid pieces joined by a few edges.
    #[test]
    fn fast_game_matches_the_reference_game() {
        let mut rng = SplitMix64::new(2026);
        for trial in 0..360u64 {
            let d = [2, 2, 3, 4][(trial % 4) as usize];
            let n = 2 + (rng.next_u64() % 60) as usize;
            let family = (trial / 4) % 9;
            let mut edges = match family {
                0 => henneberg(&mut rng, n),
                1 => {
                    let mut e = henneberg(&mut rng, n);
                    shuffle(&mut rng, &mut e);
                    e
                }
                2 => {
                    // over-braced: extra random pairs, shuffled in
                    let mut e = henneberg(&mut rng, n);
                    let extra = 1 + (rng.next_u64() % (n as u64)) as usize;
                    e.extend(random_graph(&mut rng, n, extra));
                    shuffle(&mut rng, &mut e);
                    e
                }
                3 => {
                    // flexible: a few edges removed
                    let mut e = henneberg(&mut rng, n);
                    shuffle(&mut rng, &mut e);
                    let drop = (1 + rng.next_u64() % 4) as usize;
                    e.truncate(e.len().saturating_sub(drop));
                    e
                }
                4 => {
                    let k = 2 + (rng.next_u64() % 5) as usize;
                    knn_graph(&mut rng, n, k)
                }
                5 => {
                    let m = (rng.next_u64() % (3 * n as u64 + 3)) as usize;
                    random_graph(&mut rng, n, m)
                }
                6 => {
                    // two Henneberg pieces sharing nothing, joined by 0..3 edges
                    let a = 1 + n / 2;
                    let b = n - a;
                    let mut e = henneberg(&mut rng, a);
                    if b >= 2 {
                        e.extend(henneberg(&mut rng, b).iter().map(|&[x, y]| [x + a, y + a]));
                    }
                    for _ in 0..rng.next_u64() % 4 {
                        let x = (rng.next_u64() % a as u64) as usize;
                        let y = a + (rng.next_u64() % (b.max(1) as u64)) as usize;
                        if y < n {
                            e.push([x, y]);
                        }
                    }
                    shuffle(&mut rng, &mut e);
                    e
                }
                7 => {
                    let side = 2 + (rng.next_u64() % 6) as usize;
                    let mut e = crate::test_graphs::triangulated_grid(side, trial % 8 < 4);
                    if trial % 3 == 0 {
                        shuffle(&mut rng, &mut e);
                    }
                    e
                }
                _ => {
                    // repeated and opposite pairs
                    let mut e = henneberg(&mut rng, n);
                    let copies: Vec<[usize; 2]> =
                        e.iter().step_by(3).map(|&[x, y]| [y, x]).collect();
                    e.extend(copies);
                    shuffle(&mut rng, &mut e);
                    e
                }
            };
            let nn = if family == 7 {
                edges.iter().flatten().max().map_or(2, |&x| x + 1).max(2)
            } else {
                n
            };
            if edges.is_empty() {
                edges.push([0, 1]);
            }
            let want = reference::reference_generic_rigidity(nn, &edges, d).unwrap();
            let got = generic_rigidity(nn, &edges, d).unwrap();
            assert_eq!(
                got, want,
                "trial {trial}, family {family}, n = {nn}, d = {d}"
            );
            let (rank, copies) = generic_basis(nn, &edges, d).unwrap();
            let (want_rank, want_copies) =
                reference::reference_generic_basis(nn, &edges, d).unwrap();
            assert_eq!((rank, &copies), (want_rank, &want_copies), "trial {trial}");
            assert_eq!(is_generically_rigid(nn, &edges, d).unwrap(), want.rigid);
            // the canonical order has the same rank, and its copies are a basis: independent (a
            // fresh reference game accepts every one) and as many as the rank
            let (pairs, _) = collapse_pairs(&edges);
            let (canonical_rank, canonical_copies) =
                rank_in_canonical_order(nn, &pairs, d, u64::MAX)
                    .unwrap()
                    .unwrap();
            assert_eq!(canonical_rank, want.rank, "trial {trial}");
            assert_eq!(
                canonical_copies.iter().sum::<usize>(),
                want.rank,
                "trial {trial}"
            );
            let basis: Vec<[usize; 2]> = pairs
                .iter()
                .zip(&canonical_copies)
                .flat_map(|(&pr, &c)| std::iter::repeat_n(pr, c))
                .collect();
            let independent = reference::reference_generic_rigidity(nn, &basis, d).unwrap();
            assert_eq!(
                independent.rank, want.rank,
                "trial {trial}: basis not independent"
            );
            assert_eq!(
                independent.independent_copies.iter().sum::<usize>(),
                basis.len(),
                "trial {trial}"
            );
            // and the game with components played on a flexible or rigid graph alike
            let mut game = PebbleGame::new(nn, d, d + 1).unwrap();
            let c = play(&mut game, &pairs, d).unwrap();
            assert_eq!(c, want_copies, "trial {trial}");
            assert_eq!(game.components().unwrap(), want.components, "trial {trial}");
        }
    }

    /// The acceptance shortcut alone: a vertex with fewer than k accepted edges takes any new
    /// pair (below 2k - l copies) without a search; in R^3 (k = 3, l = 4) a pair takes two copies.
    #[test]
    fn shortcut_accepts_low_degree_ends() {
        let mut g = PebbleGame::rank_only(4, 3, 4).unwrap();
        assert!(g.insert(0, 1).unwrap() && g.insert(0, 1).unwrap());
        // a third copy: the pair {0, 1} spans 2 = 2k - l copies, tight, dependent
        assert!(!g.insert(0, 1).unwrap());
        assert_eq!(g.accepted(), 2);
        let mut g = PebbleGame::new(3, 2, 3).unwrap();
        assert!(g.insert(0, 1).unwrap() && g.insert(1, 2).unwrap() && g.insert(0, 2).unwrap());
        assert!(!g.insert(2, 0).unwrap());
        assert_eq!(g.components().unwrap(), vec![vec![0, 1, 2]]);
    }

    #[test]
    fn closed_forms_in_the_plane() {
        // Triangle, K4 (one redundant edge), K4 minus an edge (rigid, Laman), 4-cycle (flexible).
        let g = generic_rigidity(3, &complete(3), 2).unwrap();
        assert!(g.rigid && g.rank == 3 && g.redundant_edges.is_empty());
        assert_eq!(g.components, vec![vec![0, 1, 2]]);
        let g = generic_rigidity(4, &complete(4), 2).unwrap();
        assert!(g.rigid && g.rank == 5 && g.redundant_edges == vec![5]);
        let k4_minus = vec![[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]];
        assert!(is_generically_rigid(4, &k4_minus, 2).unwrap());
        let g = generic_rigidity(4, &cycle(4), 2).unwrap();
        assert!(!g.rigid && g.rank == 4);
        assert_eq!(
            g.components,
            vec![vec![0, 1], vec![0, 3], vec![1, 2], vec![2, 3]]
        );
    }

    #[test]
    fn four_cycle_rigid_in_3d_not_in_2d() {
        // (d-1)·4 edge copies against dn - d - 1: 4 < 5 in R^2, 8 = 8 in R^3, 12 > 11 in R^4
        // (every 3-vertex path carries 2(d-1) <= 3d - d - 1 copies, so the count is met).
        for (d, rigid, rank) in [(2, false, 4), (3, true, 8), (4, true, 11)] {
            let g = generic_rigidity(4, &cycle(4), d).unwrap();
            assert_eq!((g.rigid, g.rank), (rigid, rank), "d = {d}");
            for seed in 0..3 {
                let r = random_rank_mod_p(4, &cycle(4), d, seed, 1 << 40).unwrap();
                assert_eq!(r.rank, rank, "d = {d}, seed = {seed}");
                // the same from the |e|^2 I - e e^T form of R~, by dense elimination
                assert_eq!(
                    projector_form_rank(4, &cycle(4), d, &r.positions, r.prime),
                    rank
                );
            }
        }
        // A path is never rigid for n >= 3; a single edge always is.
        for d in 2..6 {
            assert!(!is_generically_rigid(3, &[[0, 1], [1, 2]], d).unwrap());
            assert!(is_generically_rigid(2, &[[1, 0]], d).unwrap());
        }
    }

    #[test]
    fn directions_and_duplicates_collapse() {
        let e = vec![[0, 1], [1, 0], [1, 2], [0, 1], [2, 0]];
        let g = generic_rigidity(3, &e, 3).unwrap();
        // A triangle in R^3 has rank 3·3 - 4 = 5 < 6 copies: the last pair keeps one copy only.
        assert_eq!(g.independent_copies, vec![2, 0, 2, 0, 1]);
        assert_eq!(g.redundant_edges, vec![1, 3]);
        assert!(g.rigid && g.rank == 5);
        assert_eq!(modular_rank(3, &e, 3, 1), 5);
    }

    #[test]
    fn two_triangles_sharing_a_vertex() {
        let e = vec![[0, 1], [1, 2], [2, 0], [2, 3], [3, 4], [4, 2]];
        let g = generic_rigidity(5, &e, 2).unwrap();
        assert!(!g.rigid && g.rank == 6 && g.expected_rank == 7);
        assert_eq!(g.components, vec![vec![0, 1, 2], vec![2, 3, 4]]);
        // In every R^d the two triangles scale independently about the shared agent: rank
        // 2(2d - 1) = 4d - 2 against 4d - 1, although the multigraph has 6(d - 1) >= 4d - 1 copies
        // for d >= 3 (each triangle carries one redundant copy).
        for d in 3..6 {
            let g = generic_rigidity(5, &e, d).unwrap();
            assert!(
                !g.rigid && g.rank == 4 * d - 2 && g.expected_rank == 4 * d - 1,
                "d = {d}"
            );
            assert_eq!(g.components, vec![vec![0, 1, 2], vec![2, 3, 4]]);
            assert_eq!(modular_rank(5, &e, d, 2), 4 * d - 2);
        }
    }

    #[test]
    fn k33_is_laman_and_rigid_in_the_plane() {
        let e: Vec<[usize; 2]> = (0..3).flat_map(|i| (3..6).map(move |j| [i, j])).collect();
        let g = generic_rigidity(6, &e, 2).unwrap();
        assert!(g.rigid && g.rank == 9 && g.redundant_edges.is_empty());
        assert_eq!(modular_rank(6, &e, 2, 4), 9);
    }

    #[test]
    fn integer_rows_have_the_row_space_of_the_projector_form() {
        // rank W(p) = rank of the |e|^2 I - e e^T matrix at the same integer realization.
        let mut rng = SplitMix64::new(23);
        for trial in 0..30 {
            let d = 2 + trial % 3;
            let n = 3 + trial % 5;
            let edges = random_graph(&mut rng, n, 2 + trial % 9);
            let r = random_rank_mod_p(n, &edges, d, trial as u64, 50).unwrap();
            let (pairs, _) = collapse_pairs(&edges);
            let identity: Vec<usize> = (0..n).collect();
            let rows = integer_rigidity_rows(&pairs, &r.positions, d, &identity);
            let w_rank = rank_mod_p(&rows, d * n, r.prime, usize::MAX).unwrap();
            // With no vanishing first coordinate of an edge the row spaces coincide.
            let generic_first = pairs
                .iter()
                .all(|&[i, j]| r.positions[i * d] != r.positions[j * d]);
            let proj = projector_form_rank(n, &pairs, d, &r.positions, r.prime);
            if generic_first {
                assert_eq!(w_rank, proj, "trial {trial}");
            } else {
                assert!(w_rank <= proj, "trial {trial}");
            }
        }
    }

    /// Agreement of the pebble game and the modular rank on random multigraph-free graphs, in
    /// several dimensions, plus: components are rigid (full modular rank on the induced graph).
    #[test]
    fn pebble_game_agrees_with_modular_rank() {
        let mut rng = SplitMix64::new(99);
        for trial in 0..150u64 {
            let d = 2 + (trial % 3) as usize;
            let n = 2 + (rng.next_u64() % 10) as usize;
            let m = (rng.next_u64() % (2 * n as u64 + 3)) as usize;
            let edges = random_graph(&mut rng, n, m);
            let g = generic_rigidity(n, &edges, d).unwrap();
            let r = random_rank_mod_p(n, &edges, d, trial, 1 << 40).unwrap();
            assert_eq!(
                g.rank, r.rank,
                "trial {trial}: n = {n}, d = {d}, edges = {edges:?}"
            );
            assert_eq!(g.rigid, r.rigid);
            // Removing the redundant edges keeps the rank.
            let kept: Vec<[usize; 2]> = (0..edges.len())
                .filter(|e| !g.redundant_edges.contains(e))
                .map(|e| edges[e])
                .collect();
            assert_eq!(generic_rigidity(n, &kept, d).unwrap().rank, g.rank);
            for comp in &g.components {
                if comp.len() < 2 {
                    continue;
                }
                let (sub, nc) = induced(&edges, comp);
                assert!(is_generically_rigid(nc, &sub, d).unwrap());
                assert_eq!(
                    modular_rank(nc, &sub, d, trial),
                    d * nc - d - 1,
                    "component {comp:?}"
                );
            }
        }
    }

    fn induced(edges: &[[usize; 2]], vs: &[usize]) -> (Vec<[usize; 2]>, usize) {
        let idx = |v: usize| vs.iter().position(|&w| w == v);
        let sub = edges
            .iter()
            .filter_map(|&[i, j]| Some([idx(i)?, idx(j)?]))
            .collect();
        (sub, vs.len())
    }

    /// Components are exactly the maximal rigid vertex sets, found by brute force over all
    /// subsets with the modular rank (n <= 7), in R^2, R^3 and R^4.
    #[test]
    fn components_are_maximal_rigid_sets() {
        let mut rng = SplitMix64::new(1234);
        for trial in 0..40u64 {
            let d = 2 + (trial % 3) as usize;
            let n = 3 + (rng.next_u64() % 5) as usize;
            let m = (rng.next_u64() % (2 * n as u64)) as usize + 1;
            let edges = random_graph(&mut rng, n, m);
            let mut rigid_sets: Vec<Vec<usize>> = Vec::new();
            for mask in 1u32..(1 << n) {
                let vs: Vec<usize> = (0..n).filter(|&v| mask >> v & 1 == 1).collect();
                let rigid = if vs.len() == 1 {
                    true
                } else {
                    let (sub, nc) = induced(&edges, &vs);
                    modular_rank(nc, &sub, d, trial) == d * nc - d - 1
                };
                if rigid {
                    rigid_sets.push(vs);
                }
            }
            let is_subset = |a: &Vec<usize>, b: &Vec<usize>| a.iter().all(|x| b.contains(x));
            let mut maximal: Vec<Vec<usize>> = rigid_sets
                .iter()
                .filter(|a| {
                    !rigid_sets
                        .iter()
                        .any(|b| b.len() > a.len() && is_subset(a, b))
                })
                .cloned()
                .collect();
            maximal.sort();
            let g = generic_rigidity(n, &edges, d).unwrap();
            assert_eq!(
                g.components, maximal,
                "trial {trial}: n = {n}, d = {d}, edges = {edges:?}"
            );
        }
    }

    /// Henneberg type I and II moves keep a graph Laman, hence rigid in every dimension
    /// (Laman graphs are bearing rigid in all d, Zhao et al. 2017).
    #[test]
    fn henneberg_graphs_are_rigid() {
        let mut rng = SplitMix64::new(8);
        for _ in 0..10 {
            let mut edges = vec![[0, 1]];
            let n = 25;
            for v in 2..n {
                let a = (rng.next_u64() % v as u64) as usize;
                let mut b = (rng.next_u64() % (v as u64 - 1)) as usize;
                if b >= a {
                    b += 1;
                }
                if v < 3 || rng.next_u64().is_multiple_of(2) {
                    edges.push([v, a]);
                    edges.push([v, b]);
                } else {
                    // type II: split an edge xy, connect v to x, y and a third vertex
                    let k = (rng.next_u64() % edges.len() as u64) as usize;
                    let [x, y] = edges.swap_remove(k);
                    let mut c = (rng.next_u64() % v as u64) as usize;
                    while c == x || c == y {
                        c = (c + 1) % v;
                    }
                    edges.extend([[v, x], [v, y], [v, c]]);
                }
            }
            assert_eq!(edges.len(), 2 * n - 3);
            for d in 2..5 {
                let g = generic_rigidity(n, &edges, d).unwrap();
                assert!(g.rigid, "d = {d}");
                assert_eq!(modular_rank(n, &edges, d, 1), d * n - d - 1);
            }
            // Removing any edge breaks planar rigidity (Laman graphs are minimally rigid).
            let fewer = &edges[1..];
            assert!(!is_generically_rigid(n, fewer, 2).unwrap());
        }
    }

    #[test]
    fn failure_bound_is_reported() {
        let r = random_rank_mod_p(3, &complete(3), 2, 0, 1 << 20).unwrap();
        assert_eq!(r.bound, 1 << 20);
        let expected = 3.0 / (1u64 << 20) as f64;
        assert!(
            r.failure_probability_bound >= expected
                && r.failure_probability_bound < expected * 1.000001
        );
        let tiny = random_rank_mod_p(3, &complete(3), 2, 0, 2).unwrap();
        assert_eq!(tiny.failure_probability_bound, 1.0);
        assert!(prime_count_lower_bound(48) > 3.0e12);
        assert!(prime_count_lower_bound(62) > 3.0e16);
        // a lower bound where the primes can be counted
        for bits in 6..=20u32 {
            let count = ((1u64 << (bits - 1))..(1u64 << bits))
                .filter(|&x| is_prime_u64(x))
                .count();
            let bound = prime_count_lower_bound(bits);
            assert!(
                bound <= count as f64 && bound > 0.4 * count as f64,
                "{bits}"
            );
        }
    }
}

#[cfg(test)]
mod timing {
    use super::reference;
    use super::*;
    use std::time::Instant;

    /// Henneberg graphs (construction order and shuffled) and triangulated grids at growing n:
    /// `cargo test --release --no-default-features -- --ignored timing_scaling --nocapture`
    #[test]
    #[ignore]
    fn timing_scaling() {
        let sizes: Vec<usize> = std::env::var("GENERIC_SIZES")
            .ok()
            .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
            .unwrap_or_else(|| vec![1000, 10000, 100000]);
        for &n in &sizes {
            let mut rng = SplitMix64::new(5);
            let mut hen = vec![[0usize, 1usize]];
            for v in 2..n {
                let a = (rng.next_u64() % v as u64) as usize;
                let mut b = (rng.next_u64() % (v as u64 - 1)) as usize;
                if b >= a {
                    b += 1;
                }
                if v >= 3 && rng.next_u64().is_multiple_of(2) {
                    let k = (rng.next_u64() % hen.len() as u64) as usize;
                    let [x, y] = hen.swap_remove(k);
                    let mut c = (rng.next_u64() % v as u64) as usize;
                    while c == x || c == y {
                        c = (c + 1) % v;
                    }
                    hen.extend([[x, v], [y, v], [c, v]]);
                } else {
                    hen.extend([[a, v], [b, v]]);
                }
            }
            let mut shuffled = hen.clone();
            for i in (1..shuffled.len()).rev() {
                let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                shuffled.swap(i, j);
            }
            let side = (n as f64).sqrt() as usize;
            let grid = crate::test_graphs::triangulated_grid(side, true);
            // the game before session 8 (test-only oracle), timed up to GENERIC_REFERENCE_MAX
            let reference_max: usize = std::env::var("GENERIC_REFERENCE_MAX")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(10000);
            let skip_modp = std::env::var("GENERIC_SKIP_MODP").is_ok();
            // the modular rank of a random Henneberg graph (an expander: the elimination's fill
            // grows as about n^2.3) is skipped above GENERIC_MODP_HENNEBERG_MAX agents
            let modp_henneberg_max: usize = std::env::var("GENERIC_MODP_HENNEBERG_MAX")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(usize::MAX);
            for (name, nn, e) in [
                ("henneberg", n, &hen),
                ("henneberg shuffled", n, &shuffled),
                ("grid + both diagonals", side * side, &grid),
            ] {
                let t = Instant::now();
                let rigid = is_generically_rigid(nn, e, 2).unwrap();
                let t_rigid = t.elapsed();
                let t = Instant::now();
                let g = generic_rigidity(nn, e, 2).unwrap();
                let t_comp = t.elapsed();
                let (mod_rank, t_mod) =
                    if skip_modp || (name.starts_with("henneberg") && nn > modp_henneberg_max) {
                        (g.rank, std::time::Duration::ZERO)
                    } else {
                        let t = Instant::now();
                        let r = random_rank_mod_p(nn, e, 2, 3, 1 << 40).unwrap();
                        (r.rank, t.elapsed())
                    };
                println!(
                    "{name}: n = {nn}, m = {}, rigid {rigid} rank {} / {} (mod p {mod_rank}), is_rigid {:?}, components {:?}, mod-p {:?}",
                    e.len(), g.rank, g.expected_rank, t_rigid, t_comp, t_mod
                );
                assert_eq!((g.rank, g.rigid), (mod_rank, rigid));
                if nn <= reference_max {
                    let t = Instant::now();
                    let (rank, _) = reference::reference_generic_basis(nn, e, 2).unwrap();
                    let t_ref_rigid = t.elapsed();
                    let t = Instant::now();
                    let want = reference::reference_generic_rigidity(nn, e, 2).unwrap();
                    let t_ref_comp = t.elapsed();
                    println!(
                        "  reference game (before): is_rigid {t_ref_rigid:?}, components {t_ref_comp:?}"
                    );
                    assert_eq!(rank, g.rank);
                    assert_eq!(want, g);
                }
            }
        }
    }

    /// `cargo test --release --no-default-features -- --ignored timing --nocapture`
    #[test]
    #[ignore]
    fn timing_n2000_plane() {
        let n = 2000;
        let mut rng = SplitMix64::new(1);
        // random Henneberg-I (Laman) graph: neighbours anywhere, an expander-like worst case
        let mut random_laman = vec![[0, 1]];
        for v in 2..n {
            let a = (rng.next_u64() % v as u64) as usize;
            let mut b = (rng.next_u64() % (v as u64 - 1)) as usize;
            if b >= a {
                b += 1;
            }
            random_laman.extend([[v, a], [v, b]]);
        }
        // triangulated grid (geometric, banded after RCM)
        let side = 45;
        let grid = crate::test_graphs::triangulated_grid(side, false);
        // uniform random pairs (an expander: no good column order exists)
        let uniform: Vec<[usize; 2]> = (0..3 * n)
            .map(|_| {
                let i = (rng.next_u64() % n as u64) as usize;
                let j = (i + 1 + (rng.next_u64() % (n as u64 - 1)) as usize) % n;
                [i, j]
            })
            .collect();
        for (name, nn, e) in [
            ("random Laman", n, &random_laman),
            ("triangulated grid", side * side, &grid),
            ("uniform random, m = 3n", n, &uniform),
        ] {
            let t = Instant::now();
            let g = generic_rigidity(nn, e, 2).unwrap();
            let t_pebble = t.elapsed();
            let t = Instant::now();
            let r = random_rank_mod_p(nn, e, 2, 3, 1 << 40).unwrap();
            let t_mod = t.elapsed();
            println!(
                "{name}: n = {nn}, m = {}, rank {} / {} (mod p {}), pebble {:?}, mod-p {:?}",
                e.len(),
                g.rank,
                g.expected_rank,
                r.rank,
                t_pebble,
                t_mod
            );
            assert_eq!(g.rank, r.rank);
        }
    }
}
