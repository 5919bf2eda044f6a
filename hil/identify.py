"""``hil identify``: grey-box frequency-domain identification of the closed-loop attitude model, eq. (1).

Per axis lambda in (roll, pitch, yaw), from a recording of a scenario with an ``excitation:`` key:

1. Signals on one time grid (sim time, s; rad, NED/FRD Euler ZYX), all from the excitation window (the
   chirp and its quiet tail): the excitation e and the attitude reference the plant's loop actually held,
   u = controller setpoint + e, as its mean over each sample interval (both on ``/sim/excitation``; the
   point samples of u are on ``/sim/actuator_applied``), and the measured angle y: by default the
   ATTITUDE_QUATERNION frames the controller received (``--source attitude``: what a real test has,
   sensor noise included, so noise tests mean something), or the plant truth (``--source truth``).
2. Empirical transfer function u -> y with the excitation as instrument, G = sum S_ey / sum S_eu over
   log-spaced bands of one DFT of the window (see :func:`etfe`). The loop is closed through the
   controller, which reacts to the noisy measurement, so the direct S_uy / S_uu would be biased by
   noise fed back into u; e is uncorrelated with it. Coherence e -> y says where the data can be trusted.
3. Fit of G(s) = c exp(-s tau) / (s^2 + b_d s + b): linear least squares on the complex FRF
   (Sanathanan-Koerner), coherence-weighted, refined with scipy.optimize.least_squares on log-magnitude
   and phase. tau is fixed at minus half the physics step: the plant integrates the loop with MuJoCo's
   (semi-)implicit Euler, whose position update uses the new velocity, an effective half-step lead.
   Two fits with tau free (a dead time, which captures most of the rotor lag eq. (1) alone cannot):
   c free (reported), and c = b, tau >= 0 (:func:`fit_written`): the one written for the controller.
4. Time-domain validation: the fitted model driven by the recorded u over the window; VAF (%) against y.

Output: a VehicleModel YAML (``b_roll, bd_roll, c_roll, tau_roll, ...``, read by ``hil.links.model``,
which refuses tau >= Ts) with the fit quality and the other two fits as comments, a ``.fit.json`` side
file, a rich table on stdout and a Bode plot per axis.
Note that the plant's explicit 1 kHz loop realises eq. (1) with every parameter scaled by about
(1 + h bd / 2) (h the physics step): +3 % for pitch; :func:`discrete_equivalent` gives the exact figures.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy import optimize, signal

from hil.excitation import AXES, ExcitationCfg, Window, schedule
from hil.links.frames import quat_to_euler
from hil.record import RecordingError, topics
from hil.record.reader import Run, load

EXIT_OK, EXIT_INPUT = 0, 2
MIN_COHERENCE = 0.5  # mean e -> y coherence in band below which an axis is refused (a fit to noise)


class IdentifyError(Exception):
    """The recording cannot be identified from; the message is one line naming the file and the cause."""


@dataclass
class AxisSignals:
    """One axis's excitation window on a uniform grid: t (s, sim time), e, u, y (rad, NED/FRD)."""

    axis: str
    t: np.ndarray
    e: np.ndarray
    u: np.ndarray
    y: np.ndarray
    f0_hz: float
    f1_hz: float
    physics_dt_s: float

    @property
    def fs(self) -> float:
        """Sample rate (Hz)."""
        return 1.0 / float(np.median(np.diff(self.t)))


@dataclass
class DelayFit:
    """Eq. (1) with a fitted input dead time: c exp(-s tau) / (s^2 + bd s + b); b, c in 1/s^2, bd in 1/s,
    tau in s, VAF in %."""

    b: float
    bd: float
    c: float
    tau_s: float
    vaf_pct: float

    def model(self, f_hz: np.ndarray) -> np.ndarray:
        """This fit's G(j 2 pi f)."""
        return _model(np.array([self.b, self.bd, self.c]), 2 * np.pi * np.asarray(f_hz), self.tau_s)


