"""Rigidity and persistence verdicts for large formations, from eigenvalue counts (no dense matrix).

`analyze_sparse` decides both verdicts as nullities, like `Formation.analyze()` (Theorem 2:
infinitesimally rigid iff rank R_B = dn - d - 1; Definition 3 / Theorem 3: persistent iff
rank L_B = rank R_B), but instead of an SVD it *counts* singular values below the two ends of an
ambiguity window around the cut ``tolerance = rtol * sigma_max``. Each count is the number of
negative pivots of a sparse symmetric LBL^T factorization (Sylvester's law of inertia), computed
in Rust with faer, so counts are not limited in size (thousands of extra null vectors are counted
like one):

- R_B via M = R~^T R~ (R~ = diag(|e_k|) R_B, same null space; M is the Gram matrix of a
  rectangular matrix): #{sigma_i(R~) < s} = #{eig(M) < s^2}, from M - s^2 I;
- L_B via the Jordan-Wielandt matrix J = [[0, L_B^T], [L_B, 0]] with eigenvalues +-sigma_i(L_B):
  #{sigma_i(L_B) < s} = #{eig(J) < s} - dn, from J - s I. L_B is never squared.

Every factorization's backward error is estimated (power iteration on Q L B L^T Q^T - (A - s I));
a count is trusted only if that error is at most `CERTIFY_FRACTION` (0.1) of its shift, otherwise
the decision is `ambiguous` with ``certified=False``. faer pivots only within supernodes, which
limits the accuracy: counts are certified down to shifts of about 1e-7 sigma_max. Hence the
sparse defaults, *different from the dense path's* (rtol 1e-10, window 100): cut
`SPARSE_DEFAULT_RTOL` = 1e-6 relative to each matrix's sigma_max, window `SPARSE_DEFAULT_WINDOW`
= 10, i.e. counts below 1e-7 and 1e-5 sigma_max. Equal counts: no singular value in the window,
unambiguous. Different counts: ambiguous, both counts reported and the rank taken from a third
count at the cut. k-NN digraphs often have L_B singular values near 1e-5 sigma_max, so their
persistence verdicts are often flagged ambiguous: that is a property of the formation at this
resolution, reported rather than hidden; use the dense path where it fits.

The bearing rigidity eigenvalue lambda_{d+2}(M) / lambda_max(M) is computed for rigid
formations (shift-invert block Lanczos, trivial motions deflated). Null-space bases are not
computed (`rigidity_null_space` and `laplacian_null_space` are None).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import _core
from .analysis import AmbiguousRankWarning, _MatrixRankDecision

SPARSE_DEFAULT_RTOL: float = _core.SPARSE_DEFAULT_RTOL
SPARSE_DEFAULT_WINDOW: float = _core.SPARSE_DEFAULT_WINDOW
SPARSE_MIN_RTOL: float = _core.SPARSE_MIN_RTOL
CERTIFY_FRACTION: float = _core.CERTIFY_FRACTION
#: dn above which L_B alone exceeds the dense limit (kept for callers; `dense_path_fits` also
#: accounts for R_B, which is d m x d n and usually hits the limit first).
SPARSE_DIM_THRESHOLD: int = int(_core.DENSE_ENTRY_LIMIT ** 0.5)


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



@dataclass(frozen=True)
class InertiaDecision(_MatrixRankDecision):
    """Rank of a sparse matrix B (`shape` = rows x cols) from singular-value counts.

    `below_lower` / `below_upper` are #{sigma_i < lower_shift} and #{sigma_i < upper_shift}
    among the min(rows, cols) singular values (all of them, with shifts 0, for a zero matrix),
    the shifts being tolerance / window and
    tolerance * window (moved by 5% if a factorization had to be redone), tolerance =
    rtol * sigma_max (`sigma_max` is a Lanczos estimate, a lower bound within ~1e-4).
    `rank` = min(rows, cols) - below (the count at the cut, `below_cut`, when the window counts
    differ). `route` is "gram" (counts from B^T B - s^2 I) or "jordan_wielandt" (from
    [[0, B^T], [B, 0]] - s I). `backward_error_ratios` are the estimated backward errors of the
    factorizations divided by their shifts; `certified` requires all <= CERTIFY_FRACTION.
    `ambiguous` when the window counts differ or a count is not certified.
    """

    route: str
    shape: tuple[int, int]
    sigma_max: float
    rank: int
    rtol: float
    window: float
    tolerance: float
    lower_shift: float
    upper_shift: float
    below_lower: int
    below_upper: int
    below_cut: int | None
    backward_error_ratios: np.ndarray
    certified: bool
    ambiguous: bool

    def describe(self) -> str:
        flag = "  AMBIGUOUS" if self.ambiguous else ""
        cert = "" if self.certified else " (NOT certified)"
        cut = "" if self.below_cut is None else f", {self.below_cut} below the cut"
        return (
            f"rank {self.rank} of {self.shape[0]}x{self.shape[1]} ({self.route}): "
            f"{self.below_lower} singular values < {self.lower_shift:.3e}, {self.below_upper} < {self.upper_shift:.3e}"
            f"{cut}; cut {self.tolerance:.3e} (rtol {self.rtol:g}, window {self.window:g}), sigma_max {self.sigma_max:.4g}, "
            f"max backward error / shift {max(self.backward_error_ratios, default=0.0):.2e}{cert}{flag}"
        )

    def to_dict(self) -> dict:
        return {
            "route": self.route,
            "rank": self.rank,
            "shape": list(self.shape),
            "sigma_max": self.sigma_max,
            "rtol": self.rtol,
            "window": self.window,
            "tolerance": self.tolerance,
            "lower_shift": self.lower_shift,
            "upper_shift": self.upper_shift,
            "below_lower": self.below_lower,
            "below_upper": self.below_upper,
            "below_cut": self.below_cut,
            "backward_error_ratios": self.backward_error_ratios.tolist(),
            "certified": self.certified,
            "ambiguous": self.ambiguous,
        }


@dataclass(frozen=True)
class SparseAnalysis:
    """Verdicts of `analyze_sparse`; attribute-compatible with `Analysis` (null-space bases are
    None). `rigidity` decides rank R_B (counted on R~, Gram route), `laplacian` rank L_B
    (Jordan-Wielandt route; None with persistence=False). `rigidity_eigenvalue` is
    lambda_{d+2}(M) / lambda_max(M) when rigid, else None; `rigidity_eigenvalues` holds the few
    smallest ones with Lanczos residual bounds and lambda_max. `kappa` = dim(ker T ∩ ⊕ range P_k)
    = sum_i (r_i (d - 1) - rank D_i), the local room in which L_B can lose rank relative to R_B
    (0 means persistent whatever the counts say). `orderings` names the fill-reducing ordering
    kept for each factored matrix (geometric nested dissection of the agents or AMD, whichever
    needs fewer flops) with its multiply-adds and factor size.
    """

    n: int
    d: int
    m: int
    rigidity: InertiaDecision
    laplacian: InertiaDecision | None
    trivial_motions: np.ndarray
    rigid_rank: int
    infinitesimally_rigid: bool
    persistent: bool | None
    rigidity_eigenvalues: dict | None
    kappa: int
    ambiguous: bool
    notes: tuple[str, ...] = field(default_factory=tuple)
    factorizations: int = 0
    max_factor_entries: int = 0
    orderings: tuple[str, ...] = field(default_factory=tuple)
    rigidity_null_space: None = None
    laplacian_null_space: None = None
    method: str = "sparse"

    @property
    def rigidity_rank(self) -> int:
        return self.rigidity.rank

    @property
    def laplacian_rank(self) -> int | None:
        return None if self.laplacian is None else self.laplacian.rank

    @property
    def rigidity_eigenvalue(self) -> float | None:
        if self.rigidity_eigenvalues is None or len(self.rigidity_eigenvalues["eigenvalues"]) == 0:
            return None
        return float(self.rigidity_eigenvalues["eigenvalues"][0])

    def summary(self) -> str:
        lines = [
            f"n = {self.n}, d = {self.d}, m = {self.m} directed edges (sparse path, counts by inertia)",
            f"R_B: {self.rigidity.describe()}",
            "L_B: " + ("not computed" if self.laplacian is None else self.laplacian.describe()),
            f"infinitesimally bearing rigid: {self.infinitesimally_rigid} "
            f"(rank R_B {self.rigidity_rank} vs dn - d - 1 = {self.rigid_rank})",
        ]
        if self.laplacian is not None:
            lines.append(
                f"bearing persistent: {self.persistent} "
                f"(dim Null(L_B) {self.laplacian.nullity} vs dim Null(R_B) {self.rigidity.nullity})"
            )
        if self.rigidity_eigenvalue is not None:
            lines.append(f"bearing rigidity eigenvalue lambda_(d+2)(M)/lambda_max(M): {self.rigidity_eigenvalue:.6e}")
        lines += [f"ordering: {o}" for o in self.orderings]
        lines += [f"note: {note}" for note in self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        eig = self.rigidity_eigenvalues
        return {
            "method": self.method,
            "n": self.n,
            "d": self.d,
            "m": self.m,
            "rigidity_rank": self.rigidity_rank,
            "laplacian_rank": self.laplacian_rank,
            "rigid_rank": self.rigid_rank,
            "rigidity_nullity": self.rigidity.nullity,
            "laplacian_nullity": None if self.laplacian is None else self.laplacian.nullity,
            "infinitesimally_rigid": self.infinitesimally_rigid,
            "persistent": self.persistent,
            "rigidity_eigenvalue": self.rigidity_eigenvalue,
            "rigidity_eigenvalues": None
            if eig is None
            else {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in eig.items()},
            "kappa": self.kappa,
            "ambiguous": self.ambiguous,
            "notes": list(self.notes),
            "factorizations": self.factorizations,
            "max_factor_entries": self.max_factor_entries,
            "orderings": list(self.orderings),
            "rigidity": self.rigidity.to_dict(),
            "laplacian": None if self.laplacian is None else self.laplacian.to_dict(),
        }


def analyze_sparse(
    formation,
    rtol: float | None = None,
    *,
    window: float | None = None,
    persistence: bool = True,
    eigenvalue: bool = True,
    ordering: str = "auto",
) -> SparseAnalysis:
    """Infinitesimal bearing rigidity (Theorem 2) and bearing persistence (Definition 3) of a
    `Formation` from sparse factorizations, for formations too large for the dense SVD.

    `rtol` (default `SPARSE_DEFAULT_RTOL` = 1e-6, at least `SPARSE_MIN_RTOL`, below 1e-2) is the
    cut on singular values relative to sigma_max of each matrix; `window` (default 10, in [2, 100])
    the ambiguity factor around it. `persistence=False` decides rigidity only (`laplacian` and
    `persistent` are None); `eigenvalue=False` skips the rigidity eigenvalue. `ordering` is the
    fill-reducing ordering of the factorizations: "nested_dissection" (geometric, from the agents'
    positions), "amd", or "auto" (default: both analysed symbolically, the one needing fewer flops
    used for each matrix; the choice is in `orderings`). Verdicts do not depend on the ordering
    beyond rounding. Emits `AmbiguousRankWarning` when a decision is ambiguous or not certified
    (see the module docs).

    >>> import bearingrs as br
    >>> from bearingrs.sparse import analyze_sparse
    >>> a = analyze_sparse(br.examples.paper("fig5a"))
    >>> a.rigidity_rank, a.laplacian_rank, a.infinitesimally_rigid, a.persistent
    (5, 4, True, False)
    >>> a.laplacian.below_lower, a.laplacian.below_upper, a.laplacian.certified
    (4, 4, True)
    >>> round(a.rigidity_eigenvalue, 3)   # lambda_4(M) / lambda_max(M) of Fig. 5(a)
    0.172
    """
    core = getattr(formation, "_core", formation)
    if not isinstance(core, _core.CoreFormation):
        raise TypeError(f"analyze_sparse expects a bearingrs.Formation, got {type(formation).__name__}")
    if rtol is not None:
        rtol = float(rtol)
        if not (np.isfinite(rtol) and SPARSE_MIN_RTOL <= rtol < 1e-2):
            raise ValueError(f"rtol must be in [{SPARSE_MIN_RTOL:g}, 1e-2) for the sparse path, got {rtol!r}")
    if window is not None:
        window = float(window)
        if not (np.isfinite(window) and 2.0 <= window <= 100.0):
            raise ValueError(f"window must be in [2, 100], got {window!r}")
    if ordering not in ("auto", "nested_dissection", "amd"):
        raise ValueError(f"ordering must be 'auto', 'nested_dissection' or 'amd', got {ordering!r}")
    raw = _core.analyze_sparse(core, rtol, window, bool(persistence), bool(eigenvalue), ordering)
    result = SparseAnalysis(
        n=core.n,
        d=core.d,
        m=core.m,
        rigidity=InertiaDecision._from_core(raw["rigidity"]),
        laplacian=None if raw["laplacian"] is None else InertiaDecision._from_core(raw["laplacian"]),
        trivial_motions=raw["trivial_motions"],
        rigid_rank=raw["rigid_rank"],
        infinitesimally_rigid=raw["infinitesimally_rigid"],
        persistent=raw["persistent"],
        rigidity_eigenvalues=raw["rigidity_eigenvalues"],
        kappa=raw["kappa"],
        ambiguous=raw["ambiguous"],
        notes=tuple(raw["notes"]),
        factorizations=raw["factorizations"],
        max_factor_entries=raw["max_factor_entries"],
        orderings=tuple(raw["orderings"]),
    )
    if result.ambiguous:
        warnings.warn("; ".join(result.notes), AmbiguousRankWarning, stacklevel=2)
    return result


def count_eigenvalues_below(a, shift: float) -> dict:
    """Number of eigenvalues of the real symmetric sparse matrix `a` below `shift`, from the
    inertia of an LBL^T factorization of a - shift I (Sylvester's law of inertia), with the
    evidence: ``{"negative", "zero", "positive", "backward_error", "two_by_two_pivots", "max_l",
    "shift"}``. ``backward_error`` estimates ||Q L B L^T Q^T - (a - shift I)||_2; the count is
    exact for some shift within that distance of `shift`. Only the lower triangle of `a` is read;
    symmetry is checked. Raises `NumericalError` if a pivot is exactly zero: on an eigenvalue,
    but also off the spectrum, because faer's sparse LBL^T pivots only inside supernodes (for
    tridiag(-1, 2, -1) and shift 1 the second leading minor of a - I is 0); then choose another
    shift.

    >>> import numpy as np, scipy.sparse as sp
    >>> from bearingrs.sparse import count_eigenvalues_below
    >>> a = sp.diags([np.full(9, -1.0), np.full(10, 2.0), np.full(9, -1.0)], [-1, 0, 1])
    >>> count_eigenvalues_below(a, 1.5)["negative"]   # 2 - 2 cos(k pi / 11) < 1.5 for k = 1..4
    4
    """
    a = sp.coo_array(a)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise ValueError(f"expected a non-empty square matrix, got shape {a.shape}")
    if not np.isfinite(shift):
        raise ValueError(f"shift must be finite, got {shift!r}")
    if (a - a.T).count_nonzero() > 0 and abs(a - a.T).max() > 0.0:
        raise ValueError("the matrix is not symmetric")
    lower = a.row >= a.col
    return _core.symmetric_inertia(
        a.shape[0],
        np.ascontiguousarray(a.row[lower], dtype=np.int64),
        np.ascontiguousarray(a.col[lower], dtype=np.int64),
        np.ascontiguousarray(a.data[lower], dtype=np.float64),
        float(shift),
    )
