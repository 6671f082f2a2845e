"""The `Formation` class: a directed graph with agent positions, and everything the paper
computes from it. The numerics run in the Rust core (`bearingrs._core`)."""

from __future__ import annotations

import numbers
import warnings
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from . import _core
from ._validation import as_edges, as_option_name, as_optional_real, as_positions
from .analysis import AmbiguousRankWarning, Analysis

if TYPE_CHECKING:  # annotations of Formation.simulate / with_leaders / stability
    from .exact import ProgressArg
    from .leaders import LeaderFollower
    from .simulation import Trajectory

FormationError = _core.FormationError
ParameterError = _core.ParameterError


def _exact_rows(positions):
    """The positions as Fractions when the caller gave Fractions (and only rationals), else None:
    the exact coordinates that `analyze(exact=True)` and `stability(exact=True)` certify."""
    if isinstance(positions, np.ndarray) and positions.dtype != object:
        return None  # a numeric array holds no Fractions (and may be huge: do not iterate it)
    try:
        rows = [list(r) for r in positions]
    except TypeError:
        return None
    values = [v for r in rows for v in r]
    if any(isinstance(v, Fraction) for v in values) and all(
        isinstance(v, numbers.Rational) and not isinstance(v, bool) for v in values
    ):
        return [[Fraction(v) for v in r] for r in rows]
    return None


def _csr(parts) -> sp.csr_array:
    indptr, indices, data, shape = parts
    return sp.csr_array((data, indices, indptr), shape=shape)


