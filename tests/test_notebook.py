"""Notebook and REPL: concise reprs, `_repr_html_`, plot shortcuts, and the plots rendered to PNG
(labels, legends, titles, large-n mode, the fast animation)."""

import re
import time

import matplotlib

matplotlib.use("Agg")

import bearingrs as br
import matplotlib.pyplot as plt
import numpy as np
import pytest
from bearingrs import display, plot
from bearingrs.explore import explore
from matplotlib.collections import LineCollection
from PIL import Image

P0 = [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]]


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def _results():
    f = br.examples.paper("fig4a")
    a = f.analyze(stability=True)
    traj = f.simulate(P0, 3.0)
    lf = f.with_leaders([2, 3])
    return {
        "Formation": f,
        "Analysis": a,
        "RankDecision": a.rigidity,
        "StabilityReport": a.stability,
        "sparse Analysis": f.analyze(method="sparse"),
        "InertiaDecision": f.analyze(method="sparse").laplacian,
        "exact Analysis": br.examples.paper("fig5b").analyze(exact=True),
        "FinalFormation": f.final_formation(P0),
        "LeaderFollower": lf,
        "LeaderStability": lf.stability(),
        "GenericRigidity": f.generic_rigidity(),
        "Trajectory": traj,
        "StepInfo": traj.info,
        "big Analysis": br.generate.lattice(12, 12).analyze(),
        "ExactCertificate": br.examples.paper("fig5b").analyze(exact=True).exact,
        "Localization": br.localize(f.edges, f.bearings(), [2, 3], f.positions[[2, 3]]),
        "ExploreResult": explore(n=(4,), samples=30, seed=1),
    }


def test_every_result_has_a_concise_one_line_repr():
    for name, obj in _results().items():
        text = repr(obj)
        assert "\n" not in text and len(text) <= 300, (name, text)
        assert "array(" not in text and "[[" not in text, (name, text)
        assert text.startswith(type(obj).__name__ + "("), (name, text)


def test_formation_html_has_a_drawing_the_sizes_and_the_verdicts_once_computed():
    f = br.examples.paper("fig5a")
    page = f._repr_html_()
    assert "<svg" in page and "agents n</th><td style='text-align:left'>4<" in page
    assert "call <code>analyze()</code>" in page and "persistent" not in page
    f.analyze(stability=True)
    page = f._repr_html_()
    assert re.search(r"infinitesimally rigid</th><td[^>]*>yes<", page)
    assert re.search(r"persistent</th><td[^>]*>no<", page)  # Fig. 5(a) is not persistent
    assert "stable</th>" in page
    big = br.generate.knn(400, 3, seed=0)
    assert "data:image/png;base64," in big._repr_html_()  # PNG above SVG_MAX_N agents


def test_analysis_html_shows_the_rank_evidence():
    a = br.examples.paper("fig4a").analyze()
    page = a._repr_html_()
    assert page == display.html(a)
    sv = a.rigidity.singular_values
    # The singular values on both sides of the cut, the gap and the ambiguity flag.
    assert f"{sv[a.rigidity.rank - 1]:.4g}" in page and f"{sv[a.rigidity.rank]:.3e}" in page
    assert "R_B gap" in page and f"{a.rigidity.gap:.3e}" in page
    assert "L_B ambiguous" in page and "σ around the cut" in page


def test_stability_html_names_the_verdict_and_the_unstable_mode():
    from bearingrs.explore import explore

    r = br.examples.paper("fig4a").stability()
    page = r._repr_html_()
    assert "stable" in page and "block-triangular" in page and "eigenvalues nearest 0" in page
    assert "2.929e-01" in page or "0.2929" in page  # min nonzero real part 1 - 1/sqrt(2)
    lf = br.examples.paper("fig4a").with_leaders([2, 3]).stability()
    assert "LeaderStability" in lf._repr_html_()
    assert callable(explore)


def test_trajectory_html_has_the_summary_and_the_convergence_plot():
    traj = br.examples.paper("fig4a").simulate(P0, 3.0)
    page = traj._repr_html_()
    assert traj.summary() in page.replace("&#x27;", "'")
    assert page.count("data:image/png;base64,") == 1
    with pytest.raises(br.ParameterError):
        display.html(object())


def test_plot_shortcuts():
    f = br.examples.paper("fig4a")
    ax = f.plot(one_based=True)
    assert sorted(t.get_text() for t in ax.texts) == ["1", "2", "3", "4"]
    traj = f.simulate(P0, 3.0)
    assert traj.plot().get_title().startswith("4 agents")
    a, b = traj.plot("convergence")
    assert a.get_legend() is not None and b.get_title() == "bearing error"
    with pytest.raises(br.ParameterError, match="kind"):
        traj.plot("movie")


