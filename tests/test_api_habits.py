"""Package habits: one version, picklable formations, one exception hierarchy."""

import copy
import pickle
import subprocess
import sys
from fractions import Fraction
from importlib.metadata import version
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_version_has_one_source():
    cargo = tomllib.loads((ROOT / "Cargo.toml").read_text())["package"]["version"]
    assert br.__version__ == cargo
    assert version("bearingrs") == cargo
    out = subprocess.run([sys.executable, "-m", "bearingrs", "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"bearingrs {cargo}"


def test_license_file_is_mit():
    assert "MIT License" in (ROOT / "LICENSE").read_text()


@pytest.mark.parametrize(
    "formation",
    [
        br.examples.paper("fig4a"),
        br.Formation.undirected([[0, 0], [2, 0], [1, 3], [0, 5]], [(0, 1), (1, 2), (2, 0), (3, 1)]),
        br.Formation([[Fraction(1, 3), 0], [1, Fraction(2, 7)], [0, 1]], [(0, 1), (1, 2), (2, 0)]),
    ],
    ids=["directed", "undirected", "fractions"],
)
def test_formations_pickle_and_deepcopy_to_equal_formations(formation):
    for clone in (pickle.loads(pickle.dumps(formation)), copy.deepcopy(formation), copy.copy(formation)):
        assert isinstance(clone, br.Formation)
        assert clone.is_undirected == formation.is_undirected
        np.testing.assert_array_equal(clone.positions, formation.positions)
        np.testing.assert_array_equal(clone.edges, formation.edges)
        assert clone.rational_positions == formation.rational_positions
        np.testing.assert_array_equal(clone.bearing_laplacian().toarray(), formation.bearing_laplacian().toarray())


def _rigid(f):
    return f.analyze().infinitesimally_rigid


def test_formations_cross_process_boundaries():
    import multiprocessing as mp

    formations = [br.examples.paper(name) for name in ("fig4a", "fig4b")]
    with mp.get_context("spawn").Pool(1) as pool:
        assert pool.map(_rigid, formations) == [True, False]


def test_one_exception_hierarchy():
    for cls in (br.FormationError, br.ParameterError, br.ResourceLimitError, br.NumericalError):
        assert issubclass(cls, br.BearingrsError)
    assert issubclass(br.BearingrsError, ValueError)
    assert issubclass(br.SimulationDiverged, br.NumericalError)


def test_options_that_are_not_about_the_formation_raise_parameter_error():
    f = br.examples.paper("fig4a")
    with pytest.raises(br.ParameterError, match="rtol"):
        f.analyze(rtol=2.0)
    with pytest.raises(br.ParameterError):
        f.analyze(method="bogus")
