//! Infinitesimal bearing rigidity (Definition 2, Theorem 2: rank R_B = dn - d - 1) and bearing
//! persistence (Definition 3: Null(R_B) = Null(L_B), i.e. rank L_B = rank R_B since
//! Null(R_B) ⊆ Null(L_B) by Theorem 3), from dense SVDs of R_B and L_B.

use crate::assembly::{bearing_laplacian, rigidity_matrix, Csr};
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::persistence_test::{dense_persistence_test, join_bases};
use crate::rank::{
    null_space_with_svd_owned, InertiaDecision, RankDecision, AMBIGUITY_FACTOR, DEFAULT_RTOL,
};
use crate::sparse_analysis::{
    analyze_sparse_with, OrderingChoice, RigidityEigenvalues, SparseOrdering, SparsePlan,
};
use faer::Mat;

/// Largest dense matrix (rows x cols entries) the dense path builds: 9e6 doubles (72 MB), i.e.
/// L_B of 1500 agents in R^2 or 1000 in R^3, whose SVD takes seconds rather than minutes.
pub const DENSE_ENTRY_LIMIT: usize = 9_000_000;

/// Which path decides the ranks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// The cheaper path by predicted cost (see [`analyze`]).
    Auto,
    /// Verified SVDs of the dense R_B and L_B (null-space bases included).
    Dense,
    /// Singular-value counts by the inertia of sparse factorizations (`sparse_analysis`).
    Sparse,
}

impl Method {
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(Method::Auto),
            "dense" => Ok(Method::Dense),
            "sparse" => Ok(Method::Sparse),
            other => Err(BearingError::parameter(format!(
                "method must be 'auto', 'dense' or 'sparse', got {other:?}"
            ))),
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Auto => "auto",
            Method::Dense => "dense",
            Method::Sparse => "sparse",
        }
    }
}

/// The evidence behind one rank: singular values from a verified SVD, or counts by inertia.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    Dense(RankDecision),
    Sparse(InertiaDecision),
}

impl Decision {
    pub fn rank(&self) -> usize {
        match self {
            Decision::Dense(d) => d.rank,
            Decision::Sparse(d) => d.rank,
        }
    }
    pub fn nullity(&self) -> usize {
        match self {
            Decision::Dense(d) => d.nullity(),
            Decision::Sparse(d) => d.nullity(),
        }
    }
    pub fn ambiguous(&self) -> bool {
        match self {
            Decision::Dense(d) => d.ambiguous,
            Decision::Sparse(d) => d.ambiguous,
        }
    }
}

/// What the sparse path reports beyond the ranks.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseDetails {
    /// lambda_{d+2}(M) / lambda_max(M) (M = R~^T R~) and the next ones, when rigid and requested.
    pub rigidity_eigenvalues: Option<RigidityEigenvalues>,
    pub kappa: usize,
    pub factorizations: usize,
    pub max_factor_entries: usize,
    pub orderings: Vec<OrderingChoice>,
}

/// Infinitesimal rigidity and persistence of a formation, from either path.
#[derive(Debug, Clone)]
pub struct Analysis {
    pub method: Method,
    pub rigidity: Decision,
    /// None when persistence was not requested (sparse path only).
    pub laplacian: Option<Decision>,
    /// Orthonormal bases, dn x nullity (always on the dense path; None on the sparse path).
    pub rigidity_null_space: Option<Mat<f64>>,
    pub laplacian_null_space: Option<Mat<f64>>,
    /// Why the null-space bases are None.
    pub null_space_reason: Option<String>,
    /// Orthonormal basis of span{1 ⊗ I_d, p} (dimension d + 1, or d if all agents coincide).
    pub trivial_motions: Mat<f64>,
    /// dn - d - 1, the rank an infinitesimally rigid formation has.
    pub rigid_rank: usize,
    pub infinitesimally_rigid: bool,
    /// None when persistence was not requested.
    pub persistent: Option<bool>,
    /// Every edge's reverse is an edge too: L_B is symmetric PSD and Null(L_B) = Null(R_B).
    pub undirected: bool,
    /// True when a rank decision is ambiguous or two contradict the theory.
    pub ambiguous: bool,
    pub notes: Vec<String>,
    pub sparse: Option<SparseDetails>,
}

