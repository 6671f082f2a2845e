"""Benchmark cases: each names its workloads, its peers, a setup (not timed) and a timed run."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

import bearingrs as br
import peers
import workloads


@dataclass
class Case:
    kinds: tuple[str, ...]
    peers: tuple[str, ...]
    setup: Callable
    run: Callable
    bytes_per_agent: float  # rough peak memory per agent of the most memory-hungry impl

    def skip(self, impl: str, n: int, d: int, kind: str, budget_gb: float) -> str | None:
        need = self.bytes_per_agent * d * d * n / 1e9
        if need > budget_gb:
            return f"needs ~{need:.0f} GB, over the {budget_gb:.0f} GB budget"
        return None


def _timed(fn):
    start = time.perf_counter()
    value = fn()
    return time.perf_counter() - start, value


# --- assembly -------------------------------------------------------------------------------
def _setup_workload(impl, n, d, kind):
    p, e, undirected = workloads.workload(kind, n, d)
    return {"p": p, "e": peers.directed(e, undirected)}


def _run_laplacian(impl, s):
    if impl == "bearingrs":
        t, lb = _timed(lambda: br.Formation(s["p"], s["e"]).bearing_laplacian())
    else:
        t, lb = _timed(lambda: peers.bearing_laplacian(s["p"], s["e"]))
    return t, {"nnz": int(lb.nnz)}


def _run_rigidity(impl, s):
    if impl == "bearingrs":
        t, rb = _timed(lambda: br.Formation(s["p"], s["e"]).rigidity_matrix())
    else:
        t, rb = _timed(lambda: peers.rigidity_matrix(s["p"], s["e"]))
    return t, {"nnz": int(rb.nnz)}


CASES: dict[str, Case] = {
    "assembly_laplacian": Case(("knn4",), ("scipy-coo",), _setup_workload, _run_laplacian, 900.0),
    "assembly_rigidity": Case(("knn4",), ("scipy-coo",), _setup_workload, _run_rigidity, 1200.0),
}
