"""Plots, the animation writer and the paper's figures (matplotlib Agg backend)."""

import doctest

import matplotlib

matplotlib.use("Agg")

import bearingrs as br
import matplotlib.image
import matplotlib.pyplot as plt
import numpy as np
import pytest
from bearingrs import figures, plot
from bearingrs.simulation import simulate
from PIL import Image

P0 = figures.PAPER_INITIAL_CONDITION


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def paper_figures(tmp_path_factory):
    return figures.write_paper_figures(tmp_path_factory.mktemp("paper"))


def test_formation_draws_one_arrow_per_edge_from_tail_to_head():
    f = br.examples.paper("fig5a")
    ax = plot.formation(f)
    assert len(ax.patches) == f.m
    assert sorted(t.get_text() for t in ax.texts) == ["0", "1", "2", "3"]  # 0-based like the API
    assert sorted(t.get_text() for t in plot.formation(f, one_based=True).texts) == ["1", "2", "3", "4"]
    # Arrow k goes from agent i to agent j of edge k (i measures j).
    for patch, (i, j) in zip(ax.patches, f.edges):
        (x0, y0), (x1, y1) = patch._posA_posB
        np.testing.assert_allclose([x0, y0, x1, y1], [*f.positions[i], *f.positions[j]])


def test_formation_in_3d_uses_mplot3d():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    f = br.Formation(p, [(0, 1), (0, 2), (0, 3), (1, 2)])
    ax = plot.formation(f)
    assert ax.name == "3d"
    assert len(ax.texts) == 4
    with pytest.raises(br.FormationError, match="3d"):
        plot.formation(f, plt.figure().add_subplot())


def test_trajectory_and_convergence_plots():
    traj = simulate(br.examples.paper("fig4a"), P0, 10.0, record_every=10)
    ax = plot.trajectory(traj)
    assert len(ax.lines) == 4
    np.testing.assert_allclose(ax.lines[0].get_xydata(), traj.positions[:, 0, :])
    a, b = plot.convergence(traj)
    np.testing.assert_array_equal(a.lines[0].get_ydata(), traj.control_norm)
    np.testing.assert_array_equal(b.lines[0].get_ydata(), traj.bearing_error)
    assert a.get_yscale() == "log"
    lean = simulate(br.examples.paper("fig4a"), P0, 1.0, record_positions=False)
    with pytest.raises(br.FormationError, match="record_positions=True"):
        plot.trajectory(lean)


def test_animation_writes_a_gif_with_the_requested_frames(tmp_path):
    traj = simulate(br.examples.paper("fig5a"), P0, 4.0)
    out = plot.animate(traj, tmp_path / "run.gif", max_frames=8)
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == 8
    with pytest.raises(br.FormationError, match="max_frames"):
        plot.animate(traj, tmp_path / "x.gif", max_frames=1)


def test_paper_figures_are_written_and_non_trivial(paper_figures):
    names = [p.name for p in paper_figures.paths]
    assert names == ["fig1.png", "fig4.png", "fig5.png", "fig6.png", "fig7.png"]
    for path in paper_figures.paths:
        assert path.stat().st_size > 15_000
        img = matplotlib.image.imread(path)
        assert img.shape[0] > 300 and img.shape[1] > 600
        # Not a blank canvas: a real share of the pixels is ink.
        ink = np.mean(img[..., :3].mean(axis=2) < 0.9)
        assert ink > 0.005, (path.name, ink)


def test_numbers_behind_figs_6_and_7_have_the_papers_behaviour(paper_figures):
    runs = paper_figures.trajectories
    # ||pdot|| -> 0 in both runs (p(t) converges into Null(L_B)) ...
    for name in ("fig4a", "fig5a"):
        assert paper_figures.final_control_norm[name] < 1e-7 * runs[name].control_norm[0]
    # ... but the bearing error -> 0 only for the persistent target (Fig. 6(d) vs Fig. 7(d)).
    assert paper_figures.final_bearing_error["fig4a"] < 1e-7
    assert paper_figures.final_bearing_error["fig5a"] > 0.1
    # Same initial condition for both.
    np.testing.assert_array_equal(runs["fig4a"].positions[0], runs["fig5a"].positions[0])
    # The non-persistent run settles on the predicted limit, which is not bearing equivalent.
    pred = br.simulation.final_formation(br.examples.paper("fig5a"), P0)
    np.testing.assert_allclose(runs["fig5a"].final_positions, pred.positions, atol=1e-9)
    text = paper_figures.summary()
    assert f"{paper_figures.final_bearing_error['fig5a']:.3e}" in text


def test_cli_helper_for_paper_out_prints_the_summary(tmp_path, capsys):
    from bearingrs.cli_simulate import write_paper_figures_for_cli

    assert write_paper_figures_for_cli(tmp_path / "figs") == 0
    out = capsys.readouterr().out
    assert "Fig. 7 (non-persistent Fig. 5(a)): final ||pdot||" in out
    assert (tmp_path / "figs" / "fig7.png").exists()


@pytest.mark.parametrize(
    "module", ["bearingrs.plot", "bearingrs.simulation", "bearingrs._reference_sim", "bearingrs.figures"]
)
def test_docstring_examples(module):
    import importlib

    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
