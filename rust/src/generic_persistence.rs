//! Generic bearing persistence of a directed sensing graph: is Null(L_B(p)) = Null(R_B(p)) for
//! almost all positions p?
//!
//! # Why persistence is generic
//! The blocks P_g = I - e e^T / |e|^2 (e = p_j - p_i) are rational functions of p, so the ranks of
//! L_B(p) and of R~(p) = diag(P_gk) H̄ (same row space as R_B, Lemma 1(a)) take their maximum, the
//! generic rank, on a Zariski-open dense set. Null(R_B) ⊆ Null(L_B) at every p, so
//!     rank L_B(p) <= rank R_B(p) <= r_R := generic rank of R_B,
//! and the digraph is *generically persistent* when the generic rank of L_B equals r_R. The
//! *defect* dim Null(L_B) - dim Null(R_B) = r_R - r_L at generic positions.
//!
//! # Integer matrices with the same ranks
//! Exact arithmetic modulo a prime needs integer entries. The rows of R~ are replaced by the
//! integer rows of [`crate::generic::integer_rigidity_rows`] (same row space as R_B when no e_0
//! vanishes, always inside it). For L_B, block row i is sum over out-neighbours j of
//! P_ij (q_i - q_j); multiplying the whole block row by the nonzero scalar
//! M_i = prod_{j in N_i} |e_ij|^2 is an invertible row operation (a row scaling), so it keeps the
//! rank, and it clears every denominator: M_i P_ij = (M_i / |e_ij|^2)(|e_ij|^2 I - e_ij e_ij^T),
//! a polynomial of degree 2 |N_i| in the coordinates. (Scaling each *edge* by its own |e|^2 would
//! change the rank: a block row mixes several edges.) Over F_p the same scaled matrix is reduced;
//! reduction modulo p can only lower the rank (a nonzero minor may vanish mod p, a zero minor
//! stays zero), and so can an unlucky position. The test has one-sided error:
//!     rank_p L~(p) <= rank_Q L_B(p) <= r_L <= r_R,
//! r_R is known exactly from the pebble game of [`crate::generic::generic_rigidity`]
//! (Whiteley's parallel-redrawing count), and one trial with rank_p L~(p) = r_R *proves* generic
//! persistence. A "not persistent" verdict is wrong only if every trial lost rank: with r = r_R,
//! a nonzero r×r minor f of L~ has degree <= D (the sum of the r largest row degrees
//! 2 |N_i|), so P(f(p) = 0) <= D / bound (Schwartz–Zippel), and p divides the nonzero value
//! |f(p)| <= prod of the r largest row norms (Hadamard) with probability at most
//! log2|f(p)| / 61 / #primes in [2^61, 2^62). With t independent trials the bound is β^t.
//!
//! # Carriers of the defect
//! q in Null(L_B) \ Null(R_B) satisfies sum_j P_ij (q_i - q_j) = 0 at every agent i, but some
//! single term P_ij (q_i - q_j) is nonzero. Agent i *carries* the defect when adding the rows of
//! its own out-edges to L_B raises the rank: rank [L_B; R_i] > rank L_B (R_i = the rows of R~ of
//! the out-edges of i). An agent with at most one out-edge never does (its rows of L_B are its
//! single edge's rows), and in R^2 neither does one with two non-collinear out-edges (the two
//! terms lie in independent lines g1^⊥, g2^⊥; the paper's Proposition 1).
//!
//! # Repair (greedy)
//! For a non-persistent digraph, [`generic_persistence`] proposes edge changes: at every step it
//! tries, for every out-edge (i, j) of a carrier i, the reversal (i, j) -> (j, i) (when (j, i) is
//! absent) and the addition of (j, i), evaluated at the witnessing positions and prime, and
//! applies the change of smallest defect (reversals first on ties: they keep m). When no single
//! change lowers the defect it adds (j, i) for the first one-way out-edge of a carrier. After
//! dn + m steps, or at once when that would exceed the budget, every remaining one-way edge gets
//! its reverse: an undirected graph is always persistent (L_B = R~^T R~ since P^2 = P). This is
//! a greedy heuristic, not a minimum; its result is *certified* generically persistent (the last
//! evaluation reaches r_R).

