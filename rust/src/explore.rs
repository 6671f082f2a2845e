//! Random search for directed formations whose bearing Laplacian is not stable (some eigenvalue
//! with negative real part), i.e. counterexamples to the conjecture of the paper's Sec. IV-C.
//!
//! Each sample is generated from its own random stream, seeded by (seed, n, sample index) with
//! SplitMix64, so a sample's formation and verdict depend on nothing else: the results are the
//! same for any thread count and any chunking of the index range. Samples are processed in
//! parallel with rayon and folded in index order.
//!
//! Sampling: positions uniform in [-1, 1)^d or, with `coord_bound = Some(R)`, integer points of
//! [-R, R]^d (all agents distinct); each agent draws an out-degree uniformly in
//! [min_out, max_out] (capped at n - 1) and that many distinct out-neighbours uniformly.
//! Filters (floating point, as in `analysis`): infinitesimal rigidity, persistence, Proposition
//! 1's hypothesis (R^2: out-degree <= 2, non-collinear out-bearings; decided on integer edge
//! vectors exactly when coordinates are integers).

use crate::analysis::analyze_dense;
use crate::error::{BearingError, Result};
use crate::exact::{certify, ExactCertificate, ExactVerdict, RationalFormation, EXACT_MAX_DIM};
use crate::formation::Formation;
use crate::rng::SplitMix64;
use crate::stability::{stability_with_rank, Verdict, EIGEN_MAX_DIM};
use faer::c64;
use rayon::prelude::*;

#[derive(Debug, Clone)]
pub struct ExploreConfig {
    pub n: usize,
    pub d: usize,
    pub seed: u64,
    pub min_out: usize,
    pub max_out: usize,
    pub require_rigid: bool,
    pub require_persistent: bool,
    pub require_proposition_1: bool,
    /// Integer coordinates in [-R, R] (Some(R)), or uniform real coordinates in [-1, 1) (None).
    pub coord_bound: Option<i64>,
    /// How many of the worst (smallest min real part) accepted samples to keep.
    pub keep: usize,
    pub eig_rtol: f64,
    pub rank_rtol: f64,
    /// Samples of a chunk in parallel (rayon), or one after another on the calling thread (a
    /// Dask task: the scheduler already runs one task per worker thread). Results are identical.
    pub parallel: bool,
}

impl ExploreConfig {
    pub fn validate(&self) -> Result<()> {
        // Every field is a search option, not formation data: InvalidParameter throughout.
        let bad = |m: String| Err(BearingError::parameter(m));
        if self.n < 2 {
            return bad(format!("n must be >= 2; got {}", self.n));
        }
        if self.d < 2 {
            return bad(format!("d must be >= 2; got {}", self.d));
        }
        // Every sample is analysed with dense SVDs and eigen-solves of dn x dn matrices.
        if self
            .n
            .checked_mul(self.d)
            .is_none_or(|dim| dim > EIGEN_MAX_DIM)
        {
            return bad(format!(
                "the explorer analyses each sample densely: dn must be <= {EIGEN_MAX_DIM}; got n = {}, d = {}",
                self.n, self.d
            ));
        }
        if self.min_out > self.max_out {
            return bad(format!(
                "min_out = {} exceeds max_out = {}",
                self.min_out, self.max_out
            ));
        }
        if self.require_proposition_1 && self.d != 2 {
            return bad(format!(
                "Proposition 1 is a statement about R^2; cannot require it with d = {}",
                self.d
            ));
        }
        if let Some(r) = self.coord_bound {
            if !(1..=1_000_000).contains(&r) {
                return bad(format!("coord_bound must be in 1..=1000000; got {r}"));
            }
            // Distinct integer points must exist.
            let points = (2.0 * r as f64) + 1.0;
            if points.powi(self.d as i32) < self.n as f64 {
                return bad(format!(
                    "[-{r}, {r}]^{} has fewer than n = {} integer points",
                    self.d, self.n
                ));
            }
        }
        for (name, v) in [("eig_rtol", self.eig_rtol), ("rank_rtol", self.rank_rtol)] {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return bad(format!("{name} must be in (0, 1); got {v}"));
            }
        }
        Ok(())
    }
}

