"""Vehicle model parameters for the hybrid MPC, in one place.

Every number carries its source. Frame: the paper's, i.e. NED/FRD (x towards the surface, z down, pitch
positive nose-up, so a forward push is theta < 0 and F_x ~= -m g theta).

The identification step overrides the attitude model (1) per axis with a YAML file whose keys are the
field names of :class:`VehicleModel` (flat mapping), e.g.::

    b_pitch: 480.0      # b_{theta,theta}      [1/s^2]
    bd_pitch: 58.0      # b_{thetadot,thetadot} [1/s]
    c_pitch: 480.0      # c_{theta,theta^r}    [1/s^2]
    b_roll: 410.0
    bd_roll: 54.0
    c_roll: 410.0
    tau_pitch: 0.016    # input dead time of (1) [s], 0 <= tau < Ts

Unknown keys and bad values raise ``ValueError`` (one line) naming the key.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import yaml

__all__ = ["ATTITUDE_AXES", "VehicleModel"]

ATTITUDE_AXES = ("pitch", "roll", "yaw")


@dataclass(frozen=True)
class VehicleModel:
    """Parameters of the ASLquad hybrid model (paper Sec. II) and of the MPC sampling (Sec. IV)."""

    # --- rigid body: paper Sec. II ("m = 0.65 kg", "l_a = 0.3 m"), g standard gravity
    m: float = 0.65  # kg, overall mass (paper Sec. II)
    g: float = 9.81  # m/s^2
    l_a: float = 0.3  # m, arm length (paper Sec. II)
    beta: float = 0.14  # rad, docking-mechanism angle in l_E = l_a sin(beta - theta) (paper Sec. II-B)
    theta0: float = -0.035  # rad, typical docking pitch at which l_E is linearised (paper Sec. II-B)

    # --- closed-loop attitude model (1): [l; ldot]' = [[0,1],[-b,-bd]][l; ldot] + [0; c] l_r
    # pitch and roll: grey-box identification of the same lab's ASLquad (DESIGN.md Sec. 8)
    b_pitch: float = 491.0  # 1/s^2, b_{theta,theta}
    bd_pitch: float = 59.71  # 1/s,  b_{thetadot,thetadot}
    c_pitch: float = 491.0  # 1/s^2, c_{theta,theta^r}
    b_roll: float = 419.1  # 1/s^2, b_{phi,phi}
    bd_roll: float = 54.9  # 1/s,  b_{phidot,phidot}
    c_roll: float = 419.1  # 1/s^2, c_{phi,phi^r}
    # yaw: no published figure; a plausible overdamped pair (poles ~ -1.1 and -18.9 1/s, unit DC gain).
    # The MPC does not use it (yaw is tracked by the attitude loop); it is here for the simulator/estimator.
    b_yaw: float = 100.0  # 1/s^2
    bd_yaw: float = 20.0  # 1/s
    c_yaw: float = 100.0  # 1/s^2
    # input dead time tau of (1) per axis, s: lambda responds to lambda_ref(t - tau), 0 <= tau < Ts.
    # `hil identify` fits it (the rotor lag, 12.5/25 ms, makes the real loop third order; a dead time of
    # 16-19 ms captures most of it); the hybrid controller compensates it by predicting the state it
    # starts from tau ahead (HybridOnline.predict_delay), which holds one command in flight, hence < Ts.
    # None means 0 s (eq. (1) as published); 0 is stored as None. Why not 0.0: the explicit tables'
    # header lists the model they were built for, and a field the header lacks reads there as None, so
    # only None keeps the shipped tables (built before these keys existed) loadable. Read via dead_time().
    tau_pitch: float | None = None  # s
    tau_roll: float | None = None  # s
    tau_yaw: float | None = None  # s (not used by the MPC, like b_yaw)

    # --- linear drag / viscous friction coefficients of (3)-(5), 1/s
    lambda_lon_ff: float = 1.25  # DESIGN.md Sec. 8 ("lambda_lon = lambda_lat = 1.25 1/s")
    lambda_lat_ff: float = 1.25  # DESIGN.md Sec. 8
    lambda_alt_ff: float = 1.25  # assumed equal to the horizontal drag (no published figure)
    # In contact the pad slides on the surface: viscous friction adds to the aerodynamic drag, so
    # lambda^PI > lambda^FF (paper: "adapted damping coefficient"). No figure is published; 4.0 1/s is
    # an assumed value (pad-on-wall friction ~3x the aerodynamic drag) until identification replaces it.
    lambda_lat_pi: float = 4.0
    lambda_alt_pi: float = 4.0

    # --- contact moment in G_lon^PI = [0, 0, 0, l_E/pitch_inertia]^T. The paper writes G = [0,0,0,l_E]
    # (i.e. pitch_inertia = 1, which makes the moment negligible: l_E m g / 1 = 0.33 1/s^2 against
    # b = 491). Physically the moment divides by I_yy = 0.007 kg m^2 (DESIGN.md Sec. 8, and the MuJoCo
    # plant applies the physical moment): 47.6 1/s^2, i.e. the pitch in contact settles ~10 % further
    # nose-down than the attitude loop alone would put it (measured on press_wall at 0.8 N: theta/theta_r
    # = 1.07). Set pitch_inertia: 1.0 in the YAML for the paper's literal G. Units: kg m^2.
    pitch_inertia: float = 0.007

    # --- guard map / reset map (Table I, Sec. II-B)
    # m/s, Delta x^min of Table I, "close to zero tunable threshold". Tuned on dock_wall: it is also the
    # largest touch-down speed a docking plan may predict. 0.05 made every docking plan a last-moment
    # brake-then-dive at the 30 deg input bound (rebounds of 2 cm); 0.3 lets plans touch at 0.32 m/s
    # (over the 0.3 m/s contact_speed check); 0.1 touches at ~0.06 m/s with a 4 mm worst gap.
    dx_min: float = 0.1
    restitution: float = 0.3  # -, coefficient of restitution of the rebound edge {FF,FF} (assumed)

    # --- sampling and horizon (paper Sec. IV: "Ts = 0.02 s and N = 10")
    Ts: float = 0.02  # s
    N: int = 10

    def __post_init__(self) -> None:
        for axis in ATTITUDE_AXES:
            key = f"tau_{axis}"
            tau = getattr(self, key)
            if tau is None:
                continue
            if isinstance(tau, bool) or not isinstance(tau, int | float):
                raise ValueError(f"VehicleModel key {key!r} must be a number (s), got {tau!r}")
            if not (math.isfinite(tau) and 0.0 <= tau < self.Ts):
                raise ValueError(
                    f"VehicleModel key {key!r} must be a dead time with 0 <= {key} < Ts = {self.Ts:g} s, "
                    f"got {tau!r}"
                )
            # one spelling per model: tau = 0 is the default (see the field comment)
            object.__setattr__(self, key, None if tau == 0.0 else float(tau))

    @property
    def l_E(self) -> float:
        """Lever arm of the contact force about the CoG, l_a sin(beta - theta0) in m (paper Sec. II-B)."""
        return self.l_a * math.sin(self.beta - self.theta0)

    @property
    def hover_thrust(self) -> float:
        """Hover thrust m g in N."""
        return self.m * self.g

    def attitude(self, axis: str) -> tuple[float, float, float]:
        """(b, b_rate, c) of model (1) for axis 'pitch', 'roll' or 'yaw'."""
        if axis not in ATTITUDE_AXES:
            raise ValueError(f"unknown attitude axis {axis!r}")
        return (getattr(self, f"b_{axis}"), getattr(self, f"bd_{axis}"), getattr(self, f"c_{axis}"))

    def dead_time(self, axis: str) -> float:
        """Input dead time tau (s) of model (1) for axis 'pitch', 'roll' or 'yaw'; 0.0 when unset."""
        if axis not in ATTITUDE_AXES:
            raise ValueError(f"unknown attitude axis {axis!r}")
        tau = getattr(self, f"tau_{axis}")
        return 0.0 if tau is None else float(tau)

    @classmethod
    def from_mapping(cls, data: dict[str, Any], base: VehicleModel | None = None) -> VehicleModel:
        """Override ``base`` (defaults if None) with a flat mapping of field names; unknown key -> ValueError."""
        names = {f.name: f for f in fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key not in names:
                raise ValueError(f"unknown VehicleModel key {key!r}")
            if key == "N":
                if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                    raise ValueError(f"VehicleModel key 'N' must be a positive integer, got {value!r}")
                kwargs[key] = value
            else:
                if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                    raise ValueError(f"VehicleModel key {key!r} must be a finite number, got {value!r}")
                kwargs[key] = float(value)
        return replace(base if base is not None else cls(), **kwargs)  # __post_init__ checks tau_*

    @classmethod
    def from_yaml(cls, path: str | Path) -> VehicleModel:
        """Load overrides from a YAML file (flat mapping of field names); unknown key, bad value or broken
        YAML -> ValueError (one line, naming the file)."""
        try:
            with open(path, encoding="utf-8") as fh:
                data = yaml.safe_load(fh) or {}
        except yaml.YAMLError as exc:
            first = str(exc).strip().splitlines()[0]
            raise ValueError(f"{path}: not valid YAML ({first})") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of VehicleModel keys")
        try:
            return cls.from_mapping(data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def to_yaml(self, path: str | Path) -> None:
        """Write every field as a flat YAML mapping (round-trips through :meth:`from_yaml`); tau_* in s."""
        data = asdict(self) | {f"tau_{a}": self.dead_time(a) for a in ATTITUDE_AXES}
        with open(path, "w", encoding="utf-8") as fh:
            yaml.safe_dump(data, fh, sort_keys=False)
