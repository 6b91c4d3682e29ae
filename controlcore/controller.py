"""The combined controller (paper sec. VI, Fig. 3): admittance and singularity evasion in one joint DMP.

One ``tick`` is the whole 100 Hz step:

1. singularity indices on the measured (motion-capture) pose: Omega_ij, Omega_min and pair, det J_D;
2. admittance error e_F = F_ref(x) - F_meas (eqs. 13-14) through H (eq. 28), input held at 0 while
   singular (sing_pin), mapped to joint space f_C_adm = J_D F_H (eq. 27, J_I = I);
3. evader coupling f_C_eva (eqs. 19-25), its directions chosen by a look-ahead on the DMP with the
   candidate poses predicted to first order from the measured one, y + J_D^-1 (q_cand - q);
4. the joint DMP stepped with f_C = f_C_eva + f_C_adm (eq. 30), its output saturated to the actuator
   ranges (Fig. 1) and tracked by PD+G.

The controller sees only measurements (encoders, pose, wrench); it never knows whether the robot is real.
The loop (controlcore.loop) calls ``update``: the tick with its period checked, which never raises (a fault
is the output's ``status``); the controller owns the exercise's progress, phase and current profile row.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore import _kernels
from controlcore.admittance import Admittance, admittance_design
from controlcore.dmp import DMP, design_msd
from controlcore.dynamics import BodyParams, platform_wrench_to_pose
from controlcore.evader import Evader, EvaderParams, Score
from controlcore.force_profile import ForceProfile
from controlcore.kinematics import PAPER_GEOMETRY, Geometry, PoseIndices, evaluate_pose, pose_indices
from controlcore.pdg import PDGController, PDGGains
from controlcore.profiles import reference_lengths

__all__ = ["Controller", "ControllerConfig", "Measurement", "TickOutput"]

Array = NDArray[np.float64]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class ControllerConfig:
    """Every gain and limit of the combined controller; the paper's values (sec. VII.B) by default.

    ``dt_s`` is the one declaration of the control period: the Controller passes it to the DMP, the
    admittance, the evader and the PD+G (their parameter sets hold no period).
    """

    dt_s: float = 0.01
    settling_eva_s: float = 0.2  # t_s_eva: the joint DMP's 2 % settling time
    gain_eva_m_per_n: float = 0.001  # G_eva: the joint DMP's static gain
    design_rule: str = "exact"  # "exact" 2 % settling of a double pole, or "paper" (eq. 39's 4 / omega_n)
    evader_enabled: bool = True
    evader: EvaderParams = field(default_factory=EvaderParams)
    lookahead_steps: int = 1  # horizon of the direction choice [periods]
    admittance_enabled: bool = True
    sing_pin_enabled: bool = True
    stop_margin: float = 0.05  # while stopping, the evader aims this fraction above both thresholds
    gain_adm: Vec4 = (0.004, 0.002, 0.04, 0.04)  # m/N, m/N, rad/(N·m), rad/(N·m)
    settling_adm_s: Vec4 = (4.0, 2.0, 4.0, 4.0)
    pdg: PDGGains = field(default_factory=PDGGains)
    body: BodyParams = field(default_factory=BodyParams)
    geom: Geometry = PAPER_GEOMETRY

    def __post_init__(self) -> None:
        if not (self.dt_s > 0.0 and math.isfinite(self.dt_s)):
            raise ValueError("dt_s must be a positive period in s")
        if not (self.settling_eva_s > 2 * self.dt_s and math.isfinite(self.settling_eva_s)):
            raise ValueError("settling_eva_s must be a finite time longer than two periods")
        if not (self.gain_eva_m_per_n > 0.0 and math.isfinite(self.gain_eva_m_per_n)):
            raise ValueError("gain_eva_m_per_n must be positive and finite")
        if self.design_rule not in ("exact", "paper"):
            raise ValueError("design_rule must be 'exact' or 'paper'")
        if not (1 <= self.lookahead_steps <= 1000):
            raise ValueError("lookahead_steps must be between 1 and 1000 periods")
        if not (0.0 <= self.stop_margin <= 0.5):
            raise ValueError("stop_margin must be a fraction between 0 and 0.5")
        if len(self.gain_adm) != 4 or not all(math.isfinite(g) and g > 0.0 for g in self.gain_adm):
            raise ValueError("gain_adm must be 4 positive gains")
        if len(self.settling_adm_s) != 4 or not all(
            math.isfinite(t) and t > self.settling_eva_s for t in self.settling_adm_s
        ):
            raise ValueError(
                "settling_adm_s must be 4 finite times longer than settling_eva_s (sec. VI: t_s_adm >> t_s_eva)"
            )

    @classmethod
    def build(cls, **overrides: Any) -> ControllerConfig:
        """The defaults with overrides.

        ``pdg`` and ``evader`` may be given as objects or as dicts of their fields (from JSON), and
        sequences where the config holds tuples; an unknown field raises ValueError naming it.  A ``dt_s``
        inside ``pdg`` or ``evader`` is refused the same way: the period is the config's own ``dt_s``.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"unknown controller setting {unknown[0]!r}")
        nested: dict[str, type[PDGGains] | type[EvaderParams]] = {"pdg": PDGGains, "evader": EvaderParams}
        for name, kind in nested.items():
            if name not in overrides:
                continue
            value = overrides[name]
            if isinstance(value, dict):
                if "dt_s" in value:
                    raise ValueError(f"{name}.dt_s is not a setting: the period is the controller's dt_s")
                fields = {f.name for f in dataclasses.fields(kind)}
                bad = sorted(set(value) - fields)
                if bad:
                    raise ValueError(f"unknown {name} setting {bad[0]!r}")
                given: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
                overrides[name] = kind(**given)
            elif not isinstance(value, kind):
                raise ValueError(f"{name} must be a {kind.__name__} or an object of its fields")
        for k, v in list(overrides.items()):
            if isinstance(v, list):
                overrides[k] = tuple(v)
        return cls(**overrides)