use crate::error::{try_vec, BearingError, Result};
use crate::generic::{
    collapse_pairs, generic_rigidity, integer_rigidity_rows, mul_mod_u128, prime_count_lower_bound,
    random_prime, rank_mod_p, validate_graph, SparseRow, SplitMix64, MAX_BOUND,
};

/// Most trials accepted (each is an independent random realization and prime).
pub const MAX_TRIALS: u32 = 64;
/// The greedy repair runs only when d·n is at most this (it evaluates O(m) candidate digraphs per
/// step, each an O((dn)^3) modular rank).
pub const MAX_REPAIR_COLUMNS: usize = 256;

/// One proposed change of the digraph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EdgeChange {
    /// Replace the edge (i, j) by (j, i).
    Reverse([usize; 2]),
    /// Add the edge (i, j).
    Add([usize; 2]),
}

/// Result of [`generic_persistence`].
#[derive(Debug, Clone, PartialEq)]
pub struct GenericPersistence {
    pub n: usize,
    pub d: usize,
    /// The distinct directed edges analysed (input order, duplicates removed).
    pub edges: Vec<[usize; 2]>,
    /// Generic rank of R_B (exact, pebble game).
    pub rigidity_rank: usize,
    /// Rank of the integer R~ mod p at the witnessing trial (a cross-check, <= rigidity_rank).
    pub modular_rigidity_rank: usize,
    /// Largest rank of the scaled L_B mod p over the trials (<= generic rank of L_B).
    pub laplacian_rank: usize,
    /// dn - rigidity_rank.
    pub rigidity_nullity: usize,
    /// dn - laplacian_rank.
    pub laplacian_nullity: usize,
    /// laplacian_nullity - rigidity_nullity = dim Null(L_B) - dim Null(R_B), generically.
    pub defect: usize,
    /// Generically infinitesimally bearing rigid (rigidity_rank = dn - d - 1).
    pub rigid: bool,
    /// Generically bearing persistent (defect = 0). True is certain; False can be wrong with
    /// probability at most `failure_probability_bound`.
    pub persistent: bool,
    /// Agents whose out-neighbourhoods carry the defect (sorted; empty when persistent).
    pub defect_agents: Vec<usize>,
    /// Trials run (the loop stops at the first trial that proves persistence).
    pub trials: u32,
    pub seed: u64,
    pub bound: u64,
    /// The prime of the witnessing trial.
    pub prime: u64,
    /// The integer realization of the witnessing trial (row-major n × d).
    pub positions: Vec<i64>,
    /// Upper bound on P(laplacian_rank < generic rank of L_B); 0 when persistence is proved.
    pub failure_probability_bound: f64,
    /// The greedy repair (empty when persistent, None when not attempted: see `repair` and
    /// [`MAX_REPAIR_COLUMNS`]).
    pub repair: Option<Vec<EdgeChange>>,
    /// The edges after the repair (certified generically persistent), when a repair was run.
    pub repaired_edges: Option<Vec<[usize; 2]>>,
}

/// Distinct directed edges in first-occurrence order.
fn distinct_edges(edges: &[[usize; 2]]) -> Vec<[usize; 2]> {
    let mut seen = std::collections::HashSet::new();
    edges.iter().copied().filter(|e| seen.insert(*e)).collect()
}

/// x mod p for a signed coordinate difference.
fn residue(x: i64, p: u64) -> u64 {
    x.rem_euclid(p as i64) as u64
}

