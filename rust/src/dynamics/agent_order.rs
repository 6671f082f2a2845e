//! Internal agent numberings for memory locality: reverse Cuthill–McKee on the sensing graph and
//! a Hilbert-curve sort of the target positions. One implementation of each for the crate.

use super::bearing_operator::AgentIndex;
use rayon::prelude::*;

/// [`AgentOrdering::Auto`] renumbers formations with at least this many agents (below, the
/// vectors fit in cache and the renumbering would only cost time).
pub const REORDER_MIN_AGENTS: usize = 2048;

/// How the dynamics number the agents internally. The choice changes only the memory access
/// pattern (and the order of floating-point sums, i.e. rounding), never the operator.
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

impl AgentOrdering {
    /// "auto" | "identity" | "hilbert" | "rcm".
    pub fn name(self) -> &'static str {
        match self {
            AgentOrdering::Auto => "auto",
            AgentOrdering::Identity => "identity",
            AgentOrdering::Hilbert => "hilbert",
            AgentOrdering::ReverseCuthillMcKee => "rcm",
        }
    }

    /// The inverse of [`Self::name`]; `None` for an unknown name.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "auto" => Some(AgentOrdering::Auto),
            "identity" => Some(AgentOrdering::Identity),
            "hilbert" => Some(AgentOrdering::Hilbert),
            "rcm" => Some(AgentOrdering::ReverseCuthillMcKee),
            _ => None,
        }
    }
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

/// Agents sorted by the Hilbert index of their positions (ties by index). d <= 64.
pub(crate) fn hilbert_order(positions: &[f64], n: usize, d: usize) -> Vec<usize> {
    debug_assert!(d <= 64);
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
                    q[a] =
                        (((positions[i * d + a] - lo[a]) / span) * cells).clamp(0.0, cells) as u64;
                }
            }
            (hilbert_index(&mut q[..d], bits), i)
        })
        .collect();
    keyed.par_sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Reverse Cuthill–McKee order of the undirected graph underlying `edges` (every component):
/// components are started from their lowest-(degree, index) vertex, each breadth-first level
/// lists the unvisited neighbours by increasing (degree, index), and the whole order is
/// reversed. Degrees count every edge end (an edge listed in both directions counts twice).
/// Returns order[k] = the vertex placed k-th.
///
/// The work arrays use u32 indices when [`rcm_fits_u32`] (half the memory of usize: at 10^6
/// agents and 4 10^6 listed edges, 53 MB instead of 105 MB), usize otherwise; the order is the
/// same either way.
pub(crate) fn reverse_cuthill_mckee(n: usize, edges: &[[usize; 2]]) -> Vec<usize> {
    if rcm_fits_u32(n, edges.len()) {
        reverse_cuthill_mckee_as::<u32>(n, edges)
            .into_iter()
            .map(|v| v as usize)
            .collect()
    } else {
        reverse_cuthill_mckee_as::<usize>(n, edges)
    }
}

/// Whether [`reverse_cuthill_mckee_as::<u32>`] can run on `n` vertices and `edges` listed
/// edges: every vertex index, every degree and every adjacency offset (up to 2 `edges`) must
/// fit in a u32.
pub(crate) fn rcm_fits_u32(n: usize, edges: usize) -> bool {
    let max = u32::MAX as usize;
    n <= max && edges.checked_mul(2).is_some_and(|ends| ends <= max)
}

