"""Notebook representations: `html(obj)` renders a `Formation` (a drawing with n, d, m and the
verdicts once computed), an `Analysis` or a `StabilityReport` (a small table with the
evidence: singular values around the rank cut, gap, ambiguity; eigenvalues nearest zero) and a
`Trajectory` (its summary and the convergence plot). Jupyter calls `_repr_html_`, which these
classes have (set on the Rust result classes at import, see `install`).

>>> import bearingrs as br
>>> a = br.examples.paper("fig4a").analyze()
>>> page = a._repr_html_()
>>> "<table" in page and "infinitesimally rigid" in page and "gap" in page
True
"""

from __future__ import annotations

import base64
import html as _html
import io

import numpy as np

from . import _core

__all__ = ["html", "install", "png", "svg"]

#: Above this many agents a formation is drawn as PNG (an SVG would be large).
SVG_MAX_N: int = 300


def _esc(value) -> str:
    return _html.escape(str(value))


def _fmt(value) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (float, np.floating)):
        return f"{value:.3e}" if value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e4) else f"{value:.4g}"
    if isinstance(value, complex):
        return f"{value.real:.3e}{value.imag:+.3e}j"
    return str(value)


def _table(rows, caption: str | None = None) -> str:
    head = f"<caption style='text-align:left'><b>{_esc(caption)}</b></caption>" if caption else ""
    body = "".join(
        f"<tr><th style='text-align:left;padding-right:1em'>{_esc(k)}</th><td style='text-align:left'>{v}</td></tr>"
        for k, v in rows
    )
    return f"<table style='border-collapse:collapse;font-size:90%'>{head}{body}</table>"


def _figure_bytes(draw, fmt: str) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=draw.figsize, layout="constrained")
    FigureCanvasAgg(fig)
    draw(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=80)
    return buf.getvalue()


class _Drawing:
    def __init__(self, fn, figsize):
        self.fn, self.figsize = fn, figsize

    def __call__(self, fig):
        self.fn(fig)


def _formation_drawing(f) -> _Drawing:
    from . import plot

    def draw(fig):
        ax = fig.add_subplot(projection="3d") if f.d == 3 else fig.add_subplot()
        plot.formation(f, ax)

    return _Drawing(draw, (3.6, 3.6))


def svg(f) -> str:
    """The formation's drawing as an SVG string (no XML header)."""
    text = _figure_bytes(_formation_drawing(f), "svg").decode()
    return text[text.find("<svg") :]


def png(obj) -> bytes:
    """A PNG of a formation's drawing, or of a trajectory's convergence plot."""
    return _figure_bytes(_drawing_of(obj), "png")


def _drawing_of(obj) -> _Drawing:
    from .simulation import Trajectory

    if isinstance(obj, Trajectory):
        from . import plot

        return _Drawing(lambda fig: plot.convergence(obj, fig.subplots(1, 2)), (7.5, 2.8))
    return _formation_drawing(obj)


def _img(data: bytes) -> str:
    return f"<img src='data:image/png;base64,{base64.b64encode(data).decode()}'/>"


def _decision_rows(name: str, decision) -> list:
    d = decision.to_dict()
    rows = [(f"rank {name}", f"{d['rank']} of shape {tuple(d['shape'])}")]
    rows.append((f"{name} cut", f"σ &gt; {_fmt(d.get('tolerance'))} (rtol {_fmt(d.get('rtol'))})"))
    sv = d.get("singular_values")
    if sv:
        r = d["rank"]
        lo, hi = max(r - 3, 0), min(r + 3, len(sv))
        near = ", ".join(("<b>" if k < r else "") + _fmt(sv[k]) + ("</b>" if k < r else "") for k in range(lo, hi))
        rows.append((f"{name} σ around the cut", f"{'… ' if lo else ''}{near}{' …' if hi < len(sv) else ''}"))
    if "smallest_kept" in d:
        rows.append((f"{name} kept / dropped", f"{_fmt(d['smallest_kept'])} / {_fmt(d['largest_dropped'])}"))
    if "gap" in d:
        rows.append((f"{name} gap", _fmt(d["gap"])))
    rows.append((f"{name} ambiguous", _fmt(d.get("ambiguous"))))
    if d.get("note"):
        rows.append((f"{name} note", _esc(d["note"])))
    return rows