/// One accepted sample.
#[derive(Debug, Clone)]
pub struct Case {
    pub n: usize,
    pub d: usize,
    pub sample: u64,
    /// Row-major (n, d); integers exactly when `coord_bound` was set.
    pub positions: Vec<f64>,
    pub edges: Vec<[usize; 2]>,
    pub min_real_part: f64,
    pub verdict: Verdict,
    pub eigenvalues: Vec<c64>,
    pub integer_coordinates: bool,
    /// Exact certificate (set by [`explore_n`] for the kept worst cases with integer
    /// coordinates and dn <= EXACT_MAX_DIM).
    pub exact: Option<ExactCertificate>,
}

impl Case {
    pub fn formation(&self) -> Result<Formation> {
        Formation::new(self.positions.clone(), self.d, &self.flat_edges())
    }
    fn flat_edges(&self) -> Vec<i64> {
        self.edges
            .iter()
            .flat_map(|&[i, j]| [i as i64, j as i64])
            .collect()
    }
    /// Exact certificate (integer coordinates only).
    pub fn certify(&self) -> Result<ExactCertificate> {
        if !self.integer_coordinates {
            return Err(BearingError::invalid(
                "exact certificates of explorer cases need integer coordinates",
            ));
        }
        let ints: Vec<i64> = self.positions.iter().map(|&v| v as i64).collect();
        certify(&RationalFormation::from_integers(
            &ints,
            self.d,
            &self.flat_edges(),
        )?)
    }
}

/// Counts over a range of samples and the worst accepted cases.
#[derive(Debug, Clone, Default)]
pub struct ChunkResult {
    pub generated: u64,
    /// Rejected by a filter (not rigid / not persistent / Proposition 1 fails).
    pub rejected: u64,
    /// Rejected because a rank decision was ambiguous (the filters could not be applied).
    pub ambiguous: u64,
    pub accepted: u64,
    pub stable: u64,
    pub unstable: u64,
    pub undecided: u64,
    /// Sorted by (min real part, sample index); at most `keep`.
    pub worst: Vec<Case>,
}

impl ChunkResult {
    /// Combine two disjoint ranges (order-independent).
    pub fn merge(mut self, other: ChunkResult, keep: usize) -> ChunkResult {
        self.generated += other.generated;
        self.rejected += other.rejected;
        self.ambiguous += other.ambiguous;
        self.accepted += other.accepted;
        self.stable += other.stable;
        self.unstable += other.unstable;
        self.undecided += other.undecided;
        self.worst.extend(other.worst);
        sort_worst(&mut self.worst);
        self.worst.truncate(keep);
        self
    }
}

fn sort_worst(cases: &mut [Case]) {
    cases.sort_by(|a, b| {
        a.min_real_part
            .total_cmp(&b.min_real_part)
            .then(a.sample.cmp(&b.sample))
    });
}

/// The random stream of one sample: keyed by (seed, n, sample index) only.
fn sample_stream(seed: u64, n: usize, sample: u64) -> SplitMix64 {
    SplitMix64::for_keys(
        seed,
        &[
            (n as u64, 0xD1B5_4A32_D192_ED03),
            (sample, 0x9E37_79B9_7F4A_7C15),
        ],
    )
}