/// The rows of the scaled bearing Laplacian L~ = diag(M_i I_d) L_B modulo p (entries reduced to
/// 0..p, stored as i64 since p < 2^62): see the module docs. Agent v's coordinate a sits in
/// column d·slot[v] + a.
pub fn scaled_laplacian_rows(
    n: usize,
    edges: &[[usize; 2]],
    positions: &[i64],
    d: usize,
    p: u64,
    slot: &[usize],
) -> Vec<SparseRow> {
    let mut out_nbrs: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &[i, j] in edges {
        out_nbrs[i].push(j);
    }
    let mut rows = Vec::with_capacity(n * d);
    for (i, nbrs) in out_nbrs.iter().enumerate() {
        if nbrs.is_empty() {
            continue;
        }
        // e_ij mod p and s_j = |e_ij|^2 mod p
        let es: Vec<Vec<u64>> = nbrs
            .iter()
            .map(|&j| {
                (0..d)
                    .map(|a| residue(positions[j * d + a] - positions[i * d + a], p))
                    .collect()
            })
            .collect();
        let sq: Vec<u64> = es
            .iter()
            .map(|e| {
                e.iter()
                    .fold(0u64, |acc, &x| (acc + mul_mod_u128(x, x, p)) % p)
            })
            .collect();
        // c_j = M_i / s_j = prod_{k != j} s_k
        let coef: Vec<u64> = (0..nbrs.len())
            .map(|j| {
                (0..nbrs.len())
                    .filter(|&k| k != j)
                    .fold(1u64 % p, |acc, k| mul_mod_u128(acc, sq[k], p))
            })
            .collect();
        let ci = d * slot[i];
        for a in 0..d {
            let mut diag = vec![0u64; d];
            let mut row: SparseRow = Vec::with_capacity(d * (nbrs.len() + 1));
            for (t, &j) in nbrs.iter().enumerate() {
                let cj = d * slot[j];
                for (b, dg) in diag.iter_mut().enumerate() {
                    // c_j (s_j δ_ab - e_a e_b)
                    let q = (if a == b { sq[t] } else { 0 } + p
                        - mul_mod_u128(es[t][a], es[t][b], p))
                        % p;
                    let v = mul_mod_u128(coef[t], q, p);
                    *dg = (*dg + v) % p;
                    if v != 0 {
                        row.push((cj + b, ((p - v) % p) as i64));
                    }
                }
            }
            for (b, &v) in diag.iter().enumerate() {
                if v != 0 {
                    row.push((ci + b, v as i64));
                }
            }
            rows.push(row);
        }
    }
    rows
}

/// Per-trial bound β on P(rank_p L~(p) < r) for a nonzero r×r minor: Schwartz–Zippel plus the
/// chance that the prime divides the minor's value (see the module docs).
fn trial_bound(n: usize, edges: &[[usize; 2]], d: usize, bound: u64, r: usize) -> f64 {
    if r == 0 {
        return 0.0;
    }
    let mut outdeg = vec![0usize; n];
    for &[i, _] in edges {
        outdeg[i] += 1;
    }
    // (degree, log2 row norm) of every row (d per agent with out-edges)
    let log_entry_sq = ((d as f64) * ((bound - 1).max(1) as f64).powi(2)).log2();
    let mut rows: Vec<(f64, f64)> = Vec::new();
    for &k in outdeg.iter().filter(|&&k| k > 0) {
        let deg = 2.0 * k as f64;
        // entries <= k · M_i, M_i <= (d (bound - 1)^2)^k, at most d (k + 1) of them
        let log_norm =
            k as f64 * log_entry_sq + (k as f64).log2() + 0.5 * ((d * (k + 1)) as f64).log2();
        rows.extend(std::iter::repeat_n((deg, log_norm), d));
    }
    let mut degs: Vec<f64> = rows.iter().map(|r| r.0).collect();
    let mut norms: Vec<f64> = rows.iter().map(|r| r.1).collect();
    degs.sort_by(|a, b| b.total_cmp(a));
    norms.sort_by(|a, b| b.total_cmp(a));
    let deg: f64 = degs.iter().take(r).sum();
    let log_minor: f64 = norms.iter().take(r).map(|x| x.max(0.0)).sum();
    let sz = deg / bound as f64;
    let divisor =
        (log_minor / (PRIME_BITS - 1) as f64).ceil() / prime_count_lower_bound(PRIME_BITS);
    (sz + divisor).min(1.0)
}

/// A random realization and prime, with the ranks of R~ and L~ there.
struct Trial {
    positions: Vec<i64>,
    prime: u64,
    slot: Vec<usize>,
    rigidity_rank: usize,
    laplacian_rank: usize,
}

/// Bits of the trials' primes: p in [2^61, 2^62) (the ranks here are small and dense; see the
/// module docs for the bound).
const PRIME_BITS: u32 = 62;

fn realization(n: usize, d: usize, seed: u64, bound: u64) -> Result<(Vec<i64>, u64)> {
    let mut rng = SplitMix64::new(seed);
    let mut positions = try_vec(0i64, n * d, "random realization")?;
    positions
        .iter_mut()
        .for_each(|x| *x = rng.uniform_1_to(bound) as i64);
    let mut prime_rng = SplitMix64::new(seed ^ 0xD1B5_4A32_D192_ED03);
    let _ = prime_rng.next_u64();
    Ok((positions, random_prime(&mut prime_rng, PRIME_BITS)))
}