def _analysis_html(a) -> str:
    rows = [
        ("formation", f"n = {a.n}, d = {a.d}, m = {a.m}" + (", undirected" if a.undirected else "")),
        ("method", _esc(a.method) + (" (certified exactly)" if a.certified else "")),
        (
            "infinitesimally rigid",
            f"{_fmt(a.infinitesimally_rigid)} (rank R_B {a.rigidity_rank}, rigid = {a.rigid_rank})",
        ),
        ("persistent", f"{_fmt(a.persistent)} (dim Null R_B {a.rigidity_nullity}, dim Null L_B {a.laplacian_nullity})"),
        ("ambiguous", _fmt(a.ambiguous)),
    ]
    rows += _decision_rows("R_B", a.rigidity)
    rows += _decision_rows("L_B", a.laplacian)
    if a.stability is not None:
        rows.append(("stable", f"{_fmt(a.stability.stable)} ({_esc(a.stability.verdict)})"))
    for note in a.notes:
        rows.append(("note", _esc(note)))
    return _table(rows, "bearingrs Analysis")


def _stability_html(r) -> str:
    d = r.to_dict()
    ev = np.asarray(r.eigenvalues)
    rows = [
        ("verdict", f"{_esc(d['verdict'])}" + (" (certified)" if d.get("certified") else "")),
        ("stable", _fmt(d.get("stable"))),
    ]
    for key in ("method", "min_real_part", "min_nonzero_real_part", "tolerance", "zero_algebraic_multiplicity",
                "zero_geometric_multiplicity", "zero_semisimple", "unstable_eigenvalue"):  # fmt: skip
        if key in d:
            rows.append((key.replace("_", " "), _esc(_fmt(d[key]))))
    if ev.size:
        near = ev[np.argsort(np.abs(ev))][: min(6, ev.size)]
        rows.append(("eigenvalues nearest 0", ", ".join(_esc(_fmt(complex(z))) for z in near)))
    if d.get("reason"):
        rows.append(("reason", _esc(d["reason"])))
    for note in d.get("notes") or []:
        rows.append(("note", _esc(note)))
    return _table(rows, f"bearingrs {type(r).__name__}")


def _formation_html(f) -> str:
    kind = "undirected" if f.is_undirected else "directed"
    rows = [("agents n", f.n), ("dimension d", f.d), ("directed edges m", f.m), ("kind", kind)]
    a = getattr(f, "_analysis", None)
    if a is not None:
        rows.append(("infinitesimally rigid", _fmt(a.infinitesimally_rigid) + ("?" if a.ambiguous else "")))
        rows.append(("persistent", _fmt(a.persistent) + ("?" if a.ambiguous else "")))
    s = getattr(f, "_stability", None) or (a.stability if a is not None else None)
    if s is not None:
        rows.append(("stable", f"{_fmt(s.stable)} ({_esc(s.verdict)})"))
    if a is None:
        rows.append(("verdicts", "call <code>analyze()</code>"))
    picture = svg(f) if f.n <= SVG_MAX_N else _img(png(f))
    return (
        "<div style='display:flex;align-items:flex-start;gap:1em'>"
        f"<div style='max-width:300px'>{picture}</div>{_table(rows, 'bearingrs Formation')}</div>"
    )


def _trajectory_html(t) -> str:
    rows = [
        ("agents", f"n = {t.n}, d = {t.d}"),
        ("records", f"{len(t.t)}, t = {_fmt(float(t.t[0]))} .. {_fmt(float(t.t[-1]))}"),
        ("stop reason", _esc(t.stop_reason)),
        ("final ||pdot||", _fmt(t.final_control_norm)),
        ("final bearing error", _fmt(t.final_bearing_error)),
    ]
    return f"{_table(rows, 'bearingrs Trajectory')}<p style='font-size:85%'>{_esc(t.summary())}</p>{_img(png(t))}"


def html(obj) -> str:
    """HTML for a `Formation`, `Analysis`, `StabilityReport` / `LeaderStability` or
    `Trajectory` (what Jupyter shows); `ParameterError` for anything else."""
    from .formation import Formation
    from .simulation import Trajectory

    if isinstance(obj, Formation):
        return _formation_html(obj)
    if isinstance(obj, _core.Analysis):
        return _analysis_html(obj)
    if isinstance(obj, (_core.StabilityReport, getattr(_core, "LeaderStability", ()))):
        return _stability_html(obj)
    if isinstance(obj, Trajectory):
        return _trajectory_html(obj)
    raise _core.ParameterError(f"no HTML representation for {type(obj).__name__}")


def _repr_html_(self) -> str:
    return html(self)


def install() -> list[str]:
    """Sets `_repr_html_` on the Rust result classes (done at import); returns their names."""
    done = []
    for name in ("Analysis", "StabilityReport", "LeaderStability"):
        cls = getattr(_core, name, None)
        if cls is None:
            continue
        try:
            cls._repr_html_ = _repr_html_
            done.append(name)
        except (TypeError, AttributeError):  # an immutable type: register with IPython instead
            _register_ipython(cls)
    return done


def _register_ipython(cls) -> None:
    import sys

    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    if shell is not None:
        shell.display_formatter.formatters["text/html"].for_type(cls, html)
