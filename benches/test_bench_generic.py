"""Speed of generic rigidity at n ~ 2000 in the plane (run: pytest benches/test_bench_generic.py).

Build with `maturin develop --release` first: the dev profile leaves the crate unoptimised.
Measured once (release build, shared 2-core project machine, mean): pebble game 0.10-0.18 s for
all three graphs; modular rank 0.08 s (random Laman), 0.02 s (triangulated grid), 1.4 s (uniform
random pairs, m = 3n: no banded column order exists, so the elimination fills in).
"""

import numpy as np
import pytest
from bearingrs.generic import generic_rigidity, random_rank_mod_p

N = 2000


def random_laman(n, seed=1):
    rng = np.random.default_rng(seed)
    edges = [(0, 1)]
    for v in range(2, n):
        a, b = rng.choice(v, size=2, replace=False)
        edges += [(v, int(a)), (v, int(b))]
    return np.array(edges)


def triangulated_grid(side):
    idx = np.arange(side * side).reshape(side, side)
    right = np.c_[idx[:, :-1].ravel(), idx[:, 1:].ravel()]
    down = np.c_[idx[:-1, :].ravel(), idx[1:, :].ravel()]
    diag = np.c_[idx[:-1, :-1].ravel(), idx[1:, 1:].ravel()]
    return np.vstack([right, down, diag])


def uniform_pairs(n, m, seed=2):
    rng = np.random.default_rng(seed)
    i = rng.integers(n, size=m)
    j = (i + 1 + rng.integers(n - 1, size=m)) % n
    return np.c_[i, j]


GRAPHS = {
    "random_laman": (N, random_laman(N)),
    "triangulated_grid": (45 * 45, triangulated_grid(45)),
    "uniform_m3n": (N, uniform_pairs(N, 3 * N)),
}


@pytest.mark.parametrize("name", list(GRAPHS))
def test_pebble_game(benchmark, name):
    n, edges = GRAPHS[name]
    g = benchmark(generic_rigidity, n, edges, 2)
    assert g["rank"] <= 2 * n - 3


@pytest.mark.parametrize("name", list(GRAPHS))
def test_modular_rank(benchmark, name):
    n, edges = GRAPHS[name]
    r = benchmark.pedantic(random_rank_mod_p, args=(n, edges, 2), kwargs={"seed": 3}, rounds=3)
    assert r["rank"] == generic_rigidity(n, edges, 2)["rank"]
