"""Leader–follower formations: the follower block of the bearing Laplacian (Zhao & Zelazo, TAC
2016 / Automatica 2016; theory notes, "Leader–follower and localization").

Split the agents into leaders l, whose positions are given, and followers f (sorted by agent
index). With the rows and columns of L_B (eq. (4)) split the same way, the follower part of the
control law (3) is

    pdot_f = -(L_ff p_f + L_fl p_l).

- With fixed leaders the followers converge (globally) iff -L_ff is Hurwitz, to the *target*
  p_f* = -L_ff^{-1} L_fl p_l (`LeaderFollower.target`). The target is unique given the leaders'
  positions (`localizable`) iff L_ff is nonsingular.
- Undirected formations: L_ff is symmetric positive semidefinite, so localizable and Hurwitz
  coincide. For an infinitesimally bearing rigid undirected formation L_ff is positive definite
  with at least two leaders; with a single leader it is singular (scaling about the leader keeps
  every bearing), so the target is not unique.
- Leaders moving with a common constant velocity v: p_f*(t) = p_f*(0) + v t (translations are in
  Null(L_B)) and the proportional law lags behind by e_ss = -L_ff^{-1} (1 ⊗ v)
  (`LeaderFollower.tracking_lag`).

Numerics (all in the Rust core, never a dense matrix for the solves): L_ff and L_fl are sparse
(d x d blocks); `localizable` is a rank decision with the library's evidence (`decision`: a
`RankDecision` from a verified dense SVD when n_f d <= `DENSE_DECISION_MAX_DIM` (600), else an
`InertiaDecision`: singular values counted below the ends of the ambiguity window by the inertia
of sparse LBL^T factorizations of L_ff itself (undirected, route "symmetric") or of
[[0, L_ff^T], [L_ff, 0]] (directed)); cut rtol * sigma_max(L_ff), rtol = `DEFAULT_RTOL` (1e-10)
unless given, ambiguous within a factor 100 of the cut. `target` and `tracking_lag` use a sparse
Cholesky (undirected) or sparse LU (directed) of L_ff, computed once and cached in the object;
every solution is checked by its residual (one refinement step if needed) and refused with
`NumericalError` when L_ff is not localizable or the residual is not small.

>>> import bearingrs as br
>>> square = [[-1, 1], [1, 1], [1, -1], [-1, -1]]
>>> f = br.Formation.undirected(square, [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)])
>>> lf = f.with_leaders([0, 2])
>>> lf.followers.tolist(), lf.localizable
([1, 3], True)
>>> lf.target([[-2, 2], [2, -2]]).round(12).tolist()      # leaders scaled by 2: so is the target
[[-2.0, 2.0], [2.0, 2.0], [2.0, -2.0], [-2.0, -2.0]]
>>> f.with_leaders([1]).localizable                       # one leader: the scale is free
False
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from . import _core
from ._validation import as_positions
from .analysis import AmbiguousRankWarning

if TYPE_CHECKING:
    from .formation import Formation

FormationError = _core.FormationError
DENSE_DECISION_MAX_DIM: int = _core.DENSE_DECISION_MAX_DIM

#: Spectrum of L_ff and whether the followers converge (a frozen class of the Rust core):
#: `eigenvalues` (of L_ff, sorted by real part), `min_real_part`, `hurwitz` (True: -L_ff is
#: Hurwitz, the followers converge to the target; False; None: undecided), `verdict`
#: ("stable", "unstable", "singular", "undecided" or, certified only, "imaginary_axis"), `reason`,
#: `certified`, `charpoly` (Fractions, certified only), `tolerance` = `rtol` * `scale`
#: (scale = ||L_ff||_inf), `summary()`, `to_dict()`.
LeaderStability = _core.LeaderStability

__all__ = ["DENSE_DECISION_MAX_DIM", "LeaderFollower", "LeaderStability"]


def _as_indices(values, what: str) -> np.ndarray:
    try:
        arr = np.asarray(values)
    except ValueError as exc:
        raise FormationError(f"{what} must be a 1-D sequence of agent indices: {exc}") from None
    if arr.ndim != 1:
        raise FormationError(f"{what} must be a 1-D sequence of agent indices, got shape {arr.shape}")
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.dtype == bool or arr.dtype.kind not in "iu":
        raise FormationError(f"{what} must be integers (0-based agent indices), got dtype {arr.dtype}")
    if arr.dtype.kind == "u" and arr.max() > np.iinfo(np.int64).max:
        raise FormationError(f"{what}: index {arr.max()} is out of range")
    return np.ascontiguousarray(arr, dtype=np.int64)


def _csr(parts) -> sp.csr_array:
    indptr, indices, data, shape = parts
    return sp.csr_array((data, indices, indptr), shape=shape)


class LeaderFollower:
    """A formation with `leaders` (agent indices, in the order given) and the other agents as
    `followers` (sorted); made by `Formation.with_leaders`. See the module docs for the theory.

    Rows of the leaders' positions (`target`'s `p_leaders`) and the column blocks of `coupling()`
    follow the order of `leaders`; follower rows follow `followers`.

    >>> import bearingrs as br
    >>> f = br.examples.paper("fig4a")                  # directed, acyclic
    >>> lf = f.with_leaders([2, 3])
    >>> lf.follower_laplacian().shape, lf.coupling().shape
    ((4, 4), (4, 4))
    >>> bool(abs(lf.target(f.positions[[2, 3]]) - f.positions).max() < 1e-12)
    True
    >>> lf.stability().verdict
    'stable'
    """

    __slots__ = ("_core", "_formation")

    def __init__(
        self,
        formation: Formation,
        leaders,
        *,
        rtol: float | None = None,
        method: str = "auto",
        window: float | None = None,
    ):
        core = getattr(formation, "_core", None)
        if not isinstance(core, _core.CoreFormation):
            raise FormationError(f"expected a bearingrs.Formation, got {type(formation).__name__}")
        idx = _as_indices(leaders, "leaders")
        rational = getattr(formation, "rational_positions", None)
        flat = None if rational is None else [x for row in rational for x in row]
        self._formation = formation
        self._core = _core.CoreLeaderFollower(
            core, idx, None if rtol is None else float(rtol), method, None if window is None else float(window), flat
        )

    @property
    def formation(self) -> Formation:
        """The formation the split is of."""
        return self._formation

    @property
    def n(self) -> int:
        return self._core.n

    @property
    def d(self) -> int:
        return self._core.d

    @property
    def leaders(self) -> np.ndarray:
        """Leader agent indices (int64), in the order given."""
        return self._core.leaders

    @property
    def followers(self) -> np.ndarray:
        """Follower agent indices (int64), sorted."""
        return self._core.followers

    @property
    def symmetric(self) -> bool:
        """L_ff is symmetric (the formation is undirected)."""
        return self._core.symmetric

    def follower_laplacian(self) -> sp.csr_array:
        """L_ff, the follower rows and columns of L_B (n_f d, n_f d); row k d + a is coordinate a
        of follower `followers[k]`."""
        return _csr(self._core.follower_laplacian())

    def coupling(self) -> sp.csr_array:
        """L_fl, the follower rows and leader columns of L_B (n_f d, n_l d), leader column blocks
        in the order of `leaders`."""
        return _csr(self._core.coupling())

    @property
    def localizable(self) -> bool:
        """L_ff is nonsingular (numerical rank n_f d per `decision`): the leaders' positions
        determine the target. Decided once (cached); warns `AmbiguousRankWarning` when a singular
        value lies near the cut."""
        value = self._core.localizable
        if self._core.decision.ambiguous:
            import warnings

            warnings.warn(
                "the rank decision on L_ff is ambiguous (a singular value within the window of the cut): "
                + self._core.decision.describe(),
                AmbiguousRankWarning,
                stacklevel=2,
            )
        return value

    @property
    def decision(self) -> _core.RankDecision | _core.InertiaDecision:
        """The evidence of `localizable`: rank decision on L_ff (singular values at the cut, gap,
        ambiguity)."""
        return self._core.decision

    def target(self, p_leaders) -> np.ndarray:
        """Target positions (n, d): the leaders at `p_leaders` (n_l, d), rows in the order of
        `leaders`; the followers at p_f* = -L_ff^{-1} L_fl p_l. Raises `NumericalError` when L_ff
        is not localizable (or the solve is not accurate), `FormationError` for a wrong shape or
        non-finite positions."""
        p = as_positions(p_leaders, "p_leaders")
        return self._core.target(p)

    def tracking_lag(self, v) -> np.ndarray:
        """Steady-state lag e_ss = -L_ff^{-1} (1 ⊗ v), (n_f, d), of the followers behind
        p_f*(t) when every leader moves with the constant velocity v (d,)."""
        try:
            arr = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise FormationError(f"velocity must be a vector of {self.d} numbers") from None
        if arr.shape != (self.d,):
            raise FormationError(f"velocity must have shape ({self.d},), got {arr.shape}")
        return self._core.tracking_lag(np.ascontiguousarray(arr))

    def stability(self, exact: bool = False, tol: float | None = None, *, positions=None) -> LeaderStability:
        """Spectrum of L_ff and whether -L_ff is Hurwitz (the followers converge). Floating point:
        dense eigen-solve (n_f d <= 2000), tolerance tol * ||L_ff||_inf (tol default 1e-7).
        `exact=True` certifies over Q like `Formation.stability(exact=True)` (characteristic
        polynomial of the integer matrix D L_ff, Routh array / Cauchy index; dn <= 48), at
        `positions` or the formation's `rational_positions` or the exact values of its floats."""
        flat = None
        if exact and positions is not None:
            from .exact import rational_positions

            flat = [x for row in rational_positions(positions) for x in row]
        return self._core.stability(bool(exact), None if tol is None else float(tol), flat)

    def __repr__(self) -> str:
        return (
            f"LeaderFollower(n={self.n}, d={self.d}, leaders={len(self.leaders)}, "
            f"followers={len(self.followers)}, {'undirected' if self.symmetric else 'directed'})"
        )
