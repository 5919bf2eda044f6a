"""Hybrid MPC (13) per subsystem, solved online: one QP per admissible mode sequence.

For a mode sequence (m_0, ..., m_{N-1}) the PWA prediction (6) is affine in U = [u_0..u_{N-1}], so the
problem is a condensed QP in U (N variables):

    J = sum_{k<N} (C x_k - y_ref,k)' Q_{m_k} (C x_k - y_ref,k) + R (u_k - u_ref,k)^2 + e_N' P e_N,
    e_N = x_N - x_ref,N (end-of-horizon reference; P the LQR cost of the last mode)
    s.t. PWA dynamics, |u_k| <= u_max, state constraints (8)-(10) for k = 1..N, guards (7) of m_k,
         logical rules (11)-(12) in PI (from step ``MPCConfig.rule_start``), terminal set (e_N, p) in
         T_set of m_{N-1}.

The sequence with the smallest FULL objective (parameter-only terms such as x_0' Q x_0 included: the
PI stage cost carries constants the FF stage does not) wins. Output-feedback form: the longitudinal
output is y = [x, xdot, theta, thetadot, F_x]; in PI its weight is on (F_x - F_ref)^2 and x is pinned at 0.

Sequences: docking FF^k PI^(N-k) (k = 0..N) and undocking PI^k FF^(N-k) (k = 1..N-1); only those whose
first mode is the current mode are admissible. Guards: FF steps x_k <= 0 (closure of x < 0); the PI
entry step x_k = 0 (equality) and |xdot_k| <= dx_min, then the docking reset (xdot := 0, see pwa.py);
later PI steps inherit x = xdot = 0 exactly from the PI flow, so they are not repeated (repeating them
makes the equality set rank deficient for an active-set solver).

Infeasible (no sequence feasible) or non-finite data: the fallback is the LQR law of the current mode,
saturated, with ``feasible=False``. Never an exception from :meth:`HybridMPC.solve`.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import daqp
import numpy as np

from controllers.base import Reference
from controllers.hybrid.automaton import Edge, Mode
from controllers.hybrid.pwa import PWASystem, pwa_system
from controllers.hybrid.terminal_set import TerminalSet, block_diag, lqr_terminal_set
from controllers.model import VehicleModel

if TYPE_CHECKING:
    import osqp

SOLVERS = ("daqp", "osqp")
DEFAULT_SOLVER = "daqp"  # measured faster (see bench.py and the report)
MODES = (Mode.FF, Mode.PI)
_MODE_INDEX = {Mode.FF: 0, Mode.PI: 1}
_INF = 1e30


@dataclass(frozen=True)
class MPCConfig:
    """Weights and limits of the three MPCs. Sources in comments; SI units, radians."""

    # lon/lat weights: DESIGN.md Sec. 8, Q = 10 diag(132, 18.5, 1.05, 0.2), R = 0.165 -- except r_lon.
    # r_lon = 300 (tuned on dock_wall): with R = 0.165 the docking plans (x = 0 exactly at the entry step,
    # |xdot| <= dx_min) are bang-bang at +-30 deg; the plant's rotor lag (12.5/25 ms, not in model (1))
    # makes them miss, and the pitch steps saturate rotors at 0 N, which lifts the vehicle 8 cm. In free
    # flight the heavier R only slows the position loop (the approach still tracks the 0.25 m/s ramp).
    q_lon: tuple[float, float, float, float] = (1320.0, 185.0, 10.5, 2.0)
    r_lon: float = 300.0
    q_lat: tuple[float, float, float, float] = (1320.0, 185.0, 10.5, 2.0)
    r_lat: float = 0.165
    # force weight in PI, 1/N^2 (our choice: 10 N^-2 = 407 rad^-2 on theta, 40x the FF pitch weight)
    q_force: float = 10.0
    # altitude (our choice): ~4 rad/s closed-loop bandwidth, 0.1 m error ~ 1 N of thrust deviation
    q_alt: tuple[float, float] = (100.0, 10.0)
    r_alt: float = 1.0
    # (8)-(10): |xdot|, |ydot|, |zdot| <= 1.5 m/s; |theta_r|,|phi_r| <= pi/4; |T_r| <= 5 N
    v_max: float = 1.5
    # DESIGN Sec. 8 tightens pi/4 to 30 deg; we tighten further to 0.2 rad (11.5 deg): the steepest
    # steady state needed is the 0.8 N press (theta_r = 0.115 rad), and a 0.2 rad step asks the rotors
    # for +-0.8 N about the 1.6 N hover share, so none saturates at 0 N (30 deg steps did).
    tilt_ref_max: float = 0.2
    rate_max: float = math.radians(360.0)  # DESIGN Sec. 8: |thetadot|, |phidot| <= 360 deg/s
    thrust_dev_max: float = 5.0
    # (11): F_x >= 0.2 N in contact; (12): |theta| <= pi/12 in contact (magnitude: tip-over either way)
    force_min: float = 0.2
    theta_contact_max: float = math.pi / 12
    force_default: float = 0.5  # N, force asked in contact when Reference.force is None (our choice)
    # first predicted step at which (11)-(12) bind. theta has relative degree 2 from theta_r: one sample
    # at the input bound moves theta by only ~0.05 rad, so right after docking (theta ~ 0) the rule
    # F_x >= 0.2 N cannot hold at k = 1 and every sequence that stays in contact would be infeasible
    # (leaving undocking as the only "feasible" plan). From k = 2 on it is reachable.
    rule_start: int = 2
    # terminal steady states kept strictly inside the constraints (Gilbert-Tan tightening)
    x_ff_margin: float = 0.01  # m: the FF terminal target is at least 1 cm off the surface
    theta_margin: float = 0.005  # rad: the PI terminal pitch is inside (11)-(12) by this much
    # reference governor of the terminal target (distance reachable in one horizon), m
    governor: float = 0.15
    governor_alt: float = 0.15


@dataclass(frozen=True)
class ModeSpec:
    """MPC data of one mode: output weight, input weight, state constraints, terminal ingredients.

    Steady state of the terminal target: x_s = S p, u_s = L p for the scalar reference parameter p.
    """

    Qy: np.ndarray
    R: float
    Hx: np.ndarray
    hx: np.ndarray
    terminal: TerminalSet
    S: np.ndarray
    L: np.ndarray
    Hr: np.ndarray  # logical rules (11)-(12), binding from step ``rule_start``
    hr: np.ndarray
    rule_start: int = 1


@dataclass(frozen=True)
class SubsystemSpec:
    """Everything the MPC of one subsystem needs."""

    name: str
    pwa: PWASystem
    modes: dict[Mode, ModeSpec]
    u_max: float
    N: int


@dataclass(frozen=True)
class MPCReference:
    """Per-mode references over the horizon, in the subsystem's output coordinates.

    y_ref[i, k] (mode i = 0 FF / 1 PI, step k), u_ref[i, k]; x_term[i] the state the terminal cost
    e_N' P e_N measures from (e_N = x_N - x_term, the end-of-horizon reference, which may lie outside the
    mode's domain, e.g. 5 cm behind the surface: the cost-to-go of staying in FF then stays large);
    p[i] the terminal-set parameter of mode i (the admissible, governed steady state x_s = S p).
    """

    y_ref: np.ndarray
    u_ref: np.ndarray
    x_term: np.ndarray
    p: np.ndarray


@dataclass
class MPCSolution:
    """Result of one MPC step. u0 is the input to apply (rad or N); X, U the prediction."""

    u0: float
    feasible: bool
    cost: float
    sequence_index: int
    sequence: tuple[Mode, ...]
    U: np.ndarray
    X: np.ndarray
    solve_time: float
    n_qp: int
    reason: str = ""


def mode_sequences(N: int) -> list[tuple[Mode, ...]]:
    """Docking FF^k PI^(N-k), k = 0..N, then undocking PI^k FF^(N-k), k = 1..N-1 (2N sequences)."""
    seqs = [tuple([Mode.FF] * k + [Mode.PI] * (N - k)) for k in range(N + 1)]
    seqs += [tuple([Mode.PI] * k + [Mode.FF] * (N - k)) for k in range(1, N)]
    return seqs


def all_sequences(N: int) -> list[tuple[Mode, ...]]:
    """All 2^N mode sequences (for the check that docking optima are FF^k PI^(N-k))."""
    return [tuple(s) for s in itertools.product(MODES, repeat=N)]


def is_docking_form(seq: Sequence[Mode]) -> bool:
    """True for FF^k PI^(N-k) (k = 0..N)."""
    k = 0
    while k < len(seq) and seq[k] is Mode.FF:
        k += 1
    return all(m is Mode.PI for m in seq[k:])


class _SequenceQP:
    """Condensed QP of one mode sequence: matrices built once, data updated per solve."""

    def __init__(self, spec: SubsystemSpec, seq: tuple[Mode, ...], solver: str) -> None:
        pwa, N = spec.pwa, spec.N
        n = pwa.n
        self.seq = seq
        self.midx = np.array([_MODE_INDEX[m] for m in seq])
        self.last = seq[-1]
        # prediction X = Sx x0 + Su U + sc, X stacked k = 0..N
        Sx = np.zeros(((N + 1) * n, n))
        Su = np.zeros(((N + 1) * n, N))
        sc = np.zeros((N + 1) * n)
        Sx[:n] = np.eye(n)
        for k, m in enumerate(seq):
            pm = pwa.modes[m]
            r0, r1 = k * n, (k + 1) * n
            Ak = pm.A @ pwa.resets[Edge.DOCK] if (k > 0 and m is Mode.PI and seq[k - 1] is Mode.FF) else pm.A
            Sx[r1 : r1 + n] = Ak @ Sx[r0:r1]
            Su[r1 : r1 + n] = Ak @ Su[r0:r1]
            Su[r1 : r1 + n, k] += pm.B[:, 0]
            sc[r1 : r1 + n] = Ak @ sc[r0:r1] + pm.f
        self.Sx, self.Su, self.sc = Sx, Su, sc
        # cost: Z = Wz X - zr, weights Qbar; terminal block e_N = x_N - S p
        blocks_w, blocks_q = [], []
        for m in seq:
            pm, ms = pwa.modes[m], spec.modes[m]
            if np.any(pm.D):
                raise ValueError("output feed-through D != 0 is not supported in the cost")
            blocks_w.append(pm.C)
            blocks_q.append(ms.Qy)
        term = spec.modes[self.last].terminal
        blocks_w.append(np.eye(n))
        blocks_q.append(term.P)
        Wz = block_diag(*blocks_w)
        self.Qbar = block_diag(*blocks_q)
        self.Rvec = np.array([spec.modes[m].R for m in seq])
        M = Wz @ Su
        self.E = Wz @ Sx
        self.z0 = Wz @ sc
        self.H = 2.0 * (M.T @ self.Qbar @ M + np.diag(self.Rvec))
        self.H = 0.5 * (self.H + self.H.T)
        self.MtQ2 = 2.0 * M.T @ self.Qbar
        # constraints: Hbig X <= hbig + Pbig p (rows), equality flags
        rows_h, rows_b, rows_p, eq = [], [], [], []
        zero_p = np.zeros(2)

        def add(
            Hk: np.ndarray, hk: np.ndarray, k: int, is_eq: bool = False, Pk: np.ndarray | None = None
        ) -> None:
            for i in range(Hk.shape[0]):
                row = np.zeros((N + 1) * n)
                row[k * n : (k + 1) * n] = Hk[i]
                rows_h.append(row)
                rows_b.append(hk[i])
                rows_p.append(zero_p if Pk is None else Pk[i])
                eq.append(is_eq)

        for k in range(1, N):
            m = seq[k]
            ms, pm = spec.modes[m], pwa.modes[m]
            add(ms.Hx, ms.hx, k)
            if k >= ms.rule_start:
                add(ms.Hr, ms.hr, k)
            if m is Mode.FF or seq[k - 1] is Mode.FF:
                if m is Mode.PI:
                    Heq, heq, Hin, hin = _split_equalities(pm.H, pm.K)
                    add(Heq, heq, k, is_eq=True)
                    add(Hin, hin, k)
                else:
                    add(pm.H, pm.K, k)
            # J (input part of the guard) is zero for every mode of these automata
        # terminal: H_e x_N <= h + (H_e S - H_p) p_last
        Pk = np.zeros((term.h.shape[0], 2))
        Pk[:, _MODE_INDEX[self.last]] = term.H_e @ spec.modes[self.last].S[:, 0] - term.H_p[:, 0]
        add(term.H_e, term.h, N, Pk=Pk)
        Hbig = np.array(rows_h)
        hbig = np.array(rows_b)
        Pbig = np.array(rows_p)
        eqa = np.array(eq, dtype=bool)
        A = Hbig @ Su
        nz = np.abs(A).max(axis=1) > 1e-10
        # parameter-only rows (no dependence on U) are checked directly, not passed to the solver
        self.c_Gx, self.c_g0, self.c_P, self.c_eq = (
            (Hbig @ Sx)[~nz],
            (hbig - Hbig @ sc)[~nz],
            Pbig[~nz],
            eqa[~nz],
        )
        self.A = A[nz]
        # daqp gets the rows scaled to unit norm: guard rows have |A_i| ~ 3e-5, and unscaled they made its
        # solution miss the optimum by up to 0.03 rad on 1 % of states (same feasible set, same optimum)
        self._row_scale = 1.0 / np.linalg.norm(self.A, axis=1)
        self._A_unit = self.A * self._row_scale[:, None]
        self.Gx = (Hbig @ Sx)[nz]
        self.g0 = (hbig - Hbig @ sc)[nz]
        self.Pg = Pbig[nz]
        self.eq = eqa[nz]
        self.u_max = spec.u_max
        self.N = N
        self.n = n
        self.solver = solver
        self.sense = np.concatenate([np.zeros(N, dtype=np.intc), np.where(self.eq, 5, 0).astype(np.intc)])
        self._osqp: osqp.OSQP | None = None
        if solver == "osqp":
            import osqp  # with scipy.sparse and jinja2 ~1 s of import: only for the solver that needs it
            import scipy.sparse as sp

            self._osqp = osqp.OSQP()
            Aall = sp.csc_matrix(np.vstack([np.eye(N), self.A]))
            lo, up = self._bounds(np.zeros(self.A.shape[0]), -np.inf)
            self._osqp.setup(
                sp.csc_matrix(np.triu(self.H)),
                np.zeros(N),
                Aall,
                lo,
                up,
                verbose=False,
                polishing=False,
                eps_abs=1e-7,
                eps_rel=1e-7,
                max_iter=20000,
            )

    def _bounds(self, rhs: np.ndarray, neg_inf: float) -> tuple[np.ndarray, np.ndarray]:
        up = np.concatenate([np.full(self.N, self.u_max), rhs])
        lo = np.concatenate([np.full(self.N, -self.u_max), np.where(self.eq, rhs, neg_inf)])
        return lo, up

    def solve(self, x0: np.ndarray, ref: MPCReference) -> tuple[bool, float, np.ndarray]:
        """Solve for U; returns (feasible, full cost, U)."""
        pvec = ref.p
        # parameter-only constraint rows
        if self.c_g0.size:
            crhs = self.c_g0 + self.c_P @ pvec - self.c_Gx @ x0
            bad = np.where(self.c_eq, np.abs(crhs) > 1e-7, crhs < -1e-7)
            if np.any(bad):
                return False, math.inf, np.zeros(self.N)
        zr = np.concatenate(
            [ref.y_ref[self.midx, np.arange(self.N)].ravel(), ref.x_term[_MODE_INDEX[self.last]]]
        )
        ur = ref.u_ref[self.midx, np.arange(self.N)]
        r = self.E @ x0 + self.z0 - zr
        f = self.MtQ2 @ r - 2.0 * self.Rvec * ur
        const = float(r @ self.Qbar @ r + ur @ (self.Rvec * ur))
        rhs = self.g0 + self.Pg @ pvec - self.Gx @ x0
        if self.solver == "daqp":
            lo, up = self._bounds(rhs * self._row_scale, -_INF)
            U, _, flag, _ = daqp.solve(self.H, f, self._A_unit, up, lo, self.sense)
            if flag != 1:
                return False, math.inf, np.zeros(self.N)
            U = np.asarray(U, dtype=float)
        else:
            assert self._osqp is not None
            lo, up = self._bounds(rhs, -np.inf)
            self._osqp.update(q=f, l=lo, u=up)
            res = self._osqp.solve(raise_error=False)
            if res.info.status_val != 1 or res.x is None:
                return False, math.inf, np.zeros(self.N)
            U = np.asarray(res.x, dtype=float)
            # ADMM leaves small violations; accept only within a tight tolerance
            viol = max(
                float(np.max(np.abs(U)) - self.u_max),
                float(np.max(self.A @ U - rhs, initial=-np.inf)),
            )
            if viol > 1e-5:
                return False, math.inf, np.zeros(self.N)
        cost = float(0.5 * U @ self.H @ U + f @ U + const)
        return True, cost, U

    def predict(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Predicted states, shape (N+1, n)."""
        return (self.Sx @ x0 + self.Su @ U + self.sc).reshape(self.N + 1, self.n)


