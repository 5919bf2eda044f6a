"""Explicit hybrid MPC (paper Sec. III-E): mp-QP tables per subsystem and mode sequence, Algorithm 1.

One *table* per subsystem (lon, lat, alt) and first mode (FF, PI) holds, for every admissible mode
sequence of mpc.py (first mode = the table's), the partition of that sequence's parametric QP into
critical regions Pi^r = {zeta : H^r zeta <= K^r} with the law u0 = F^r zeta + G^r (full U law kept) and
the full cost J_r = theta' Q_r theta + f_r' theta + g_r (parameter-only terms included).

Parameters. mpc.py's QP is affine in v = [x0; vec(mref)] (see parametric.py). The references mpc.py
builds lie on a low-dimensional affine manifold v = v_c + T theta (found by sampling mpc.py's own
reference functions over the envelope; theta are its coordinates). Each sequence's QP solution depends
on theta only through a few named linear functionals zeta = Z v (state, tracking error, reference
velocity, force, governed target offset; ``TableSpec.names``): the build checks that numerically (after
removing from f the part along the equality constraints' normals, which only shifts the cost by a
parameter-only term) and refuses otherwise. Regions and laws are in zeta; the cost's parameter-only part
Y_s is per sequence in theta: Q_r = Z_theta' Q^zeta_r Z_theta + Y_s (stored factored).

Lookup. ``table_traversal`` is Algorithm 1 as printed (every region in order, minimum cost, tie-break on
u' R_p u, previous input and an out-of-domain flag when no region holds the state). ``Table.evaluate``
gives the same answer through one hyperplane search tree per partition (search_tree.py) and a compiled
kernel (lookup_kernel.py) that tests the leaf's regions exactly and runs Algorithm 1's comparison.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from controllers.base import ControlInput, ControlOutput, Reference
from controllers.hybrid.automaton import Mode
from controllers.hybrid.controller import HybridOnline
from controllers.hybrid.lookup_kernel import STATUS_OFF_MANIFOLD, KernelTable, evaluate, pack, run
from controllers.hybrid.mpc import (
    DEFAULT_SOLVER,
    HybridMPC,
    HybridSpecs,
    MPCConfig,
    MPCReference,
    MPCSolution,
    SubsystemSpec,
    _SequenceQP,
    alt_reference,
    force_reference,
    lat_reference,
    lon_reference,
    theta_force_min,
)
from controllers.hybrid.mpqp import MPQP, CriticalRegion, solve_mpqp
from controllers.hybrid.parametric import RawQP, RefLayout, raw_qp
from controllers.hybrid.search_tree import LeafFilters, SearchTrees, build_search_trees
from controllers.model import VehicleModel

SUBSYSTEMS = ("lon", "lat", "alt")
TIE_TOL = 1e-9  # relative cost tie tolerance, the same as HybridMPC.solve
INSIDE_TOL = 1e-8  # region membership tolerance on H^r zeta <= K^r (unit rows, zeta units)
MANIFOLD_TOL = 1e-6  # max |v - v_c - T theta| (relative) for a reference to be on the table's manifold


# --------------------------------------------------------------------------------------------------
# operating envelope and named parameters


@dataclass(frozen=True)
class TableSpec:
    """Parameter set of one table: named zeta, box lo <= zeta <= hi, extra rows Az zeta <= bz."""

    subsystem: str
    mode: Mode
    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    Az: tuple[tuple[float, ...], ...] = ()
    bz: tuple[float, ...] = ()

    @property
    def key(self) -> str:
        """'lon/FF' etc."""
        return f"{self.subsystem}/{self.mode.value}"


def table_specs(model: VehicleModel, cfg: MPCConfig) -> list[TableSpec]:
    """The operating envelope of the shipped missions (dock_wall, press_wall, hover), per table.

    Position within [-1.6, 0] m of the wall (lon), tracking errors within 0.3 m (0.5 m in altitude),
    velocities within 0.6 m/s (1 m/s vertical), tilt within 0.3 rad, rates within 3 rad/s, reference
    velocities within 0.3 m/s (approach speed 0.25 m/s), forces over the admissible range. The
    governed terminal target p obeys |p - (x + N Ts xdot)| <= governor (rows below), as mpc.py makes it.
    """
    hor = model.N * model.Ts
    gv, ga = cfg.governor, cfg.governor_alt
    mg = model.m * model.g
    f_lo = -mg * (theta_force_min(model, cfg) - cfg.theta_margin)
    f_hi = mg * (cfg.theta_contact_max - cfg.theta_margin)
    out = []
    # lon FF: zeta = [x, xdot, theta, thetadot, ref_x - x, vx, F, p - x]
    rows_ff = ((0, -hor, 0, 0, 0, 0, 0, 1.0), (0, hor, 0, 0, 0, 0, 0, -1.0), (1.0, 0, 0, 0, 0, 0, 0, 1.0))
    out.append(
        TableSpec(
            "lon",
            Mode.FF,
            ("x", "xdot", "theta", "thetadot", "e_ref", "vx", "F", "e_p"),
            (-1.6, -0.6, -0.3, -3.0, -0.3, 0.0, f_lo, -0.3),
            (0.0, 0.6, 0.3, 3.0, 0.3, 0.3, f_hi, 0.3),
            rows_ff,
            (gv, gv, -cfg.x_ff_margin),
        )
    )
    # lon PI (x = xdot = 0 pinned): zeta = [theta, thetadot, ref_x, vx, F, p]
    out.append(
        TableSpec(
            "lon",
            Mode.PI,
            ("theta", "thetadot", "ref_x", "vx", "F", "p"),
            (-0.3, -3.0, -0.3, 0.0, f_lo, -gv),
            (0.1, 3.0, 0.1, 0.3, f_hi, -cfg.x_ff_margin),
        )
    )
    for m in (Mode.FF, Mode.PI):
        out.append(
            TableSpec(
                "lat",
                m,
                ("e_y", "ydot", "phi", "phidot", "vy", "e_p"),
                (-0.3, -0.6, -0.3, -3.0, -0.3, -0.3),
                (0.3, 0.6, 0.3, 3.0, 0.3, 0.3),
                ((0, -hor, 0, 0, 0, 1.0), (0, hor, 0, 0, 0, -1.0)),
                (gv, gv),
            )
        )
    for m in (Mode.FF, Mode.PI):
        out.append(
            TableSpec(
                "alt",
                m,
                ("e_z", "zdot", "vz", "e_p"),
                (-0.5, -1.0, -0.3, -0.4),
                (0.5, 1.0, 0.3, 0.4),
                ((0, -hor, 0, 1.0), (0, hor, 0, -1.0)),
                (ga, ga),
            )
        )
    return out


def zeta_matrix(ts: TableSpec, layout: RefLayout) -> np.ndarray:
    """Z with zeta = Z v, v = [x0; vec(mref)], for the names of ``ts``."""
    n = layout.n
    nv = n + layout.size

    def e(i: int) -> np.ndarray:
        r = np.zeros(nv)
        r[i] = 1.0
        return r

    y00 = n + layout.index_y(0, 0, 0)
    y01 = n + layout.index_y(0, 0, 1)
    p0 = n + layout.index_p(0)
    if ts.subsystem == "lon" and ts.mode is Mode.FF:
        F = n + layout.index_y(1, 0, 4)
        rows = [e(0), e(1), e(2), e(3), e(y00) - e(0), e(y01), e(F), e(p0) - e(0)]
    elif ts.subsystem == "lon":
        F = n + layout.index_y(1, 0, 4)
        rows = [e(2), e(3), e(y00), e(y01), e(F), e(p0)]
    elif ts.subsystem == "lat":
        rows = [e(0) - e(y00), e(1), e(2), e(3), e(y01), e(p0) - e(0)]
    else:
        rows = [e(0) - e(y00), e(1), e(y01), e(p0) - e(0)]
    return np.array(rows)


def sample_envelope(
    ts: TableSpec, model: VehicleModel, cfg: MPCConfig, N: int, rng: np.random.Generator
) -> tuple[np.ndarray, MPCReference]:
    """One random (x0, mref) of the table's envelope, the mref built by mpc.py's reference function."""
    lo, hi = np.array(ts.lo), np.array(ts.hi)
    u = rng.uniform(lo, hi)
    if ts.subsystem == "lon":
        if ts.mode is Mode.FF:
            x0 = u[:4].copy()
            ref = Reference(x=float(x0[0] + u[4]), y=0.0, z=0.0, vx=float(u[5]), force=_force(rng, u[6]))
        else:
            x0 = np.array([0.0, 0.0, u[0], u[1]])
            ref = Reference(x=float(u[2]), y=0.0, z=0.0, vx=float(u[3]), force=_force(rng, u[4]))
        return x0, lon_reference(model, cfg, ref, x0, N)
    if ts.subsystem == "lat":
        y = float(rng.uniform(-1.0, 1.0))
        x0 = np.array([y, u[1], u[2], u[3]])
        ref = Reference(x=0.0, y=y - float(u[0]), z=0.0, vy=float(u[4]))
        return x0, lat_reference(model, cfg, ref, x0, N)
    z = float(rng.uniform(-2.0, 0.0))
    x0 = np.array([z, u[1]])
    ref = Reference(x=0.0, y=0.0, z=z - float(u[0]), vz=float(u[2]))
    return x0, alt_reference(model, cfg, ref, x0, N)


def _force(rng: np.random.Generator, f: float) -> float | None:
    # the mission's force (clipped by mpc.py to the admissible range) or none (mpc.py's default)
    r = rng.random()
    return None if r < 0.1 else (f * 3.0 if r < 0.15 else f)


@dataclass(frozen=True)
class Manifold:
    """Affine hull v = v_c + T theta of the sampled raw parameters (T orthonormal columns)."""

    v_c: np.ndarray
    T: np.ndarray


def reference_manifold(
    ts: TableSpec, model: VehicleModel, cfg: MPCConfig, N: int, n_samples: int = 400, seed: int = 0
) -> Manifold:
    """Affine hull of [x0; vec(mref)] over ``n_samples`` envelope samples (rank at 1e-9 relative)."""
    rng = np.random.default_rng(seed)
    spec_n = 4 if ts.subsystem in ("lon", "lat") else 2
    ny = {"lon": 5, "lat": 4, "alt": 2}[ts.subsystem]
    layout = RefLayout(N, ny, spec_n)
    V = []
    for _ in range(n_samples):
        x0, mref = sample_envelope(ts, model, cfg, N, rng)
        V.append(np.concatenate([x0, layout.vec(mref)]))
    Vm = np.array(V)
    v_c = Vm.mean(axis=0)
    _, s, Wt = np.linalg.svd(Vm - v_c, full_matrices=False)
    r = int(np.sum(s > 1e-9 * s[0]))
    return Manifold(v_c, Wt[:r].T.copy())


# --------------------------------------------------------------------------------------------------
# reduction of one sequence's QP to zeta


@dataclass(frozen=True)
class ReducedQP:
    """The mp-QP in zeta plus the parameter-only cost in theta: J = J_qp(zeta) + theta'Y theta + y'theta + y0."""

    mpqp: MPQP
    Y: np.ndarray
    y: np.ndarray
    y0: float
    residual: float


def reduce_qp(raw: RawQP, man: Manifold, Zv: np.ndarray, ts: TableSpec) -> ReducedQP:
    """Express ``raw`` on the manifold and in zeta; raises ValueError when zeta does not suffice."""
    T, vc = man.T, man.v_c
    Ft = raw.Fv @ T
    ct = raw.Fv @ vc + raw.c
    St = raw.Sv @ T
    bt = raw.b + raw.Sv @ vc
    Y = T.T @ raw.Yv @ T
    y = T.T @ (2.0 * raw.Yv @ vc + raw.yv)
    y0 = float(vc @ raw.Yv @ vc + raw.yv @ vc + raw.y0)
    eq = np.asarray(raw.eq, dtype=bool)
    if np.any(eq):
        Aeq = raw.A[eq]
        Wf = np.linalg.solve(Aeq @ Aeq.T, Aeq)  # w = Wf f: the part of f along the equality normals
        Seq, beq = St[eq], bt[eq]
        Qx = Ft.T @ Wf.T @ Seq
        Y = Y + 0.5 * (Qx + Qx.T)
        y = y + Ft.T @ Wf.T @ beq + Seq.T @ Wf @ ct
        y0 = y0 + float(ct @ Wf.T @ beq)
        P = np.eye(raw.H.shape[0]) - Aeq.T @ Wf
        Ft, ct = P @ Ft, P @ ct
    Zt = Zv @ T
    zc = Zv @ vc
    Zpinv = np.linalg.pinv(Zt)
    if np.linalg.matrix_rank(Zt, tol=1e-9) < Zt.shape[0]:
        raise ValueError(f"{ts.key}: named parameters are not independent on the reference manifold")
    Gpt = raw.Gp @ T
    hpt = raw.hp - raw.Gp @ vc
    if raw.Gpe.shape[0] and np.max(np.abs(raw.Gpe @ T)) > 1e-9:
        raise ValueError(f"{ts.key}: parameter-only equality rows: the feasible set has no interior")
    X = np.vstack([Ft, St, Gpt])
    L = X @ Zpinv
    scale = max(1.0, float(np.max(np.abs(X))))
    resid = float(np.max(np.abs(X - L @ Zt), initial=0.0)) / scale
    if resid > 1e-8:
        raise ValueError(f"{ts.key}: the QP depends on more than {ts.names} (residual {resid:.2e})")
    nu = raw.H.shape[0]
    LF, LS, LG = L[:nu], L[nu : nu + St.shape[0]], L[nu + St.shape[0] :]
    Az = np.array(ts.Az, dtype=float).reshape(-1, len(ts.names))
    bz = np.array(ts.bz, dtype=float)
    Az = np.vstack([Az, LG])
    bz = np.concatenate([bz, hpt + LG @ zc])
    # rows that do not involve zeta (e.g. x <= 0 with x pinned at 0 in contact) hold or fail everywhere
    zero = np.linalg.norm(Az, axis=1) < 1e-12
    if np.any(bz[zero] < -1e-9):
        raise ValueError(f"{ts.key}: a parameter-only constraint fails on the whole envelope")
    Az, bz = Az[~zero], bz[~zero]
    p = MPQP(
        raw.H,
        LF,
        ct - LF @ zc,
        raw.A,
        bt - LS @ zc,
        LS,
        eq,
        np.array(ts.lo, float),
        np.array(ts.hi, float),
        Az,
        bz,
    )
    return ReducedQP(p, Y, y, y0, resid)


# --------------------------------------------------------------------------------------------------
# tables


@dataclass
class Partition:
    """Regions of one mode sequence (index into mpc.mode_sequences) with its parameter-only cost."""

    seq_index: int
    seq: tuple[Mode, ...]
    regions: list[CriticalRegion]
    Y: np.ndarray
    y: np.ndarray
    y0: float
    stats: dict[str, float] = field(default_factory=dict)


@dataclass
class Table:
    """All partitions of one (subsystem, first mode), flattened for lookup.

    Region r: rows Hc[ptr[r]:ptr[r+1]] zeta <= Kc[...]; U = FU[r] zeta + GU[r] (u0 = row 0; files keep row 0 only);
    J_r = zeta'Qz[r] zeta + fz[r]'zeta + gz[r] + theta'Y[s]theta + y[s]'theta + y0[s], s = part[r].
    """

    spec: TableSpec
    layout: RefLayout
    Zv: np.ndarray
    v_c: np.ndarray
    T: np.ndarray
    seq_index: np.ndarray  # per partition: index into mode_sequences
    Y: np.ndarray
    y: np.ndarray
    y0: np.ndarray
    part: np.ndarray  # per region: partition number
    ptr: np.ndarray
    Hc: np.ndarray
    Kc: np.ndarray
    FU: np.ndarray
    GU: np.ndarray
    Qz: np.ndarray
    fz: np.ndarray
    gz: np.ndarray
    u_max: float
    R_p: float
    complete: np.ndarray | None = None  # per partition: exploration finished (no hole found)
    trees: SearchTrees | None = None  # one search tree per partition (built with the table)
    filters: LeafFilters | None = None  # the trees' interval filters (tables.py's filter file)
    _kernel: KernelTable | None = None
    last_hits: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def n_regions(self) -> int:
        """Number of regions over all partitions."""
        return int(self.part.size)

    def parameters(self, x0: np.ndarray, mref: MPCReference) -> tuple[np.ndarray, np.ndarray] | None:
        """(zeta, theta) of a state and reference, or None when the reference is off the manifold."""
        v = np.concatenate([x0, mref.y_ref.ravel(), mref.u_ref.ravel(), mref.x_term.ravel(), mref.p])
        d = v - self.v_c
        th = self.T.T @ d
        # |d - T theta|^2 = |d|^2 - |theta|^2 (T orthonormal)
        if float(d @ d - th @ th) > (MANIFOLD_TOL * (1.0 + float(d @ d))) ** 2 + 1e-12:
            return None
        return self.Zv @ v, th

    def seq_costs(self, theta: np.ndarray) -> np.ndarray:
        """Parameter-only cost theta'Y_s theta + y_s'theta + y0_s per partition."""
        return np.einsum("i,sij,j->s", theta, self.Y, theta) + self.y @ theta + self.y0

    def region_cost(self, r: int, zeta: np.ndarray, seq_cost: float) -> float:
        """J_r = theta'Q_r theta + f_r'theta + g_r (factored: zeta part + the partition's theta part)."""
        return float(zeta @ self.Qz[r] @ zeta + self.fz[r] @ zeta + self.gz[r] + seq_cost)

    # --- lookups ---------------------------------------------------------------------------------------
    def index(self, workers: int = 1) -> SearchTrees:
        """The partitions' search trees (built here when the table has none)."""
        if self.trees is None:
            self.trees = build_search_trees(self.Hc, self.Kc, self.ptr, self.part, workers=workers)
            self.filters = None  # they belong to the trees they were computed for
            self._kernel = None
        return self.trees

    def kernel(self) -> KernelTable:
        """The table in the compiled kernel's layout (packed on first use)."""
        if self._kernel is None:
            self._kernel = pack(
                self.Zv, self.T, self.v_c, self.Hc, self.Kc, self.ptr, self.FU[:, 0], self.GU[:, 0],
                self.Qz, self.fz, self.gz, self.part, self.Y, self.y, self.y0, self.seq_index, self.index(),
                self.filters, self.u_max, self.R_p, (INSIDE_TOL, TIE_TOL, MANIFOLD_TOL),
            )  # fmt: skip
        return self._kernel

    def evaluate(self, v: np.ndarray, part: int, u_prev: float) -> tuple[float, int, int]:
        """Indexed Algorithm 1 from v = [x0; vec(mref)]: (u0, status, region), the same as
        ``table_traversal`` at this v's parameters. status: 1 a region holds the state, 0 none does
        (u0 = u_prev), STATUS_OFF_MANIFOLD the reference is not the table's. ``part``: the one
        partition to search, -1 for all. ``last_hits``: the regions holding the state (a view of the
        kernel's scratch, valid until the next lookup)."""
        k = self.kernel()
        u, status, r, nh, _ = run(k, v, part, u_prev)
        self.last_hits = k.hits[:nh]
        return u, status, r

    def evaluate_ref(
        self, x0: np.ndarray, mref: MPCReference, part: int, u_prev: float
    ) -> tuple[float, int, int, int]:
        """:meth:`evaluate` at (x0, mref) without building v (the controller's call): (u0, status,
        region, mode-sequence index or -1)."""
        k = self._kernel if self._kernel is not None else self.kernel()
        u, status, r, nh, si = evaluate(
            x0, mref.y_ref, mref.u_ref, mref.x_term, mref.p, part, u_prev, k.F, k.I, k.hits
        )
        self.last_hits = k.hits[:nh]
        return u, status, r, si


def _clip(u: float, u_max: float) -> float:
    return float(min(max(u, -u_max), u_max))


def table_traversal(
    table: Table, zeta: np.ndarray, theta: np.ndarray, u_prev: float, part_mask: np.ndarray | None = None
) -> tuple[float, bool, int]:
    """Algorithm 1 (extended sequential table traversal) as printed: every region in order.

    Returns (u0*, in_domain, region); in_domain False means no region contains the state and u0* is
    u_prev. Equality of costs is tested with the relative tolerance TIE_TOL (the online solver's).
    """
    J_min = math.inf
    u_opt = u_prev
    found = -1
    sc = table.seq_costs(theta)
    hits = []
    for r in range(table.n_regions):
        if part_mask is not None and not part_mask[table.part[r]]:
            continue
        a, b = table.ptr[r], table.ptr[r + 1]
        if np.all(table.Hc[a:b] @ zeta <= table.Kc[a:b] + INSIDE_TOL):
            hits.append(r)
            J_r = table.region_cost(r, zeta, float(sc[table.part[r]]))  # region cost
            u_r = float(table.FU[r, 0] @ zeta + table.GU[r, 0])  # region control input
            tie = TIE_TOL * (1.0 + abs(J_r))
            if J_r < J_min - tie:  # noqa: SIM114 - Algorithm 1's two branches, as printed
                J_min, u_opt, found = J_r, u_r, r
            elif abs(J_r - J_min) <= tie and u_r * table.R_p * u_r <= u_opt * table.R_p * u_opt:
                J_min, u_opt, found = J_r, u_r, r
    table.last_hits = np.array(hits, dtype=np.int64)
    if found < 0:
        return u_prev, False, -1
    return _clip(u_opt, table.u_max), True, found


# --------------------------------------------------------------------------------------------------
# building


def table_key_layout(spec: SubsystemSpec) -> RefLayout:
    """Reference layout of a subsystem spec."""
    return RefLayout(spec.N, spec.pwa.ny, spec.pwa.n)


def accurate_solve(raw: RawQP, v: np.ndarray) -> tuple[bool, float, np.ndarray]:
    """mpc.py's sequence QP at raw parameter v, rows normalised, daqp primal tolerance 1e-10.

    mpc.py's own solve passes rows of norm down to ~1e-2 with daqp's absolute primal tolerance 1e-6, so
    its optimum can be off by ~1e-4 in normalised constraint terms (~1e-3 rad in u0); this is the exact
    optimum the tables reproduce. Returns (feasible, full cost, U).
    """
    import daqp

    if raw.Gp.shape[0] and np.any(raw.Gp @ v > raw.hp + 1e-7):
        return False, math.inf, np.zeros(raw.H.shape[0])
    an = np.linalg.norm(raw.A, axis=1)
    A = raw.A / an[:, None]
    ub = (raw.b + raw.Sv @ v) / an
    lb = np.where(raw.eq, ub, -1e30)
    sense = np.where(raw.eq, 5, 0).astype(np.intc)
    f = raw.Fv @ v + raw.c
    U, _, flag, _ = daqp.solve(raw.H, f, A, ub, lb, sense, primal_tol=1e-10)
    if flag != 1:
        return False, math.inf, np.zeros(raw.H.shape[0])
    U = np.asarray(U, dtype=float)
    return True, float(0.5 * U @ raw.H @ U + f @ U + v @ raw.Yv @ v + raw.yv @ v + raw.y0), U


def validate_partition(
    qp: _SequenceQP,
    raw: RawQP,
    layout: RefLayout,
    man: Manifold,
    Zv: np.ndarray,
    red: ReducedQP,
    regions: list[CriticalRegion],
) -> tuple[list[CriticalRegion], dict[str, float]]:
    """Check every region's law and full cost at its Chebyshev centre against a fresh solve of mpc.py's QP.

    The centre's zeta is lifted to the manifold (least-norm theta), turned into (x0, mref) and solved
    (``accurate_solve`` on mpc.py's matrices). Disagreeing regions (|du0| > 1e-6 or relative cost error
    > 1e-6) are dropped. ``max_du_mpc`` is the largest |du0| against mpc.py's own (daqp default) solve.
    """
    Zt = Zv @ man.T
    zc = Zv @ man.v_c
    Zp = np.linalg.pinv(Zt)
    kept = []
    worst_u = 0.0
    worst_j = 0.0
    dropped = 0
    worst_mpc = 0.0
    n = layout.n
    for reg in regions:
        th = Zp @ (reg.centre - zc)
        v = man.v_c + man.T @ th
        x0, mref = v[:n], layout.unvec(v[n:])
        ok, cost, U = accurate_solve(raw, v)
        ok2, _, U2 = qp.solve(x0, mref)
        if ok and ok2:
            worst_mpc = max(worst_mpc, abs(float(U2[0]) - float(reg.Fu[0] @ reg.centre + reg.Gu[0])))
        u_tab = float(reg.Fu[0] @ reg.centre + reg.Gu[0])
        J_tab = float(
            reg.centre @ reg.Q @ reg.centre
            + reg.f @ reg.centre
            + reg.g
            + th @ red.Y @ th
            + red.y @ th
            + red.y0
        )
        du = abs(u_tab - float(U[0])) if ok else math.inf
        dj = abs(J_tab - cost) / (1.0 + abs(cost)) if ok else math.inf
        if du <= 1e-6 and dj <= 1e-6:
            kept.append(reg)
            worst_u = max(worst_u, du)
            worst_j = max(worst_j, dj)
        else:
            dropped += 1
    return kept, {
        "validated": float(len(regions)),
        "dropped": float(dropped),
        "max_du": worst_u,
        "max_dJ": worst_j,
        "max_du_mpc": worst_mpc,
    }


@dataclass(frozen=True)
class BuildOptions:
    """mp-QP exploration settings (see solve_mpqp)."""

    n_check: int = 2000
    max_rounds: int = 10
    max_regions: int = 60_000
    max_seconds: float = 600.0
    seed: int = 0


def build_partition(
    specs: HybridSpecs,
    ts: TableSpec,
    man: Manifold,
    seq_index: int,
    seq: tuple[Mode, ...],
    opts: BuildOptions,
) -> Partition:
    """mp-QP of one mode sequence over the table's envelope, validated against mpc.py."""
    spec: SubsystemSpec = getattr(specs, ts.subsystem)
    layout = table_key_layout(spec)
    qp = _SequenceQP(spec, seq, DEFAULT_SOLVER)
    raw = raw_qp(qp, layout)
    Zv = zeta_matrix(ts, layout)
    red = reduce_qp(raw, man, Zv, ts)
    sol = solve_mpqp(
        red.mpqp,
        seed=opts.seed + seq_index,
        n_check=opts.n_check,
        max_rounds=opts.max_rounds,
        max_regions=opts.max_regions,
        max_seconds=opts.max_seconds,
    )
    kept, vstats = validate_partition(qp, raw, layout, man, Zv, red, sol.regions)
    stats = {**sol.stats, **vstats, "reduction_residual": red.residual}
    return Partition(seq_index, seq, kept, red.Y, red.y, red.y0, stats)


def assemble_table(ts: TableSpec, spec: SubsystemSpec, man: Manifold, parts: Sequence[Partition]) -> Table:
    """Flatten partitions into a :class:`Table`."""
    layout = table_key_layout(spec)
    Zv = zeta_matrix(ts, layout)
    d = len(ts.names)
    N = spec.N
    part, ptr, Hs, Ks, FU, GU, Qz, fz, gz = [], [0], [], [], [], [], [], [], []
    for pi, p in enumerate(parts):
        for reg in p.regions:
            part.append(pi)
            Hs.append(reg.H)
            Ks.append(reg.K)
            ptr.append(ptr[-1] + reg.H.shape[0])
            FU.append(reg.Fu)
            GU.append(reg.Gu)
            Qz.append(reg.Q)
            fz.append(reg.f)
            gz.append(reg.g)
    dth = man.T.shape[1]
    return Table(
        spec=ts,
        layout=layout,
        Zv=Zv,
        v_c=man.v_c,
        T=man.T,
        seq_index=np.array([p.seq_index for p in parts], dtype=np.int64),
        Y=np.array([p.Y for p in parts]).reshape(len(parts), dth, dth),
        y=np.array([p.y for p in parts]).reshape(len(parts), dth),
        y0=np.array([p.y0 for p in parts], dtype=float),
        part=np.array(part, dtype=np.int64),
        ptr=np.array(ptr, dtype=np.int64),
        Hc=np.vstack(Hs) if Hs else np.zeros((0, d)),
        Kc=np.concatenate(Ks) if Ks else np.zeros(0),
        FU=np.array(FU).reshape(-1, N, d),
        GU=np.array(GU).reshape(-1, N),
        Qz=np.array(Qz).reshape(-1, d, d),
        fz=np.array(fz).reshape(-1, d),
        gz=np.array(gz, dtype=float),
        u_max=spec.u_max,
        R_p=float(spec.modes[ts.mode].R),
        complete=np.array([p.stats.get("complete", 1.0) > 0.5 for p in parts], dtype=bool),
    )


# --------------------------------------------------------------------------------------------------
# the explicit MPC of one subsystem and the controller


class ExplicitMPC:
    """Drop-in for :class:`HybridMPC` answering from the tables; the online solve as fallback.

    ``solve`` has HybridMPC's signature. Counters: ``n_out_of_domain`` (no region held the state, or its
    reference was off the table's manifold; the online MPC answered), ``n_partial_online`` (a partition
    the build left incomplete had no region at the state, so that one sequence was solved online),
    ``last_in_domain``.
    ``method`` 'indexed' (search trees and the compiled kernel) or 'sequential' (Algorithm 1 loop).
    """

    def __init__(self, online: HybridMPC, tables: dict[Mode, Table], method: str = "indexed") -> None:
        if method not in ("indexed", "sequential"):
            raise ValueError(f"unknown lookup method {method!r}")
        self.online = online
        self.spec = online.spec
        self.sequences = online.sequences
        self.tables = tables
        self.method = method
        self.u_prev = 0.0
        self.n_out_of_domain = 0
        self.n_partial_online = 0  # steps where a truncated partition's sequence was solved online
        self.last_in_domain = True
        self.last_region = -1
        self._parts: dict[tuple[Mode, int], int] = {}
        # partitions the build left incomplete (time cap), per table: checked on every lookup, so as lists
        self._open = {
            m: [] if t.complete is None else np.flatnonzero(~t.complete.astype(bool)).tolist()
            for m, t in tables.items()
        }
        for m, t in tables.items():
            for j, si in enumerate(t.seq_index):
                self._parts[(m, int(si))] = j
        # per table and partition, its regions' id range [lo, hi)
        self._ranges = {
            m: [
                (int(np.searchsorted(t.part, j)), int(np.searchsorted(t.part, j, side="right")))
                for j in range(t.seq_index.size)
            ]
            for m, t in tables.items()
        }

    def law(
        self, x0: np.ndarray, mode: Mode, ref: MPCReference, sequence_index: int | None = None
    ) -> tuple[float, bool, int, int]:
        """(u0, in_domain, sequence index, region) from the table of ``mode`` (u_prev when out of domain)."""
        t = self.tables.get(mode)
        if t is None:
            return self.u_prev, False, -1, -1
        part = -1
        if sequence_index is not None:
            part = self._parts.get((mode, sequence_index), -2)
            if part == -2:
                return self.u_prev, False, -1, -1
        si = -1
        if self.method == "indexed":
            u, status, r, si = t.evaluate_ref(x0, ref, part, self.u_prev)
            if status == STATUS_OFF_MANIFOLD:
                return self.u_prev, False, -1, -1
            ok = status == 1
            if ok and not self._open[mode]:
                return u, True, si, r
        else:
            par = t.parameters(x0, ref)
            if par is None:
                return self.u_prev, False, -1, -1
            mask = None
            if part >= 0:
                mask = np.zeros(t.seq_index.size, dtype=bool)
                mask[part] = True
            u, ok, r = table_traversal(t, par[0], par[1], self.u_prev, mask)
        open_parts = self._open[mode]
        if open_parts:
            # a truncated partition (build time cap) without a region here may still hold the optimum:
            # solve that one sequence online and compare full costs (same selection as HybridMPC.solve);
            # partitions are contiguous id ranges, so a hit h is in p when lo_p <= h < hi_p
            hits = t.last_hits.tolist()
            ranges = self._ranges[mode]
            missing = [
                p
                for p in open_parts
                if part in (-1, p) and not any(ranges[p][0] <= h < ranges[p][1] for h in hits)
            ]
            if missing:
                self.n_partial_online += 1
                zeta, theta = t.parameters(x0, ref)  # type: ignore[misc]  # on the manifold (checked above)
                best_J = t.region_cost(r, zeta, float(t.seq_costs(theta)[t.part[r]])) if ok else math.inf
                best_u = u
                for pj in missing:
                    si_j = int(t.seq_index[pj])
                    feas, cost, U = self.online._qps[si_j].solve(x0, ref)
                    tol = TIE_TOL * (1.0 + abs(cost))
                    if feas and (
                        cost < best_J - tol or (abs(cost - best_J) <= tol and abs(U[0]) < abs(best_u))
                    ):
                        best_J, best_u, ok, r, si_online = cost, _clip(float(U[0]), t.u_max), True, -1, si_j
                if r == -1 and ok:
                    return best_u, True, si_online, -1
        if self.method == "sequential":
            si = int(t.seq_index[t.part[r]]) if ok else -1
        return u, ok, si, r

    def solve(
        self, x0: np.ndarray, mode: Mode | str, ref: MPCReference, sequence_index: int | None = None
    ) -> MPCSolution:
        """As HybridMPC.solve; the table's answer when a region holds the state, else the online solve."""
        t0 = time.perf_counter()
        mode = Mode(mode)
        x0 = np.asarray(x0, dtype=float)
        finite = bool(np.all(np.isfinite(x0)))
        u, ok, si, r = self.law(x0, mode, ref, sequence_index) if finite else (self.u_prev, False, -1, -1)
        self.last_in_domain = ok
        self.last_region = r
        if not ok:
            self.n_out_of_domain += 1
            sol = self.online.solve(x0, mode, ref, sequence_index)
            if sol.feasible:
                self.u_prev = sol.u0
            return sol
        self.u_prev = u
        if r < 0:  # the optimum came from a truncated partition's online solve
            sol = self.online.solve(x0, mode, ref, si)
            sol.u0 = u
            return sol
        t = self.tables[mode]
        zeta, theta = t.parameters(x0, ref)  # type: ignore[misc]  # on the manifold: a region held it
        U = t.FU[r] @ zeta + t.GU[r]  # the shipped tables keep the first input only (U[0] = u0)
        qp = self.online._qps[si]
        cost = t.region_cost(r, zeta, float(t.seq_costs(theta)[t.part[r]]))
        return MPCSolution(
            u0=u,
            feasible=True,
            cost=cost,
            sequence_index=si,
            sequence=qp.seq,
            U=U,
            X=qp.predict(x0, U) if U.size == qp.N else np.full((qp.N + 1, qp.n), np.nan),
            solve_time=time.perf_counter() - t0,
            n_qp=0,
        )


class HybridExplicit(HybridOnline):
    """Explicit hybrid MPC controller (name "hybrid-explicit"): the shipped tables, online fallback.

    Loads ``controllers/data/hybrid_explicit_N<N>.npz.zst`` (or ``table_path``); refuses (TableError, one line
    naming the file and the mismatch) a table whose problem description or checksum does not match.
    Reports ``out_of_domain`` (1 when a subsystem fell back to the online solve this tick) and counters.
    """

    name = "hybrid-explicit"

    def __init__(
        self,
        model: VehicleModel | None = None,
        config: MPCConfig | None = None,
        table_path: str | None = None,
        method: str = "indexed",
    ) -> None:
        super().__init__(model, DEFAULT_SOLVER, config)
        from controllers.hybrid.tables import default_table_path, load_tables

        path = default_table_path(self.model.N) if table_path is None else table_path
        tables = load_tables(path, self.specs)
        self.table_path = str(path)
        self.online = {"lon": self.lon, "lat": self.lat, "alt": self.alt}
        self.explicit = {s: ExplicitMPC(self.online[s], tables[s], method) for s in SUBSYSTEMS}
        for by_mode in tables.values():
            for t in by_mode.values():
                # pack and compile (or load the cached kernel) now, not within the first tick's deadline
                t.evaluate(t.v_c, -1, 0.0)
        self.lon, self.lat, self.alt = self.explicit["lon"], self.explicit["lat"], self.explicit["alt"]  # type: ignore[assignment]

    def step(self, inp: ControlInput) -> ControlOutput:
        """HybridOnline's step with the table lookups; adds out-of-domain flags to the internals."""
        out = super().step(inp)
        flags = {s: not e.last_in_domain for s, e in self.explicit.items()}
        out.internals["out_of_domain"] = 1.0 if any(flags.values()) else 0.0
        for s, f in flags.items():
            out.internals[f"out_of_domain_{s}"] = 1.0 if f else 0.0
            out.internals[f"n_out_of_domain_{s}"] = float(self.explicit[s].n_out_of_domain)
            out.internals[f"n_partial_online_{s}"] = float(self.explicit[s].n_partial_online)
        out.internals["region_lon"] = float(self.explicit["lon"].last_region)
        out.internals["n_partial_online"] = float(sum(e.n_partial_online for e in self.explicit.values()))
        return out


SampleFn = Callable[[np.random.Generator], tuple[np.ndarray, MPCReference]]
__all__ = [
    "ExplicitMPC",
    "HybridExplicit",
    "Table",
    "TableSpec",
    "table_specs",
    "table_traversal",
    "force_reference",
]