/// The random formation of sample `sample` (deterministic in (cfg.seed, cfg.n, sample)).
pub fn sample_formation(cfg: &ExploreConfig, sample: u64) -> (Vec<f64>, Vec<[usize; 2]>) {
    let (n, d) = (cfg.n, cfg.d);
    let mut rng = sample_stream(cfg.seed, n, sample);
    let positions = loop {
        let p: Vec<f64> = (0..n * d)
            .map(|_| match cfg.coord_bound {
                Some(r) => (rng.below((2 * r + 1) as u64) as i64 - r) as f64,
                None => 2.0 * rng.unit() - 1.0,
            })
            .collect();
        let distinct =
            (0..n).all(|i| (0..i).all(|j| p[i * d..(i + 1) * d] != p[j * d..(j + 1) * d]));
        if distinct {
            break p;
        }
    };
    let mut edges = Vec::new();
    for i in 0..n {
        let span = (cfg.max_out.min(n - 1)).saturating_sub(cfg.min_out.min(n - 1)) as u64 + 1;
        let k = cfg.min_out.min(n - 1) + rng.below(span) as usize;
        let mut others: Vec<usize> = (0..n).filter(|&j| j != i).collect();
        for t in 0..k {
            let pick = t + rng.below((others.len() - t) as u64) as usize;
            others.swap(t, pick);
            edges.push([i, others[t]]);
        }
    }
    (positions, edges)
}

fn satisfies_proposition_1(f: &Formation, integer: bool) -> bool {
    let d = f.d();
    (0..f.n()).all(|i| match f.out_edges(i) {
        [] | [_] => true,
        [a, b] => {
            let (e, g) = (
                &f.edge_vectors()[a * d..a * d + 2],
                &f.edge_vectors()[b * d..b * d + 2],
            );
            let cross = e[0] * g[1] - e[1] * g[0];
            // Integer edge vectors (|coords| <= 1e6): the cross product is exact in f64.
            if integer {
                cross != 0.0
            } else {
                cross.abs() > 1e-9 * f.edge_lengths()[*a] * f.edge_lengths()[*b]
            }
        }
        _ => false,
    })
}

enum Outcome {
    Rejected,
    Ambiguous,
    /// Boxed: a case (positions, edges, eigenvalues) is far larger than the other variants.
    Accepted(Box<Case>),
}

fn run_sample(cfg: &ExploreConfig, sample: u64) -> Result<Outcome> {
    let (positions, edges) = sample_formation(cfg, sample);
    let flat: Vec<i64> = edges
        .iter()
        .flat_map(|&[i, j]| [i as i64, j as i64])
        .collect();
    let f = Formation::new(positions.clone(), cfg.d, &flat)?;
    let integer = cfg.coord_bound.is_some();
    if cfg.require_proposition_1 && !satisfies_proposition_1(&f, integer) {
        return Ok(Outcome::Rejected);
    }
    let analysis = analyze_dense(&f, cfg.rank_rtol)?;
    if (cfg.require_rigid || cfg.require_persistent) && analysis.ambiguous {
        return Ok(Outcome::Ambiguous);
    }
    if (cfg.require_rigid && !analysis.infinitesimally_rigid)
        || (cfg.require_persistent && analysis.persistent != Some(true))
    {
        return Ok(Outcome::Rejected);
    }
    let report = stability_with_rank(
        &f,
        cfg.eig_rtol,
        cfg.rank_rtol,
        analysis.dense_laplacian().cloned(),
    )?;
    Ok(Outcome::Accepted(Box::new(Case {
        n: cfg.n,
        d: cfg.d,
        sample,
        positions,
        edges,
        min_real_part: report.min_real_part,
        verdict: report.verdict,
        eigenvalues: report.eigenvalues,
        integer_coordinates: integer,
        exact: None,
    })))
}

/// Samples start..start + count of configuration `cfg`.
pub fn explore_chunk(cfg: &ExploreConfig, start: u64, count: u64) -> Result<ChunkResult> {
    cfg.validate()?;
    let end = start
        .checked_add(count)
        .ok_or_else(|| BearingError::parameter("sample range overflows u64"))?;
    let outcomes: Vec<Result<Outcome>> = if cfg.parallel {
        (start..end)
            .into_par_iter()
            .map(|s| run_sample(cfg, s))
            .collect()
    } else {
        (start..end).map(|s| run_sample(cfg, s)).collect()
    };
    let mut out = ChunkResult {
        generated: count,
        ..Default::default()
    };
    for o in outcomes {
        match o? {
            Outcome::Rejected => out.rejected += 1,
            Outcome::Ambiguous => out.ambiguous += 1,
            Outcome::Accepted(case) => {
                out.accepted += 1;
                match case.verdict {
                    Verdict::Stable => out.stable += 1,
                    Verdict::Unstable => out.unstable += 1,
                    Verdict::Undecided => out.undecided += 1,
                }
                out.worst.push(*case);
            }
        }
    }
    sort_worst(&mut out.worst);
    out.worst.truncate(cfg.keep);
    Ok(out)
}