def _split_equalities(H: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split H x <= K into equalities (row pairs (h, k), (-h, -k), one row kept) and the other rows."""
    n = H.shape[1]
    used = np.zeros(len(K), dtype=bool)
    Hs, Ks = [], []
    for i in range(len(K)):
        if used[i]:
            continue
        for j in range(i + 1, len(K)):
            if not used[j] and np.allclose(H[i], -H[j]) and np.isclose(K[i], -K[j]):
                used[i] = used[j] = True
                Hs.append(H[i])
                Ks.append(K[i])
                break
    return np.array(Hs).reshape(-1, n), np.array(Ks), H[~used], K[~used]


class HybridMPC:
    """Online hybrid MPC (13) of one subsystem.

    ``solve`` enumerates the admissible sequences (first mode = current mode), one QP each, and returns
    the minimum-full-cost solution, or the saturated LQR fallback of the current mode (feasible=False).
    Counters ``n_fallback`` and ``n_nonfinite`` count fallbacks and non-finite inputs.
    """

    def __init__(
        self,
        spec: SubsystemSpec,
        solver: str = DEFAULT_SOLVER,
        sequences: Sequence[tuple[Mode, ...]] | None = None,
    ) -> None:
        if solver not in SOLVERS:
            raise ValueError(f"unknown solver {solver!r}; expected one of {SOLVERS}")
        self.spec = spec
        self.solver = solver
        self.sequences = list(mode_sequences(spec.N) if sequences is None else sequences)
        for s in self.sequences:
            if len(s) != spec.N:
                raise ValueError(f"sequence {s} has length {len(s)} != N = {spec.N}")
        self._qps = [_SequenceQP(spec, tuple(Mode(m) for m in s), solver) for s in self.sequences]
        self.n_fallback = 0
        self.n_nonfinite = 0

    def fallback(self, x0: np.ndarray, mode: Mode, ref: MPCReference) -> float:
        """Saturated LQR law of ``mode`` towards its terminal steady state.

        Non-finite state entries read as zero error; a non-finite target gives u = 0 (level / hover).
        """
        ms = self.spec.modes[mode]
        p = float(ref.p[_MODE_INDEX[mode]])
        if not math.isfinite(p):
            return 0.0  # no usable target: level attitude / hover thrust
        e = np.asarray(x0, dtype=float) - ms.S[:, 0] * p
        e = np.where(np.isfinite(e), e, 0.0)
        if mode is Mode.PI and self.spec.name == "lon":
            e[:2] = 0.0  # x, xdot pinned in contact
        u = float(ms.L[0, 0] * p - ms.terminal.K[0] @ e)
        return float(np.clip(u, -self.spec.u_max, self.spec.u_max))

    def solve(
        self, x0: np.ndarray, mode: Mode | str, ref: MPCReference, sequence_index: int | None = None
    ) -> MPCSolution:
        """Optimal first input from state x0 in ``mode``; restrict to one sequence if sequence_index given."""
        t0 = time.perf_counter()
        mode = Mode(mode)
        x0 = np.asarray(x0, dtype=float)
        N = self.spec.N
        finite = bool(
            np.all(np.isfinite(x0)) and np.all(np.isfinite(ref.y_ref)) and np.all(np.isfinite(ref.u_ref))
        ) and bool(np.all(np.isfinite(ref.p)) and np.all(np.isfinite(ref.x_term)))
        best: tuple[float, int, np.ndarray] | None = None
        n_qp = 0
        if finite:
            cands = range(len(self._qps)) if sequence_index is None else [sequence_index]
            for i in cands:
                qp = self._qps[i]
                if qp.seq[0] is not mode:
                    continue
                n_qp += 1
                ok, cost, U = qp.solve(x0, ref)
                if not ok:
                    continue
                if best is None or cost < best[0] - 1e-9 * (1.0 + abs(cost)):
                    best = (cost, i, U)
                elif abs(cost - best[0]) <= 1e-9 * (1.0 + abs(cost)) and abs(U[0]) < abs(best[2][0]):
                    best = (cost, i, U)  # Algorithm 1 tie-break: smaller input
        else:
            self.n_nonfinite += 1
        if best is None:
            self.n_fallback += 1
            u = self.fallback(x0, mode, ref)
            return MPCSolution(
                u0=u,
                feasible=False,
                cost=math.inf,
                sequence_index=-1,
                sequence=(mode,) * N,
                U=np.full(N, u),
                X=np.full((N + 1, self.spec.pwa.n), np.nan),
                solve_time=time.perf_counter() - t0,
                n_qp=n_qp,
                reason="non-finite input" if not finite else "no feasible mode sequence",
            )
        cost, i, U = best
        qp = self._qps[i]
        return MPCSolution(
            u0=float(np.clip(U[0], -self.spec.u_max, self.spec.u_max)),
            feasible=True,
            cost=cost,
            sequence_index=i,
            sequence=qp.seq,
            U=U,
            X=qp.predict(x0, U),
            solve_time=time.perf_counter() - t0,
            n_qp=n_qp,
        )


# --------------------------------------------------------------------------------------------------
# subsystem specifications


@dataclass(frozen=True)
class HybridSpecs:
    """The three subsystem specs built from one model and config."""

    lon: SubsystemSpec
    lat: SubsystemSpec
    alt: SubsystemSpec
    model: VehicleModel = field(default_factory=VehicleModel)
    config: MPCConfig = field(default_factory=MPCConfig)


def theta_force_min(model: VehicleModel, cfg: MPCConfig) -> float:
    """Pitch bound of rule (11): F_x = -m g theta >= F_min  <=>  theta <= -F_min/(m g), rad."""
    return -cfg.force_min / (model.m * model.g)


def contact_stiffness(model: VehicleModel) -> float:
    """l_E m g / I: the contact-moment term added to the theta column of the thetaddot row (PI), 1/s^2."""
    return model.l_E * model.m * model.g / model.pitch_inertia


def lon_spec(model: VehicleModel, cfg: MPCConfig, N: int | None = None) -> SubsystemSpec:
    """Longitudinal spec: constraints (8), |thetadot| bound, x <= 0 (FF), rules (11)-(12) (PI)."""
    N = model.N if N is None else N
    pwa = pwa_system("lon", model)
    b, _, c = model.attitude("pitch")
    mg = model.m * model.g
    q = cfg.q_lon
    R = np.array([[cfg.r_lon]])
    u_max = min(math.pi / 4, cfg.tilt_ref_max)
    # FF: |xdot| <= v_max, |thetadot| <= rate_max; the guard x <= 0 enters the terminal set as well
    Hff = np.array([[0, 1.0, 0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0], [0, 0, 0, -1.0]])
    hff = np.array([cfg.v_max, cfg.v_max, cfg.rate_max, cfg.rate_max])
    Qff = np.diag([q[0], q[1], q[2], q[3], 0.0])
    ff = pwa.modes[Mode.FF]
    S_ff = np.array([[1.0], [0.0], [0.0], [0.0]])
    term_ff = lqr_terminal_set(
        ff.A,
        ff.B,
        np.diag(q),
        R,
        np.vstack([Hff, [[1.0, 0, 0, 0]]]),
        np.concatenate([hff, [0.0]]),
        u_max,
        S=S_ff,
        L=np.zeros((1, 1)),
        Hp=np.array([[1.0], [-1.0]]),
        hp=np.array([-cfg.x_ff_margin, 1e3]),
    )
    # PI: rules (11) theta <= theta_Fmin, (12) |theta| <= pi/12, plus |thetadot| <= rate_max
    th_f = theta_force_min(model, cfg)
    Hrule = np.array([[0, 0, 1.0, 0], [0, 0, -1.0, 0]])
    hrule = np.array([min(th_f, cfg.theta_contact_max), cfg.theta_contact_max])
    Hrate = np.array([[0, 0, 0, 1.0], [0, 0, 0, -1.0]])
    hrate = np.array([cfg.rate_max, cfg.rate_max])
    Hpi = np.vstack([Hrule, Hrate])
    hpi = np.concatenate([hrule, hrate])
    Qpi = np.diag([q[0], q[1], q[2], q[3], cfg.q_force])
    pi = pwa.modes[Mode.PI]
    T = np.array([[0, 0, 1.0, 0], [0, 0, 0, 1.0]])  # PI: x = xdot = 0, only (theta, thetadot) move
    L_pi = np.array([[(b - contact_stiffness(model)) / c]])  # u_s = theta_s (b - l_E m g/I)/c
    Q_red = np.diag([q[2] + cfg.q_force * mg**2, q[3]])
    red = lqr_terminal_set(
        T @ pi.A @ T.T,
        T @ pi.B,
        Q_red,
        R,
        Hpi[:, 2:],
        hpi,
        u_max,
        S=np.array([[1.0], [0.0]]),
        L=L_pi,
        Hp=np.array([[1.0], [-1.0]]),
        hp=np.array([hpi[0] - cfg.theta_margin, cfg.theta_contact_max - cfg.theta_margin]),
    )
    term_pi = TerminalSet(K=red.K @ T, P=T.T @ red.P @ T, H_e=red.H_e @ T, H_p=red.H_p, h=red.h)
    none = (np.zeros((0, 4)), np.zeros(0))
    modes = {
        Mode.FF: ModeSpec(Qff, cfg.r_lon, Hff, hff, term_ff, S_ff, np.zeros((1, 1)), *none),
        Mode.PI: ModeSpec(
            Qpi,
            cfg.r_lon,
            Hrate,
            hrate,
            term_pi,
            np.array([[0.0], [0.0], [1.0], [0.0]]),
            L_pi,
            Hrule,
            hrule,
            cfg.rule_start,
        ),
    }
    return SubsystemSpec("lon", pwa, modes, u_max, N)


def lat_spec(model: VehicleModel, cfg: MPCConfig, N: int | None = None) -> SubsystemSpec:
    """Lateral spec: constraints (9) and |phidot| bound in both modes (friction differs in PI)."""
    N = model.N if N is None else N
    pwa = pwa_system("lat", model)
    u_max = min(math.pi / 4, cfg.tilt_ref_max)
    Hx = np.array([[0, 1.0, 0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0], [0, 0, 0, -1.0]])
    hx = np.array([cfg.v_max, cfg.v_max, cfg.rate_max, cfg.rate_max])
    S = np.array([[1.0], [0.0], [0.0], [0.0]])
    modes = {}
    for m in MODES:
        pm = pwa.modes[m]
        t = lqr_terminal_set(pm.A, pm.B, np.diag(cfg.q_lat), np.array([[cfg.r_lat]]), Hx, hx, u_max)
        term = TerminalSet(t.K, t.P, t.H_e, np.zeros((t.h.shape[0], 1)), t.h)
        modes[m] = ModeSpec(
            np.diag(cfg.q_lat), cfg.r_lat, Hx, hx, term, S, np.zeros((1, 1)), np.zeros((0, 4)), np.zeros(0)
        )
    return SubsystemSpec("lat", pwa, modes, u_max, N)


def alt_spec(model: VehicleModel, cfg: MPCConfig, N: int | None = None) -> SubsystemSpec:
    """Altitude spec: constraints (10) in both modes (friction differs in PI)."""
    N = model.N if N is None else N
    pwa = pwa_system("alt", model)
    Hx = np.array([[0, 1.0], [0, -1.0]])
    hx = np.array([cfg.v_max, cfg.v_max])
    S = np.array([[1.0], [0.0]])
    modes = {}
    for m in MODES:
        pm = pwa.modes[m]
        t = lqr_terminal_set(
            pm.A, pm.B, np.diag(cfg.q_alt), np.array([[cfg.r_alt]]), Hx, hx, cfg.thrust_dev_max
        )
        term = TerminalSet(t.K, t.P, t.H_e, np.zeros((t.h.shape[0], 1)), t.h)
        modes[m] = ModeSpec(
            np.diag(cfg.q_alt), cfg.r_alt, Hx, hx, term, S, np.zeros((1, 1)), np.zeros((0, 2)), np.zeros(0)
        )
    return SubsystemSpec("alt", pwa, modes, cfg.thrust_dev_max, N)


def build_specs(model: VehicleModel, cfg: MPCConfig | None = None, N: int | None = None) -> HybridSpecs:
    """Build the lon, lat and alt specs (LQR + MPI sets: ~1 s)."""
    cfg = MPCConfig() if cfg is None else cfg
    return HybridSpecs(lon_spec(model, cfg, N), lat_spec(model, cfg, N), alt_spec(model, cfg, N), model, cfg)


# --------------------------------------------------------------------------------------------------
# references in deviation coordinates


def _governed(target: float, x0: float, v0: float, reach: float, horizon: float) -> float:
    """Terminal target limited to what one horizon can reach (reference governor), m."""
    centre = x0 + v0 * horizon
    if not (math.isfinite(centre) and math.isfinite(target)):
        return target
    return float(min(max(target, centre - reach), centre + reach))


def force_reference(model: VehicleModel, cfg: MPCConfig, force: float | None) -> float:
    """Contact force to track in PI (N): the mission's, or the default, within the admissible steady range."""
    mg = model.m * model.g
    f = cfg.force_default if force is None else float(force)
    lo = -mg * (theta_force_min(model, cfg) - cfg.theta_margin)
    hi = mg * (cfg.theta_contact_max - cfg.theta_margin)
    return float(min(max(f, lo), hi)) if math.isfinite(f) else f


def lon_reference(
    model: VehicleModel, cfg: MPCConfig, ref: Reference, x0: np.ndarray, N: int
) -> MPCReference:
    """Longitudinal references: FF tracks x (ramped by vx), PI tracks F_ref with x pinned at 0.

    FF: y_ref = [x_ref + vx k Ts, vx, theta_v, 0, -], theta_v = -lambda vx / g (steady-velocity tilt).
    PI: y_ref = [min(x_ref, 0), 0, theta_F, 0, F_ref], theta_F = -F_ref/(m g); the x term is then a
    constant that makes docking cost what hovering at the surface would when the mission asks for x < 0.
    Terminal parameters: FF the governed position target (<= -x_ff_margin), PI theta_F.
    """
    b, _, c = model.attitude("pitch")
    Ts, g, mg = model.Ts, model.g, model.m * model.g
    k = np.arange(N)
    xr = ref.x + ref.vx * Ts * k
    th_v = -model.lambda_lon_ff * ref.vx / g
    F = force_reference(model, cfg, ref.force)
    th_F = -F / mg
    y = np.zeros((2, N, 5))
    y[0, :, 0] = xr
    y[0, :, 1] = ref.vx
    y[0, :, 2] = th_v
    y[1, :, 0] = np.minimum(xr, 0.0)
    y[1, :, 2] = th_F
    y[1, :, 4] = F
    u = np.zeros((2, N))
    u[0] = th_v * b / c
    u[1] = th_F * (b - contact_stiffness(model)) / c
    xN = ref.x + ref.vx * Ts * N
    xt = _governed(xN, float(x0[0]), float(x0[1]), cfg.governor, N * Ts)
    p = np.array([min(xt, -cfg.x_ff_margin), th_F])
    x_term = np.array([[xN, ref.vx, th_v, 0.0], [0.0, 0.0, th_F, 0.0]])
    return MPCReference(y, u, x_term, p)


def lat_reference(
    model: VehicleModel, cfg: MPCConfig, ref: Reference, x0: np.ndarray, N: int
) -> MPCReference:
    """Lateral references: y ramped by vy, phi_v = lambda vy / g per mode (friction differs), target governed."""
    b, _, c = model.attitude("roll")
    Ts, g = model.Ts, model.g
    k = np.arange(N)
    y = np.zeros((2, N, 4))
    u = np.zeros((2, N))
    for i, lam in enumerate((model.lambda_lat_ff, model.lambda_lat_pi)):
        ph = lam * ref.vy / g
        y[i, :, 0] = ref.y + ref.vy * Ts * k
        y[i, :, 1] = ref.vy
        y[i, :, 2] = ph
        u[i] = ph * b / c
    yN = ref.y + ref.vy * Ts * N
    yt = _governed(yN, float(x0[0]), float(x0[1]), cfg.governor, N * Ts)
    x_term = np.array([[yN, ref.vy, y[i, 0, 2], 0.0] for i in range(2)])
    return MPCReference(y, u, x_term, np.array([yt, yt]))


def alt_reference(
    model: VehicleModel, cfg: MPCConfig, ref: Reference, x0: np.ndarray, N: int
) -> MPCReference:
    """Altitude references: z ramped by vz; steady thrust deviation T = -m lambda vz per mode; target governed."""
    Ts = model.Ts
    k = np.arange(N)
    y = np.zeros((2, N, 2))
    u = np.zeros((2, N))
    for i, lam in enumerate((model.lambda_alt_ff, model.lambda_alt_pi)):
        y[i, :, 0] = ref.z + ref.vz * Ts * k
        y[i, :, 1] = ref.vz
        u[i] = -model.m * lam * ref.vz
    zN = ref.z + ref.vz * Ts * N
    zt = _governed(zN, float(x0[0]), float(x0[1]), cfg.governor_alt, N * Ts)
    x_term = np.array([[zN, ref.vz], [zN, ref.vz]])
    return MPCReference(y, u, x_term, np.array([zt, zt]))
