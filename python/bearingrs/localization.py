"""Bearing-only network localization (Zhao & Zelazo, Automatica 2016; theory notes,
"Leader–follower and localization").

Given the measured unit bearings g_k of the edges k = (i, j) of a network (the direction from
node i to node j; which endpoint comes first is irrelevant, P_g = P_{-g}) and the positions of
some anchor nodes, `localize` returns the linear least-squares estimate

    p_hat = argmin over p with p_anchors fixed of  sum_k |P_{g_k} (p_i - p_j)|^2,

P_g = I_d - g g^T. The objective is p^T L(g) p with L(g) the *symmetrized* bearing Laplacian of
the measurements (each edge adds P_{g_k} at (i, i) and (j, j), -P_{g_k} at (i, j) and (j, i)),
so the estimate solves the normal equations L_ff(g) p_f = -L_fa(g) p_a: the leader-follower
target of `bearingrs.leaders` for an undirected formation whose projections come from the
measurements, computed by the same code (a sparse Cholesky of L_ff(g)).

- The network is *localizable* iff L_ff(g) is nonsingular (then the estimate is unique); the
  decision carries the usual evidence (`decision`: singular values at the cut, gap, ambiguity).
  A single anchor never suffices in an infinitesimally bearing rigid network (the scale is free).
- Exact bearings of a localizable network: the estimate is the true configuration (residual 0 to
  rounding). Noisy bearings: it is the least-squares solution above (not a maximum-likelihood
  estimate for angular noise; its bias grows with the noise level), and `residual` =
  sqrt(sum_k |P_{g_k}(p_i - p_j)|^2) at the estimate measures the inconsistency of the data
  (units of length).

Input rules: `edges` (m, 2) node indices in 0..n-1 (no self-loops; a pair may be measured more
than once, each measurement adds its term), `bearings` (m, d), d >= 2, finite, each of norm
within `UNIT_NORM_TOL` (1e-6) of 1 (they are normalized before use: the tolerance only rejects
data that are not bearings); `anchors` distinct node indices, at least one, not every node;
`anchor_positions` (n_anchors, d) finite. `n` defaults to 1 + the largest index in `edges` and
`anchors`. Violations raise `FormationError`.

>>> import numpy as np, bearingrs as br
>>> p = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
>>> edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [0, 2]])
>>> g = p[edges[:, 1]] - p[edges[:, 0]]
>>> g /= np.linalg.norm(g, axis=1, keepdims=True)
>>> loc = br.localize(edges, g, anchors=[0, 1], anchor_positions=p[[0, 1]])
>>> loc.localizable, bool(np.abs(loc.positions - p).max() < 1e-12), loc.residual < 1e-12
(True, True, True)
"""

from __future__ import annotations

import numpy as np

from . import _core
from ._validation import as_count, as_edges, as_positions
from .leaders import _as_indices

FormationError = _core.FormationError
UNIT_NORM_TOL: float = _core.UNIT_NORM_TOL

#: Result of `localize` (a frozen class of the Rust core): `positions` (n, d) read-only array or
#: None when not localizable, `localizable`, `decision` (`RankDecision` or `InertiaDecision` on
#: L_ff(g)), `residual` (sqrt(sum_k |P_{g_k}(p_i - p_j)|^2) at the estimate, None when not
#: localizable), `n`, `d`, `m`, `anchors`, `summary()`, `to_dict()`.
Localization = _core.Localization

__all__ = ["UNIT_NORM_TOL", "Localization", "localize"]


def localize(
    edges,
    bearings,
    anchors,
    anchor_positions,
    n: int | None = None,
    *,
    rtol: float | None = None,
    method: str = "auto",
    window: float | None = None,
) -> Localization:
    """Least-squares bearing-only localization (see the module docs): positions of all n nodes
    from the measured unit `bearings` (m, d) of `edges` (m, 2) and the `anchors`' positions
    (n_anchors, d); d is the bearings' dimension. `rtol` / `method` ("auto", "dense", "sparse")
    / `window` set the localizability decision (as in `Formation.analyze`).

    >>> import bearingrs as br
    >>> loc = br.localize([[0, 1], [1, 2], [2, 0]], [[1, 0], [0, 1], [-0.6, -0.8]], [0, 1], [[0, 0], [3, 0]])
    >>> loc.positions.round(12).tolist()
    [[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]
    """
    e = as_edges(edges)
    g = as_positions(bearings, "bearings")
    a = _as_indices(anchors, "anchors")
    pa = as_positions(anchor_positions, "anchor_positions")
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise FormationError(f"n must be a nonnegative integer, got {n!r}")
        n = as_count(n, "n")
    return _core.localize(
        e, g, a, pa, n, None if rtol is None else float(rtol), method, None if window is None else float(window)
    )
