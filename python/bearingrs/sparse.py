"""Rigidity and persistence verdicts for large formations, from eigenvalue counts (no dense matrix).

`analyze_sparse` decides both verdicts as nullities, like `Formation.analyze()` (Theorem 2:
infinitesimally rigid iff rank R_B = dn - d - 1; Definition 3 / Theorem 3: persistent iff
rank L_B = rank R_B), but instead of an SVD it *counts* singular values below the two ends of an
ambiguity window around the cut ``tolerance = rtol * sigma_max``. Each count is the number of
negative pivots of a sparse symmetric LBL^T factorization (Sylvester's law of inertia), computed
in Rust with faer, so counts are not limited in size (thousands of extra null vectors are counted
like one):

- R_B via its Gram matrix G = (c R_B)^T (c R_B) (c = the shortest edge length, so that G is O(1)
  at any scale): #{sigma_i(R_B) < s} = #{eig(G) < (c s)^2}, from G - (c s)^2 I;
- L_B via the Jordan-Wielandt matrix J = [[0, L_B^T], [L_B, 0]] with eigenvalues +-sigma_i(L_B):
  #{sigma_i(L_B) < s} = #{eig(J) < s} - dn, from J - s I. L_B is never squared.

`rtol` and the window mean what they mean on the dense path: singular values of R_B and L_B
relative to their sigma_max, defaults `DEFAULT_RTOL` (1e-10) and `AMBIGUITY_FACTOR` (100).
Every factorization's backward error is estimated; a count is trusted only if that error is at
most `CERTIFY_FRACTION` (0.1) of its shift. faer pivots only within supernodes, so counts are
certified down to shifts of about 1e-7 sigma_max (`SPARSE_MIN_RTOL`), not down to the default
window's lower end 1e-12 sigma_max. Then the smallest certifiable shift s_c is searched (for
factorizations of 2e9 multiply-adds and more the search starts at the predicted resolution
sqrt(4 eps / 0.03) sigma_max ~ 1.7e-7 sigma_max instead of the lower end, saving one
factorization; s_c can then be up to ~4x above the smallest certifiable shift): if the
count below s_c equals the number of known exact null vectors (the trivial motions), no singular
value lies between rounding level and s_c, and the decision is unambiguous (`resolution` = s_c,
`known_null`); otherwise the extra small singular values cannot be placed relative to the cut,
and the counts alone leave the decision ambiguous. Those few singular values are then placed
by shift-invert subspace iteration on one of the factorizations and Rayleigh-Ritz with the
matrix itself: an upper bound (Courant-Fischer) for the ones below the window and a distance
bound (Kahan's theorem on J(B)) for the others (`refined_singular_values`,
`refined_upper_bound`, `refined_distance_bound`, and the note); only when they cannot be
separated from the window does the decision stay ambiguous (`Formation.analyze(method="auto")`
then decides on the dense path where it fits). When the count at the window's upper end is not
certified, the first certified count above it bounds the window instead (`upper_moved`,
`upper_shift`, and the note). Factorizations that hit a shift exactly (a zero pivot) are redone
at a nearby shift. Undirected formations need no L_B count: L_B is symmetric
PSD with Null(L_B) = Null(R_B), so rank L_B = rank R_B and they are persistent.

The bearing rigidity eigenvalue lambda_{d+2}(M) / lambda_max(M) (M = R~^T R~, R~ = diag(|e_k|)
R_B) is computed for rigid formations when `eigenvalue=True` (shift-invert block Lanczos,
trivial motions deflated). Null-space bases are given when a decision rests on the trivial
motions (then they are the basis) or on refined singular values (their Ritz vectors), and
Null(L_B) = Null(R_B) for persistent formations; otherwise they are None and
`null_space_reason` says why.

The counts' evidence (sigma_max, shifts, counts, backward-error ratios, ranks) is the same in
every run and for any number of threads (`RAYON_NUM_THREADS`): the parallel sums are taken over
fixed chunks. The refinement's values, rounding-level singular values and their bounds, can
differ in the last digits with the thread count (dense QR / SVD).
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp

from . import _core
from .analysis import AmbiguousRankWarning, Analysis, InertiaDecision

__all__ = [
    "CERTIFY_FRACTION",
    "SPARSE_DEFAULT_RTOL",
    "SPARSE_DEFAULT_WINDOW",
    "SPARSE_MIN_RTOL",
    "Analysis",
    "InertiaDecision",
    "ShiftedInertia",
    "analyze_sparse",
    "count_eigenvalues_below",
    "dense_path_fits",
]

#: Inertia of A - shift I with its evidence (`count_eigenvalues_below`).
ShiftedInertia = _core.ShiftedInertia

SPARSE_DEFAULT_RTOL: float = _core.SPARSE_DEFAULT_RTOL
SPARSE_DEFAULT_WINDOW: float = _core.SPARSE_DEFAULT_WINDOW
SPARSE_MIN_RTOL: float = _core.SPARSE_MIN_RTOL
CERTIFY_FRACTION: float = _core.CERTIFY_FRACTION
#: dn above which L_B alone exceeds the dense limit (kept for callers; `dense_path_fits` also
#: accounts for R_B, which is d m x d n and usually hits the limit first).
SPARSE_DIM_THRESHOLD: int = int(_core.DENSE_ENTRY_LIMIT**0.5)


def dense_path_fits(formation) -> bool:
    """Whether `Formation.analyze()` (dense SVDs of R_B, dm x dn, and L_B, dn x dn) stays within
    DENSE_ENTRY_LIMIT entries. A method="auto" should prefer dense whenever this holds: the dense
    SVD resolves singular values to ~1e-16 sigma_max, the sparse counts only to ~1e-7.

    >>> import bearingrs as br
    >>> from bearingrs.sparse import dense_path_fits
    >>> dense_path_fits(br.examples.paper("fig4a"))
    True
    """
    core = getattr(formation, "_core", formation)
    dn = core.d * core.n
    return max(core.d * core.m, dn) * dn <= _core.DENSE_ENTRY_LIMIT


def analyze_sparse(
    formation,
    rtol: float | None = None,
    *,
    window: float | None = None,
    persistence: bool = True,
    eigenvalue: bool = True,
    ordering: str = "auto",
) -> Analysis:
    """Infinitesimal bearing rigidity (Theorem 2) and bearing persistence (Definition 3) of a
    `Formation` from sparse factorizations: `Formation.analyze(method="sparse")` with the sparse
    options. Returns the same `Analysis` type as the dense path (`method` = "sparse").

    `rtol` (default `DEFAULT_RTOL`) is the cut on singular values relative to sigma_max of R_B and
    of L_B, as on the dense path; `window` (default `AMBIGUITY_FACTOR` = 100, in [2, 1e4]) the
    ambiguity factor around it. `persistence=False` decides rigidity only (`laplacian` and
    `persistent` are None); `eigenvalue=False` skips the rigidity eigenvalue. `ordering` is the
    fill-reducing ordering of the factorizations: "nested_dissection" (geometric, from the agents'
    positions), "metis" (METIS multilevel nested dissection of the sensing graph), "amd", or
    "auto" (default: geometric nested dissection and AMD, and in R^3 and up METIS too, analysed
    symbolically, the one needing fewer flops used for each matrix; the choice is in
    `orderings`; 10^5 kNN agents in R^3: METIS's needs 3x fewer flops than the geometric one). Verdicts do not depend on the ordering
    beyond rounding. Bad options raise `ParameterError`. Emits `AmbiguousRankWarning` when a
    decision is ambiguous or not certified (see the module docs).

    >>> import bearingrs as br
    >>> from bearingrs.sparse import analyze_sparse
    >>> a = analyze_sparse(br.examples.paper("fig5a"), rtol=1e-6, window=10)   # a cut the counts resolve
    >>> a.method, a.rigidity_rank, a.laplacian_rank, a.infinitesimally_rigid, a.persistent
    ('sparse', 5, 4, True, False)
    >>> a.laplacian.certified, a.laplacian.ambiguous
    (True, False)
    >>> round(a.rigidity_eigenvalue, 3)   # lambda_4(M) / lambda_max(M) of Fig. 5(a)
    0.172
    """
    core = getattr(formation, "_core", formation)
    if not isinstance(core, _core.CoreFormation):
        raise TypeError(f"analyze_sparse expects a bearingrs.Formation, got {type(formation).__name__}")
    result = _core.analyze_sparse(core, rtol, window, bool(persistence), bool(eigenvalue), ordering)
    if result.ambiguous:
        warnings.warn("; ".join(result.notes), AmbiguousRankWarning, stacklevel=2)
    return result


def count_eigenvalues_below(a, shift: float) -> ShiftedInertia:
    """Number of eigenvalues of the real symmetric sparse matrix `a` below `shift`, from the
    inertia of an LBL^T factorization of a - shift I (Sylvester's law of inertia), with the
    evidence: a `ShiftedInertia` (`negative`, `zero`, `positive`, `backward_error`,
    `two_by_two_pivots`, `max_l`, `shift`). ``backward_error`` estimates ||Q L B L^T Q^T - (a - shift I)||_2; the count is
    exact for some shift within that distance of `shift`. Only the lower triangle of `a` is read;
    symmetry is checked. Raises `NumericalError` if a pivot is exactly zero: on an eigenvalue,
    but also off the spectrum, because faer's sparse LBL^T pivots only inside supernodes (for
    tridiag(-1, 2, -1) and shift 1 the second leading minor of a - I is 0); then choose another
    shift.

    >>> import numpy as np, scipy.sparse as sp
    >>> from bearingrs.sparse import count_eigenvalues_below
    >>> a = sp.diags([np.full(9, -1.0), np.full(10, 2.0), np.full(9, -1.0)], [-1, 0, 1])
    >>> count_eigenvalues_below(a, 1.5).negative   # 2 - 2 cos(k pi / 11) < 1.5 for k = 1..4
    4
    """
    a = sp.coo_array(a)
    if a.dtype.kind not in "biuf":
        # a complex matrix would lose its imaginary part in the float64 conversion below
        raise _core.ParameterError(f"expected a real matrix, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise _core.ParameterError(f"expected a non-empty square matrix, got shape {a.shape}")
    if (a - a.T).count_nonzero() > 0 and abs(a - a.T).max() > 0.0:
        raise _core.ParameterError("the matrix is not symmetric")
    lower = a.row >= a.col
    return _core.symmetric_inertia(
        a.shape[0],
        np.ascontiguousarray(a.row[lower], dtype=np.int64),
        np.ascontiguousarray(a.col[lower], dtype=np.int64),
        np.ascontiguousarray(a.data[lower], dtype=np.float64),
        float(shift),
    )
