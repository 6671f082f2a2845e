"""Result objects of `Formation.analyze()`: rank decisions with their evidence, and verdicts."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from . import _core


class AmbiguousRankWarning(UserWarning):
    """A numerical rank decision had a singular value close to the cut: the verdict may flip
    under a slightly different tolerance. Inspect `RankDecision.singular_values`."""


class _MatrixRankDecision:
    """What every rank decision on a rows x cols matrix shares (dense SVD or sparse inertia):
    construction from the core's dict and the nullity cols - rank."""

    @classmethod
    def _from_core(cls, d: dict):
        return cls(**{**d, "shape": tuple(d["shape"])})

    @property
    def nullity(self) -> int:
        return self.shape[1] - self.rank


#: Numerical rank of a matrix from its singular values, with the evidence (a frozen Rust type):
#: `rank` counts singular values > `tolerance` = `rtol` * sigma_max; `smallest_kept`,
#: `largest_dropped` and `gap` describe the cut; `ambiguous` flags a singular value within a
#: factor `AMBIGUITY_FACTOR` (100) of it; `describe()` and `to_dict()` as before.
RankDecision = _core.RankDecision


@dataclass(frozen=True)
class Analysis:
    """Bearing rigidity and persistence of a formation (dense SVD path).

    - `infinitesimally_rigid`: rank R_B = dn - d - 1 (Definition 2, Theorem 2);
    - `persistent`: Null(R_B) = Null(L_B) (Definition 3), decided as rank L_B = rank R_B because
      Null(R_B) ⊆ Null(L_B) always holds (Theorem 3);
    - null spaces are orthonormal bases (dn, k); `trivial_motions` spans {1 ⊗ I_d, p}.
    A verdict built on an ambiguous rank decision has `ambiguous = True` and an explanation in
    `notes`; `Formation.analyze` also emits an `AmbiguousRankWarning`.
    """

    n: int
    d: int
    m: int
    rigidity: RankDecision
    laplacian: RankDecision
    rigidity_null_space: np.ndarray
    laplacian_null_space: np.ndarray
    trivial_motions: np.ndarray
    rigid_rank: int
    infinitesimally_rigid: bool
    persistent: bool
    ambiguous: bool
    notes: tuple[str, ...] = field(default_factory=tuple)
    #: Stability of pdot = -L_B p (`bearingrs.stability.StabilityReport`); None above
    #: `bearingrs.stability.EIGEN_MAX_DIM`.
    stability: object | None = None
    #: `bearingrs.exact.ExactCertificate` when analysed with `exact=True`; the verdicts above are
    #: then the certified ones and `certified` is True.
    exact: object | None = None
    certified: bool = False

    @property
    def rigidity_rank(self) -> int:
        return self.rigidity.rank

    @property
    def laplacian_rank(self) -> int:
        return self.laplacian.rank

    @classmethod
    def _from_core(cls, n: int, d: int, m: int, raw: dict) -> "Analysis":
        analysis = cls(
            n=n,
            d=d,
            m=m,
            rigidity=raw["rigidity"],
            laplacian=raw["laplacian"],
            rigidity_null_space=raw["rigidity_null_space"],
            laplacian_null_space=raw["laplacian_null_space"],
            trivial_motions=raw["trivial_motions"],
            rigid_rank=raw["rigid_rank"],
            infinitesimally_rigid=raw["infinitesimally_rigid"],
            persistent=raw["persistent"],
            ambiguous=raw["ambiguous"],
            notes=tuple(raw["notes"]),
        )
        if analysis.ambiguous:
            warnings.warn("; ".join(analysis.notes), AmbiguousRankWarning, stacklevel=3)
        return analysis

    def summary(self) -> str:
        lines = [
            f"n = {self.n}, d = {self.d}, m = {self.m} directed edges",
            f"R_B: {self.rigidity.describe()}",
            f"L_B: {self.laplacian.describe()}",
            f"infinitesimally bearing rigid: {self.infinitesimally_rigid} "
            f"(rank R_B {self.rigidity_rank} vs dn - d - 1 = {self.rigid_rank})",
            f"bearing persistent: {self.persistent} "
            f"(dim Null(L_B) {self.laplacian.nullity} vs dim Null(R_B) {self.rigidity.nullity})",
        ]
        if self.certified:
            lines.append("verdicts certified by exact rational arithmetic (no tolerance)")
        if self.stability is not None:
            lines.append(self.stability.summary())
        lines += [f"note: {note}" for note in self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "n": self.n,
            "d": self.d,
            "m": self.m,
            "rigidity_rank": self.rigidity_rank,
            "laplacian_rank": self.laplacian_rank,
            "rigid_rank": self.rigid_rank,
            "rigidity_nullity": self.rigidity.nullity,
            "laplacian_nullity": self.laplacian.nullity,
            "infinitesimally_rigid": self.infinitesimally_rigid,
            "persistent": self.persistent,
            "ambiguous": self.ambiguous,
            "notes": list(self.notes),
            "rigidity": self.rigidity.to_dict(),
            "laplacian": self.laplacian.to_dict(),
            "certified": self.certified,
            "stability": None if self.stability is None else self.stability.to_dict(),
        }