@dataclass(slots=True)
class Measurement:
    """What the drivers gave this tick: encoder lengths [m], the measured pose, the F/T wrench in {M}.

    This and TickOutput are built once per tick each, so they are not frozen: a frozen dataclass's
    __init__ sets each field through object.__setattr__, at three times the cost.
    """

    q: Array
    y: Array
    wrench: Array


@dataclass(slots=True)
class TickOutput:
    tau: Array  # N, the actuator command
    q_ref: Array  # m, the DMP output after the range saturator
    qd_ref: Array  # m/s
    indices: PoseIndices  # at the measured pose
    f_eva: Array  # joint-space coupling of the evader
    f_adm: Array  # joint-space coupling of the admittance
    f_h: Array  # F_H, the admittance filter's output in pose coordinates
    f_meas: Array  # pose-coordinate wrench the robot exerts on the patient [N, N, N·m, N·m]
    evader_active: bool
    sing_pin: bool
    phase: float  # canonical phase x
    progress: float  # 0-1 through the exercise
    status: str | None = None  # None: a good tick; else why not (Controller.update: tau is zero, the loop faults)


class Controller:
    """Builds the DMP from a position profile (and a force profile) and runs the combined law."""

    def __init__(self, profile: ArrayLike, force: ArrayLike | None = None, config: ControllerConfig | None = None):
        self.config = cfg = config or ControllerConfig()
        y_d = np.asarray(profile, dtype=float)
        q_d, _ = reference_lengths(y_d, cfg.dt_s)
        self.rows = len(q_d)
        if self.rows < 3:
            raise ValueError("a profile needs at least 3 rows")
        design = design_msd(cfg.gain_eva_m_per_n, cfg.settling_eva_s, cfg.design_rule)
        self.dmp = DMP(design, cfg.dt_s).fit(q_d)
        self.force = ForceProfile(self.dmp.basis_).fit(np.zeros((self.rows, 4)) if force is None else force)
        self.admittance = Admittance(
            admittance_design(cfg.gain_adm, cfg.settling_adm_s, cfg.gain_eva_m_per_n, cfg.design_rule), cfg.dt_s
        )
        self.evader = Evader(cfg.evader, dt_s=cfg.dt_s)
        self.pdg = PDGController(cfg.pdg, cfg.body, cfg.geom, dt_s=cfg.dt_s)
        self._q_lo = list(cfg.geom.q_min)
        self._q_hi = list(cfg.geom.q_max)
        self.q_demo = q_d
        self.y_demo = y_d
        self._q_hold = q_d[0]

    def start(self, q_meas: ArrayLike) -> None:
        """Seed the DMP and PD+G from the measured lengths (at rest); clear every coupling state."""
        q = np.asarray(q_meas, dtype=float)
        self.dmp.reset(q)
        self._q_hold = q
        self.admittance.reset()
        self.evader.reset()
        self.pdg.reset(q)

    @property
    def finished(self) -> bool:
        return self.dmp.n >= self.rows - 1

    @property
    def tau_max_n(self) -> float:
        """The actuators' force limit the PD+G saturates at [N] (the watchdog's saturation level)."""
        return self.config.pdg.tau_max_n

    @property
    def row(self) -> int:
        """The profile row the phase has reached (0 to rows - 1)."""
        return min(self.dmp.n, self.rows - 1)

    @property
    def progress(self) -> float:
        """0-1 through the exercise."""
        return min(1.0, self.dmp.n / (self.rows - 1))

    @property
    def phase(self) -> float:
        """The canonical phase x (eq. 4): 1 at the start, decaying towards 0."""
        return self.dmp.x

    @property
    def y_ref(self) -> Array:
        """The profile's pose at the row the phase has reached (what the exercise asks for now)."""
        return self.y_demo[self.row]

    def update(
        self, m: Measurement, dt: float, rate: float = 1.0, *, hold: bool = False, stopping: bool = False
    ) -> TickOutput:
        """The loop's step: ``tick`` (or ``hold``), checked, and never raising.  ``stopping``: the loop is
        bringing the exercise to rest, and the evader aims ``stop_margin`` outside the singular band.

        A period that is not the controller's, an exception or a command that is not finite comes back as
        a TickOutput whose ``status`` says why, with zero forces: the loop brakes and faults on it.
        """
        if abs(dt - self.config.dt_s) > 1e-9:
            return self._failed(m, f"the loop's period {dt:g} s is not the controller's dt_s {self.config.dt_s:g} s")
        try:
            self.evader.set_margin(1.0 + self.config.stop_margin if stopping else 1.0)
            out = self.hold(m) if hold else self.tick(m, rate)
        except Exception as exc:  # the hot path must not raise into the loop: its fault names the cause
            return self._failed(m, f"internal error in the controller: {type(exc).__name__}: {exc}")
        t0, t1, t2, t3 = out.tau.tolist()
        isfinite = math.isfinite
        if not (isfinite(t0) and isfinite(t1) and isfinite(t2) and isfinite(t3)):
            return self._failed(m, "the controller's actuator command is not finite")
        return out

    def _failed(self, m: Measurement, why: str) -> TickOutput:
        try:
            ind = evaluate_pose(m.y, self.config.geom)
        except (ValueError, ArithmeticError):
            nan = math.nan
            ind = PoseIndices(np.full(4, nan), np.full((4, 4), nan), nan, np.full(6, nan), nan, (0, 0))
        zero = np.zeros(4)
        return TickOutput(
            zero, self._q_hold, zero, ind, zero, zero, zero, zero, False, False, self.phase, self.progress, why
        )

    def follow(self, m: Measurement, q_ref: Array, qd_ref: Array) -> TickOutput:
        """PD+G on a given joint reference (the loop's approach), checked like ``update`` and never raising;
        the DMP, its phase and every coupling stay as ``start`` left them."""
        try:
            ind = evaluate_pose(m.y, self.config.geom)
            tau = self.pdg.command(q_ref, qd_ref, m.q, m.y, ind.jd)
        except Exception as exc:
            return self._failed(m, f"internal error in the controller: {type(exc).__name__}: {exc}")
        if not np.all(np.isfinite(tau)):
            return self._failed(m, "the controller's actuator command is not finite")
        zero = np.zeros(4)
        f_meas = -platform_wrench_to_pose(m.wrench, m.y)
        return TickOutput(tau, q_ref, qd_ref, ind, zero, zero, zero, f_meas, False, False, self.dmp.x, 0.0)

    def hold(self, m: Measurement) -> TickOutput:
        """Pause: PD+G on the last reference at zero velocity; the phase and every coupling state frozen."""
        ind = evaluate_pose(m.y, self.config.geom)
        q_ref = self._q_hold
        zero = np.zeros(4)
        tau = self.pdg.command(q_ref, zero, m.q, m.y, ind.jd)
        return TickOutput(
            tau=tau,
            q_ref=q_ref,
            qd_ref=zero,
            indices=ind,
            f_eva=self.evader.force,
            f_adm=zero,
            f_h=self.admittance.f_h,
            f_meas=-platform_wrench_to_pose(m.wrench, m.y),
            evader_active=False,
            sing_pin=False,
            phase=self.dmp.x,
            progress=self.progress,
        )

    def tick(self, m: Measurement, rate: float = 1.0) -> TickOutput:
        """The 100 Hz step; ``rate`` < 1 slows the phase (1 runs the exercise as learned, 0 halts it).

        The 4-vectors go through it as lists of floats into the compiled kernels (controlcore/_kernels.c):
        a numpy call on 4 floats costs several times its arithmetic.
        """
        cfg = self.config
        y = m.y.tolist()
        kin = _kernels.pose_indices(*y, cfg.geom._scalars)
        ind, jd = pose_indices(*kin), kin[1]
        # e_F = F_ref - F_meas (eq. 14), F_meas the robot's wrench on the patient: minus the reading
        f_meas, e_f = _kernels.force_error(self.force.reference(self.dmp.x).tolist(), m.wrench.tolist(), y[2], y[3])
        k = self.evader.margin
        singular = ind.omega_min_deg < k * cfg.evader.omega_lim_deg or abs(ind.det_jd) < k * cfg.evader.det_lim
        sing_pin = cfg.sing_pin_enabled and singular
        if cfg.admittance_enabled:
            f_h = self.admittance.step(e_f, sing_pin)  # eq. 28
            adm = _kernels.matvec4(jd, f_h)  # f_C_adm = J_D F_H (eq. 27)
        else:
            f_h = adm = [0.0] * 4
        if cfg.evader_enabled:
            eva = self.evader.update(ind.omega_min_deg, ind.pair, ind.det_jd, self._scorer(m, y, jd, adm))
        else:
            eva = [0.0] * 4
        q_dmp, qd_ref = self.dmp.advance((eva, adm), rate)  # f_C = f_C_eva + f_C_adm (eq. 30)
        q_ref = [min(max(v, lo), hi) for v, lo, hi in zip(q_dmp, self._q_lo, self._q_hi, strict=True)]  # Fig. 1
        self._q_hold = q_ref_arr = np.array(q_ref)
        tau = self.pdg.command(q_ref, qd_ref, m.q.tolist(), y, jd)
        # positional, in the fields' order (keywords cost the tick another microsecond)
        return TickOutput(
            tau,  # tau
            q_ref_arr,  # q_ref
            np.array(qd_ref),  # qd_ref
            ind,  # indices
            np.array(eva),  # f_eva
            np.array(adm),  # f_adm
            np.array(f_h),  # f_h
            np.array(f_meas),  # f_meas
            cfg.evader_enabled and self.evader.active,  # evader_active
            sing_pin,  # sing_pin
            self.dmp.x,  # phase
            min(1.0, self.dmp.n / (self.rows - 1)),  # progress
        )

    def _scorer(self, m: Measurement, y: list[float], jd: list[list[float]], f_adm: list[float]) -> Score:
        """The evader's look-ahead: next DMP reference per candidate, its pose to first order, Omega_min."""
        steps, dmp, geom = self.config.lookahead_steps, self.dmp, self.config.geom

        def score(candidates: list[list[float]]) -> tuple[list[bool], list[float]]:
            free, gain = dmp.free_response(steps), dmp.coupling_gain(steps)
            return _kernels.lookahead(
                candidates, free, gain, f_adm, self._q_lo, self._q_hi, m.q.tolist(), y, jd, geom._scalars
            )

        return score
