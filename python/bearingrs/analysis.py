"""Result types of `Formation.analyze()` (frozen Rust types from `bearingrs._core`): one
`Analysis` whatever the path, with its rank evidence (`RankDecision` from verified dense SVDs,
`InertiaDecision` from sparse singular-value counts)."""

from __future__ import annotations

from . import _core


class AmbiguousRankWarning(UserWarning):
    """A numerical rank decision had a singular value close to the cut (or the sparse counts
    could not resolve it): the verdict may flip under a slightly different tolerance. Inspect
    `Analysis.notes` and the decisions' evidence."""


#: Numerical rank of a matrix from its singular values, with the evidence (a frozen Rust type):
#: `rank` counts singular values > `tolerance` = `rtol` * sigma_max; `smallest_kept`,
#: `largest_dropped` and `gap` describe the cut; `ambiguous` flags a singular value within a
#: factor `AMBIGUITY_FACTOR` (100) of it (or an SVD whose a-posteriori error bound reaches the
#: window: `error_bound`, `note`); `describe()` and `to_dict()`.
RankDecision = _core.RankDecision

#: Rank of a sparse matrix from singular-value counts (see `bearingrs.sparse`).
InertiaDecision = _core.InertiaDecision

#: Bearing rigidity and persistence of a formation (either path; see `Formation.analyze`).
Analysis = _core.Analysis

#: The fill-reducing ordering the sparse path kept for one factored matrix.
OrderingChoice = _core.OrderingChoice

#: The bearing rigidity eigenvalue and the next ones (sparse path, `eigenvalue=True`).
RigidityEigenvalues = _core.RigidityEigenvalues

__all__ = [
    "AmbiguousRankWarning",
    "Analysis",
    "InertiaDecision",
    "OrderingChoice",
    "RankDecision",
    "RigidityEigenvalues",
]