@dataclass
class AxisFit:
    """Identified eq. (1) for one axis: b (1/s^2), bd (1/s), c (1/s^2), and how well it fits.

    ``b, bd, c``: eq. (1) alone (with the fixed pipeline delay ``delay_s``), reported for comparison;
    ``with_delay``: the same with a fitted dead time, c free, reported; ``written``: eq. (1) with c = b
    and a dead time tau >= 0 (:func:`fit_written`), what goes to the controller (VehicleModel b_, bd_,
    c_, tau_<axis>). The rotor lag makes the real loop third order; a dead time captures most of it,
    eq. (1) alone cannot."""

    axis: str
    b: float
    bd: float
    c: float
    coherence_mean: float  # mean e -> y coherence over the fit band
    vaf_pct: float  # time-domain variance accounted for, %
    band_hz: tuple[float, float]
    n_samples: int
    fs_hz: float
    delay_s: float
    with_delay: DelayFit
    written: DelayFit
    f_hz: np.ndarray = field(repr=False)
    frf: np.ndarray = field(repr=False)  # complex G(j 2 pi f) from data, band values
    coherence: np.ndarray = field(repr=False)

    def model(self, f_hz: np.ndarray) -> np.ndarray:
        """The fitted G(j 2 pi f) (with the fixed delay)."""
        return _model(np.array([self.b, self.bd, self.c]), 2 * np.pi * np.asarray(f_hz), self.delay_s)

    def summary(self) -> dict[str, Any]:
        """Plain-data view (no arrays), for the side file."""
        d = asdict(self)
        for k in ("f_hz", "frf", "coherence"):
            d.pop(k)
        return d


def _model(p: np.ndarray, w: np.ndarray, delay_s: float) -> np.ndarray:
    b, bd, c = p
    s = 1j * w
    return np.asarray(c * np.exp(-s * delay_s) / (s * s + bd * s + b))


# -- reading -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Signals:
    """What a recording gives for identification: the complete excitation windows as aligned signals,
    the axes refused (axis -> why: a window cut short or missing because the file is truncated) and
    warnings (e.g. the file is truncated after the windows used)."""

    axes: list[AxisSignals]
    refused: dict[str, str]
    warnings: list[str]
    cut: str = ""  # why the run's end is not in the recording, "" when it is


def _expected_windows(run: Run) -> list[Window] | None:
    """The excitation windows the run's attached scenario schedules; None without a usable scenario."""
    sc = run.scenario()
    cfg = getattr(sc, "excitation", None) if sc is not None else None
    return schedule(cfg) if isinstance(cfg, ExcitationCfg) else None


def _ended(run: Run) -> bool:
    """True when the recording holds the run's end (a verdict) and nothing of it was cut off."""
    return not run.truncated and run.finished and run.verdict() is not None


def load_signals(path: Path, source: str = "attitude") -> list[AxisSignals]:
    """The complete excitation windows of the recording at ``path`` as aligned signals (see module doc).

    Raises IdentifyError when the recording has no excitation, no attitude measurement, or a window is
    cut short (see :func:`read_signals`), and RecordingError (from hil.record) when it is missing or
    not an MCAP file."""
    sig = read_signals(path, source)
    if sig.refused:
        raise IdentifyError(f"{path}: " + "; ".join(f"{a}: {why}" for a, why in sig.refused.items()))
    return sig.axes


def read_signals(path: Path, source: str = "attitude") -> Signals:
    """Every excitation window of the recording at ``path``, each complete one as aligned signals.

    A window counts as complete when its samples reach the end the attached scenario schedules for
    it (chirp and quiet tail); without a scenario, the window the file ends in is refused unless the
    recording holds the run's end. A truncated recording thus refuses the axes it cut and warns for
    the others. Raises IdentifyError when no axis is left to fit from."""
    path = Path(path)
    meas_topic = topics.mavlink_topic("ATTITUDE_QUATERNION") if source == "attitude" else topics.TRUTH_STATE
    run = load(path, [topics.EXCITATION, meas_topic])
    if not run.has(topics.EXCITATION):
        raise IdentifyError(
            f"{path}: no excitation messages on {topics.EXCITATION}; record a scenario with an "
            "'excitation:' key (e.g. scenarios/identify_attitude.yaml) - refusing to fit to noise"
        )
    if not run.has(meas_topic):
        raise IdentifyError(f"{path}: no messages on {meas_topic} (the measured attitude)")
    try:
        sig = _signals(run, meas_topic, source)
    except (KeyError, IndexError, TypeError, ValueError) as e:  # a payload without the fields we read
        raise IdentifyError(
            f"{path}: {meas_topic} or {topics.EXCITATION}: malformed message ({e!r})"
        ) from None
    if not sig.axes:
        why = "; ".join(f"{a}: {w}" for a, w in sig.refused.items())
        raise IdentifyError(
            f"{path}: no complete excitation window{': ' + sig.cut if sig.cut else ''}: {why}"
        )
    return sig