fn agent_slots(n: usize, pairs: &[[usize; 2]]) -> Result<Vec<usize>> {
    let order = crate::dynamics::agent_order::reverse_cuthill_mckee(n, pairs);
    let mut slot = try_vec(0usize, n, "RCM order")?;
    for (s, &v) in order.iter().enumerate() {
        slot[v] = s;
    }
    Ok(slot)
}

/// rank_p of L~ for `edges` at the given realization.
fn laplacian_rank_at(
    n: usize,
    edges: &[[usize; 2]],
    d: usize,
    positions: &[i64],
    prime: u64,
    slot: &[usize],
    cap: usize,
) -> Result<usize> {
    let rows = scaled_laplacian_rows(n, edges, positions, d, prime, slot);
    rank_mod_p(&rows, d * n, prime, cap)
}

/// Refuses inputs whose sparse matrices would not fit in memory (before allocating them).
fn check_memory(n: usize, m: usize, d: usize) -> Result<()> {
    let entries = d
        .checked_mul(d)
        .and_then(|dd| dd.checked_mul(m.checked_add(n)?))
        .and_then(|e| e.checked_mul(2 * 16));
    let Some(bytes) = entries.filter(|&b| b <= isize::MAX as usize) else {
        return Err(BearingError::parameter(format!(
            "n = {n}, m = {m} in R^{d} is impossible: the bearing Laplacian would exceed the address space"
        )));
    };
    crate::generic::check_working_memory(
        &format!("the bearing Laplacian of n = {n}, m = {m} in R^{d}"),
        bytes as f64,
    )
}

/// Generic persistence of the digraph (n, edges) in R^d, by exact ranks modulo random primes at
/// random integer positions in 1..=bound (`trials` independent attempts, stopping at the first
/// that proves persistence), with the carriers of the defect and, when `repair` is set and
/// d·n <= [`MAX_REPAIR_COLUMNS`], a greedy repair. See the module docs for the mathematics.
pub fn generic_persistence(
    n: usize,
    edges: &[[usize; 2]],
    d: usize,
    seed: u64,
    bound: u64,
    trials: u32,
    repair: bool,
) -> Result<GenericPersistence> {
    validate_graph(n, edges, d)?;
    if !(2..=MAX_BOUND).contains(&bound) {
        return Err(BearingError::parameter(format!(
            "bound must be in 2..=2**60 (coordinates are drawn from 1..=bound); got {bound}"
        )));
    }
    if !(1..=MAX_TRIALS).contains(&trials) {
        return Err(BearingError::parameter(format!(
            "trials must be in 1..={MAX_TRIALS}; got {trials}"
        )));
    }
    let edges = distinct_edges(edges);
    check_memory(n, edges.len(), d)?;
    let pebble = generic_rigidity(n, &edges, d)?;
    let r_r = pebble.rank;
    let (pairs, _) = collapse_pairs(&edges);
    let slot = agent_slots(n, &pairs)?;
    let mut seeder = SplitMix64::new(seed);
    let mut best: Option<Trial> = None;
    let mut run = 0u32;
    while run < trials {
        crate::interrupt::check()?;
        run += 1;
        let (positions, prime) = realization(n, d, seeder.next_u64(), bound)?;
        let lr = laplacian_rank_at(n, &edges, d, &positions, prime, &slot, r_r)?;
        let rr_rows = integer_rigidity_rows(&pairs, &positions, d, &slot);
        let rr = rank_mod_p(&rr_rows, d * n, prime, r_r)?;
        let better = best
            .as_ref()
            .is_none_or(|b| (lr, rr) > (b.laplacian_rank, b.rigidity_rank));
        if better {
            best = Some(Trial {
                positions,
                prime,
                slot: slot.clone(),
                rigidity_rank: rr,
                laplacian_rank: lr,
            });
        }
        if lr == r_r {
            break;
        }
    }
    let best = best.expect("trials >= 1");
    let r_l = best.laplacian_rank;
    let persistent = r_l == r_r;
    let dn = d * n;
    let failure_probability_bound = if persistent {
        0.0
    } else {
        trial_bound(n, &edges, d, bound, r_r).powi(run as i32)
    };
    let defect_agents = if persistent {
        Vec::new()
    } else {
        carriers(n, &edges, d, &best, r_r)?
    };
    let (repair_steps, repaired_edges) = if persistent {
        (Some(Vec::new()), None)
    } else if repair && dn <= MAX_REPAIR_COLUMNS {
        let (steps, out) = greedy_repair(n, &edges, d, &best, &defect_agents)?;
        (Some(steps), Some(out))
    } else {
        (None, None)
    };
    Ok(GenericPersistence {
        n,
        d,
        edges,
        rigidity_rank: r_r,
        modular_rigidity_rank: best.rigidity_rank,
        laplacian_rank: r_l,
        rigidity_nullity: dn - r_r,
        laplacian_nullity: dn - r_l,
        defect: r_r - r_l,
        rigid: pebble.rigid,
        persistent,
        defect_agents,
        trials: run,
        seed,
        bound,
        prime: best.prime,
        positions: best.positions,
        failure_probability_bound,
        repair: repair_steps,
        repaired_edges,
    })
}

