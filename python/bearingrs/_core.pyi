"""Type stub of the Rust extension module `bearingrs._core` (binding layer: rust/src/python)."""

from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str
DEFAULT_RTOL: float
AMBIGUITY_FACTOR: float
DENSE_ENTRY_LIMIT: int

class BearingrsError(ValueError): ...
class FormationError(BearingrsError): ...
class ParameterError(BearingrsError): ...
class ResourceLimitError(BearingrsError): ...
class NumericalError(BearingrsError): ...

_Index = npt.NDArray[np.int32] | npt.NDArray[np.int64]
_Csr = tuple[_Index, _Index, npt.NDArray[np.float64], tuple[int, int]]

class CoreFormation:
    def __init__(
        self, positions: npt.NDArray[np.float64], edges: npt.NDArray[np.int64], undirected: bool = False
    ) -> None: ...
    @property
    def n(self) -> int: ...
    @property
    def d(self) -> int: ...
    @property
    def m(self) -> int: ...
    def positions(self) -> npt.NDArray[np.float64]: ...
    def edges(self) -> npt.NDArray[np.int64]: ...
    def edge_vectors(self) -> npt.NDArray[np.float64]: ...
    def edge_lengths(self) -> npt.NDArray[np.float64]: ...
    def bearings(self) -> npt.NDArray[np.float64]: ...
    def incidence(self) -> _Csr: ...
    def rigidity_matrix(self) -> _Csr: ...
    def bearing_laplacian(self) -> _Csr: ...
    def projected_edge_errors(self, p: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]: ...
    def proposition_1_violations(self, collinear_tol: float) -> list[int] | None: ...
    def analyze(self, rtol: float | None = None) -> dict[str, Any]: ...

def stream_triad_bandwidth(length: int = 50_000_000, repetitions: int = 5) -> float: ...

MAX_DIMENSION: int
MAX_COORDINATE_BOUND: int

def is_generically_rigid(n: int, edges: npt.NDArray[np.int64], d: int) -> bool: ...
def generic_rigidity(n: int, edges: npt.NDArray[np.int64], d: int) -> dict[str, Any]: ...
def random_rank_mod_p(n: int, edges: npt.NDArray[np.int64], d: int, seed: int, bound: int) -> dict[str, Any]: ...

RK4_HALF_DISK_RADIUS: float
DP5_HALF_DISK_RADIUS: float
MIN_RTOL: float
DEFAULT_SIM_RTOL: float
DEFAULT_SEMISIMPLE_TOL: float
DEFAULT_REAL_PART_RTOL: float

class Simulator:
    def __init__(
        self,
        target: CoreFormation,
        p0: npt.NDArray[np.float64],
        t_end: float,
        dt: float | None = None,
        rtol: float = ...,
        record_every: int = 1,
        record_positions: bool = True,
        control_tol: float | None = None,
        ordering: str = "auto",
    ) -> None: ...
    def advance(self, max_steps: int, max_seconds: float | None = None) -> bool: ...
    def record_current(self) -> None: ...
    step: int
    total_steps: int
    time: float
    finished: bool
    stop_reason: str | None
    def step_info(self) -> dict[str, Any]: ...
    def state(self) -> npt.NDArray[np.float64]: ...
    def records(self) -> dict[str, Any]: ...

class AdaptiveSimulator:
    def __init__(
        self,
        target: CoreFormation,
        p0: npt.NDArray[np.float64],
        t_end: float,
        rtol: float,
        atol: float,
        first_step: float | None = None,
        max_step: float | None = None,
        record_every: int = 1,
        record_positions: bool = True,
        control_tol: float | None = None,
        ordering: str = "auto",
    ) -> None: ...
    def advance(self, max_steps: int, max_seconds: float | None = None) -> bool: ...
    def record_current(self) -> None: ...
    step: int
    time: float
    t_end: float
    finished: bool
    stop_reason: str | None
    def step_info(self) -> dict[str, Any]: ...
    def state(self) -> npt.NDArray[np.float64]: ...
    def records(self) -> dict[str, Any]: ...

def laplacian_bounds(target: CoreFormation) -> dict[str, float]: ...
def choose_rk4_step(target: CoreFormation, t_end: float, dt: float | None = None, rtol: float = ...) -> dict[str, Any]: ...
def apply_bearing_laplacian(target: CoreFormation, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]: ...
def final_formation(
    target: CoreFormation,
    p0: npt.NDArray[np.float64],
    rank_rtol: float = ...,
    semisimple_tol: float = ...,
    real_part_rtol: float = ...,
) -> dict[str, Any]: ...

SPARSE_DEFAULT_RTOL: float
SPARSE_DEFAULT_WINDOW: float
SPARSE_MIN_RTOL: float
CERTIFY_FRACTION: float

def analyze_sparse(
    formation: CoreFormation,
    rtol: float | None = None,
    window: float | None = None,
    persistence: bool = True,
    eigenvalue: bool = True,
    ordering: str = "auto",
) -> dict[str, Any]: ...
def symmetric_inertia(
    dim: int, rows: npt.NDArray[np.int64], cols: npt.NDArray[np.int64], vals: npt.NDArray[np.float64], shift: float
) -> dict[str, Any]: ...

EIGEN_MAX_DIM: int
DEFAULT_EIG_RTOL: float
EXACT_MAX_DIM: int
EXACT_MAX_COORD_BITS: int

def stability_report(formation: CoreFormation, rtol: float | None = None, rank_rtol: float | None = None) -> dict[str, Any]: ...
def exact_certificate(numerators: list[str], denominators: list[str], d: int, edges: list[int]) -> dict[str, Any]: ...
def explore_samples(
    n: int,
    d: int,
    seed: int,
    min_out: int,
    max_out: int,
    require_rigid: bool,
    require_persistent: bool,
    require_proposition_1: bool,
    coord_bound: int | None,
    keep: int,
    start: int,
    count: int,
    certify_worst: bool,
    eig_rtol: float | None = None,
    rank_rtol: float | None = None,
) -> dict[str, Any]: ...