impl Analysis {
    /// The dense path's rank decision on L_B (its singular values), if this is a dense result.
    pub fn dense_laplacian(&self) -> Option<&RankDecision> {
        match &self.laplacian {
            Some(Decision::Dense(d)) => Some(d),
            _ => None,
        }
    }
}

/// Options of [`analyze`]; `Default` is the documented behaviour of `Formation.analyze()`.
#[derive(Debug, Clone, Copy)]
pub struct AnalyzeOptions {
    pub method: Method,
    pub rtol: f64,
    /// Sparse ambiguity window factor (the dense path's is [`AMBIGUITY_FACTOR`]).
    pub window: f64,
    pub ordering: SparseOrdering,
    pub persistence: bool,
    pub rigidity_eigenvalue: bool,
}

impl Default for AnalyzeOptions {
    fn default() -> Self {
        AnalyzeOptions {
            method: Method::Auto,
            rtol: DEFAULT_RTOL,
            window: AMBIGUITY_FACTOR,
            ordering: SparseOrdering::Auto,
            persistence: true,
            rigidity_eigenvalue: false,
        }
    }
}

/// The one check of a rank cut's parameters (analysis and leader-follower decisions share it):
/// `rtol` in (0, 1), the ambiguity `window` in [2, 1e4], and the window's upper end below 1.
pub(crate) fn validate_cut(rtol: f64, window: f64) -> Result<()> {
    if !(rtol.is_finite() && rtol > 0.0 && rtol < 1.0) {
        return Err(BearingError::parameter(format!(
            "rtol must be in (0, 1); got {rtol}"
        )));
    }
    if !(window.is_finite() && (2.0..=1e4).contains(&window)) {
        return Err(BearingError::parameter(format!(
            "window (the ambiguity factor around the cut) must be in [2, 1e4]; got {window}"
        )));
    }
    if rtol * window >= 1.0 {
        return Err(BearingError::parameter(format!(
            "rtol * window must be below 1 (the window's upper end is rtol * window * sigma_max); got {rtol} * {window}"
        )));
    }
    Ok(())
}

impl AnalyzeOptions {
    /// The one place the options are validated (every binding calls `analyze`).
    pub fn validate(&self) -> Result<()> {
        validate_cut(self.rtol, self.window)?;
        if self.method == Method::Dense && !self.persistence {
            return Err(BearingError::parameter(
                "persistence=False is a sparse-path option (the dense path decides both)",
            ));
        }
        Ok(())
    }
}

/// Whether every edge (i, j) has its reverse (j, i): an undirected formation.
pub fn is_undirected(f: &Formation) -> bool {
    if f.m() == 0 {
        return false;
    }
    let mut forward: Vec<[usize; 2]> = f.edges().to_vec();
    forward.sort_unstable();
    f.edges()
        .iter()
        .all(|&[i, j]| forward.binary_search(&[j, i]).is_ok())
}

/// Notes for numerical ranks that contradict the theory (then the verdicts are ambiguous): rank
/// R_B <= dn - d - 1 (Lemma 1) and rank L_B <= rank R_B (Null(R_B) ⊆ Null(L_B), Theorem 3).
/// Shared by the dense and the sparse path.
pub(crate) fn rank_contradictions(
    rank_r: usize,
    rank_l: Option<usize>,
    rigid_rank: usize,
) -> Vec<String> {
    let mut notes = Vec::new();
    if rank_r > rigid_rank {
        notes.push(format!(
            "numerical rank of R_B ({rank_r}) exceeds dn - d - 1 = {rigid_rank} (Lemma 1): the formation is too \
             ill-conditioned for this tolerance"
        ));
    }
    if let Some(rank_l) = rank_l.filter(|&l| l > rank_r) {
        notes.push(format!(
            "numerical ranks contradict Theorem 3 (rank L_B = {rank_l} > rank R_B = {rank_r}): the formation is too \
             ill-conditioned for this tolerance"
        ));
    }
    notes
}

