//! Infinitesimal bearing rigidity (Definition 2, Theorem 2: rank R_B = dn - d - 1) and bearing
//! persistence (Definition 3: Null(R_B) = Null(L_B), i.e. rank L_B = rank R_B since
//! Null(R_B) ⊆ Null(L_B) by Theorem 3), from dense SVDs of R_B and L_B.

use crate::assembly::{bearing_laplacian, rigidity_matrix, Csr};
use crate::error::{BearingError, Result};
use crate::formation::Formation;
use crate::rank::{null_space, RankDecision};
use faer::Mat;

/// Largest dense matrix (rows x cols entries) the dense path builds: 9e6 doubles (72 MB), i.e.
/// L_B of 1500 agents in R^2 or 1000 in R^3, whose SVD takes seconds rather than minutes.
pub const DENSE_ENTRY_LIMIT: usize = 9_000_000;

#[derive(Debug, Clone)]
pub struct Analysis {
    pub rigidity: RankDecision,
    pub laplacian: RankDecision,
    /// Orthonormal bases, dn x nullity.
    pub rigidity_null_space: Mat<f64>,
    pub laplacian_null_space: Mat<f64>,
    /// Orthonormal basis of span{1 ⊗ I_d, p} (dimension d + 1, or d if all agents coincide).
    pub trivial_motions: Mat<f64>,
    /// dn - d - 1, the rank an infinitesimally rigid formation has.
    pub rigid_rank: usize,
    pub infinitesimally_rigid: bool,
    pub persistent: bool,
    /// True when either rank decision is ambiguous or the two contradict Theorem 3.
    pub ambiguous: bool,
    pub notes: Vec<String>,
}

/// Notes for numerical ranks that contradict the theory (then the verdicts are ambiguous): rank
/// R_B <= dn - d - 1 (Lemma 1) and rank L_B <= rank R_B (Null(R_B) ⊆ Null(L_B), Theorem 3).
/// Shared by the dense and the sparse path.
pub(crate) fn rank_contradictions(rank_r: usize, rank_l: Option<usize>, rigid_rank: usize) -> Vec<String> {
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

pub fn csr_to_dense(a: &Csr) -> Result<Mat<f64>> {
    if a.nrows.saturating_mul(a.ncols) > DENSE_ENTRY_LIMIT {
        return Err(BearingError::invalid(format!(
            "a dense {} x {} matrix exceeds the dense path's limit of {DENSE_ENTRY_LIMIT} entries; \
             this formation is too large for the dense SVD",
            a.nrows, a.ncols
        )));
    }
    let mut m = Mat::<f64>::zeros(a.nrows, a.ncols);
    for r in 0..a.nrows {
        for k in a.indptr[r]..a.indptr[r + 1] {
            m[(r, a.indices[k])] += a.data[k];
        }
    }
    Ok(m)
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
            if r % d == c { inv_sqrt_n } else { 0.0 }
        } else {
            centred[r] / norm
        }
    })
}

pub fn analyze_dense(f: &Formation, rtol: f64) -> Result<Analysis> {
    let (n, d) = (f.n(), f.d());
    let rb = csr_to_dense(&rigidity_matrix(f))?;
    let lb = csr_to_dense(&bearing_laplacian(f))?;
    let (rigidity, rigidity_null_space) = null_space(rb.as_ref(), rtol)?;
    let (laplacian, laplacian_null_space) = null_space(lb.as_ref(), rtol)?;
    let rigid_rank = d * n - d - 1;
    let infinitesimally_rigid = rigidity.rank == rigid_rank;
    let persistent = laplacian.rank == rigidity.rank;
    let mut notes = Vec::new();
    if rigidity.ambiguous {
        notes.push(format!(
            "rank of R_B is ambiguous: a singular value lies within {}x of the cut {:.3e}",
            crate::rank::AMBIGUITY_FACTOR,
            rigidity.tolerance
        ));
    }
    if laplacian.ambiguous {
        notes.push(format!(
            "rank of L_B is ambiguous: a singular value lies within {}x of the cut {:.3e}",
            crate::rank::AMBIGUITY_FACTOR,
            laplacian.tolerance
        ));
    }
    let contradictions = rank_contradictions(rigidity.rank, Some(laplacian.rank), rigid_rank);
    let contradiction = !contradictions.is_empty();
    notes.extend(contradictions);
    let ambiguous = rigidity.ambiguous || laplacian.ambiguous || contradiction;
    Ok(Analysis {
        trivial_motions: trivial_motions(f),
        rigidity,
        laplacian,
        rigidity_null_space,
        laplacian_null_space,
        rigid_rank,
        infinitesimally_rigid,
        persistent,
        ambiguous,
        notes,
    })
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
        let coeffs: Vec<f64> = (0..q.ncols()).map(|c| (0..q.nrows()).map(|r| q[(r, c)] * v[r]).sum()).collect();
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
        assert_eq!((fig4a.rigidity.rank, fig4a.laplacian.rank), (5, 5));
        assert!(fig4a.infinitesimally_rigid && fig4a.persistent && !fig4a.ambiguous);
        let fig5a = analyze(&SQUARE, &[0, 3, 1, 0, 1, 2, 2, 3, 1, 3]);
        assert_eq!((fig5a.rigidity.rank, fig5a.laplacian.rank), (5, 4));
        assert!(fig5a.infinitesimally_rigid && !fig5a.persistent && !fig5a.ambiguous);
        // The paper's vectors: columns of Null(R_B) and the extra vector of Null(L_B).
        let paper_null_rb = [
            [1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0],
            [0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0],
            [-1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0],
        ];
        for v in &paper_null_rb {
            assert!(distance_to_span(&fig4a.rigidity_null_space, v) < 1e-12);
            assert!(distance_to_span(&fig5a.rigidity_null_space, v) < 1e-12);
            assert!(distance_to_span(&fig5a.laplacian_null_space, v) < 1e-12);
        }
        let extra = [0.0, 2.0, -1.0, 1.0, -2.0, 0.0, 0.0, 0.0];
        assert!(distance_to_span(&fig5a.laplacian_null_space, &extra) < 1e-12);
        assert!(distance_to_span(&fig5a.rigidity_null_space, &extra) > 0.5);
    }

    #[test]
    fn paper_fig4b_and_fig5b() {
        let fig4b = analyze(&SQUARE, &[0, 3, 1, 0, 1, 2, 2, 3]);
        assert!(!fig4b.infinitesimally_rigid && fig4b.persistent);
        assert_eq!((fig4b.rigidity.rank, fig4b.laplacian.rank), (4, 4));
        // Fig. 5(b), tikz coordinates: agent 3 sees 2 and 4 along one line.
        let p = [0.0, 4.0, 8.0 / 3.0, 0.0, 0.0, 0.0, -8.0 / 3.0, 0.0];
        let fig5b = analyze(&p, &[0, 3, 0, 1, 2, 1, 2, 3]);
        assert!(!fig5b.infinitesimally_rigid && !fig5b.persistent);
        assert_eq!((fig5b.rigidity.rank, fig5b.laplacian.rank), (4, 3));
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
        assert_eq!((a.rigidity.rank, a.laplacian.rank), (0, 0));
        assert!(!a.infinitesimally_rigid && a.persistent && !a.ambiguous);
        assert_eq!(a.rigidity_null_space.ncols(), 8);
    }

    #[test]
    fn two_agents_one_edge_is_rigid() {
        let a = analyze(&[0.0, 0.0, 1.0, 2.0], &[0, 1]);
        assert_eq!(a.rigid_rank, 1);
        assert!(a.infinitesimally_rigid && a.persistent);
    }
}