/// Whether the digraph is generically bearing persistent in R^d (4 trials, bound 2^40, seed 0).
pub fn is_generically_persistent(n: usize, edges: &[[usize; 2]], d: usize) -> Result<bool> {
    Ok(generic_persistence(n, edges, d, 0, 1 << 40, 4, false)?.persistent)
}

/// The agents i with rank [L~; R_i] > rank L~ at the witnessing trial.
fn carriers(n: usize, edges: &[[usize; 2]], d: usize, t: &Trial, cap: usize) -> Result<Vec<usize>> {
    let base = scaled_laplacian_rows(n, edges, &t.positions, d, t.prime, &t.slot);
    let mut out = Vec::new();
    for i in 0..n {
        let own: Vec<[usize; 2]> = edges.iter().copied().filter(|e| e[0] == i).collect();
        if own.len() < 2 {
            continue;
        }
        let mut rows = base.clone();
        rows.extend(integer_rigidity_rows(&own, &t.positions, d, &t.slot));
        if rank_mod_p(&rows, d * n, t.prime, cap)? > t.laplacian_rank {
            out.push(i);
        }
    }
    Ok(out)
}

/// Defect of a candidate digraph at the trial's realization: pebble rank - rank_p L~.
fn defect_at(n: usize, edges: &[[usize; 2]], d: usize, t: &Trial) -> Result<usize> {
    let r_r = generic_rigidity(n, edges, d)?.rank;
    let (pairs, _) = collapse_pairs(edges);
    let slot = agent_slots(n, &pairs)?;
    let lr = laplacian_rank_at(n, edges, d, &t.positions, t.prime, &slot, r_r)?;
    Ok(r_r - lr)
}

fn apply(edges: &[[usize; 2]], c: EdgeChange) -> Vec<[usize; 2]> {
    match c {
        EdgeChange::Reverse([i, j]) => edges
            .iter()
            .map(|&e| if e == [i, j] { [j, i] } else { e })
            .collect(),
        EdgeChange::Add(e) => {
            let mut out = edges.to_vec();
            out.push(e);
            out
        }
    }
}