/// The dense copy of a sparse matrix for the dense path, refused above [`DENSE_ENTRY_LIMIT`].
pub fn csr_to_dense(a: &Csr) -> Result<Mat<f64>> {
    if a.nrows.saturating_mul(a.ncols) > DENSE_ENTRY_LIMIT {
        return Err(BearingError::too_large(format!(
            "a dense {} x {} matrix exceeds the dense path's limit of {DENSE_ENTRY_LIMIT} entries; \
             this formation is too large for the dense SVD (use method='sparse' or 'auto')",
            a.nrows, a.ncols
        )));
    }
    Ok(a.to_mat())
}

/// Whether the dense R_B (dm x dn) and L_B (dn x dn) fit [`DENSE_ENTRY_LIMIT`].
pub fn dense_fits(f: &Formation) -> bool {
    let dn = f.d() * f.n();
    (f.d() * f.m()).max(dn).saturating_mul(dn) <= DENSE_ENTRY_LIMIT
}

/// Orthonormal basis of span{1 ⊗ I_d, p}: the trivial infinitesimal bearing motions
/// (translations and scaling, Lemma 1(b)). Built in closed form: the translations
/// 1 ⊗ e_a / sqrt(n) are orthonormal, and the centred p is orthogonal to all of them, so it only
/// needs normalising. (An SVD of [1 ⊗ I_d, p] would lose accuracy when |p - centroid| << |p|.)
/// The scaling column is dropped when all agents coincide up to rounding.
pub fn trivial_motions(f: &Formation) -> Mat<f64> {
    let (n, d) = (f.n(), f.d());
    let p = f.positions();
    let mut centroid = vec![0.0; d];
    for i in 0..n {
        for a in 0..d {
            centroid[a] += p[i * d + a] / n as f64;
        }
    }
    let centred: Vec<f64> = (0..d * n).map(|r| p[r] - centroid[r % d]).collect();
    let norm = crate::kernels::euclidean_norm(&centred);
    let magnitude = crate::kernels::euclidean_norm(p);
    let has_scaling = norm > 8.0 * f64::EPSILON * magnitude && norm > 0.0;
    let columns = if has_scaling { d + 1 } else { d };
    let inv_sqrt_n = 1.0 / (n as f64).sqrt();
    Mat::from_fn(d * n, columns, |r, c| {
        if c < d {
            if r % d == c {
                inv_sqrt_n
            } else {
                0.0
            }
        } else {
            centred[r] / norm
        }
    })
}

/// Sorted |eigenvalues| of a symmetric matrix (its singular values), nonincreasing.
fn symmetric_singular_values(a: Mat<f64>) -> Result<Vec<f64>> {
    let flops = crate::offload::symmetric_eigen_flops(a.nrows(), false);
    let ev = crate::offload::run(flops, a, |a| {
        a.self_adjoint_eigenvalues(faer::Side::Lower)
            .map_err(|e| BearingError::numerical(format!("symmetric eigen-solver failed: {e:?}")))
    })?;
    let mut s: Vec<f64> = ev.iter().map(|x| x.abs()).collect();
    s.sort_by(|a, b| b.total_cmp(a));
    Ok(s)
}

pub const UNDIRECTED_NOTE: &str =
    "undirected formation: L_B = sum P_g over both directions is symmetric PSD with \
     Null(L_B) = Null(R_B), so rank L_B = rank R_B and the formation is persistent by construction";