def _signals(run: Run, meas_topic: str, source: str) -> Signals:
    path = run.path
    meas: dict[int, tuple[float, float, float]] = {}
    if source == "attitude":
        for _, m in run.rows(meas_topic):
            if m.get("direction", "plant->ctrl") != "plant->ctrl":
                continue
            meas[int(m["time_boot_ms"]) * 1000] = quat_to_euler((m["q1"], m["q2"], m["q3"], m["q4"]))
    else:
        for t, m in run.rows(meas_topic):
            r = m["rpy_ned"]
            meas[t] = (float(r[0]), float(r[1]), float(r[2]))
    windows: dict[int, list[tuple[int, dict[str, Any]]]] = {}
    for t, m in run.rows(topics.EXCITATION):
        windows.setdefault(int(m["window"]), []).append((t, m))

    ended = _ended(run)
    cut = "" if ended else f"the recording ends at sim t = {run.end_s:.3f} s ({_why_cut(run)})"
    expected = _expected_windows(run)
    refused: dict[str, str] = {}
    if expected is not None:
        for w in expected:
            if w.index not in windows:
                refused[w.axis] = f"window {w.t0_s:g}-{w.t1_s + w.tail_s:g} s not in the recording"
    out = []
    for index, rows in sorted(windows.items()):
        axis = rows[0][1]["axis"]
        if axis not in AXES:
            raise IdentifyError(f"{path}: {topics.EXCITATION}: unknown axis {axis!r}")
        last_s = rows[-1][0] * 1e-6
        want = next((w for w in expected if w.index == index), None) if expected is not None else None
        if want is not None:
            period_s = float(np.median(np.diff([t for t, _ in rows]))) * 1e-6 if len(rows) > 1 else 0.0
            end_s = want.t1_s + want.tail_s
            if last_s < end_s - 2 * period_s - 1e-9:
                refused[axis] = f"window cut short: samples up to {last_s:.3f} s of {want.t0_s:g}-{end_s:g} s"
                continue
        elif not ended and last_s >= run.end_s - 0.1:
            refused[axis] = f"the recording ends inside this window (at {last_s:.3f} s)"
            continue
        k = AXES.index(axis)
        by_t = {t: m for t, m in rows if t in meas}
        ts = sorted(by_t)
        if len(ts) < 64:
            raise IdentifyError(
                f"{path}: {axis} window has {len(ts)} samples where excitation and measured attitude "
                "coincide (record truth at the attitude rate: rates.truth_hz)"
            )
        t_arr = np.array(ts, dtype=float) * 1e-6
        dt = np.diff(t_arr)
        if np.max(dt) > 1.5 * np.median(dt):
            raise IdentifyError(f"{path}: {axis} window has gaps (missing attitude frames)")
        y = np.unwrap(np.array([meas[t][k] for t in ts]))
        u = np.array([by_t[t]["applied_mean_rad"][k] for t in ts], dtype=float)
        hold = {int(by_t[t]["mean_over_us"]) for t in ts[1:]}
        if len(hold) != 1 or abs(hold.pop() * 1e-6 - float(np.median(dt))) > 1e-9:
            raise IdentifyError(f"{path}: {axis}: applied-reference means do not span the sample intervals")
        if k == 2:  # yaw reference and angle on the same branch as the measurement
            u = y[0] + np.remainder(u - y[0] + np.pi, 2 * np.pi) - np.pi
        out.append(
            AxisSignals(
                axis,
                t_arr,
                np.array([float(by_t[t]["value_rad"]) for t in ts]),
                u,
                y,
                float(rows[0][1]["f0_hz"]),
                float(rows[0][1]["f1_hz"]),
                int(rows[0][1]["physics_dt_us"]) * 1e-6,
            )
        )
    warnings = []
    if cut and out:
        warnings.append(
            f"{path}: {cut}; fitted from its complete windows only: {', '.join(a.axis for a in out)}"
        )
    order: dict[str, int] = {a: i for i, a in enumerate(AXES)}
    return Signals(out, dict(sorted(refused.items(), key=lambda kv: order.get(kv[0], 9))), warnings, cut)


def _why_cut(run: Run) -> str:
    if run.truncated or not run.finished:
        return f"truncated, {run.stop_reason or 'no footer'}"
    return "no verdict, the run never finished"


