"""Built-in leader maneuvers for `bearingrs.simulate(..., leaders=..., leader_positions=...)`.

A maneuver moves the leaders rigidly by translation and scaling, the motions that keep every
bearing (Zhao & Zelazo, TCNS 2017): with p_l(0) the leaders' rows of p0,

    p_l(t) = c + v t + s(t) (p_l(0) - c),   s(t) = exp(rate t) ("exponential") or 1 + rate t ("linear"),

c = `center` (default: the centroid of the leaders' initial positions). The core evaluates it at
every stage time of the integrator (no Python in the loop); any other path can be given as a
Python function t -> (n_leaders, d) instead.

>>> import bearingrs as br, numpy as np
>>> m = br.maneuver.translate([1.0, 0.0])
>>> m.positions(np.array([[0.0, 0.0], [2.0, 0.0]]), 2.0).tolist()
[[2.0, 0.0], [4.0, 0.0]]
>>> br.maneuver.scale(np.log(2.0)).positions(np.array([[0.0, 0.0], [2.0, 0.0]]), 1.0).round(12).tolist()
[[-1.0, 0.0], [3.0, 0.0]]
"""

from __future__ import annotations

from collections.abc import Sequence

from . import _core

__all__ = ["Maneuver", "hold", "maneuver", "scale", "translate"]

Maneuver = _core.Maneuver


def maneuver(
    velocity: Sequence[float] | None = None,
    rate: float = 0.0,
    *,
    kind: str = "exponential",
    center: Sequence[float] | None = None,
) -> Maneuver:
    """Translation with `velocity` combined with scaling at `rate` about `center` (module docs).

    >>> import bearingrs as br
    >>> m = br.maneuver.maneuver([0.5, 0.0], 0.1, kind="linear")
    >>> m.kind, m.rate, m.velocity.tolist()
    ('linear', 0.1, [0.5, 0.0])
    """
    return _core.Maneuver(
        velocity=None if velocity is None else [float(v) for v in velocity],
        rate=float(rate),
        kind=kind,
        center=None if center is None else [float(c) for c in center],
    )


def translate(velocity: Sequence[float]) -> Maneuver:
    """The leaders translate with constant velocity v: p_l(t) = p_l(0) + v t.

    >>> import bearingrs as br
    >>> br.maneuver.translate([0.0, 1.0]).velocity.tolist()
    [0.0, 1.0]
    """
    return maneuver(velocity)


def scale(rate: float, center: Sequence[float] | None = None, *, kind: str = "exponential") -> Maneuver:
    """The leaders scale about `center` (default: their centroid): p_l(t) = c + s(t)(p_l(0) - c),
    s(t) = exp(rate t) or, with ``kind="linear"``, 1 + rate t (which must stay > 0 over the run).

    >>> import bearingrs as br
    >>> br.maneuver.scale(-0.5, kind="linear").scale_at(1.0)
    0.5
    """
    return maneuver(None, rate, kind=kind, center=center)


def hold() -> Maneuver:
    """Static leaders (the same as ``leader_positions=None``).

    >>> import bearingrs as br
    >>> br.maneuver.hold().velocity is None
    True
    """
    return maneuver()