def test_every_plot_has_axis_labels_title_and_legend(tmp_path):
    f = br.examples.paper("fig4a")
    traj = f.simulate(P0, 3.0)
    axes = [plot.formation(f), plot.trajectory(traj), *plot.convergence(traj)]
    for ax in axes:
        assert ax.get_xlabel() and ax.get_ylabel() and ax.get_title() and ax.get_legend() is not None
    axes[1].figure.savefig(tmp_path / "trajectory.png")
    assert (tmp_path / "trajectory.png").stat().st_size > 10_000


def test_undirected_pairs_are_plain_lines_and_directed_edges_arrows():
    g = br.Formation.undirected([[0, 0], [2, 0], [1, 2], [1, 0.7]], [(0, 1), (1, 2), (2, 0), (0, 3)])
    ax = plot.formation(g)
    assert len(ax.patches) == 0
    (coll,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    np.testing.assert_allclose(coll.get_segments()[1], g.positions[[1, 2]])
    assert len(coll.get_segments()) == 4  # one line per pair, not two arrows
    d = br.generate.random_orientation(g, seed=1)
    assert len(plot.formation(d).patches) == 4


def test_labels_in_3d_are_drawn_above_the_markers(tmp_path):
    f = br.generate.platonic("octahedron")
    ax = plot.formation(f)
    assert ax.name == "3d" and ax.get_zlabel() == "z" and len(ax.texts) == 6
    assert ax.computed_zorder is False
    markers = max(c.get_zorder() for c in ax.collections)
    assert all(t.get_zorder() > markers and t.get_bbox_patch() is not None for t in ax.texts)
    ax.figure.savefig(tmp_path / "octa.png")
    assert (tmp_path / "octa.png").stat().st_size > 10_000


def test_large_n_mode_draws_2000_agents_without_labels(tmp_path):
    f = br.generate.knn(2000, 3, seed=0)
    ax = plot.formation(f)
    ax.figure.savefig(tmp_path / "big.png", dpi=80)
    assert len(ax.texts) == 0 and len(ax.patches) == 0
    (coll,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(coll.get_segments()) == f.m and coll.get_linewidths()[0] < 0.5
    assert "large-n" in ax.get_title()
    assert (tmp_path / "big.png").stat().st_size > 10_000
    # Forcing labels still works, and large=False restores arrows.
    small = br.generate.knn(200, 2, seed=1)
    assert len(plot.formation(small, large=False).patches) == small.m
    assert len(plot.formation(small, labels=True).texts) == 200


def _one_relayout(traj) -> float:
    """Seconds for what the old animate did per frame: a fresh drawing of the formation."""
    best = float("inf")
    for k in (0, len(traj.t) // 2, -1):
        start = time.perf_counter()
        fig = plt.figure(figsize=(4.5, 4.5), dpi=80)
        plot.formation(traj, fig.add_subplot(), positions=traj.positions[k])
        fig.canvas.draw()
        best = min(best, time.perf_counter() - start)
        plt.close(fig)
    return best


def test_animation_is_fast_and_has_the_frames(tmp_path, capsys):
    traj = br.examples.paper("fig4a").simulate(P0, 10.0)
    per_frame = _one_relayout(traj)
    start = time.perf_counter()
    out = plot.animate(traj, tmp_path / "run.gif", max_frames=200)
    elapsed = time.perf_counter() - start
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 200
        first = np.asarray(im.convert("RGB"))
        im.seek(199)
        last = np.asarray(im.convert("RGB"))
    assert (first != last).any()  # the agents move
    # At least 10x faster than re-laying out each of the 200 frames (measured on this machine,
    # whatever its load): ~20-30x here.
    assert elapsed < 200 * per_frame / 10, (elapsed, per_frame)
    assert "animate" in capsys.readouterr().err  # tqdm progress bar
    traj3 = br.generate.platonic("tetrahedron").simulate(br.generate.platonic("tetrahedron").positions * 1.3, 1.0)
    with Image.open(plot.animate(traj3, tmp_path / "t3.gif", max_frames=5, progress=False)) as im:
        assert im.n_frames == 5
    with pytest.raises(br.ParameterError, match="fps"):
        plot.animate(traj, tmp_path / "x.gif", fps=0)


def test_label_base_validation():
    with pytest.raises(br.ParameterError, match="label_base"):
        plot.formation(br.examples.paper("fig4a"), label_base="1")


def test_install_sets_repr_html_on_the_rust_classes_or_registers_with_ipython(monkeypatch):
    import sys
    import types

    assert {"Analysis", "StabilityReport"} <= set(display.install())
    registered = {}

    class Formatter:
        def for_type(self, cls, fn):
            registered[cls] = fn

    shell = types.SimpleNamespace(display_formatter=types.SimpleNamespace(formatters={"text/html": Formatter()}))
    monkeypatch.setitem(sys.modules, "IPython", types.SimpleNamespace(get_ipython=lambda: shell))
    display._register_ipython(br.Analysis)
    assert registered[br.Analysis] is display.html