# -- frequency domain ----------------------------------------------------------------------------------
@dataclass
class Frf:
    """Empirical transfer function u -> y in frequency bands (instrument e).

    Per band: ``g`` = sum S_ey / sum S_eu over the band's DFT bins (complex), ``coherence`` =
    |sum S_ey|^2 / (sum S_ee sum S_yy), ``f_hz`` the |S_eu|-weighted centre frequency. The bins are
    kept (``bin_f_hz``, ``bin_s_eu``, ``bin_band``) so a model can be averaged over a band exactly as
    the data were (:meth:`average`): no bias from the band width.
    """

    f_hz: np.ndarray
    g: np.ndarray
    coherence: np.ndarray
    bin_f_hz: np.ndarray
    bin_s_eu: np.ndarray
    bin_band: np.ndarray
    power: np.ndarray  # output power coherent with e per band, |sum S_ey|^2 / sum S_ee (rad^2, DFT units)

    def average(self, g_bins: np.ndarray) -> np.ndarray:
        """Band values of a per-bin transfer function, weighted as the data: sum G S_eu / sum S_eu."""
        n = self.f_hz.size
        num = np.bincount(self.bin_band, (g_bins * self.bin_s_eu).real, n) + 1j * np.bincount(
            self.bin_band, (g_bins * self.bin_s_eu).imag, n
        )
        den = np.bincount(self.bin_band, self.bin_s_eu.real, n) + 1j * np.bincount(
            self.bin_band, self.bin_s_eu.imag, n
        )
        return np.asarray(num / den)


def etfe(sig: AxisSignals, min_bins: int = 6, rel_width: float = 0.08) -> Frf:
    """ETFE of one window (chirp plus its quiet tail) in the chirp's band.

    One DFT over the whole window (rectangular: the chirp is tapered and the response has died out by
    the end, so Y = G U holds bin by bin up to small transients), then averaging over log-spaced bands
    of at least ``min_bins`` bins and ``rel_width`` relative width. Welch-style short Hann segments are
    not used: over a segment a swept sine changes frequency while the response lags it, which biases
    the segment spectra (a phase error growing to ~10 deg at the top of the band in tests). The recorded
    u is the mean over each sample interval T, U_mean = U exp(-j pi f T) sinc(f T); that known filter is
    undone, so the FRF is from the reference the loop held to the sampled angle."""
    fs = sig.fs
    e, u, y = (x - np.mean(x) for x in (sig.e, sig.u, sig.y))
    f = np.fft.rfftfreq(e.size, 1.0 / fs)
    ef, uf, yf = np.fft.rfft(e), np.fft.rfft(u), np.fft.rfft(y)
    hold = 1.0 / fs
    h_box = np.exp(-1j * np.pi * f * hold) * np.sinc(f * hold)
    uf = uf / h_box
    sel = (f >= sig.f0_hz) & (f <= sig.f1_hz)
    f_b, ef, uf, yf = f[sel], ef[sel], uf[sel], yf[sel]
    s_eu, s_ey = np.conj(ef) * uf, np.conj(ef) * yf
    s_ee, s_yy = np.abs(ef) ** 2, np.abs(yf) ** 2
    band = np.zeros(f_b.size, dtype=int)
    k, i = 0, 0
    while i < f_b.size:
        j = i + min_bins
        while j < f_b.size and f_b[j - 1] < f_b[i] * (1.0 + rel_width):
            j += 1
        if f_b.size - j < min_bins:  # a short remainder joins the last band
            j = f_b.size
        band[i:j] = k
        k, i = k + 1, j
    n = k

    def bsum(x: np.ndarray) -> np.ndarray:
        if np.iscomplexobj(x):
            return np.bincount(band, x.real, n) + 1j * np.bincount(band, x.imag, n)
        return np.bincount(band, x, n)

    sum_eu, sum_ey = bsum(s_eu), bsum(s_ey)
    sum_ee = np.maximum(bsum(s_ee), 1e-300)
    coh = np.abs(sum_ey) ** 2 / np.maximum(sum_ee * bsum(s_yy), 1e-300)
    fc = bsum(f_b * np.abs(s_eu)) / np.maximum(bsum(np.abs(s_eu)), 1e-300)
    power = np.abs(sum_ey) ** 2 / sum_ee
    return Frf(fc, sum_ey / sum_eu, np.clip(coh, 0.0, 1.0), f_b, s_eu, band, power)


def _weights(coh: np.ndarray) -> np.ndarray:
    """Least-squares weights from coherence: the ETFE variance goes as (1 - coh) / coh."""
    c = np.clip(coh, 0.0, 0.99)
    return c / (1.0 - c)


