"""Rigidity and persistence verdicts for large formations without dense dn x dn matrices.

`analyze_sparse` decides both verdicts from the smallest eigenvalues of two sparse symmetric
positive semidefinite Gram matrices (computed in Rust by shift-invert block Lanczos on a sparse
Cholesky factorization with an AMD ordering):

- M = R~^T R~ = H̄^T diag(P_k) H̄ (R~ = diag(|e_k|) R_B): Null(M) = Null(R_B), so the formation is
  infinitesimally bearing rigid iff dim Null(M) = d + 1 (Theorem 2);
- S = L_B^T D^+ L_B with D the block diagonal of L_B (D_i = sum of the out-edge projections of
  agent i): Null(S) = Null(L_B), so the formation is bearing persistent iff
  dim Null(S) = dim Null(M) (Definition 3; Null(R_B) ⊆ Null(L_B) by Theorem 3).

The trivial motions span{1 ⊗ I_d, p} are deflated exactly. Eigenvalues are normalized by an
estimate of the largest one; an eigenvalue counts as zero when lambda / lambda_max <= rtol
(default 1e-10, i.e. a singular-value cut of 1e-5 relative: eigenvalues of a Gram matrix are
resolved only to ~1e-15). Each decision reports the computed eigenvalues around the cut, their
Lanczos residual bounds, the gap and an ambiguity flag, like the dense path's `RankDecision`.
Null-space bases are not computed (`rigidity_null_space` and `laplacian_null_space` are None).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from . import _core
from .analysis import AmbiguousRankWarning

SPARSE_DEFAULT_RTOL: float = _core.SPARSE_DEFAULT_RTOL
SPARSE_MIN_RTOL: float = _core.SPARSE_MIN_RTOL
#: method="auto" uses the sparse path only when dn exceeds this, i.e. when the dense path would
#: refuse (dn^2 > DENSE_ENTRY_LIMIT = 9e6): the dense SVD resolves singular values to ~1e-16,
#: the sparse Gram route only to ~1e-8, so dense is preferred wherever it runs.
SPARSE_DIM_THRESHOLD: int = int(_core.DENSE_ENTRY_LIMIT ** 0.5)


@dataclass(frozen=True)
class SpectralDecision:
    """Rank of a dim x dim PSD Gram matrix from its smallest eigenvalues (partial spectrum).

    `eigenvalues` are the computed normalized eigenvalues lambda / `scale` beyond the
    `known_null` exactly deflated ones, ascending, with Lanczos `residual_bounds`. `rank` =
    dim - known_null - #(eigenvalues <= tolerance). `smallest_kept`, `largest_dropped` (0.0 for
    the deflated ones) and `gap` describe the cut; `ambiguous` is True when an eigenvalue lies
    within a factor 100 of the cut or its residual bound crosses it.
    """

    eigenvalues: np.ndarray
    residual_bounds: np.ndarray
    dim: int
    known_null: int
    scale: float
    rank: int
    rtol: float
    tolerance: float
    smallest_kept: float | None
    largest_dropped: float | None
    gap: float
    ambiguous: bool

    @property
    def nullity(self) -> int:
        return self.dim - self.rank

    @property
    def shape(self) -> tuple[int, int]:
        return (self.dim, self.dim)

    def describe(self) -> str:
        kept = "-" if self.smallest_kept is None else f"{self.smallest_kept:.3e}"
        dropped = "-" if self.largest_dropped is None else f"{self.largest_dropped:.3e}"
        flag = "  AMBIGUOUS" if self.ambiguous else ""
        return (
            f"rank {self.rank} of {self.dim}x{self.dim} Gram ({self.known_null} trivial null vectors deflated): "
            f"smallest kept lambda/lambda_max {kept}, largest dropped {dropped}, cut {self.tolerance:.3e}, "
            f"gap {self.gap:.3g}, lambda_max {self.scale:.4g}{flag}"
        )

    def to_dict(self) -> dict:
        return {
            "rank": self.rank,
            "dim": self.dim,
            "known_null": self.known_null,
            "scale": self.scale,
            "rtol": self.rtol,
            "tolerance": self.tolerance,
            "smallest_kept": self.smallest_kept,
            "largest_dropped": self.largest_dropped,
            "gap": None if not np.isfinite(self.gap) else self.gap,
            "ambiguous": self.ambiguous,
            "eigenvalues": self.eigenvalues.tolist(),
            "residual_bounds": self.residual_bounds.tolist(),
        }


@dataclass(frozen=True)
class SparseAnalysis:
    """Verdicts of `analyze_sparse`; attribute-compatible with `Analysis` (null-space bases are
    None). `rigidity` decides on M (its nullity is dim Null(R_B)), `laplacian` on S (nullity
    dim Null(L_B)). `rigidity_eigenvalue` is the bearing rigidity eigenvalue
    lambda_{d+2}(M) / lambda_max(M) when rigid, else None. `kappa` = dim(ker T ∩ ⊕ range P_k), the
    local room in which L_B can lose rank relative to R_B (0 for agents satisfying Proposition 1).
    """

    n: int
    d: int
    m: int
    rigidity: SpectralDecision
    laplacian: SpectralDecision | None
    trivial_motions: np.ndarray
    rigid_rank: int
    infinitesimally_rigid: bool
    persistent: bool | None
    rigidity_eigenvalue: float | None
    kappa: int
    ambiguous: bool
    notes: tuple[str, ...] = field(default_factory=tuple)
    solves: int = 0
    rigidity_null_space: None = None
    laplacian_null_space: None = None
    method: str = "sparse"

    @property
    def rigidity_rank(self) -> int:
        return self.rigidity.rank

    @property
    def laplacian_rank(self) -> int | None:
        return None if self.laplacian is None else self.laplacian.rank

    def summary(self) -> str:
        lines = [
            f"n = {self.n}, d = {self.d}, m = {self.m} directed edges (sparse path)",
            f"M = R~^T R~: {self.rigidity.describe()}",
            "S = L_B^T D^+ L_B: " + ("not computed" if self.laplacian is None else self.laplacian.describe()),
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
        lines += [f"note: {note}" for note in self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict:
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
            "kappa": self.kappa,
            "ambiguous": self.ambiguous,
            "notes": list(self.notes),
            "rigidity": self.rigidity.to_dict(),
            "laplacian": None if self.laplacian is None else self.laplacian.to_dict(),
        }


def _decision(raw: dict) -> SpectralDecision:
    return SpectralDecision(**raw)


def analyze_sparse(formation, rtol: float | None = None, *, persistence: bool = True) -> SparseAnalysis:
    """Infinitesimal bearing rigidity (Theorem 2) and bearing persistence (Definition 3) of a
    `Formation` from sparse factorizations, for formations too large for the dense SVD.

    `rtol` (default `SPARSE_DEFAULT_RTOL` = 1e-10, at least `SPARSE_MIN_RTOL` = 1e-13) is the cut
    on eigenvalues of the Gram matrices normalized by their largest one; note it is not the dense
    path's singular-value rtol (an eigenvalue cut of 1e-10 is a singular-value cut of 1e-5).
    `persistence=False` decides rigidity only (`laplacian` is None, `persistent` is None).
    Emits `AmbiguousRankWarning` when a decision is ambiguous. Raises `NumericalError` if more
    than `MAX_EXTRA_NULLITY` (256) non-trivial null vectors are present (use the dense path).

    >>> import bearingrs as br
    >>> from bearingrs.sparse import analyze_sparse
    >>> a = analyze_sparse(br.examples.paper("fig5a"))
    >>> a.rigidity_rank, a.laplacian_rank, a.infinitesimally_rigid, a.persistent
    (5, 4, True, False)
    >>> round(a.rigidity_eigenvalue, 6)   # lambda_4(M) / lambda_max(M) of Fig. 5(a)
    0.171573
    """
    core = getattr(formation, "_core", formation)
    if not isinstance(core, _core.CoreFormation):
        raise TypeError(f"analyze_sparse expects a bearingrs.Formation, got {type(formation).__name__}")
    if rtol is not None:
        rtol = float(rtol)
        if not (np.isfinite(rtol) and SPARSE_MIN_RTOL <= rtol < 1.0):
            raise ValueError(f"rtol must be in [{SPARSE_MIN_RTOL:g}, 1) for the sparse path, got {rtol!r}")
    raw = _core.analyze_sparse(core, rtol, persistence)
    result = SparseAnalysis(
        n=core.n,
        d=core.d,
        m=core.m,
        rigidity=_decision(raw["rigidity"]),
        laplacian=None if raw["laplacian"] is None else _decision(raw["laplacian"]),
        trivial_motions=raw["trivial_motions"],
        rigid_rank=raw["rigid_rank"],
        infinitesimally_rigid=raw["infinitesimally_rigid"],
        persistent=raw["persistent"] if persistence else None,
        rigidity_eigenvalue=raw["rigidity_eigenvalue"],
        kappa=raw["kappa"],
        ambiguous=raw["ambiguous"],
        notes=tuple(raw["notes"]),
        solves=raw["solves"],
    )
    if result.ambiguous:
        warnings.warn("; ".join(result.notes), AmbiguousRankWarning, stacklevel=2)
    return result