/// Exact certificates of several cases, in parallel (order preserved).
pub fn certify_cases(cases: &[Case]) -> Vec<Result<ExactCertificate>> {
    cases.par_iter().map(Case::certify).collect()
}

/// The explorer's result for one n: counts over all samples and the kept worst cases.
#[derive(Debug, Clone)]
pub struct ExploreStats {
    pub n: usize,
    pub seed: u64,
    pub generated: u64,
    pub rejected: u64,
    pub ambiguous: u64,
    pub accepted: u64,
    pub stable: u64,
    pub unstable: u64,
    pub undecided: u64,
    /// Kept worst cases whose exact certificate says "unstable".
    pub certified_unstable: u64,
    /// Sorted by (min real part, sample index); at most `keep`.
    pub worst: Vec<Case>,
}

/// Samples first..first + samples of `cfg` in chunks of `chunk` (the results do not depend on
/// `chunk`);
/// after each chunk `progress(count)` is called (a progress bar, a Ctrl-C check: an error stops
/// the search). With `certify`, integer coordinates and dn <= EXACT_MAX_DIM, the kept worst
/// cases are then certified exactly, in parallel.
pub fn explore_n<E: From<BearingError>>(
    cfg: &ExploreConfig,
    first: u64,
    samples: u64,
    chunk: u64,
    certify: bool,
    mut progress: impl FnMut(u64) -> std::result::Result<(), E>,
) -> std::result::Result<ExploreStats, E> {
    cfg.validate()?;
    if samples == 0 || chunk == 0 {
        return Err(BearingError::parameter(format!(
            "samples and chunk must be positive integers; got samples = {samples}, chunk = {chunk}"
        ))
        .into());
    }
    if first.checked_add(samples).is_none() {
        return Err(BearingError::parameter(
            "the sample range first..first + samples overflows u64",
        )
        .into());
    }
    let mut total = ChunkResult::default();
    let mut done = 0u64;
    while done < samples {
        let count = chunk.min(samples - done);
        total = total.merge(explore_chunk(cfg, first + done, count)?, cfg.keep);
        progress(count)?;
        done += count;
    }
    finish(cfg, total, certify).map_err(E::from)
}

/// The kept worst cases of `total`, certified when asked (and possible), as an [`ExploreStats`].
fn finish(cfg: &ExploreConfig, total: ChunkResult, certify: bool) -> Result<ExploreStats> {
    let mut worst = total.worst;
    if certify && cfg.coord_bound.is_some() && cfg.n * cfg.d <= EXACT_MAX_DIM {
        let certificates = certify_cases(&worst);
        for (case, cert) in worst.iter_mut().zip(certificates) {
            case.exact = Some(cert?);
        }
    }
    let certified_unstable = worst
        .iter()
        .filter(|c| {
            c.exact
                .as_ref()
                .and_then(|e| e.stability.as_ref())
                .is_some_and(|s| s.verdict == ExactVerdict::Unstable)
        })
        .count() as u64;
    Ok(ExploreStats {
        n: cfg.n,
        seed: cfg.seed,
        generated: total.generated,
        rejected: total.rejected,
        ambiguous: total.ambiguous,
        accepted: total.accepted,
        stable: total.stable,
        unstable: total.unstable,
        undecided: total.undecided,
        certified_unstable,
        worst,
    })
}

