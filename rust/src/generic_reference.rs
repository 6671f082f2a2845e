//! Test-only oracle: the pebble game exactly as it was before session 8 (no acceptance
//! shortcut, depth-first pebble searches, component detection after every accepted edge, every
//! graph played with components). The tests compare the fast game of `generic.rs` against it.
#![allow(dead_code)]

use super::{collapse_pairs, validate_graph, GenericRigidity};
use crate::error::{try_vec, BearingError, Result};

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
/// union), which rejects later edges inside them without a search. Both modes accept exactly the
/// same edges (the greedy basis of the count matroid in insertion order).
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
    accepted: usize,
    // Scratch space for the searches.
    mark: Vec<u64>,
    visit: Vec<u64>,
    bad: Vec<u64>,
    component_mark: Vec<u64>,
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
            accepted: 0,
            mark: try_vec(0, n, what)?,
            visit: try_vec(0, n, what)?,
            bad: try_vec(0, n, what)?,
            component_mark: Vec::new(),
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
        'search: while let Some(x) = self.stack.pop() {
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
        if self.same_component(u, v) {
            return Ok(false);
        }
        while self.pebbles[u] + self.pebbles[v] < self.l + 1 {
            if self.pebbles[u] < self.k && self.fetch_pebble(u, v) {
                continue;
            }
            if self.pebbles[v] < self.k && self.fetch_pebble(v, u) {
                continue;
            }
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
        }
        Ok(true)
    }

    /// Collects into `members` the closure of {u, v} along oriented edges, stamped `s` in `mark`;
    /// returns false (early) if it holds a free pebble outside {u, v}.
    fn closure_is_pebble_free(&mut self, u: usize, v: usize, s: u64) -> bool {
        self.mark[u] = s;
        self.mark[v] = s;
        self.members.clear();
        self.members.extend([u, v]);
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
        if !self.closure_is_pebble_free(u, v, s) {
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
        let mut i = 0;
        while i < self.members.len() {
            let x = self.members[i];
            i += 1;
            for t in 0..self.inn[x].len() {
                let w = self.inn[x][t];
                if self.mark[w] == s || self.bad[w] == bad {
                    continue;
                }
                self.grow_from(w, s, bad);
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
    fn grow_from(&mut self, w: usize, s: u64, bad: u64) {
        let seen = self.next_stamp();
        self.trail.clear();
        self.stack.clear();
        self.visit[w] = seen;
        self.parent[w] = usize::MAX;
        self.trail.push(w);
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
                self.trail.push(y);
                self.stack.push(y);
            }
        }
        if hit == usize::MAX {
            for &y in &self.trail {
                self.mark[y] = s;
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

/// Feeds every pair d - 1 times to `game` (pairs in order); returns the accepted copies per pair.
fn play(game: &mut PebbleGame, pairs: &[[usize; 2]], d: usize) -> Result<Vec<usize>> {
    let mut pair_copies = try_vec(0usize, pairs.len(), "pebble game")?;
    for (p, &[i, j]) in pairs.iter().enumerate() {
        crate::interrupt::check()?;
        for _ in 0..d - 1 {
            // Once a copy is rejected, i and j lie in a common component (or no l + 1 pebbles
            // can be found), and so does every further copy: stop early.
            if !game.insert(i, j)? {
                break;
            }
            pair_copies[p] += 1;
        }
    }
    Ok(pair_copies)
}

/// Runs the (d, d + 1) pebble game on the graph with every pair taken d - 1 times.
pub fn reference_generic_rigidity(
    n: usize,
    edges: &[[usize; 2]],
    d: usize,
) -> Result<GenericRigidity> {
    validate_graph(n, edges, d)?;
    let (pairs, of_edge) = collapse_pairs(edges);
    let mut game = PebbleGame::new(n, d, d + 1)?;
    let pair_copies = play(&mut game, &pairs, d)?;
    let independent_copies: Vec<usize> = of_edge
        .iter()
        .map(|&(p, first)| if first { pair_copies[p] } else { 0 })
        .collect();
    let redundant_edges = (0..edges.len())
        .filter(|&e| independent_copies[e] == 0)
        .collect();
    let expected_rank = d * n - d - 1;
    let rank = game.accepted();
    Ok(GenericRigidity {
        n,
        d,
        rigid: rank == expected_rank,
        rank,
        expected_rank,
        independent_copies,
        redundant_edges,
        components: game.components()?,
    })
}

/// The generic rank and, for every distinct pair (first-occurrence order of `edges`, as in
/// [`collapse_pairs`]), how many of its d - 1 copies the greedy basis takes: the rank-only
/// pebble game (no component bookkeeping). Validates like [`generic_rigidity`].
pub fn reference_generic_basis(
    n: usize,
    edges: &[[usize; 2]],
    d: usize,
) -> Result<(usize, Vec<usize>)> {
    validate_graph(n, edges, d)?;
    let (pairs, _) = collapse_pairs(edges);
    let mut game = PebbleGame::rank_only(n, d, d + 1)?;
    let copies = play(&mut game, &pairs, d)?;
    Ok((game.accepted(), copies))
}
