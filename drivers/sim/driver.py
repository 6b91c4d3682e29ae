"""The simulated robot behind the control core's hardware interfaces (the default driver set).

``SimRobot`` implements ``PoseSource``, ``WrenchSource`` and ``Actuators``; the plant's state stays
private.  Time is the simulator's own: ``advance(dt_s)`` integrates the plant, holding the last actuator
command (zero-order hold), while the sensors sample on their own clocks:

* encoders: q = IK(y) quantised to ``encoder_resolution_m`` (1 µm);
* motion capture: y at 120 Hz (the paper's OptiTrack Flex 13), taken at the sample time within the
  plant step that reaches it and stamped with it, Gaussian noise 0.05 mm on xm, zm and 0.17 mrad on
  theta, psi (0.05 mm over the 0.3 m marker spread);
* F/T: the patient's wrench in {M} about Om at the last plant step, with a constant bias (drawn once,
  within +-2 N and +-0.1 N·m) and Gaussian noise at the FTN-Delta's resolution (0.065 N Fx, Fy;
  0.125 N Fz; 0.004 N·m), until ``tare()``.

Deterministic for a given seed: one numpy Generator draws every noise sample in a fixed order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controlcore import _kernels
from controlcore.interfaces import PoseSample, WrenchSample
from drivers.sim.patient import Patient, PatientSpec
from drivers.sim.plant import Plant, PlantParams

__all__ = ["SimConfig", "SimFaults", "SimRobot"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SimConfig:
    plant: PlantParams = field(default_factory=PlantParams)
    encoder_resolution_m: float = 1.0e-6
    mocap_rate_hz: float = 120.0
    mocap_noise: tuple[float, float, float, float] = (5.0e-5, 5.0e-5, 1.7e-4, 1.7e-4)  # m, m, rad, rad
    ft_noise: tuple[float, ...] = (0.065, 0.065, 0.125, 0.004, 0.004, 0.004)  # N x3, N·m x3
    ft_bias_max: tuple[float, float] = (2.0, 0.1)  # N, N·m
    drive_kp_n_per_m: float = 2.0e5  # the drives' position loop (position mode), at the plant rate
    drive_kd_n_s_per_m: float = 4.0e3

    def __post_init__(self) -> None:
        if not (self.encoder_resolution_m > 0.0 and math.isfinite(self.encoder_resolution_m)):
            raise ValueError("encoder_resolution_m must be a positive length in m")
        if not (self.mocap_rate_hz > 0.0 and math.isfinite(self.mocap_rate_hz)):
            raise ValueError("mocap_rate_hz must be a positive rate in Hz")
        if len(self.mocap_noise) != 4 or len(self.ft_noise) != 6:
            raise ValueError("mocap_noise has 4 standard deviations and ft_noise 6")


@dataclass
class SimFaults:
    """Sensor faults injected into the simulator (fault tests, rehearsals of what the watchdogs do)."""

    pose_frozen: bool = False  # the motion capture stops delivering: its last sample goes stale
    wrench_frozen: bool = False  # the F/T box stops streaming
    pose_nan: bool = False  # the motion capture delivers NaN
    wrench_nan: bool = False
    encoder_nan: bool = False
    encoder_offset_m: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # a slipped encoder


class SimRobot:
    """A simulated robot and its sensors, stepped in simulated time."""

    def __init__(
        self,
        y0: ArrayLike,
        patient: PatientSpec | None = None,
        config: SimConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.config = config or SimConfig()
        self._plant = Plant(self.config.plant, y0)
        self._patient = Patient(patient or PatientSpec(), y0)
        self._rng = np.random.default_rng(seed)
        self._tau = [0.0] * 4  # the held command, plain floats for the plant
        self._enabled = False
        self._plant.set_brake(True)
        c = self.config
        self._mocap_sigma = list(c.mocap_noise)
        self._ft_sigma = list(c.ft_noise)
        self._ft_bias = (self._rng.uniform(-1.0, 1.0, 6) * np.repeat(c.ft_bias_max, 3)).tolist()
        self._ft_tare = [0.0] * 6
        self._mocap_period = 1.0 / c.mocap_rate_hz
        self._next_mocap = 0.0
        self._pose = PoseSample(0.0, self._plant.y.copy())
        self.faults = SimFaults()
        self._q_target: Array | None = None
        self._q_target_list = [0.0] * 4
        self._wrench_last: WrenchSample | None = None
        self._w_patient = [0.0, 0.0, 0.0, 0.0]
        self._sample_mocap()

    @property
    def time_s(self) -> float:
        return self._plant.t_s

    def advance(self, dt_s: float) -> None:
        """Integrate the plant for dt_s [s] under the held command.

        dt_s is a whole number of plant steps: of params.step_s (2 ms), or for a period that is not
        (an odd number of milliseconds), of half of it (1 ms).
        """
        plant = self._plant
        h = self._plant_step(dt_s)
        if h != plant.step_s:
            plant.set_step(h)
        patient, step = self._patient, plant.step
        force = None if patient.none else patient.force  # no patient: W_ext stays 0
        tau = [0.0] * 4 if plant.braked else self._tau
        servo = self._q_target is not None and not plant.braked
        for _ in range(round(dt_s / h)):
            if servo:
                tau = self._position_servo()
            t0, y0 = plant.t_s, plant._y
            if force is not None:
                self._w_patient = force(t0, y0, plant._v)
            step(tau, self._w_patient)
            # Only the motion capture samples on its own clock; the F/T (1 kHz and faster on the real
            # box) is read as its latest sample, drawn when read.
            if plant.t_s + 1e-12 >= self._next_mocap:
                self._sample_mocap(t0, y0)

    def _plant_step(self, dt_s: float) -> float:
        step_s = self.config.plant.step_s
        for h in (step_s, 0.5 * step_s):
            n = round(dt_s / h)
            if n >= 1 and abs(n * h - dt_s) <= 1e-9:
                return h
        raise ValueError(f"dt_s = {dt_s} s is not a whole number of {0.5 * step_s} s plant steps")

    def _position_servo(self) -> list[float]:
        # The drives' own position loop, at the plant rate: PD on the lengths, saturated like any command.
        (q0, q1, q2, q3), jd = self._plant.kinematics()
        v0, v1, v2, v3 = self._plant._v
        t0, t1, t2, t3 = self._q_target_list
        kp, kd, limit = self.config.drive_kp_n_per_m, self.config.drive_kd_n_s_per_m, self.config.plant.tau_max_n
        tau = []
        for t, q, (j0, j1, j2, j3) in ((t0, q0, jd[0]), (t1, q1, jd[1]), (t2, q2, jd[2]), (t3, q3, jd[3])):
            f = kp * (t - q) - kd * (j0 * v0 + j1 * v1 + j2 * v2 + j3 * v3)
            tau.append(-limit if f < -limit else limit if f > limit else f)
        return tau

    def _sample_mocap(self, t0: float | None = None, y0: list[float] | None = None) -> None:
        """The pose at the sample time, within the plant step from (t0, y0) that reached it.

        The plant moves at a constant rate within a step, so the pose at the 120 Hz clock's tick is
        the linear interpolation of the step's ends (without t0, y0: the current pose).
        """
        plant = self._plant
        t_m = self._next_mocap
        self._next_mocap += self._mocap_period
        if self.faults.pose_frozen:
            return
        n0, n1, n2, n3 = self._rng.standard_normal(4).tolist()
        (s0, s1, s2, s3), (p0, p1, p2, p3) = self._mocap_sigma, plant._y
        if y0 is not None and t0 is not None and t_m < plant.t_s:
            a = max(0.0, (t_m - t0) / (plant.t_s - t0))
            (o0, o1, o2, o3), b = y0, 1.0 - a
            p0, p1, p2, p3 = b * o0 + a * p0, b * o1 + a * p1, b * o2 + a * p2, b * o3 + a * p3
        else:
            t_m = plant.t_s
        y = np.array([p0 + n0 * s0, p1 + n1 * s1, p2 + n2 * s2, p3 + n3 * s3])
        if self.faults.pose_nan:
            y = np.full(4, np.nan)
        self._pose = PoseSample(t_m, y)

    # PoseSource
    def read_pose(self) -> PoseSample:
        return self._pose

    # WrenchSource
    def _wrench_raw(self) -> list[float]:
        y = self._plant._y
        w0, w1, w2, w3, w4, w5 = _kernels.pose_to_wrench(self._w_patient, y[2], y[3])
        b0, b1, b2, b3, b4, b5 = self._ft_bias
        s0, s1, s2, s3, s4, s5 = self._ft_sigma
        n0, n1, n2, n3, n4, n5 = self._rng.standard_normal(6).tolist()
        return [
            w0 + b0 + n0 * s0,
            w1 + b1 + n1 * s1,
            w2 + b2 + n2 * s2,
            w3 + b3 + n3 * s3,
            w4 + b4 + n4 * s4,
            w5 + b5 + n5 * s5,
        ]

    def read_wrench(self) -> WrenchSample:
        if self.faults.wrench_frozen and self._wrench_last is not None:
            return self._wrench_last
        if self.faults.wrench_nan:
            w = np.full(6, np.nan)
        else:
            (r0, r1, r2, r3, r4, r5), (t0, t1, t2, t3, t4, t5) = self._wrench_raw(), self._ft_tare
            w = np.array([r0 - t0, r1 - t1, r2 - t2, r3 - t3, r4 - t4, r5 - t5])
        self._wrench_last = WrenchSample(self._plant.t_s, w)
        return self._wrench_last

    def tare(self) -> None:
        """Zero the sensor on the mean of 100 samples (0.1 s at the sensor's 1 kHz), as one does in practice."""
        self._ft_tare = np.mean([self._wrench_raw() for _ in range(100)], axis=0).tolist()

    # Actuators
    def read_positions(self) -> Array:
        if self.faults.encoder_nan:
            return np.full(4, np.nan)
        (q0, q1, q2, q3), (o0, o1, o2, o3) = self._plant.kinematics()[0], self.faults.encoder_offset_m
        res = self.config.encoder_resolution_m
        c0, c1, c2, c3 = (q0 + o0) / res, (q1 + o1) / res, (q2 + o2) / res, (q3 + o3) / res
        isfinite = math.isfinite
        if not (isfinite(c0) and isfinite(c1) and isfinite(c2) and isfinite(c3)):
            return np.round(np.array([c0, c1, c2, c3])) * res  # a diverged plant: round() would raise on NaN
        # round() rounds half to even as np.round does, so the counts are the same
        return np.array([round(c0) * res, round(c1) * res, round(c2) * res, round(c3) * res])

    def command_force(self, tau_n: Array) -> Array:
        tau = np.asarray(tau_n, dtype=float)
        if tau.shape != (4,):
            raise ValueError("an actuator command is 4 finite forces in N")
        t0, t1, t2, t3 = tau.tolist()
        isfinite = math.isfinite
        if not (isfinite(t0) and isfinite(t1) and isfinite(t2) and isfinite(t3)):
            raise ValueError("an actuator command is 4 finite forces in N")
        if not self._enabled:
            return np.zeros(4)
        self._q_target = None
        lim = self.config.plant.tau_max_n
        # unrolled over the 4 actuators; a command within the limits is sent as it is
        c0 = -lim if t0 < -lim else lim if t0 > lim else t0
        c1 = -lim if t1 < -lim else lim if t1 > lim else t1
        c2 = -lim if t2 < -lim else lim if t2 > lim else t2
        c3 = -lim if t3 < -lim else lim if t3 > lim else t3
        self._tau = sent = [c0, c1, c2, c3]
        return tau.copy() if sent == [t0, t1, t2, t3] else np.array(sent)

    def command_position(self, q_m: Array) -> Array:
        """Position mode: the drives servo the lengths to q_m [m] (clipped to the actuator ranges)."""
        q = np.asarray(q_m, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)):
            raise ValueError("a position command is 4 finite lengths in m")
        geom = self.config.plant.geom
        target = np.clip(q, geom.q_min, geom.q_max)
        if self._enabled:
            self._q_target = target
            self._q_target_list = target.tolist()
        return target

    def enable(self) -> None:
        self._enabled = True
        self._plant.set_brake(False)

    def brake(self) -> None:
        self._enabled = False
        self._tau = [0.0] * 4
        self._q_target = None
        self._plant.set_brake(True)

    def fault(self) -> str | None:
        if True not in self._plant.end_stop:
            return None
        for i, stop in enumerate(self._plant.end_stop):
            if stop:
                return f"actuator {i + 1} is at its end stop"
        return None

    def ground_truth(self) -> tuple[Array, Array]:
        """The plant's true pose and velocity, for tests and experiment metrics only (not an interface)."""
        return self._plant.y.copy(), self._plant.yd.copy()

    def patient_force(self) -> Array:
        """The true generalized force the patient applies now (tests and metrics only)."""
        return np.array(self._w_patient)