/// Reassembles a search that ran in parts (e.g. Dask tasks over disjoint sample ranges): `counts`
/// are the summed counts of the parts (its `worst` is ignored) and `worst_samples` the indices of
/// the kept worst accepted samples. Those samples are re-run here (each sample is deterministic
/// in (seed, n, index)), sorted, cut to `cfg.keep` and certified as [`explore_n`] does, so the
/// result equals a single-process run over the same samples. A listed sample that is not
/// accepted is an error (the parts and `cfg` disagree).
pub fn assemble(
    cfg: &ExploreConfig,
    counts: ChunkResult,
    worst_samples: &[u64],
    certify: bool,
) -> Result<ExploreStats> {
    cfg.validate()?;
    let sum = counts.rejected + counts.ambiguous + counts.accepted;
    let classified = counts.stable + counts.unstable + counts.undecided;
    if sum != counts.generated || classified != counts.accepted {
        return Err(BearingError::parameter(format!(
            "inconsistent counts: generated = {} but rejected + ambiguous + accepted = {sum}; accepted = {} but stable + unstable + undecided = {classified}",
            counts.generated, counts.accepted
        )));
    }
    let mut worst = Vec::with_capacity(worst_samples.len());
    for &s in worst_samples {
        let part = explore_chunk(cfg, s, 1)?;
        match part.worst.into_iter().next() {
            Some(case) => worst.push(case),
            None => {
                return Err(BearingError::parameter(format!(
                    "sample {s} is not an accepted sample of this configuration"
                )))
            }
        }
    }
    sort_worst(&mut worst);
    worst.dedup_by_key(|c| c.sample);
    worst.truncate(cfg.keep);
    let total = ChunkResult { worst, ..counts };
    finish(cfg, total, certify)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(n: usize) -> ExploreConfig {
        ExploreConfig {
            n,
            d: 2,
            seed: 7,
            min_out: 1,
            max_out: 2,
            require_rigid: true,
            require_persistent: true,
            require_proposition_1: true,
            coord_bound: Some(5),
            keep: 3,
            eig_rtol: crate::stability::DEFAULT_EIG_RTOL,
            rank_rtol: crate::rank::DEFAULT_RTOL,
            parallel: true,
        }
    }

    #[test]
    fn chunking_does_not_change_results() {
        let cfg = config(5);
        let whole = explore_chunk(&cfg, 0, 400).unwrap();
        let parts = explore_chunk(&cfg, 0, 150)
            .unwrap()
            .merge(explore_chunk(&cfg, 150, 250).unwrap(), cfg.keep);
        assert_eq!(
            (whole.accepted, whole.stable, whole.unstable, whole.rejected),
            (parts.accepted, parts.stable, parts.unstable, parts.rejected)
        );
        let ids = |r: &ChunkResult| r.worst.iter().map(|c| c.sample).collect::<Vec<_>>();
        assert_eq!(ids(&whole), ids(&parts));
        assert_eq!(
            whole.generated,
            whole.rejected + whole.ambiguous + whole.accepted
        );
    }

    #[test]
    fn samples_obey_the_configuration() {
        let mut cfg = config(6);
        cfg.min_out = 2;
        for s in 0..50 {
            let (p, e) = sample_formation(&cfg, s);
            assert!(p.iter().all(|v| v.fract() == 0.0 && v.abs() <= 5.0));
            for i in 0..6 {
                let out: Vec<_> = e.iter().filter(|x| x[0] == i).collect();
                assert_eq!(out.len(), 2);
                assert!(out.iter().all(|x| x[1] != i));
                assert_ne!(out[0][1], out[1][1]);
            }
        }
        // Same seed, same sample.
        assert_eq!(sample_formation(&cfg, 3), sample_formation(&cfg, 3));
        assert_ne!(sample_formation(&cfg, 3).0, sample_formation(&cfg, 4).0);
    }

    #[test]
    fn accepted_cases_pass_the_filters_and_certify_consistently() {
        let cfg = config(4);
        let r = explore_chunk(&cfg, 0, 300).unwrap();
        assert!(r.accepted > 0);
        for (case, cert) in r.worst.iter().zip(certify_cases(&r.worst)) {
            let cert = cert.unwrap();
            assert!(cert.infinitesimally_rigid && cert.persistent);
            let s = cert.exact_stability().unwrap();
            let float_unstable = case.verdict == Verdict::Unstable;
            assert_eq!(
                float_unstable,
                s.verdict == ExactVerdict::Unstable || (s.roots.left > 0)
            );
            if case.verdict == Verdict::Stable {
                assert_eq!(s.verdict, ExactVerdict::Stable);
            }
        }
    }

    #[test]
    fn rejects_bad_configuration() {
        let mut cfg = config(4);
        cfg.min_out = 3;
        assert!(explore_chunk(&cfg, 0, 1).is_err());
        let mut cfg = config(4);
        cfg.d = 3;
        assert!(explore_chunk(&cfg, 0, 1)
            .unwrap_err()
            .to_string()
            .contains("Proposition 1"));
        let mut cfg = config(30);
        cfg.coord_bound = Some(1);
        assert!(explore_chunk(&cfg, 0, 1).is_err());
        // Sizes that are not about a formation are parameters; a huge n is refused at once.
        let mut cfg = config(4);
        cfg.n = 1 << 40;
        assert!(
            matches!(explore_chunk(&cfg, 0, 1), Err(BearingError::InvalidParameter(m)) if m.contains("dn"))
        );
        assert!(matches!(
            explore_chunk(&config(4), u64::MAX, 2),
            Err(BearingError::InvalidParameter(_))
        ));
        let never = |_| -> Result<()> { panic!("no chunk may run") };
        assert!(matches!(
            explore_n(&config(4), 0, 0, 10, true, never),
            Err(BearingError::InvalidParameter(_))
        ));
    }

    #[test]
    fn serial_chunks_equal_parallel_ones() {
        let cfg = config(5);
        let serial = ExploreConfig {
            parallel: false,
            ..cfg.clone()
        };
        let (a, b) = (
            explore_chunk(&cfg, 10, 200).unwrap(),
            explore_chunk(&serial, 10, 200).unwrap(),
        );
        assert_eq!(
            (
                a.generated,
                a.rejected,
                a.ambiguous,
                a.accepted,
                a.stable,
                a.unstable
            ),
            (
                b.generated,
                b.rejected,
                b.ambiguous,
                b.accepted,
                b.stable,
                b.unstable
            )
        );
        assert!(a.accepted > 0, "the workload must accept some samples");
        let key = |c: &Case| (c.sample, c.min_real_part.to_bits());
        assert_eq!(
            a.worst.iter().map(key).collect::<Vec<_>>(),
            b.worst.iter().map(key).collect::<Vec<_>>()
        );
    }

    #[test]
    fn explore_n_chunks_merge_and_certify_inside_the_loop() {
        let cfg = config(4);
        let mut calls = Vec::new();
        let stats = explore_n(&cfg, 0, 300, 70, true, |c| -> Result<()> {
            calls.push(c);
            Ok(())
        })
        .unwrap();
        assert_eq!(calls, vec![70, 70, 70, 70, 20]);
        let whole = explore_chunk(&cfg, 0, 300).unwrap();
        assert_eq!(
            (stats.accepted, stats.unstable),
            (whole.accepted, whole.unstable)
        );
        let ids = |w: &[Case]| w.iter().map(|c| c.sample).collect::<Vec<_>>();
        assert_eq!(ids(&stats.worst), ids(&whole.worst));
        assert!(stats.worst.iter().all(|c| c.exact.is_some()));
        let unstable = stats
            .worst
            .iter()
            .filter(|c| {
                c.exact.as_ref().unwrap().exact_stability().unwrap().verdict
                    == ExactVerdict::Unstable
            })
            .count() as u64;
        assert_eq!(stats.certified_unstable, unstable);
        // The progress callback can stop the search.
        let stop = explore_n(&cfg, 0, 300, 70, false, |_| -> Result<()> {
            Err(BearingError::parameter("stop"))
        });
        assert!(matches!(stop, Err(BearingError::InvalidParameter(m)) if m == "stop"));
    }
}