def _linear_fit(f_hz: np.ndarray, g: np.ndarray, wt: np.ndarray, delay_s: float) -> np.ndarray:
    """(b, bd, c) from G (s^2 + bd s + b) = c exp(-s tau), linear LS (Levy) with Sanathanan-Koerner
    re-weighting by 1/|G D_prev| so that the equation error becomes a relative error."""
    s = 2j * np.pi * f_hz
    gc = g * np.exp(s * delay_s)  # remove the known delay: gc ~ c / D(s)
    d_prev = np.abs(s * s) + 1.0
    p = np.ones(3)
    for _ in range(10):
        scale = wt / (np.abs(gc) * d_prev + 1e-12)
        a = np.column_stack([gc, gc * s, -np.ones_like(gc)]) * scale[:, None]
        rhs = -(gc * s * s) * scale
        p_new, *_ = np.linalg.lstsq(
            np.vstack([a.real, a.imag]), np.concatenate([rhs.real, rhs.imag]), rcond=None
        )
        d_prev = np.abs(s * s + p_new[1] * s + p_new[0])
        done = np.allclose(p_new, p, rtol=1e-10)
        p = p_new
        if done:
            break
    return np.asarray(p)


def fit_frf(
    frf: Frf,
    delay_s: float = 0.0,
    weighting: str = "coherence",
    fit_delay: bool = False,
    unit_gain: bool = False,
) -> tuple[float, float, float, float]:
    """Fit G(s) = c exp(-s tau) / (s^2 + bd s + b) to the band FRF; returns (b, bd, c, tau).

    Linear LS (coherence-weighted, Sanathanan-Koerner) for a start, then scipy.optimize.least_squares
    on log-magnitude and phase of model/data, the model averaged over each band as the data were.
    ``delay_s``: tau, fixed unless ``fit_delay`` (then the start value of a fourth parameter).
    ``unit_gain``: c = b (static gain 1, the attitude loop holds a constant reference), one parameter less.
    Weights per band: ``coherence`` (default): coh / (1 - coh), the inverse variance of the ETFE;
    ``output``: that times the output power coherent with the excitation, so that a band counts as
    much as the response it carries (closer to the time-domain output error)."""
    wc = _weights(frf.coherence)
    if weighting == "output":
        wc = wc * frf.power / np.max(frf.power)
    elif weighting != "coherence":
        raise ValueError(f"weighting {weighting!r}: expected 'output' or 'coherence'")
    wt = np.sqrt(wc)
    p0 = np.maximum(_linear_fit(frf.f_hz, frf.g, np.sqrt(_weights(frf.coherence)), delay_s), 1e-3)
    w_bins = 2 * np.pi * frf.bin_f_hz
    n_p = 2 if unit_gain else 3  # log b, log bd[, log c]

    def params(q: np.ndarray) -> np.ndarray:
        p = np.exp(q[:n_p])
        return np.array([p[0], p[1], p[0]]) if unit_gain else p

    def resid(q: np.ndarray) -> np.ndarray:
        tau = q[n_p] if fit_delay else delay_s
        ratio = frf.average(_model(params(q), w_bins, tau)) / frf.g
        return np.concatenate([wt * np.log(np.abs(ratio)), wt * np.angle(ratio)])

    x0 = np.log(p0[:n_p])
    if fit_delay:
        x0 = np.append(x0, delay_s)
    sol = optimize.least_squares(resid, x0, method="lm", x_scale="jac")
    b, bd, c = params(sol.x)
    return float(b), float(bd), float(c), float(sol.x[n_p]) if fit_delay else delay_s


# -- time domain ---------------------------------------------------------------------------------------
def simulate(
    b: float, bd: float, c: float, t: np.ndarray, u: np.ndarray, y0: float, delay_s: float
) -> np.ndarray:
    """Response (rad) of eq. (1) to u (rad) sampled at t (s), starting at rest at y0."""
    sys_ = signal.StateSpace([[0.0, 1.0], [-b, -bd]], [[0.0], [c]], [[1.0, 0.0]], [[0.0]])
    tt = t - t[0]
    # u[k] is the mean of the reference over [t_{k-1}, t_k): hold u[k+1] over [t_k, t_{k+1}).
    u_hold = np.append(u[1:], u[-1])
    if delay_s != 0.0:
        u_hold = np.interp(tt - delay_s, tt, u_hold)
    _, yout, _ = signal.lsim(sys_, u_hold, tt, X0=[y0, 0.0], interp=False)
    return np.asarray(yout)


