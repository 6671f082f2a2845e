"""bearingrs: bearing rigidity, bearing persistence and bearing-based formation control.

After S. Zhao and D. Zelazo, "Bearing-Based Formation Stabilization with Directed Interaction
Topologies", IEEE CDC 2015. The numerics run in a Rust core; `bearingrs.reference` is a pure
numpy implementation used as a test oracle.

>>> import bearingrs as br
>>> a = br.examples.paper("fig4a").analyze()
>>> a.infinitesimally_rigid, a.persistent
(True, True)
"""

from . import (
    _core,
    exact,
    examples,
    explore,
    generate,
    generic,
    maneuver,
    plot,
    reference,
    serialize,
    sparse,
    stability,
)
from ._core import (
    AMBIGUITY_FACTOR,
    DEFAULT_RTOL,
    BearingrsError,
    FormationError,
    NumericalError,
    ParameterError,
    ResourceLimitError,
)
from .analysis import AmbiguousRankWarning, Analysis, RankDecision
from .digraph_atlas import atlas, atlas_summary, plot_atlas_summary, read_atlas, write_atlas
from .exact import ExactCertificate
from .formation import Formation
from .generic import generic_rigidity, is_generically_rigid, random_rank_mod_p, rigid_components
from .leaders import LeaderFollower, LeaderStability
from .localization import Localization, localize
from .persistence import GenericPersistence, generic_persistence, is_generically_persistent
from .simulation import (
    FinalFormation,
    NoFinalFormationError,
    SimulationDiverged,
    SimulationInterrupted,
    Trajectory,
    final_formation,
    simulate,
)
from .sparse import analyze_sparse
from .stability import StabilityReport

__all__ = [
    "AMBIGUITY_FACTOR",
    "DEFAULT_RTOL",
    "AmbiguousRankWarning",
    "Analysis",
    "BearingrsError",
    "ParameterError",
    "ResourceLimitError",
    "Formation",
    "FormationError",
    "NumericalError",
    "RankDecision",
    "ExactCertificate",
    "FinalFormation",
    "NoFinalFormationError",
    "SimulationDiverged",
    "SimulationInterrupted",
    "StabilityReport",
    "Trajectory",
    "analyze_sparse",
    "exact",
    "examples",
    "explore",
    "generate",
    "final_formation",
    "maneuver",
    "plot",
    "simulate",
    "serialize",
    "sparse",
    "stability",
    "atlas",
    "atlas_summary",
    "plot_atlas_summary",
    "read_atlas",
    "write_atlas",
    "GenericPersistence",
    "generic_persistence",
    "is_generically_persistent",
    "generic",
    "generic_rigidity",
    "is_generically_rigid",
    "random_rank_mod_p",
    "rigid_components",
    "reference",
    "LeaderFollower",
    "LeaderStability",
    "Localization",
    "localize",
]
__version__: str = _core.__version__  # one place: Cargo.toml

from . import display as _display  # noqa: E402  (after the result classes exist)

_display.install()  # `_repr_html_` on the Rust result classes (Jupyter)