fn greedy_repair(
    n: usize,
    edges: &[[usize; 2]],
    d: usize,
    t: &Trial,
    first_carriers: &[usize],
) -> Result<(Vec<EdgeChange>, Vec<[usize; 2]>)> {
    let mut cur = edges.to_vec();
    let mut steps = Vec::new();
    let mut defect = defect_at(n, &cur, d, t)?;
    let mut carriers_now = first_carriers.to_vec();
    let budget = d * n + edges.len();
    while defect > 0 && steps.len() < budget {
        let present: std::collections::HashSet<[usize; 2]> = cur.iter().copied().collect();
        let one_way = |e: &[usize; 2]| !present.contains(&[e[1], e[0]]);
        let sources: Vec<[usize; 2]> = if carriers_now.is_empty() {
            cur.iter().copied().filter(one_way).collect()
        } else {
            cur.iter()
                .copied()
                .filter(|e| carriers_now.contains(&e[0]) && one_way(e))
                .collect()
        };
        if sources.is_empty() {
            break;
        }
        let mut best: Option<(usize, EdgeChange)> = None;
        for &[i, j] in &sources {
            for c in [EdgeChange::Reverse([i, j]), EdgeChange::Add([j, i])] {
                let cand = apply(&cur, c);
                let dc = defect_at(n, &cand, d, t)?;
                if best.is_none_or(|(b, _)| dc < b) {
                    best = Some((dc, c));
                }
            }
        }
        let (dc, c) = best.expect("sources nonempty");
        let change = if dc < defect {
            c
        } else {
            let [i, j] = sources[0];
            EdgeChange::Add([j, i])
        };
        cur = apply(&cur, change);
        steps.push(change);
        defect = defect_at(n, &cur, d, t)?;
        if defect > 0 {
            let r_r = generic_rigidity(n, &cur, d)?.rank;
            let (pairs, _) = collapse_pairs(&cur);
            let slot = agent_slots(n, &pairs)?;
            let lr = laplacian_rank_at(n, &cur, d, &t.positions, t.prime, &slot, r_r)?;
            let tt = Trial {
                positions: t.positions.clone(),
                prime: t.prime,
                slot,
                rigidity_rank: 0,
                laplacian_rank: lr,
            };
            carriers_now = carriers(n, &cur, d, &tt, r_r)?;
        }
    }
    if defect > 0 {
        // Fallback: make every remaining one-way edge two-way (undirected => persistent).
        let present: std::collections::HashSet<[usize; 2]> = cur.iter().copied().collect();
        let missing: Vec<[usize; 2]> = cur
            .iter()
            .filter(|e| !present.contains(&[e[1], e[0]]))
            .map(|e| [e[1], e[0]])
            .collect();
        for e in missing {
            cur.push(e);
            steps.push(EdgeChange::Add(e));
        }
    }
    Ok((steps, cur))
}