def discrete_equivalent(b: float, bd: float, c: float, h: float) -> tuple[float, float, float, float]:
    """The continuous eq. (1) that the plant's loop really realises: (b, bd, c, lead in s).

    The plant computes lambda_ddot = c u - b lambda - bd lambda_dot from the state at each physics
    step h (s) and MuJoCo integrates it with symplectic Euler (v += h a; lambda += h v). The exact
    zero-order-hold continuous equivalent of that discrete loop is (beta1 s + beta0) / (s^2 + a1 s + a0);
    returned as b = a0, bd = a1, c = beta0 and the lead beta1 / beta0 (~ h / 2)."""
    from scipy.linalg import logm

    a_d = np.array([[1 - h * h * b, h * (1 - h * bd)], [-h * b, 1 - h * bd]])
    b_d = np.array([h * h * c, h * c])
    a_c = np.real(logm(a_d)) / h
    b_c = a_c @ np.linalg.solve(a_d - np.eye(2), b_d)
    a1, a0 = -np.trace(a_c), np.linalg.det(a_c)
    beta1, beta0 = b_c[0], -a_c[1, 1] * b_c[0] + a_c[0, 1] * b_c[1]
    return float(a0), float(a1), float(beta0), float(beta1 / beta0)


def vaf_pct(y: np.ndarray, yhat: np.ndarray) -> float:
    """Variance accounted for (%): 100 (1 - var(y - yhat) / var(y))."""
    return float(100.0 * (1.0 - np.var(y - yhat) / np.var(y)))


def fit_written(frf: Frf, sig: AxisSignals, tau_start_s: float) -> DelayFit:
    """The model ``write_params`` puts in the VehicleModel file: eq. (1) with static gain 1 (c = b) and a
    fitted dead time tau >= 0 (s), VAF against ``sig``.

    c = b: with c free the dead-time fit trades the static gain for the phase above ~1 Hz (c/b 0.81 on
    the default-lag plant, where the loop's gain is 1: |G| is 0.96 at 0.47 Hz and the zero-lag fit gives
    c/b = 0.999), and a force controller's steady pitch goes as b/c (measured on press_wall, seed 1, no
    dead-time compensation: force RMSE 0.135 N with c free, 0.032 N with c = b). tau >= 0: the
    controller's model has no lead: a fitted tau below the pipeline's own delay ``tau_start_s`` (the
    plant integrator's half-step lead; zero rotor lag) means there is no dead time to model, so b, bd, c
    are refitted at that fixed delay, as the plain eq. (1) fit is, and tau is written as 0 (refitting at
    tau = 0 instead put b and bd 6 % over the loop's values on the zero-lag plant)."""
    b, bd, c, tau = fit_frf(frf, tau_start_s, fit_delay=True, unit_gain=True)
    if tau < max(tau_start_s, 0.0):
        b, bd, c, _ = fit_frf(frf, tau_start_s, unit_gain=True)
        vaf = vaf_pct(sig.y, simulate(b, bd, c, sig.t, sig.u, sig.y[0], tau_start_s))
        return DelayFit(b, bd, c, 0.0, vaf)
    return DelayFit(b, bd, c, tau, vaf_pct(sig.y, simulate(b, bd, c, sig.t, sig.u, sig.y[0], tau)))


def identify(
    path: Path, source: str = "attitude", delay_s: float | None = None, min_coherence: float = MIN_COHERENCE
) -> list[AxisFit]:
    """Identify eq. (1) on every excitation window of the recording at ``path``.

    ``source``: 'attitude' (ATTITUDE_QUATERNION frames) or 'truth'; ``delay_s``: the model's fixed input
    delay tau (s), by default minus half the recorded physics step (see the module doc). Raises
    IdentifyError when a window is cut short (a truncated recording): see :func:`read_signals`."""
    return fit_axes(path, load_signals(path, source), delay_s, min_coherence)


