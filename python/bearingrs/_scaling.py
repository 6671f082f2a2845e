"""Scale normalization of `simulate` runs (issue 14: verdicts identical from 1e-300 to 1e300).

The integrators work with squared norms (||p||^2 overflows beyond ~1e154 and underflows below
~1e-154), so a run whose coordinates lie outside [2^-200, 2^200] is made on rescaled data and
mapped back. For the linear law the scale c is a power of two, so the rescaling is exact in
floating point; each law has an exact symmetry that makes the rescaled run the same run:

- linear law, pdot = -L_B p (with or without leaders): L_B is homogeneous of degree 1, so p(t)
  for (c p0, c p*, c leaders) is c p(t). Positions, velocities, atol, control_tol,
  ||L_B p|| ("control_norm") and the bearing error scale by c; time does not.
- bearing-only law, pdot_i = -sum_j P_{g_ij} g*_ij: the field is homogeneous of degree 0 (unit
  bearings), so if p(t) solves it, c p(t / c) does too: positions scale by c and *time* by c,
  so the length unit is also the time unit. The core's default steps (rk4's dt, rk45's first
  step) come from bounds on L_B, which is dimensionless, so they would not scale with the
  formation: this law's runs are therefore *always* made at the canonical size (largest
  |coordinate| of p0 and p* equal to 1, c = 1 / that maximum), which makes every run, its step
  choice included, the same at every scale: bit for bit when the scales differ by a power of
  two (c then differs by exactly that power), to rounding otherwise (c is not a power of two:
  the rescaled coordinates carry one rounding each, far below any tolerance of the
  integrators). In the user's units
  velocities and ||u|| ("control_norm") are unchanged. So t_end, dt, first_step, max_step,
  t_eval and the recorded times scale by c; atol, collision_distance and the bearing error
  (position units) by c; control_tol (a velocity) not at all; a leader maneuver's velocity is
  unchanged and its rate (1 / time) is divided by c; a leader path t -> p_l(t) becomes
  tau -> c p_l(tau / c).

The core's own report (`Trajectory.info`) describes the run it made, in the normalized units
(the Trajectory's own fields are in the user's units).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _core

#: Coordinates whose largest magnitude lies outside [2^-NORMALIZE_EXPONENT, 2^NORMALIZE_EXPONENT]
#: are rescaled.
NORMALIZE_EXPONENT = 200


def normalizing_scale(*arrays) -> float:
    """2^-e with 2^(e-1) <= max |entry| < 2^e when that maximum is outside the safe range, else 1.

    >>> normalizing_scale([[1e300, 0.0]]) == 2.0 ** -997, normalizing_scale([[3.0]])
    (True, 1.0)
    """
    m = max((float(np.max(np.abs(a))) if np.size(a) else 0.0) for a in arrays)
    if m == 0.0 or not math.isfinite(m) or 2.0**-NORMALIZE_EXPONENT <= m <= 2.0**NORMALIZE_EXPONENT:
        return 1.0
    return math.ldexp(1.0, -math.frexp(m)[1])


def canonical_scale(*arrays) -> float:
    """1 / max |entry| (1 for all-zero or non-finite input, or a maximum whose reciprocal
    overflows).

    >>> canonical_scale([[4.0, -1.0]]), canonical_scale([[1.0]])
    (0.25, 1.0)
    """
    m = max((float(np.max(np.abs(a))) if np.size(a) else 0.0) for a in arrays)
    if m == 0.0 or not math.isfinite(m) or not math.isfinite(1.0 / m):
        return 1.0
    return 1.0 / m


@dataclass(frozen=True)
class RunScale:
    """Positions of the run are `position` x the user's, times `time` x the user's (module docs).

    >>> s = RunScale(0.25, 0.25)
    >>> s.run_time(8.0), s.user_time(2.0), s.run_length(4.0), s.user_length(1.0)
    (2.0, 8.0, 1.0, 4.0)
    """

    position: float = 1.0
    time: float = 1.0

    @property
    def trivial(self) -> bool:
        return self.position == 1.0 and self.time == 1.0

    def run_time(self, t):
        return t if t is None or self.time == 1.0 else t * self.time

    def user_time(self, t):
        return t if t is None or self.time == 1.0 else t / self.time

    def run_length(self, x):
        return x if x is None or self.position == 1.0 else x * self.position

    def user_length(self, x):
        return x if x is None or self.position == 1.0 else x / self.position

    def run_velocity(self, v):
        return v if v is None or self.position == self.time else v * (self.position / self.time)

    def user_velocity(self, v):
        return v if v is None or self.position == self.time else v * (self.time / self.position)

    def leader_source(self, source):
        """The leader path in run units: a Maneuver rescaled, a function wrapped, None kept."""
        if source is None or self.trivial:
            return source
        if isinstance(source, _core.Maneuver):
            velocity = source.velocity
            center = source.center
            return _core.Maneuver(
                velocity=None if velocity is None else [float(self.run_velocity(v)) for v in velocity],
                rate=source.rate / self.time,
                kind=source.kind,
                center=None if center is None else [float(self.run_length(c)) for c in center],
            )
        if callable(source):
            c, ts = self.position, self.time

            def path(tau):
                return np.asarray(source(tau / ts), dtype=float) * c

            return path
        return source  # the core reports the type error

    def user_collision(self, collision):
        if collision is None or self.trivial:
            return collision
        i, j, dist, t = collision
        return (i, j, self.user_length(dist), self.user_time(t))


def choose(law, p, target_positions, t_end, leaders_given: bool) -> RunScale:
    """The normalization for a run of `law` from `p` to the target (module docs); the identity
    when the coordinates are in the safe range or the rescaled times would not be finite.

    >>> choose("bearing-only", np.array([[1e300, 0.0]]), np.array([[0.0, 1e300]]), 1.0, False).time == 2.0**-997
    True
    >>> choose("bearing-only", np.array([[4.0]]), np.array([[1.0]]), 1.0, False)
    RunScale(position=0.25, time=0.25)
    """
    del leaders_given  # leaders are rescaled like every position (module docs)
    if law == "bearing-only":
        # Always to the canonical size (largest |coordinate| in [1/2, 1)): the core's default
        # steps come from L_B, which is dimensionless, while this law's time unit is a length,
        # so only a run at a fixed size is the same run at every scale (module docs).
        c = canonical_scale(p, target_positions)
        if c == 1.0:
            return RunScale()
        try:
            finite = math.isfinite(float(t_end) * c)
        except (TypeError, ValueError):
            finite = True  # the core reports the type error
        return RunScale(c, c) if finite else RunScale()
    c = normalizing_scale(p, target_positions)
    return RunScale() if c == 1.0 else RunScale(c, 1.0)