// ---------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exact::IntMatrix;

    fn report(n: usize, edges: &[[usize; 2]], d: usize) -> GenericPersistence {
        generic_persistence(n, edges, d, 7, 1 << 40, 4, true).unwrap()
    }

    /// Dense float L_B and R_B at positions, ranks by SVD (faer) with a relative tolerance.
    fn float_ranks(n: usize, edges: &[[usize; 2]], d: usize, pos: &[f64]) -> (usize, usize) {
        let dn = d * n;
        let m = edges.len();
        let mut l = faer::Mat::<f64>::zeros(dn, dn);
        let mut r = faer::Mat::<f64>::zeros(d * m, dn);
        for (k, &[i, j]) in edges.iter().enumerate() {
            let e: Vec<f64> = (0..d).map(|a| pos[j * d + a] - pos[i * d + a]).collect();
            let s: f64 = e.iter().map(|x| x * x).sum();
            for a in 0..d {
                for b in 0..d {
                    let pab = if a == b { 1.0 } else { 0.0 } - e[a] * e[b] / s;
                    l[(i * d + a, i * d + b)] += pab;
                    l[(i * d + a, j * d + b)] -= pab;
                    r[(k * d + a, i * d + b)] -= pab;
                    r[(k * d + a, j * d + b)] += pab;
                }
            }
        }
        let rank = |a: &faer::Mat<f64>| {
            let s = a.singular_values().unwrap();
            let top = s.iter().copied().fold(0.0f64, f64::max);
            s.iter().filter(|&&x| x > 1e-9 * top.max(1e-300)).count()
        };
        (rank(&r), rank(&l))
    }

    /// Exact rational ranks of R_B and L_B at integer positions, via the integer matrices
    /// |e|^2 P (edge rows) and M_i L_B (agent rows) and Bareiss elimination (crate::exact).
    fn exact_ranks(n: usize, edges: &[[usize; 2]], d: usize, pos: &[i64]) -> (usize, usize) {
        let dn = d * n;
        let mut rv = vec![0i64; d * edges.len() * dn];
        for (k, &[i, j]) in edges.iter().enumerate() {
            let e: Vec<i64> = (0..d).map(|a| pos[j * d + a] - pos[i * d + a]).collect();
            let s: i64 = e.iter().map(|x| x * x).sum();
            for a in 0..d {
                for b in 0..d {
                    let q = if a == b { s } else { 0 } - e[a] * e[b];
                    rv[(k * d + a) * dn + i * d + b] -= q;
                    rv[(k * d + a) * dn + j * d + b] += q;
                }
            }
        }
        let mut lv = vec![0i64; dn * dn];
        for i in 0..n {
            let nb: Vec<usize> = edges.iter().filter(|e| e[0] == i).map(|e| e[1]).collect();
            let sq: Vec<i64> = nb
                .iter()
                .map(|&j| {
                    (0..d)
                        .map(|a| (pos[j * d + a] - pos[i * d + a]).pow(2))
                        .sum()
                })
                .collect();
            for (t, &j) in nb.iter().enumerate() {
                let c: i64 = (0..nb.len()).filter(|&k| k != t).map(|k| sq[k]).product();
                for a in 0..d {
                    for b in 0..d {
                        let ea = pos[j * d + a] - pos[i * d + a];
                        let eb = pos[j * d + b] - pos[i * d + b];
                        let q = c * (if a == b { sq[t] } else { 0 } - ea * eb);
                        lv[(i * d + a) * dn + i * d + b] += q;
                        lv[(i * d + a) * dn + j * d + b] -= q;
                    }
                }
            }
        }
        let r = IntMatrix::from_i64(d * edges.len(), dn, &rv)
            .rank()
            .unwrap();
        let l = IntMatrix::from_i64(dn, dn, &lv).rank().unwrap();
        (r, l)
    }

    // The paper's formations (0-based): Fig. 1 triangle, Fig. 4(a)/(b), Fig. 5(a)/(b).
    const FIG1: [[usize; 2]; 3] = [[0, 1], [1, 2], [2, 0]];
    const FIG4A: [[usize; 2]; 5] = [[0, 3], [0, 1], [1, 2], [2, 3], [1, 3]];
    const FIG4B: [[usize; 2]; 4] = [[0, 3], [1, 0], [1, 2], [2, 3]];
    const FIG5A: [[usize; 2]; 5] = [[0, 3], [1, 0], [1, 2], [2, 3], [1, 3]];
    const FIG5B: [[usize; 2]; 4] = [[0, 3], [0, 1], [2, 1], [2, 3]];

    #[test]
    fn paper_figures_generic_verdicts() {
        // Fig. 1: directed triangle, rigid and persistent (out-degree 1).
        let r = report(3, &FIG1, 2);
        assert!(r.rigid && r.persistent && r.failure_probability_bound == 0.0);
        // Fig. 4(a): rigid and persistent; 4(b): persistent, not rigid.
        let r = report(4, &FIG4A, 2);
        assert!(r.rigid && r.persistent);
        let r = report(4, &FIG4B, 2);
        assert!(!r.rigid && r.persistent);
        assert_eq!((r.rigidity_nullity, r.laplacian_nullity), (4, 4));
        // Fig. 5(a): agent 1 has three out-edges in R^2: rigid, generically NOT persistent,
        // and agent 1 carries the defect.
        let r = report(4, &FIG5A, 2);
        assert!(r.rigid && !r.persistent);
        assert_eq!(r.defect, 1);
        assert_eq!(r.defect_agents, vec![1]);
        assert!(r.failure_probability_bound < 1e-9);
        // Fig. 5(b) is non-persistent only because of its collinear bearings: generically it has
        // out-degree 2 and is persistent (Proposition 1), not rigid (4 < 2n - 3 edges).
        let r = report(4, &FIG5B, 2);
        assert!(!r.rigid && r.persistent);
    }

    #[test]
    fn repair_is_certified_and_small() {
        let r = report(4, &FIG5A, 2);
        let steps = r.repair.clone().unwrap();
        assert!(!steps.is_empty() && steps.len() <= 2, "{steps:?}");
        let fixed = r.repaired_edges.clone().unwrap();
        let again = report(4, &fixed, 2);
        assert!(again.persistent && again.rigid);
        // a persistent digraph needs no repair
        assert_eq!(report(4, &FIG4A, 2).repair, Some(vec![]));
        // no repair requested
        let r = generic_persistence(4, &FIG5A, 2, 0, 1 << 40, 2, false).unwrap();
        assert!(r.repair.is_none() && r.repaired_edges.is_none());
    }

    #[test]
    fn matches_float_and_exact_ranks_on_paper_and_random_digraphs() {
        let mut rng = SplitMix64::new(11);
        let mut cases: Vec<(usize, Vec<[usize; 2]>, usize)> = vec![
            (3, FIG1.to_vec(), 2),
            (4, FIG4A.to_vec(), 2),
            (4, FIG4B.to_vec(), 2),
            (4, FIG5A.to_vec(), 2),
            (4, FIG5B.to_vec(), 2),
            (4, FIG5A.to_vec(), 3),
        ];
        for _ in 0..30 {
            let n = 3 + (rng.next_u64() % 3) as usize;
            let d = 2 + (rng.next_u64() % 2) as usize;
            let mut e = Vec::new();
            for i in 0..n {
                for j in 0..n {
                    if i != j && rng.next_u64().is_multiple_of(2) {
                        e.push([i, j]);
                    }
                }
            }
            cases.push((n, e, d));
        }
        for (n, e, d) in cases {
            let r = report(n, &e, d);
            // float ranks at random real positions
            let pos: Vec<f64> = (0..n * d)
                .map(|_| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
                .collect();
            let (fr, fl) = float_ranks(n, &e, d, &pos);
            assert_eq!(
                (fr, fl),
                (r.rigidity_rank, r.laplacian_rank),
                "float {n} {d} {e:?}"
            );
            // exact rational ranks at small random integer positions
            let ipos: Vec<i64> = (0..n * d)
                .map(|_| 1 + (rng.next_u64() % 9) as i64)
                .collect();
            let distinct =
                (0..n).all(|i| (0..i).all(|j| ipos[i * d..i * d + d] != ipos[j * d..j * d + d]));
            if distinct {
                let (er, el) = exact_ranks(n, &e, d, &ipos);
                assert!(er <= r.rigidity_rank && el <= r.laplacian_rank && el <= er);
            }
            // the exact ranks at the witnessing realization agree with the modular ones when the
            // coordinates are small enough for i64 (bound 16 here)
            let small = generic_persistence(n, &e, d, 3, 16, 8, false).unwrap();
            let (er, el) = exact_ranks(n, &e, d, &small.positions);
            assert_eq!(el, small.laplacian_rank, "exact L {n} {d} {e:?}");
            assert!(er >= small.modular_rigidity_rank);
        }
    }

    #[test]
    fn proposition_1_out_degree_two_in_the_plane() {
        // Every digraph on 4 agents with out-degree <= 2 is generically persistent in R^2.
        let pairs: Vec<[usize; 2]> = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| [i, j]))
            .collect();
        for mask in 0u32..(1 << 12) {
            let e: Vec<[usize; 2]> = (0..12)
                .filter(|b| mask >> b & 1 == 1)
                .map(|b| pairs[b])
                .collect();
            let mut od = [0usize; 4];
            e.iter().for_each(|x| od[x[0]] += 1);
            if od.iter().all(|&k| k <= 2) {
                assert!(is_generically_persistent(4, &e, 2).unwrap(), "{e:?}");
            }
        }
    }

    #[test]
    fn undirected_is_persistent_and_three_out_edges_in_r3() {
        let k4: Vec<[usize; 2]> = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| [i, j]))
            .collect();
        for d in 2..=4 {
            assert!(report(4, &k4, d).persistent);
        }
        // the report's nullities and defect are consistent
        let r = report(3, &[[0, 1], [0, 2]], 3);
        assert_eq!(r.defect, r.laplacian_nullity - r.rigidity_nullity);
    }

    #[test]
    fn validation() {
        assert!(matches!(
            generic_persistence(1, &[], 2, 0, 10, 1, false),
            Err(BearingError::InvalidParameter(_))
        ));
        assert!(matches!(
            generic_persistence(3, &[[0, 0]], 2, 0, 10, 1, false),
            Err(BearingError::InvalidInput(_))
        ));
        assert!(matches!(
            generic_persistence(3, &[[0, 5]], 2, 0, 10, 1, false),
            Err(BearingError::InvalidInput(_))
        ));
        assert!(matches!(
            generic_persistence(3, &[], 2, 0, 1, 1, false),
            Err(BearingError::InvalidParameter(_))
        ));
        assert!(matches!(
            generic_persistence(3, &[], 2, 0, 10, 0, false),
            Err(BearingError::InvalidParameter(_))
        ));
        assert!(matches!(
            generic_persistence(1usize << 58, &[], 2, 0, 10, 1, false),
            Err(BearingError::TooLarge(_) | BearingError::InvalidParameter(_))
        ));
        // duplicates collapse; empty graph: everything null, persistent
        let r = generic_persistence(3, &[[0, 1], [0, 1]], 2, 0, 10, 1, false).unwrap();
        assert_eq!(r.edges, vec![[0, 1]]);
        let r = generic_persistence(3, &[], 2, 0, 10, 1, false).unwrap();
        assert!(r.persistent && r.rigidity_nullity == 6);
    }
}