def fit_axes(
    path: Path, signals: list[AxisSignals], delay_s: float | None = None, min_coherence: float = MIN_COHERENCE
) -> list[AxisFit]:
    """Eq. (1) fitted on each axis's signals (``path`` names the recording in errors)."""
    fits = []
    for sig in signals:
        fs = sig.fs
        if sig.f1_hz > 0.4 * fs:
            raise IdentifyError(
                f"{path}: {sig.axis}: f1 {sig.f1_hz:g} Hz too close to Nyquist ({fs / 2:g} Hz)"
            )
        frf = etfe(sig)
        if frf.f_hz.size < 4:
            raise IdentifyError(f"{path}: {sig.axis}: fewer than 4 frequency bands in the chirp's band")
        cm = float(np.mean(frf.coherence))
        if cm < min_coherence:
            raise IdentifyError(
                f"{path}: {sig.axis}: mean coherence {cm:.2f} in {sig.f0_hz:g}-{sig.f1_hz:g} Hz is below "
                f"{min_coherence:g}: the response is not explained by the excitation (noise?)"
            )
        tau = -0.5 * sig.physics_dt_s if delay_s is None else delay_s
        b, bd, c, _ = fit_frf(frf, tau)
        vaf = vaf_pct(sig.y, simulate(b, bd, c, sig.t, sig.u, sig.y[0], tau))
        b2, bd2, c2, tau2 = fit_frf(frf, tau, fit_delay=True)
        vaf2 = vaf_pct(sig.y, simulate(b2, bd2, c2, sig.t, sig.u, sig.y[0], tau2))
        written = fit_written(frf, sig, tau)
        fits.append(
            AxisFit(
                sig.axis,
                b,
                bd,
                c,
                cm,
                vaf,
                (sig.f0_hz, sig.f1_hz),
                sig.t.size,
                fs,
                tau,
                DelayFit(b2, bd2, c2, tau2, vaf2),
                written,
                frf.f_hz,
                frf.g,
                frf.coherence,
            )
        )
    return fits


# -- output --------------------------------------------------------------------------------------------
def write_params(fits: list[AxisFit], out: Path, recording: Path) -> None:
    """VehicleModel YAML (keys b_<axis>, bd_<axis>, c_<axis>, tau_<axis>: the ``written`` fits) with the
    fit quality and the other fits as comments, and ``<out>.fit.json`` beside it."""
    lines = [
        f"# Closed-loop attitude model, eq. (1) with an input dead time, identified by `hil identify` from "
        f"{recording.name}",
        "# lambda_ddot = -b lambda - bd lambda_dot + c lambda_ref(t - tau)  (rad, NED/FRD; b, c in 1/s^2, "
        "bd in 1/s, tau in s; c = b: static gain 1)",
    ]
    for fit in fits:
        w, d = fit.written, fit.with_delay
        lines += [
            f"# {fit.axis}: coherence mean {fit.coherence_mean:.3f} in {fit.band_hz[0]:g}-{fit.band_hz[1]:g} Hz, "
            f"{fit.n_samples} samples at {fit.fs_hz:g} Hz; this model: tau {w.tau_s * 1e3:.2f} ms, "
            f"VAF {w.vaf_pct:.1f} %",
            f"#   eq. (1) alone (no dead time): b {fit.b:.6g}, bd {fit.bd:.6g}, c {fit.c:.6g}, "
            f"VAF {fit.vaf_pct:.1f} %",
            f"#   dead time with c free: b {d.b:.6g}, bd {d.bd:.6g}, c {d.c:.6g}, tau {d.tau_s * 1e3:.2f} ms, "
            f"VAF {d.vaf_pct:.1f} %",
        ]
    for fit in fits:
        w, a = fit.written, fit.axis
        lines += [f"b_{a}: {w.b:.6g}", f"bd_{a}: {w.bd:.6g}", f"c_{a}: {w.c:.6g}", f"tau_{a}: {w.tau_s:.6g}"]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    side = out.with_suffix(".fit.json")
    side.write_text(json.dumps({"recording": str(recording), "axes": [f.summary() for f in fits]}, indent=2))


