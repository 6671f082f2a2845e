"""Records at requested times: ``simulate(..., t_eval=times)``, as ``scipy.integrate.solve_ivp``.

`t_eval` is a 1-D, sorted (non-decreasing) sequence of times in [0, t_end]; the trajectory's
``t`` is then exactly `t_eval`, and its positions, ||pdot|| and bearing error are those of the
state at those times. The integrator takes the same steps as without `t_eval` (its accuracy and
guarantees are unchanged); the state between two steps comes from

- ``method="rk45"``: the continuous extension of Dormand–Prince 5(4) (Hairer, Nørsett & Wanner,
  Solving ODEs I, Sec. II.6, as DOPRI5's ``CONTD5`` and scipy's ``RK45`` dense output): order 4
  for every point of the step, from the step's own stages, no extra evaluation of the law;
- ``method="rk4"``: the cubic Hermite interpolant of the two end states and their derivatives
  f(p) (error O(dt^4), the order of RK4's own global error; two evaluations per step that holds
  a requested time, none for the others).

Leaders are put back on their path at every requested time. `t_eval` replaces `max_records` /
`record_every` (giving both is a ParameterError); `record_positions=False` keeps only the
metrics; the memory limit counts ``len(t_eval)`` frames. A run that stops before t_end
(`control_tol`, divergence, collision, Ctrl-C) holds the requested times it reached plus the state
where it stopped, like the other record modes; `final_positions` is always the end state.

>>> import numpy as np, bearingrs as br
>>> f = br.examples.paper("fig4a")
>>> times = np.linspace(0.0, 2.0, 5)
>>> traj = br.simulate(f, f.positions + 0.3, t_end=2.0, method="rk45", t_eval=times)
>>> bool(np.array_equal(traj.t, times)), traj.positions.shape
(True, (5, 4, 2))
"""

from __future__ import annotations

import numpy as np

from ._core import ParameterError

__all__ = ["as_t_eval", "parse_t_eval"]


def as_t_eval(t_eval) -> list[float]:
    """`t_eval` as a list of floats: any 1-D array-like of real numbers (ParameterError
    otherwise; the core then checks that the times are finite, sorted and in [0, t_end]).

    >>> as_t_eval(range(3))
    [0.0, 1.0, 2.0]
    """
    if isinstance(t_eval, (str, bytes)):
        raise ParameterError(f"t_eval must be a 1-D sequence of times, got {t_eval!r}")
    try:
        arr = np.asarray(t_eval)
    except (TypeError, ValueError) as e:
        raise ParameterError(f"t_eval must be a 1-D sequence of times: {e}") from None
    if arr.ndim != 1:
        raise ParameterError(f"t_eval must be 1-D (a sequence of times); got shape {arr.shape}")
    if arr.size and (
        arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating))
    ):
        raise ParameterError(f"t_eval must hold real numbers; got dtype {arr.dtype}")
    return arr.astype(np.float64).tolist()


def parse_t_eval(text: str) -> list[float]:
    """The command line's ``--t-eval``: ``"T1,T2,..."`` or ``"START:STOP:COUNT"`` (COUNT evenly
    spaced times, both ends included, as ``numpy.linspace``). ParameterError otherwise.

    >>> parse_t_eval("0:1:5")
    [0.0, 0.25, 0.5, 0.75, 1.0]
    >>> parse_t_eval("0.5, 2,7")
    [0.5, 2.0, 7.0]
    """
    spec = text.strip()
    try:
        if ":" in spec:
            parts = spec.split(":")
            if len(parts) != 3:
                raise ValueError("expected START:STOP:COUNT")
            start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
            if count < 1:
                raise ValueError("COUNT must be >= 1")
            if not np.isfinite([start, stop]).all():
                raise ValueError("START and STOP must be finite")
            with np.errstate(over="ignore", invalid="ignore"):
                times = np.linspace(start, stop, count)
            if not np.isfinite(times).all():  # STOP - START beyond the float64 range
                raise ValueError("STOP - START overflows float64")
            return times.tolist()
        return [float(v) for v in spec.split(",")]
    except ValueError as e:
        raise ParameterError(f"--t-eval {text!r} is not a list of times T1,T2,... or START:STOP:COUNT ({e})") from None