/// Dense path: verified SVDs of R_B and L_B (`rank::null_space`); for an undirected formation L_B's
/// evidence is its symmetric spectrum and its rank is rank R_B (same null space).
pub fn analyze_dense(f: &Formation, rtol: f64) -> Result<Analysis> {
    let (n, d) = (f.n(), f.d());
    let undirected = is_undirected(f);
    // R_B scales like 1 / length: its SVD runs on c R_B (c = the shortest edge length, entries
    // O(1)), whose rank and null space are R_B's; the singular values are reported for R_B.
    let c = f
        .edge_lengths()
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    let c = if c.is_finite() && c > 0.0 { c } else { 1.0 };
    let mut rb = csr_to_dense(&rigidity_matrix(f))?;
    rb.as_mut()
        .col_iter_mut()
        .for_each(|col| col.iter_mut().for_each(|x| *x *= c));
    let lb = csr_to_dense(&bearing_laplacian(f))?;
    // R_B and L_B are moved into their (interruptible) decompositions, not copied.
    let (rigidity, rigidity_null_space, rb_svd) = null_space_with_svd_owned(rb, rtol)?;
    // Persistence is decided from the structure L_B = -T R~ (`persistence_test`), not from a
    // second cut of L_B's singular values (they scale like the square of R_B's near a
    // degeneracy); L_B's SVD stays as the evidence and gives nothing but its values.
    let structural = if undirected {
        None
    } else {
        Some(dense_persistence_test(
            f,
            &rigidity,
            rb_svd.as_ref(),
            rtol,
            AMBIGUITY_FACTOR,
        )?)
    };
    drop(rb_svd);
    let rigidity = rigidity.rescaled(1.0 / c);
    let (laplacian, laplacian_null_space) = if undirected {
        crate::interrupt::check()?;
        let s = symmetric_singular_values(lb)?;
        let mut l = RankDecision::with_rank(
            s,
            d * n,
            d * n,
            rtol,
            rigidity.rank,
            "rank L_B = rank R_B (undirected)".into(),
        )?;
        l.ambiguous = rigidity.ambiguous;
        (l, rigidity_null_space.clone())
    } else {
        let test = structural
            .as_ref()
            .expect("directed formations run the test");
        let (by_cut, _, _) = null_space_with_svd_owned(lb, rtol)?;
        let rank = rigidity.rank.saturating_sub(test.defect);
        let mut l = RankDecision::with_rank(
            by_cut.singular_values.clone(),
            d * n,
            d * n,
            rtol,
            rank,
            test.note.clone(),
        )?;
        l.error_bound = by_cut.error_bound;
        l.ambiguous = test.ambiguous || rigidity.ambiguous;
        if by_cut.rank != rank {
            l.note = Some(format!(
                "{}; the plain cut of L_B's singular values would give rank {} (its small singular values are \
                 products of R_B's and the local angles)",
                test.note, by_cut.rank
            ));
        }
        let basis = join_bases(&rigidity_null_space, &test.extra_null_vectors);
        (l, basis)
    };
    let rigid_rank = d * n - d - 1;
    let infinitesimally_rigid = rigidity.rank == rigid_rank;
    let persistent = undirected || laplacian.rank == rigidity.rank;
    let mut notes = Vec::new();
    for (what, dec) in [("R_B", &rigidity), ("L_B", &laplacian)] {
        if undirected && what == "L_B" {
            continue;
        }
        if dec.ambiguous {
            notes.push(match &dec.note {
                Some(reason) => format!("rank of {what} is ambiguous: {reason}"),
                None => format!(
                    "rank of {what} is ambiguous: a singular value lies within {AMBIGUITY_FACTOR}x of the cut {:.3e}",
                    dec.tolerance
                ),
            });
        } else if let Some(note) = &dec.note {
            notes.push(format!("{what}: {note}"));
        }
    }
    if undirected {
        notes.push(UNDIRECTED_NOTE.into());
    }
    let contradictions = rank_contradictions(rigidity.rank, Some(laplacian.rank), rigid_rank);
    let contradiction = !contradictions.is_empty();
    notes.extend(contradictions);
    let ambiguous = rigidity.ambiguous || laplacian.ambiguous || contradiction;
    Ok(Analysis {
        method: Method::Dense,
        trivial_motions: trivial_motions(f),
        rigidity: Decision::Dense(rigidity),
        laplacian: Some(Decision::Dense(laplacian)),
        rigidity_null_space: Some(rigidity_null_space),
        laplacian_null_space: Some(laplacian_null_space),
        null_space_reason: None,
        rigid_rank,
        infinitesimally_rigid,
        persistent: Some(persistent),
        undirected,
        ambiguous,
        notes,
        sparse: None,
    })
}

