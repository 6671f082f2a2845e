"""3-D plots keep every axis label inside the figure (the z-label used to fall off the right
edge): rendered to PNG and measured in pixels. The PNGs were looked at (docs: trajectory-3d.png)."""

import bearingrs as br
import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CUBE = br.generate.platonic("cube")
P0 = CUBE.positions + 0.25 * np.random.default_rng(0).normal(size=CUBE.positions.shape)


def _inside_figure(ax, path):
    fig = ax.figure
    fig.savefig(path, dpi=90)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        label = axis.label
        assert label.get_text(), axis
        ext = label.get_window_extent(renderer)
        assert box.x0 <= ext.x0 and ext.x1 <= box.x1 and box.y0 <= ext.y0 and ext.y1 <= box.y1, (label, ext, box)
    plt.close(fig)


@pytest.mark.parametrize("what", ["trajectory", "formation", "large"])
def test_3d_axis_labels_are_inside_the_png(what, tmp_path):
    if what == "trajectory":
        ax = br.simulate(CUBE, P0, 3.0, method="rk45").plot()
    elif what == "formation":
        ax = CUBE.plot()
    else:
        ax = br.generate.knn(300, 4, d=3, seed=0, directed=False).plot()
    assert ax.name == "3d" and ax.get_zlabel() == "z"
    _inside_figure(ax, tmp_path / f"{what}.png")