def _raise_in_pair_numbering(p: np.ndarray, pairs: np.ndarray) -> None:
    """After the core refused an undirected formation (whose messages number the doubled edge
    list), raise the error in the caller's numbering of the pairs: the pairs as a directed list
    first (range, self-loop, duplicate, coincident endpoints), else the pair that repeats an
    earlier one reversed. Returns only if neither explains the refusal."""
    _core.CoreFormation(p, pairs, False)  # raises with the user's edge numbers
    key = np.sort(pairs, axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    repeats = np.nonzero(first[inverse.reshape(-1)] != np.arange(len(pairs)))[0]
    if repeats.size:
        k = int(repeats[0])
        a = int(first[inverse.reshape(-1)[k]])
        (i, j), (r, s) = pairs[a].tolist(), pairs[k].tolist()
        raise FormationError(
            f"edges {a} and {k} are ({i}, {j}) and ({r}, {s}): the same undirected pair listed "
            f"twice: duplicate pairs are rejected (Formation.undirected takes each pair once, meaning both directions)"
        )


def _rebuild_formation(positions, edges, undirected: bool) -> Formation:
    """Unpickling entry point of `Formation.__reduce__`."""
    return Formation.undirected(positions, edges) if undirected else Formation(positions, edges)


class Formation:
    """A formation G(p) in R^d (paper, Section II): n agents at `positions` (n, d), d >= 2, and
    directed `edges` (m, 2) of 0-based agent indices, (i, j) meaning agent i measures agent j.

    Input rules: coordinates must be finite; edges must be integer pairs within 0..n-1, with no
    self-loops, no duplicates (duplicates are rejected, not merged) and distinct endpoints (a
    zero-length edge has no bearing). An empty edge list or a disconnected graph is valid: such a
    formation is simply not infinitesimally rigid. Violations raise `FormationError` (a
    `ValueError`) naming the agent or edge. Integer or non-contiguous arrays are converted.

    >>> import bearingrs as br
    >>> square = [[-1, 1], [1, 1], [1, -1], [-1, -1]]
    >>> f = br.Formation(square, [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)])   # Fig. 4(a)
    >>> f.n, f.d, f.m
    (4, 2, 5)
    >>> f.is_infinitesimally_rigid(), f.is_persistent()
    (True, True)
    """

    __slots__ = ("_analysis", "_core", "_edges", "_positions", "_rational_positions", "_stability", "_undirected")

    def __init__(self, positions, edges, *, _undirected: bool = False):
        p = as_positions(positions)
        e = as_edges(edges)
        try:
            self._core = _core.CoreFormation(p, e, _undirected)
        except FormationError:
            if not _undirected:
                raise
            _raise_in_pair_numbering(p, e)
            raise
        self._undirected = _undirected
        self._positions = self._core.positions()
        self._positions.setflags(write=False)
        self._edges = self._core.edges()
        self._edges.setflags(write=False)
        self._rational_positions = _exact_rows(positions)
        self._analysis = None  # the last analyze() / stability() results, shown by _repr_html_
        self._stability = None

    @classmethod
    def undirected(cls, positions, edges) -> Formation:
        """Undirected formation: every listed pair (i, j) becomes the two directed edges (i, j)
        and (j, i) (paper, Section IV). List each pair once.

        >>> import bearingrs as br
        >>> g = br.Formation.undirected([[0, 0], [1, 0], [0, 1]], [(0, 1), (1, 2), (2, 0)])
        >>> g.m
        6
        """
        return cls(positions, edges, _undirected=True)

    # --- basic data -------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of agents."""
        return self._core.n

    @property
    def d(self) -> int:
        """Dimension of the space the agents live in."""
        return self._core.d

    @property
    def m(self) -> int:
        """Number of directed edges."""
        return self._core.m

    @property
    def positions(self) -> np.ndarray:
        """(n, d) read-only array p."""
        return self._positions

    @property
    def edges(self) -> np.ndarray:
        """(m, 2) read-only int64 array of directed edges (both directions for undirected)."""
        return self._edges

    @property
    def rational_positions(self) -> list[list[Fraction]] | None:
        """The exact coordinates when the formation was built from `fractions.Fraction` values
        (else None); used by the exact certificates."""
        return self._rational_positions

    @property
    def is_undirected(self) -> bool:
        """True if built with `Formation.undirected`."""
        return self._undirected

    def __repr__(self) -> str:
        kind = "undirected" if self._undirected else "directed"
        return f"Formation(n={self.n}, d={self.d}, m={self.m}, {kind})"

    def _repr_html_(self) -> str:
        """Jupyter: a drawing with n, d, m, and the verdicts once `analyze()` / `stability()` ran."""
        from .display import html

        return html(self)

    def plot(self, ax=None, **options):
        """Draws the formation (`bearingrs.plot.formation`; same options). Returns the Axes.

        >>> import matplotlib; matplotlib.use("Agg")
        >>> import bearingrs as br
        >>> br.examples.paper("fig4a").plot().get_title()
        '4 agents, 5 edges'
        """
        from .plot import formation

        return formation(self, ax, **options)

    # --- files ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-friendly dict in the format `bearingrs analyze` reads: `version`, `positions`,
        `edges` (each undirected pair once), `directed` (see `bearingrs.serialize`).

        >>> import bearingrs as br
        >>> br.Formation.undirected([[0, 0], [1, 0], [0, 1]], [(0, 1), (1, 2)]).to_dict()["edges"]
        [[0, 1], [1, 2]]
        """
        from .serialize import formation_to_dict

        return formation_to_dict(self)

    @classmethod
    def from_dict(cls, data) -> Formation:
        """Inverse of `to_dict` with strict keys: an unknown key raises `FormationError` with a
        "did you mean" hint, 1-based edges get a hint.

        >>> import bearingrs as br
        >>> try:
        ...     br.Formation.from_dict({"positions": [[0, 0], [1, 0]], "edges": [[0, 1]], "Directed": False})
        ... except br.FormationError as e:
        ...     print(e)
        formation: unknown key 'Directed' (did you mean 'directed'?); allowed keys: version, positions, edges, directed
        """
        from .serialize import formation_from_dict

        return formation_from_dict(data)

    def to_json(self, path):
        """Writes `to_dict()` as a JSON file (the CLI's format); returns the path."""
        from .serialize import save_json

        return save_json(self, path)

    @classmethod
    def from_json(cls, path) -> Formation:
        """Reads a formation JSON file (the CLI's format, strict keys)."""
        from .serialize import load_json

        return load_json(path)

    def __reduce__(self):
        # Pickle / copy.deepcopy (multiprocessing, joblib): rebuild from the validated data. The
        # exact coordinates are kept when the formation was built from Fractions; undirected
        # formations store each pair as (i, j), (j, i), so every other edge is the listed pair.
        positions = self._rational_positions if self._rational_positions is not None else self._positions.copy()
        if self._undirected:
            return (_rebuild_formation, (positions, self._edges[::2].copy(), True))
        return (_rebuild_formation, (positions, self._edges.copy(), False))

    def edge_vectors(self) -> np.ndarray:
        """e_ij = p_j - p_i per edge, (m, d)."""
        return self._core.edge_vectors()

    def edge_lengths(self) -> np.ndarray:
        """|e_ij| per edge, (m,)."""
        return self._core.edge_lengths()

    def bearings(self) -> np.ndarray:
        """g_ij = e_ij / |e_ij| per edge, (m, d) unit vectors."""
        return self._core.bearings()

    # --- matrices ---------------------------------------------------------------------------
    def incidence(self) -> sp.csr_array:
        """Incidence matrix H (m, n): -1 at the tail i, +1 at the head j, so e = (H ⊗ I_d) p."""
        return _csr(self._core.incidence())

    def rigidity_matrix(self) -> sp.csr_array:
        """Bearing rigidity matrix R_B = diag(P_{g_k} / |e_k|) (H ⊗ I_d), (dm, dn): the Jacobian of
        the bearing function (eq. (1), Lemma 1(a)).

        >>> import bearingrs as br
        >>> br.examples.paper("fig4a").rigidity_matrix().shape
        (10, 8)
        """
        return _csr(self._core.rigidity_matrix())

    def bearing_laplacian(self) -> sp.csr_array:
        """Directed bearing Laplacian L_B (dn, dn) of eq. (4): [L_B]_ii = sum_{j in N_i} P_{g_ij},
        [L_B]_ij = -P_{g_ij} for (i, j) in E; the control law is pdot = -L_B p (eq. (3)).

        >>> import bearingrs as br
        >>> L = br.examples.paper("fig4a").bearing_laplacian()
        >>> L.shape, bool(abs(L @ br.examples.paper("fig4a").positions.ravel()).max() < 1e-14)
        ((8, 8), True)
        """
        return _csr(self._core.bearing_laplacian())

    # --- configurations ---------------------------------------------------------------------
    def edge_bearing_errors(self, p) -> np.ndarray:
        """|P_{g*_ij} (p_i - p_j)| per edge for configuration p (n, d), g* this formation's
        bearings."""
        q = as_positions(p, "configuration")
        if q.shape != (self.n, self.d):
            raise FormationError(f"configuration must have shape {(self.n, self.d)}, got {q.shape}")
        return self._core.projected_edge_errors(q)

    def bearing_error(self, p) -> float:
        """Bearing error of configuration p: sum over edges of |P_{g*_ij} (p_i - p_j)| (the
        quantity plotted in Figs. 6(d) and 7(d)); zero iff p is bearing equivalent to this
        formation.

        >>> import bearingrs as br
        >>> f = br.examples.paper("fig4a")
        >>> f.bearing_error(2 * f.positions + 1.0) < 1e-14
        True
        """
        return float(np.sum(self.edge_bearing_errors(p)))

    def is_bearing_equivalent(self, p_other, rtol: float = 1e-9) -> bool:
        """Definition 1 via Theorem 1: p' is bearing equivalent to this formation iff
        R_B(p) p' = 0, i.e. P_{g_ij}(p'_j - p'_i) = 0 on every edge. Numerically: every edge's
        |P_{g_ij} e'_ij| <= rtol * max_k |e'_k| (a configuration with all edges of zero length is
        in Null(R_B) and counts as equivalent, as Theorem 1 says).

        >>> import bearingrs as br
        >>> f = br.examples.paper("fig1a")
        >>> f.is_bearing_equivalent(-f.positions)      # Fig. 1(b): opposite bearings
        True
        """
        q = as_positions(p_other, "p_other")
        errors = self.edge_bearing_errors(q)
        if not (0.0 < rtol < 1.0):
            raise ParameterError(f"rtol must be in (0, 1), got {rtol!r}")
        e = q[self.edges[:, 1]] - q[self.edges[:, 0]]
        scale = float(np.max(np.linalg.norm(e, axis=1))) if len(e) else 0.0
        return bool(np.all(errors <= rtol * scale))

    # --- analysis ---------------------------------------------------------------------------
    def analyze(
        self,
        rtol: float | None = None,
        method: str = "auto",
        exact: bool = False,
        *,
        stability: bool = False,
        window: float | None = None,
        ordering: str = "auto",
    ) -> Analysis:
        """Ranks of R_B and L_B with the verdicts of Theorem 2 (infinitesimal bearing rigidity)
        and Definition 3 (bearing persistence), as one `Analysis` whatever the path.

        `rtol` (default `bearingrs.DEFAULT_RTOL` = 1e-10) sets the cut rtol * sigma_max on the
        singular values of R_B and of L_B, on both paths. The result reports the evidence on both
        sides of the cut (`rigidity`, `laplacian`) and warns (`AmbiguousRankWarning`,
        `Analysis.ambiguous`, reason in `notes`) when a singular value is within a factor
        `window` (default 100) of it, or when the path could not resolve the cut.

        `method="dense"`: SVDs of R_B and L_B, each verified a posteriori (residuals of all
        singular triplets; a failed check is redone by another decomposition or reported as
        ambiguous), null-space bases returned. `"sparse"`: singular values counted by the inertia
        of sparse factorizations (`bearingrs.sparse`; no null-space bases). `"auto"` (default):
        the path predicted to be cheaper (dense SVD cost O((dn)^3) against the sparse
        factorizations' flop counts from their symbolic analysis), dense whenever the sparse
        counts cannot resolve `rtol` and the dense matrices fit `DENSE_ENTRY_LIMIT`.
        `result.method` says which path ran. `ordering` is the sparse path's fill-reducing
        ordering ("auto", "nested_dissection", "metis", "amd"). Bad options raise `ParameterError`.

        Undirected formations (every edge's reverse present): L_B is symmetric PSD with
        Null(L_B) = Null(R_B), so rank L_B = rank R_B and `persistent` is True by construction.

        `stability=True` attaches `Formation.stability()` (eigenvalues of L_B: only when asked).
        `exact=True` certifies the ranks over the rationals (`bearingrs.exact`, dn <= 48; the
        characteristic polynomial only with stability=True): the verdicts are then the certified
        ones, `certified` is True, and a disagreement with the floating-point ranks is noted.

        >>> import bearingrs as br
        >>> a = br.examples.paper("fig5a").analyze()
        >>> a.method, a.rigidity_rank, a.laplacian_rank, a.infinitesimally_rigid, a.persistent
        ('dense', 5, 4, True, False)
        >>> a.stability is None
        True
        """
        result = self._analyze(rtol, method, exact, stability, window, ordering)
        self._analysis = result
        return result

    def _analyze(self, rtol, method, exact, stability, window, ordering) -> Analysis:
        rtol, window = as_optional_real(rtol, "rtol"), as_optional_real(window, "window")
        method, ordering = as_option_name(method, "method"), as_option_name(ordering, "ordering")
        result = self._core.analyze(rtol, method, window, ordering, True, False)
        if exact:
            from .exact import certify_formation

            if stability:
                report = self.stability(exact=True)
                cert = report.certificate
            else:
                report = None
                cert = certify_formation(self, stability=False)
            return result.with_reports(
                stability=report,
                exact=cert,
                certified_verdicts=(bool(cert.infinitesimally_rigid), bool(cert.persistent)),
            )
        if result.ambiguous:
            warnings.warn("; ".join(result.notes), AmbiguousRankWarning, stacklevel=3)
        if stability:
            return result.with_reports(stability=self.stability())
        return result

    def stability(
        self,
        exact: bool = False,
        tol: float | None = None,
        *,
        positions=None,
        max_seconds: float | None = None,
        progress: ProgressArg = None,
    ) -> _core.StabilityReport:
        """Spectrum and stability of pdot = -L_B p: eigenvalues, minimum real part, multiplicity and
        semisimplicity of the zero eigenvalue, and a verdict (stable / unstable with the offending
        mode / undecided within the reported tolerance). Acyclic digraphs take the
        block-triangular shortcut. `exact=True` certifies the verdict over Q (coordinates:
        `positions` if given, exact values the caller vouches for; else `rational_positions` if
        kept; else the exact binary values of the floats), refused with `ResourceLimitError`
        when estimated to take more than `max_seconds` (default
        `bearingrs.exact.EXACT_MAX_SECONDS`), with a progress bar after a second
        (`progress=False`: none; a callable receives `(done, total)`). The keywords are those of
        `bearingrs.stability.stability`, which this calls. The paper's Sec. IV-C conjecture
        (spectrum in the closed right half-plane) is false in general: see `bearingrs.explore`.

        >>> import bearingrs as br
        >>> br.examples.paper("fig4a").stability().stable
        True
        >>> br.examples.paper("fig1a").stability(exact=True, max_seconds=60, progress=False).certified
        True
        """
        from .stability import stability

        self._stability = stability(
            self, exact=exact, tol=tol, positions=positions, max_seconds=max_seconds, progress=progress
        )
        return self._stability

    def is_infinitesimally_rigid(self, rtol: float | None = None) -> bool:
        """rank R_B = dn - d - 1 (Theorem 2), by `analyze(rtol)` (the cheaper path; warns when
        ambiguous). See `analyze` for the evidence."""
        return self.analyze(rtol).infinitesimally_rigid

    def is_persistent(self, rtol: float | None = None) -> bool:
        """Null(R_B) = Null(L_B) (Definition 3), by `analyze(rtol)`. See `analyze` for the
        evidence."""
        return bool(self.analyze(rtol).persistent)

    def proposition_1_violations(self, collinear_tol: float = 1e-9) -> list[int] | None:
        """Agents that violate Proposition 1's hypothesis (more than two outgoing edges, or two
        collinear ones: |g_1 x g_2| <= collinear_tol); None when d != 2 (the proposition is about
        R^2 only)."""
        return self._core.proposition_1_violations(float(collinear_tol))

    def satisfies_proposition_1(self, collinear_tol: float = 1e-9) -> bool:
        """Proposition 1's sufficient condition for persistence in R^2: each agent has at most two
        outgoing edges, and two outgoing edges of one agent are not collinear. False for d != 2.

        >>> import bearingrs as br
        >>> br.examples.paper("fig4a").satisfies_proposition_1(), br.examples.paper("fig5b").satisfies_proposition_1()
        (True, False)
        """
        violations = self.proposition_1_violations(collinear_tol)
        return violations is not None and not violations

    def final_formation(
        self,
        p0,
        *,
        rtol: float | None = None,
        semisimple_tol: float = _core.DEFAULT_SEMISIMPLE_TOL,
        real_part_rtol: float = _core.DEFAULT_REAL_PART_RTOL,
    ) -> _core.FinalFormation:
        """Predicted lim p(t) of the control law pdot = -L_B p (eq. (3)) from p0, without
        simulating: the oblique projection onto Null(L_B) along Range(L_B), when the zero
        eigenvalue is semisimple and the rest of the spectrum is in the open right half-plane;
        otherwise the result says which condition failed. See `bearingrs.final_formation`.

        >>> import bearingrs as br
        >>> f = br.examples.paper("fig4a")
        >>> r = f.final_formation(f.positions + [[0.3, 0], [0, 0], [0, 0.2], [0, 0]])
        >>> r.positions is not None and f.bearing_error(r.positions) < 1e-9
        True
        """
        from .simulation import final_formation

        return final_formation(self, p0, rtol=rtol, semisimple_tol=semisimple_tol, real_part_rtol=real_part_rtol)

    def simulate(
        self,
        p0,
        t_end: float,
        dt: float | None = None,
        *,
        method: str = "rk4",
        rtol: float = _core.DEFAULT_SIM_RTOL,
        atol: float | None = None,
        first_step: float | None = None,
        max_step: float | None = None,
        record_every: int | None = None,
        max_records: int | None = None,
        record_positions: bool = True,
        control_tol: float | None = None,
        progress: bool = False,
        chunk_seconds: float = 0.1,
        ordering: str = "auto",
        memory_limit: int | None = None,
        divergence_factor: float = _core.DEFAULT_DIVERGENCE_FACTOR,
        **law_options,
    ) -> Trajectory:
        """Integrates the control law (3) towards this formation's bearings from p0 (RK4 by
        default, or adaptive Dormand–Prince with ``method="rk45"``); at most 1000 records by
        default. See `bearingrs.simulate` for the options; `law_options` are its keywords
        `law`, `leaders`, `leader_positions`, `bearing_noise`, `seed`, `collision_distance`.

        >>> import bearingrs as br
        >>> f = br.examples.paper("fig4a")
        >>> traj = f.simulate(f.positions + 0.2, t_end=1.0)
        >>> traj.positions.shape[1:], bool(traj.t[0] == 0.0 and traj.t[-1] == 1.0)
        ((4, 2), True)
        """
        from .simulation import simulate

        return simulate(
            self,
            p0,
            t_end,
            dt,
            method=method,
            rtol=rtol,
            atol=atol,
            first_step=first_step,
            max_step=max_step,
            record_every=record_every,
            max_records=max_records,
            record_positions=record_positions,
            control_tol=control_tol,
            progress=progress,
            chunk_seconds=chunk_seconds,
            ordering=ordering,
            memory_limit=memory_limit,
            divergence_factor=divergence_factor,
            **law_options,
        )

    def with_leaders(
        self, leaders, *, rtol: float | None = None, method: str = "auto", window: float | None = None
    ) -> LeaderFollower:
        """This formation with `leaders` (agent indices) and the other agents as followers: the
        follower block L_ff of L_B, its coupling L_fl to the leaders, localizability (L_ff
        nonsingular), the target p_f* = -L_ff^{-1} L_fl p_l, the tracking lag and the follower
        stability; see `bearingrs.leaders`. `rtol` / `method` / `window` set the rank decision on
        L_ff as in `analyze`.

        >>> import bearingrs as br
        >>> lf = br.examples.paper("fig4a").with_leaders([2, 3])
        >>> lf.followers.tolist(), lf.localizable
        ([0, 1], True)
        """
        from .leaders import LeaderFollower

        return LeaderFollower(self, leaders, rtol=rtol, method=method, window=window)

    def generic_rigidity(self) -> _core.GenericRigidity:
        """Generic bearing rigidity of this formation's graph (positions ignored): the
        (d, d+1)-count pebble game on the (d-1)-fold multigraph; see `bearingrs.generic`.

        >>> import bearingrs as br
        >>> br.examples.paper("fig4b").generic_rigidity().rigid     # a 4-cycle in the plane
        False
        """
        from .generic import generic_rigidity

        return generic_rigidity(self.n, self.edges, self.d)

    # --- PyRigi (optional extra) -------------------------------------------------------------
    @classmethod
    def from_pyrigi(cls, framework, *, return_labels: bool = False):
        """An undirected formation from a `pyrigi.Framework`; see `bearingrs.interop_pyrigi`
        (in R^2 infinitesimal bearing and distance rigidity agree: a cross-check)."""
        from .interop_pyrigi import from_pyrigi

        return from_pyrigi(framework, return_labels=return_labels)

    def to_pyrigi(self, labels=None):
        """A `pyrigi.Framework` on this formation's pairs; see `bearingrs.interop_pyrigi`."""
        from .interop_pyrigi import to_pyrigi

        return to_pyrigi(self, labels)

    # --- networkx ---------------------------------------------------------------------------
    @classmethod
    def from_networkx(cls, graph, pos="pos", *, return_labels: bool = False):
        """Build from a networkx graph. `pos` is either the name of a node attribute holding each
        node's position, or a mapping node -> position (what `nx.circular_layout(G)` and the
        other layouts return, the `nx.draw` convention). Nodes are numbered in `graph.nodes`
        order. A `DiGraph` gives a directed formation, a `Graph` an undirected one. Edges are
        taken in the order of their "index" attribute when every edge has one (as
        `to_networkx` writes), so edge-indexed results line up after a round trip; otherwise in
        `graph.edges` order.

        Node labels: agent k is node ``list(graph.nodes)[k]``; with ``return_labels=True`` the
        result is ``(formation, labels)`` with that list, and ``to_networkx(labels=labels)``
        gives the nodes back their labels.

        >>> import networkx as nx, bearingrs as br
        >>> H = nx.Graph([("a", "b"), ("b", "c"), ("c", "a")])
        >>> f, labels = br.Formation.from_networkx(H, pos=nx.circular_layout(H), return_labels=True)
        >>> labels, sorted(f.to_networkx(labels=labels).nodes)
        (['a', 'b', 'c'], ['a', 'b', 'c'])
        >>> G = nx.DiGraph([(0, 1), (1, 2)]); nx.set_node_attributes(G, {0: (0, 0), 1: (1, 0), 2: (0, 1)}, "pos")
        >>> br.Formation.from_networkx(G).m
        2
        >>> C = nx.cycle_graph(4)
        >>> br.Formation.from_networkx(C, pos=nx.circular_layout(C)).m      # 4 pairs, both ways
        8
        """
        nodes = list(graph.nodes)
        index = {v: k for k, v in enumerate(nodes)}
        if isinstance(pos, str):
            missing = [v for v in nodes if pos not in graph.nodes[v]]
            if missing:
                raise FormationError(f"node {missing[0]!r} has no {pos!r} attribute")
            positions = [graph.nodes[v][pos] for v in nodes]
        else:
            try:
                missing = [v for v in nodes if v not in pos]
            except TypeError:
                raise FormationError(
                    f"pos must be a node attribute name or a mapping node -> position, got {type(pos).__name__}"
                ) from None
            if missing:
                raise FormationError(f"pos has no position for node {missing[0]!r}")
            positions = [pos[v] for v in nodes]
        edge_data = list(graph.edges(data=True))
        if edge_data and all("index" in data for _, _, data in edge_data):
            edge_data.sort(key=lambda e: e[2]["index"])
        # An undirected edge has no orientation in networkx; `to_networkx` records the listed one
        # as "tail" so that the pair comes back as it was listed.
        edges = [
            (index[v], index[u]) if data.get("tail", u) == v != u else (index[u], index[v]) for u, v, data in edge_data
        ]
        f = cls(positions, edges) if graph.is_directed() else cls.undirected(positions, edges)
        return (f, nodes) if return_labels else f

    def to_networkx(self, labels=None):
        """A networkx graph on nodes 0..n-1 (or ``labels[k]`` for agent k: a sequence of n
        distinct hashable labels, as `from_networkx(..., return_labels=True)` returns) with node
        attribute "pos" (a numpy array): a
        `Graph` for an undirected formation (one edge per pair), else a `DiGraph`. Each edge
        carries its row in `edges` as attribute "index" (for undirected ones: the row of the pair's
        listed direction, whose first agent is attribute "tail"), which `from_networkx` uses to
        restore the edge order and orientation.

        >>> import bearingrs as br
        >>> g = br.Formation.undirected([[0, 0], [1, 0], [0, 1]], [(0, 1), (1, 2), (2, 0)])
        >>> G = g.to_networkx(); type(G).__name__, G.number_of_edges()
        ('Graph', 3)
        >>> back = br.Formation.from_networkx(G)
        >>> back.is_undirected, bool((back.edges == g.edges).all())
        (True, True)
        """
        import networkx as nx

        if labels is None:
            names = list(range(self.n))
        else:
            try:
                names = list(labels)
                distinct = len(set(names)) == len(names)
            except TypeError:
                raise FormationError("labels must be a sequence of n distinct hashable node labels") from None
            if len(names) != self.n or not distinct:
                raise FormationError(
                    f"labels must be {self.n} distinct node labels, got {len(names)} (distinct: {distinct})"
                )
        graph = nx.Graph() if self._undirected else nx.DiGraph()
        for i in range(self.n):
            graph.add_node(names[i], pos=self.positions[i].copy())
        step = 2 if self._undirected else 1  # undirected pairs are stored as (i, j), (j, i)
        for k in range(0, self.m, step):
            i, j = (names[int(x)] for x in self.edges[k])
            if self._undirected:
                graph.add_edge(i, j, index=k, tail=i)
            else:
                graph.add_edge(i, j, index=k)
        return graph