def bode_plot(fit: AxisFit, out: Path) -> None:
    """PNG at ``out``: data FRF (points) vs fitted model (line), magnitude, phase and coherence."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fm = np.logspace(np.log10(fit.band_hz[0]), np.log10(fit.band_hz[1]), 300)
    gm = fit.model(fm)
    w = fit.written
    fig, (ax_m, ax_p, ax_c) = plt.subplots(3, 1, sharex=True, figsize=(7, 8), height_ratios=[3, 3, 1.5])
    ax_m.semilogx(fit.f_hz, 20 * np.log10(np.abs(fit.frf)), "o", ms=3, label="data (ETFE)")
    gd = w.model(fm)
    ax_m.semilogx(fm, 20 * np.log10(np.abs(gm)), "-", label=f"(1) alone (VAF {fit.vaf_pct:.1f} %)")
    ax_m.semilogx(
        fm, 20 * np.log10(np.abs(gd)), "--", label=f"(1) + dead time, c = b (VAF {w.vaf_pct:.1f} %)"
    )
    ax_m.set_ylabel("|G| (dB)")
    ax_m.set_title(
        f"{fit.axis}: b={w.b:.4g} 1/s², bd={w.bd:.4g} 1/s, c={w.c:.4g} 1/s², tau={w.tau_s * 1e3:.2f} ms"
    )
    ax_m.legend()
    ax_m.grid(True, which="both", alpha=0.3)
    ax_p.semilogx(fit.f_hz, np.degrees(np.unwrap(np.angle(fit.frf))), "o", ms=3)
    ax_p.semilogx(fm, np.degrees(np.unwrap(np.angle(gm))), "-")
    ax_p.semilogx(fm, np.degrees(np.unwrap(np.angle(gd))), "--")
    ax_p.set_ylabel("phase (deg)")
    ax_p.grid(True, which="both", alpha=0.3)
    ax_c.semilogx(fit.f_hz, fit.coherence, ".-")
    ax_c.set_ylim(0, 1.05)
    ax_c.set_ylabel("coherence")
    ax_c.set_xlabel("frequency (Hz)")
    ax_c.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)


# -- CLI -----------------------------------------------------------------------------------------------
def cmd_identify(args: argparse.Namespace, console: Console) -> int:
    """``hil identify RUN.mcap [--out params.yaml] [--plots DIR]``."""
    path = Path(args.recording)
    err = Console(stderr=True, soft_wrap=True)
    try:
        if path.suffix != ".mcap" and not path.name.endswith(".mcap.partial"):
            raise IdentifyError(f"{path}: expected an MCAP recording (RUN.mcap)")
        delay = None if args.delay_us is None else args.delay_us * 1e-6
        sig = read_signals(path, args.source)
        fits = fit_axes(path, sig.axes, delay, args.min_coherence)
    except (IdentifyError, RecordingError) as exc:
        err.print(f"error: {exc}", markup=False, highlight=False)
        return EXIT_INPUT
    for line in sig.warnings:
        err.print(f"warning: {line}", markup=False, highlight=False)
    table = Table(title=f"eq. (1) + dead time (c = b) identified from {path.name} ({args.source})")
    for col in ("axis", "b 1/s²", "bd 1/s", "c 1/s²", "tau ms", "VAF %", "band Hz", "coh", "(1) alone VAF %"):
        table.add_column(col)
    for fit in fits:
        w = fit.written
        table.add_row(
            fit.axis,
            f"{w.b:.4g}",
            f"{w.bd:.4g}",
            f"{w.c:.4g}",
            f"{w.tau_s * 1e3:.2f}",
            f"{w.vaf_pct:.1f}",
            f"{fit.band_hz[0]:g}-{fit.band_hz[1]:g}",
            f"{fit.coherence_mean:.3f}",
            f"{fit.vaf_pct:.1f}",
        )
    console.print(table)
    if sig.refused:  # a partial parameter file would mix fitted and default axes: write none
        refused = "; ".join(f"{axis} refused: {why}" for axis, why in sig.refused.items())
        where = f"{sig.cut}: " if sig.cut else ""
        err.print(f"error: {path}: {where}{refused}; no parameters written", markup=False, highlight=False)
        return EXIT_INPUT
    if args.out:
        out = Path(args.out)
        write_params(fits, out, path)
        console.print(f"parameters: {out} (fit details: {out.with_suffix('.fit.json')})")
    if args.plots:
        for fit in fits:
            png = Path(args.plots) / f"bode_{fit.axis}.png"
            bode_plot(fit, png)
            console.print(f"Bode plot: {png}")
    return EXIT_OK


def register(sub: Any) -> None:
    """Add ``identify`` to the ``hil`` subparsers."""
    p = sub.add_parser("identify", help="grey-box identification of the attitude model (1) from a recording")
    p.add_argument("recording", help="RUN.mcap of a scenario with an excitation: key")
    p.add_argument("--out", help="write the VehicleModel YAML (b_roll, bd_roll, c_roll, tau_roll, ...) here")
    p.add_argument("--plots", help="directory for Bode plots (bode_<axis>.png)")
    p.add_argument(
        "--source",
        choices=("attitude", "truth"),
        default="attitude",
        help="measured angle: ATTITUDE_QUATERNION frames the controller got (default) or the plant truth",
    )
    p.add_argument(
        "--delay-us",
        type=float,
        help="fixed input delay tau of the model, us (default: minus half the recorded physics step)",
    )
    p.add_argument("--min-coherence", type=float, default=MIN_COHERENCE)
    p.set_defaults(func=cmd_identify)