/// [`reverse_cuthill_mckee`] with the work arrays and the result in index type `I`, which must
/// hold n - 1 and 2 `edges.len()` (for u32: [`rcm_fits_u32`]; checked, a clear panic
/// otherwise, never a wrapped index).
pub(crate) fn reverse_cuthill_mckee_as<I: AgentIndex + Ord>(
    n: usize,
    edges: &[[usize; 2]],
) -> Vec<I> {
    assert!(
        I::fits(n) && edges.len().checked_mul(2).is_some_and(I::fits),
        "reverse Cuthill-McKee: {n} vertices and {} edges do not fit the index type",
        edges.len()
    );
    let at = |v: I| v.get();
    let mut degree = vec![I::from_usize(0); n + 1];
    for &[i, j] in edges {
        degree[i] = I::from_usize(at(degree[i]) + 1);
        degree[j] = I::from_usize(at(degree[j]) + 1);
    }
    let mut start = vec![I::from_usize(0); n + 1];
    for i in 0..n {
        start[i + 1] = I::from_usize(at(start[i]) + at(degree[i]));
    }
    let mut fill = start.clone();
    let mut adj = vec![I::from_usize(0); at(start[n])];
    for &[i, j] in edges {
        adj[at(fill[i])] = I::from_usize(j);
        fill[i] = I::from_usize(at(fill[i]) + 1);
        adj[at(fill[j])] = I::from_usize(i);
        fill[j] = I::from_usize(at(fill[j]) + 1);
    }
    drop(fill);
    // The keys (degree, index) are distinct: the unstable sort gives the one order, without the
    // n / 2 buffer of a stable sort.
    let mut seeds: Vec<I> = (0..n).map(I::from_usize).collect();
    seeds.sort_unstable_by_key(|&i| (degree[at(i)], i));
    let mut visited = vec![false; n];
    let mut order: Vec<I> = Vec::with_capacity(n);
    let mut nbrs: Vec<I> = Vec::new();
    for &s in &seeds {
        if visited[at(s)] {
            continue;
        }
        visited[at(s)] = true;
        let mut head = order.len();
        order.push(s);
        while head < order.len() {
            let v = at(order[head]);
            head += 1;
            nbrs.clear();
            nbrs.extend(
                adj[at(start[v])..at(start[v + 1])]
                    .iter()
                    .copied()
                    .filter(|&w| !visited[at(w)]),
            );
            nbrs.sort_by_key(|&w| (degree[at(w)], w));
            nbrs.dedup();
            for &w in &nbrs {
                visited[at(w)] = true;
                order.push(w);
            }
        }
    }
    order.reverse();
    order
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn rcm_of_a_shuffled_path_is_the_path_from_one_end() {
        // A path 0 - 1 - ... - 9 with its vertices relabelled: RCM walks it end to end (bandwidth
        // 1), starting from the end with the lower label, then reverses.
        let n = 10;
        let label = [3usize, 7, 0, 9, 4, 1, 8, 2, 6, 5];
        let edges: Vec<[usize; 2]> = (0..n - 1).map(|k| [label[k], label[k + 1]]).collect();
        let order = reverse_cuthill_mckee(n, &edges);
        // Both ends have degree 1; the lower label (3, not 5) starts the breadth-first walk
        // along the path, and the walk is reversed.
        let mut expected: Vec<usize> = label.to_vec();
        expected.reverse();
        assert_eq!(order, expected);
        // Isolated vertices and several components are all placed exactly once.
        let order = reverse_cuthill_mckee(6, &[[0, 1], [4, 5]]);
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..6).collect::<Vec<_>>());
    }

    /// The usize implementation as it was before the index type became generic (stable seed
    /// sort, usize work arrays): the u32 and usize instantiations must give exactly its order.
    fn rcm_reference(n: usize, edges: &[[usize; 2]]) -> Vec<usize> {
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
                nbrs.extend(
                    adj[start[v]..start[v + 1]]
                        .iter()
                        .copied()
                        .filter(|&w| !visited[w]),
                );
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

    #[test]
    fn rcm_u32_and_usize_give_the_order_of_the_usize_reference() {
        // Random graphs with repeated pairs, both directions, self-free, isolated vertices and
        // several components; and a k-NN-like geometric graph.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = |bound: usize| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % bound as u64) as usize
        };
        for (n, m) in [(1, 0), (2, 1), (10, 0), (50, 40), (300, 900), (2000, 8000)] {
            let mut edges = Vec::with_capacity(m);
            while edges.len() < m {
                let (i, j) = (next(n), next(n));
                if i != j {
                    edges.push([i, j]);
                    if next(4) == 0 {
                        edges.push([j, i]);
                    }
                }
            }
            let expected = rcm_reference(n, &edges);
            assert_eq!(reverse_cuthill_mckee_as::<usize>(n, &edges), expected);
            let narrow: Vec<usize> = reverse_cuthill_mckee_as::<u32>(n, &edges)
                .into_iter()
                .map(|v| v as usize)
                .collect();
            assert_eq!(narrow, expected, "n = {n}, m = {m}");
            assert_eq!(reverse_cuthill_mckee(n, &edges), expected);
        }
        let side = 40usize;
        let edges: Vec<[usize; 2]> = (0..side * side)
            .flat_map(|v| {
                let (r, c) = (v / side, v % side);
                let mut e = Vec::new();
                if c + 1 < side {
                    e.push([v, v + 1]);
                    e.push([v + 1, v]);
                }
                if r + 1 < side {
                    e.push([v, v + side]);
                }
                e
            })
            .collect();
        let n = side * side;
        assert_eq!(reverse_cuthill_mckee(n, &edges), rcm_reference(n, &edges));
    }

    #[test]
    fn rcm_index_width_is_chosen_at_the_u32_boundary() {
        // u32 holds every vertex, degree and adjacency offset (2 per listed edge) or usize runs.
        let max = u32::MAX as usize;
        assert!(rcm_fits_u32(max, max / 2));
        assert!(!rcm_fits_u32(max, max / 2 + 1), "2 m = 2^32 does not fit");
        assert!(!rcm_fits_u32(max + 1, 0));
        assert!(!rcm_fits_u32(10, usize::MAX), "2 m overflows usize");
        assert!(u32::fits(max) && !u32::fits(max + 1) && usize::fits(usize::MAX));
    }

    #[test]
    #[should_panic(expected = "u32::MAX")]
    fn a_u32_index_beyond_its_range_panics_and_never_wraps() {
        let _ = <u32 as AgentIndex>::from_usize(u32::MAX as usize + 1);
    }

    #[test]
    fn names_round_trip() {
        for o in [
            AgentOrdering::Auto,
            AgentOrdering::Identity,
            AgentOrdering::Hilbert,
            AgentOrdering::ReverseCuthillMcKee,
        ] {
            assert_eq!(AgentOrdering::from_name(o.name()), Some(o));
        }
        assert_eq!(AgentOrdering::from_name("morton"), None);
    }
}