/// Predicted multiply-adds of the dense path: Golub-Kahan SVDs with the full V of R_B (dm x dn,
/// ~2 r c^2 + 11 c^3) and L_B (dn x dn), plus the a-posteriori checks (three products each).
pub fn dense_flops(f: &Formation) -> f64 {
    let (dn, dm) = ((f.d() * f.n()) as f64, (f.d() * f.m()) as f64);
    let svd = |r: f64, c: f64| {
        2.0 * r * c * c + 11.0 * c * c * c + r * c * c + r.min(c).powi(2) * r + c * c * c
    };
    svd(dm.max(1.0), dn) + svd(dn, dn)
}

/// Dense multiply-adds per second and sparse factorization multiply-adds per second used to
/// predict the two paths' times (measured on the benchmark machine, benches/analyze_defaults.py;
/// only their ratio matters for the choice).
const DENSE_RATE: f64 = 4e9;
const SPARSE_RATE: f64 = 1e9;
/// Below this many dense multiply-adds the dense path is taken without planning the sparse one
/// (the symbolic analyses alone cost about as much).
const DENSE_ALWAYS_FLOPS: f64 = 2e8;

/// Rigidity and persistence verdicts by the path `options.method` names; `Method::Auto` takes
/// the dense path when it fits [`DENSE_ENTRY_LIMIT`] and is predicted cheaper than the sparse
/// one (dense: [`dense_flops`]; sparse: the symbolic factorizations' flop counts), and the dense
/// path as well when the sparse counts could not resolve the requested cut and the dense path
/// fits (so that the default rtol is honoured at every size where it can be).
pub fn analyze(f: &Formation, options: AnalyzeOptions) -> Result<Analysis> {
    options.validate()?;
    match options.method {
        Method::Dense => analyze_dense(f, options.rtol),
        Method::Sparse => analyze_sparse_with(f, options.into()),
        Method::Auto => {
            let fits = dense_fits(f);
            if fits && dense_flops(f) <= DENSE_ALWAYS_FLOPS {
                return analyze_dense(f, options.rtol);
            }
            if !fits {
                return analyze_sparse_with(f, options.into());
            }
            let plan = SparsePlan::new(f, options.into())?;
            let dense_seconds = dense_flops(f) / DENSE_RATE;
            let sparse_seconds = plan.predicted_flops() / SPARSE_RATE;
            if dense_seconds <= sparse_seconds {
                return analyze_dense(f, options.rtol);
            }
            let sparse = plan.run(f)?;
            if sparse_unresolved(&sparse) {
                let mut dense = analyze_dense(f, options.rtol)?;
                dense.notes.push(
                    "the sparse counts could not resolve the requested cut (see the sparse notes); decided by the dense path".into(),
                );
                return Ok(dense);
            }
            Ok(sparse)
        }
    }
}

