"""The runnable examples of issue 10 (`bearingrs examples`): numbers and figures, at small size."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import bearingrs as br
import numpy as np
import pytest
from bearingrs import cli
from bearingrs.cli_examples import (
    example_formation,
    law_comparison,
    leader_maneuver,
    noisy_localization,
    write_examples,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    return path.exists() and path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize("d", [2, 3])
def test_example_formation_is_rigid_and_localizable(d):
    f, leaders = example_formation(d)
    assert f.analyze().infinitesimally_rigid
    lf = f.with_leaders(leaders)
    assert lf.localizable
    assert lf.stability().hurwitz
    assert not f.with_leaders(leaders[:1]).localizable  # one leader: the scale is free


@pytest.mark.parametrize("d", [2, 3])
def test_leader_maneuver_lag_and_final_error(tmp_path, d):
    r = leader_maneuver(tmp_path, d, settle=10.0)
    assert r.path == tmp_path / f"leaders-{d}d.png" and _is_png(r.path)
    # during the translation the followers lag by -L_ff^{-1}(1 x v) (decayed transients e^-10)
    assert r.numbers["lag error"] < 1e-3
    assert r.numbers["predicted lag"] > 0.1  # the lag is visible, not trivially zero
    # after the leaders stop, the target of their final (translated, scaled) positions is reached
    assert r.numbers["final error"] < 1e-3
    assert r.numbers["final bearing error"] < 1e-2
    assert "lag at t" in r.summary()


def test_leader_maneuver_final_target_is_translated_and_scaled_copy():
    f, leaders = example_formation(2)
    lf = f.with_leaders(leaders)
    q = f.positions
    c = q[leaders].mean(axis=0)
    moved = c + np.array([3.0, -1.0]) + 1.5 * (q - c)
    np.testing.assert_allclose(lf.target(moved[leaders]), moved, atol=1e-12)


def test_law_comparison_invariants_and_limits(tmp_path):
    r = law_comparison(tmp_path, t_end=30.0)
    assert _is_png(tmp_path / "laws.png")
    num = r.numbers
    for law in ("linear", "bearing-only"):
        assert num[f"{law} centroid drift"] < 1e-9, law  # undirected: both keep the centroid
        assert num[f"{law} limit error"] < 1e-3, law  # closed-form limits
        assert num[f"{law} final bearing error"] < 1e-2, law
    assert num["bearing-only scale drift"] < 1e-6  # bearing-only keeps sum |p_i - c|^2
    assert num["linear scale ratio"] < 0.99  # the linear law shrinks it (projection onto Null(L_B))


def test_law_comparison_limits_differ():
    """The two closed-form limits are different points (the comparison is not vacuous)."""
    f, _ = example_formation(2)
    rng = np.random.default_rng(3)
    p0 = f.positions + 0.8 * rng.standard_normal(f.positions.shape)
    lin = br.simulate(f, p0, 30.0).final_positions
    bo = br.simulate(f, p0, 30.0, law="bearing-only").final_positions
    assert np.abs(lin - bo).max() > 0.05


def test_noisy_localization_error_grows_with_noise(tmp_path):
    r = noisy_localization(tmp_path, 1500, noise_levels=(0.0, 1e-3, 1e-2, 1e-1))
    assert _is_png(tmp_path / "localization.png")
    num = r.numbers
    assert num["rms error sigma=0"] < 1e-9  # exact bearings: exact recovery
    errs = [num[f"rms error sigma={s:g}"] for s in (1e-3, 1e-2, 1e-1)]
    assert errs[0] < errs[1] < errs[2]
    assert 0.6 < num["slope"] < 1.5  # about linear in the noise level
    assert errs[0] < 0.5  # small noise, small error (units of the median edge length)


def test_errors_are_clear(tmp_path):
    with pytest.raises(br.ParameterError, match="d must be 2 or 3"):
        leader_maneuver(tmp_path, 4)
    with pytest.raises(br.ParameterError, match="settle"):
        leader_maneuver(tmp_path, 2, settle=-1.0)
    with pytest.raises(br.ParameterError, match="n must be"):
        noisy_localization(tmp_path, 5)
    with pytest.raises(br.ParameterError, match="noise_levels"):
        noisy_localization(tmp_path, 100, noise_levels=(-1.0,))
    with pytest.raises(br.ParameterError, match="t_end"):
        law_comparison(tmp_path, t_end=0.0)
    with pytest.raises(br.ParameterError, match="unknown example"):
        write_examples(tmp_path, ("nope",))


def test_cli_examples(tmp_path, capsys):
    assert cli.main(["examples", "--out", str(tmp_path), "--only", "laws,localization", "--n", "800"]) == 0
    out = capsys.readouterr().out
    assert "laws: wrote" in out and "localization: wrote" in out and "slope" in out
    assert _is_png(tmp_path / "laws.png") and _is_png(tmp_path / "localization.png")


def test_cli_examples_bad_subset(tmp_path, capsys):
    assert cli.main(["examples", "--out", str(tmp_path), "--only", "bogus"]) == 2
    assert "unknown example" in capsys.readouterr().err