/// Whether a sparse result is ambiguous because the counts could not resolve the cut (rather
/// than because of a singular value in the window). A refinement that ran and still found
/// values near the window (`refined_singular_values` non-empty) has placed them there: the dense
/// path would see the same singular values, so its cost buys nothing.
fn sparse_unresolved(a: &Analysis) -> bool {
    let unresolved = |d: &Decision| {
        matches!(d, Decision::Sparse(s) if s.ambiguous
            && (!s.certified || (s.resolution.is_some() && s.refined_singular_values.is_empty())))
    };
    unresolved(&a.rigidity) || a.laplacian.as_ref().is_some_and(unresolved)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rank::DEFAULT_RTOL;

    #[test]
    fn rank_contradictions_flag_lemma_1_and_theorem_3() {
        assert!(rank_contradictions(5, Some(4), 5).is_empty());
        assert!(rank_contradictions(5, Some(5), 5).is_empty());
        let lemma = rank_contradictions(6, None, 5);
        assert!(lemma.len() == 1 && lemma[0].contains("Lemma 1"));
        let theorem = rank_contradictions(4, Some(5), 5);
        assert!(theorem.len() == 1 && theorem[0].contains("Theorem 3"));
        assert_eq!(rank_contradictions(7, Some(8), 5).len(), 2);
    }

    const SQUARE: [f64; 8] = [-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0];

    fn analyze(p: &[f64], edges: &[i64]) -> Analysis {
        analyze_dense(&Formation::new(p.to_vec(), 2, edges).unwrap(), DEFAULT_RTOL).unwrap()
    }

    /// Residual of projecting v onto the column space of the orthonormal basis q.
    fn distance_to_span(q: &Mat<f64>, v: &[f64]) -> f64 {
        let coeffs: Vec<f64> = (0..q.ncols())
            .map(|c| (0..q.nrows()).map(|r| q[(r, c)] * v[r]).sum())
            .collect();
        (0..q.nrows())
            .map(|r| {
                let proj: f64 = (0..q.ncols()).map(|c| q[(r, c)] * coeffs[c]).sum();
                (v[r] - proj).powi(2)
            })
            .sum::<f64>()
            .sqrt()
    }

    #[test]
    fn paper_section_iv_a_fig4a_and_fig5a() {
        let fig4a = analyze(&SQUARE, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]);
        assert_eq!(
            (
                fig4a.rigidity.rank(),
                fig4a.laplacian.as_ref().unwrap().rank()
            ),
            (5, 5)
        );
        assert!(fig4a.infinitesimally_rigid && fig4a.persistent == Some(true) && !fig4a.ambiguous);
        let fig5a = analyze(&SQUARE, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]);
        assert_eq!(
            (
                fig5a.rigidity.rank(),
                fig5a.laplacian.as_ref().unwrap().rank()
            ),
            (5, 4)
        );
        assert!(fig5a.infinitesimally_rigid && fig5a.persistent == Some(false) && !fig5a.ambiguous);
        // The paper's vectors: columns of Null(R_B) and the extra vector of Null(L_B).
        let paper_null_rb = [
            [1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0],
            [0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0],
            [-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0],
        ];
        for v in &paper_null_rb {
            assert!(distance_to_span(fig4a.rigidity_null_space.as_ref().unwrap(), v) < 1e-12);
            assert!(distance_to_span(fig5a.rigidity_null_space.as_ref().unwrap(), v) < 1e-12);
            assert!(distance_to_span(fig5a.laplacian_null_space.as_ref().unwrap(), v) < 1e-12);
        }
        let extra = [0.0, 2.0, -1.0, 1.0, -2.0, 0.0, 0.0, 0.0];
        assert!(distance_to_span(fig5a.laplacian_null_space.as_ref().unwrap(), &extra) < 1e-12);
        assert!(distance_to_span(fig5a.rigidity_null_space.as_ref().unwrap(), &extra) > 0.5);
    }

    #[test]
    fn paper_fig4b_and_fig5b() {
        let fig4b = analyze(&SQUARE, &[0, 3, 1, 0, 1, 2, 2, 3]);
        assert!(!fig4b.infinitesimally_rigid && fig4b.persistent == Some(true));
        assert_eq!(
            (
                fig4b.rigidity.rank(),
                fig4b.laplacian.as_ref().unwrap().rank()
            ),
            (4, 4)
        );
        // Fig. 5(b), tikz coordinates: agent 3 sees 2 and 4 along one line.
        let p = [0.0, 4.0, 8.0 / 3.0, 0.0, 0.0, 0.0, -8.0 / 3.0, 0.0];
        let fig5b = analyze(&p, &[0, 3, 0, 1, 2, 1, 2, 3]);
        assert!(!fig5b.infinitesimally_rigid && fig5b.persistent == Some(false));
        assert_eq!(
            (
                fig5b.rigidity.rank(),
                fig5b.laplacian.as_ref().unwrap().rank()
            ),
            (4, 3)
        );
    }

    #[test]
    fn trivial_motions_basis_is_orthonormal_and_spans_generators() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 1]).unwrap();
        let t = trivial_motions(&f);
        assert_eq!(t.ncols(), 3);
        for a in 0..3 {
            for b in 0..3 {
                let dot: f64 = (0..8).map(|r| t[(r, a)] * t[(r, b)]).sum();
                assert!((dot - if a == b { 1.0 } else { 0.0 }).abs() < 1e-14);
            }
        }
        assert!(distance_to_span(&t, &SQUARE) < 1e-13);
    }

    #[test]
    fn empty_graph_is_flexible_not_ambiguous() {
        let a = analyze(&SQUARE, &[]);
        assert_eq!(
            (a.rigidity.rank(), a.laplacian.as_ref().unwrap().rank()),
            (0, 0)
        );
        assert!(!a.infinitesimally_rigid && a.persistent == Some(true) && !a.ambiguous);
        assert_eq!(a.rigidity_null_space.as_ref().unwrap().ncols(), 8);
    }

    #[test]
    fn two_agents_one_edge_is_rigid() {
        let a = analyze(&[0.0, 0.0, 1.0, 2.0], &[0, 1]);
        assert_eq!(a.rigid_rank, 1);
        assert!(a.infinitesimally_rigid && a.persistent == Some(true));
    }

    /// 4 agents in R^150, a triangle plus agent 3 hanging on one edge: agent 3 slides along it.
    fn r150() -> Formation {
        // Deterministic pseudo-random normal-ish positions (the Python test uses numpy's).
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let p: Vec<f64> = (0..600).map(|_| next() + next() + next()).collect();
        Formation::new(p, 150, &[0, 1, 1, 2, 2, 0, 3, 0]).unwrap()
    }

    #[test]
    fn high_dimensional_flex_is_found_whatever_the_thread_count() {
        for par in [faer::Par::Seq, faer::Par::rayon(2)] {
            let previous = faer::get_global_parallelism();
            faer::set_global_parallelism(par);
            let a = analyze_dense(&r150(), DEFAULT_RTOL);
            faer::set_global_parallelism(previous);
            let a = a.unwrap();
            let Decision::Dense(r) = &a.rigidity else {
                panic!()
            };
            assert_eq!(r.rank, 448, "{par:?}: {r:?}");
            assert!(!a.infinitesimally_rigid);
            let f = r150();
            let mut flex = vec![0.0; 600];
            for c in 0..150 {
                flex[450 + c] = f.positions()[450 + c] - f.positions()[c];
            }
            let norm = crate::kernels::euclidean_norm(&flex);
            assert!(
                distance_to_span(a.rigidity_null_space.as_ref().unwrap(), &flex) < 1e-8 * norm,
                "{par:?}"
            );
        }
    }

    #[test]
    fn verified_svd_bounds_are_tiny_on_well_behaved_matrices() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 3, 0, 1, 1, 2, 2, 3, 1, 3]).unwrap();
        let a = analyze_dense(&f, DEFAULT_RTOL).unwrap();
        for d in [&a.rigidity, a.laplacian.as_ref().unwrap()] {
            let Decision::Dense(r) = d else { panic!() };
            assert!(r.error_bound.unwrap() < 1e-13, "{r:?}");
        }
        // R_B's rank is the plain cut; L_B's is decided structurally and says how.
        let Decision::Dense(r) = &a.rigidity else {
            panic!()
        };
        assert!(r.note.is_none());
        assert!(a
            .dense_laplacian()
            .unwrap()
            .note
            .as_ref()
            .unwrap()
            .contains("kappa"));
    }

    #[test]
    fn undirected_laplacian_rank_is_the_rigidity_rank() {
        let f =
            Formation::new_undirected(SQUARE.to_vec(), 2, &[0, 1, 1, 2, 2, 3, 3, 0, 0, 2]).unwrap();
        assert!(is_undirected(&f));
        let a = analyze_dense(&f, DEFAULT_RTOL).unwrap();
        assert!(a.undirected && a.persistent == Some(true));
        assert_eq!(a.laplacian.as_ref().unwrap().rank(), a.rigidity.rank());
        assert!(!is_undirected(
            &Formation::new(SQUARE.to_vec(), 2, &[0, 1, 1, 2, 2, 1]).unwrap()
        ));
    }

    #[test]
    fn options_are_validated_as_parameters() {
        let f = Formation::new(SQUARE.to_vec(), 2, &[0, 1]).unwrap();
        for rtol in [0.0, 1.0, f64::NAN, -1.0] {
            let e = super::analyze(
                &f,
                AnalyzeOptions {
                    rtol,
                    ..Default::default()
                },
            )
            .unwrap_err();
            assert!(matches!(e, BearingError::InvalidParameter(_)), "{e:?}");
        }
        assert!(Method::parse("svd").is_err());
    }
}
