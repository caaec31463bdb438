"""Disturbances of the closed loop: a heavier arm, wind on the body, noisy sensors, a start offset.

Everything here is seeded: the wind profile and the sensor noise draw from generators that
:func:`generators` spawns from one seed, so the same seed gives the same run.

=======================  =======  ============================================================
field                    unit     meaning
=======================  =======  ============================================================
arm_mass_scale           -        multiplies every arm link's mass and inertia
wind_force               N        constant force (x, z) on the body (world axes)
gust_amplitude           N        peak force of one gust
gust_duration            s        length of one gust (a 1 - cos pulse)
gust_rate                1/s      mean number of gusts per second (Poisson arrivals; 0: none)
position_noise           m        standard deviation of a position measurement (x and z)
attitude_noise           rad      standard deviation of a pitch measurement
gyro_noise               rad/s    standard deviation of a pitch-rate (gyroscope) measurement
position_rate            Hz       position measurements per second (GNSS / motion capture)
attitude_rate            Hz       attitude measurements per second; the pose filter's rate
initial_offset           m        true start position minus the planned one (x, z)
initial_pitch_offset     rad      true start pitch minus the planned one
use_estimate             -        controllers read the filter's estimate instead of the truth
estimator                -        "ekf" or "ukf" (:mod:`uavarm.estimation`)
=======================  =======  ============================================================

The named **conditions** (:data:`CONDITIONS`) pair a base mode with a disturbance: the cells
of ``uavarm compare``, the environment's conditions and the DQN's training conditions;
:func:`condition_setup` gives a scenario's base mode and disturbance under one of them.

A gust starts at a Poisson arrival time, lasts ``gust_duration`` and has the shape
``F(t) = A d (1 - cos(2 pi (t - t_g) / gust_duration)) / 2``: its peak ``A`` is drawn uniformly in
[0.5, 1] x ``gust_amplitude``, its direction ``d`` within 30 degrees of +x or -x (each sign equally
likely).
"""

from __future__ import annotations

import copy
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavarm.errors import ModelError, SimulationError
from uavarm.model import AerialManipulator

ESTIMATORS = ("ekf", "ukf")
_GUST_CONE = math.pi / 6  # [rad] a gust's direction lies within this of the x axis


def _finite(name: str, v: float, *, positive: bool = False, nonneg: bool = False) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise SimulationError(f"disturbance: {name} must be a finite number, got {v!r}")
    if positive and v <= 0.0:
        raise SimulationError(f"disturbance: {name} must be > 0, got {v!r}")
    if nonneg and v < 0.0:
        raise SimulationError(f"disturbance: {name} must be >= 0, got {v!r}")


@dataclass(frozen=True)
class Disturbance:
    """What disturbs the closed loop (table in the module docstring). The default disturbs
    nothing except that the sensors are exact and the controllers read the truth.

    Raises
    ------
    SimulationError
        For a non-positive mass scale, gust duration or measurement rate, a negative noise,
        amplitude or gust rate, a non-finite value or an unknown estimator.
    """

    arm_mass_scale: float = 1.0  # [-]
    wind_force: tuple[float, float] = (0.0, 0.0)  # [N] world (x, z)
    gust_amplitude: float = 0.0  # [N]
    gust_duration: float = 1.0  # [s]
    gust_rate: float = 0.0  # [1/s]
    position_noise: float = 0.0  # [m] standard deviation
    attitude_noise: float = 0.0  # [rad] standard deviation
    gyro_noise: float = 0.0  # [rad/s] standard deviation
    position_rate: float = 50.0  # [Hz]
    attitude_rate: float = 100.0  # [Hz] also the pose filter's rate
    initial_offset: tuple[float, float] = (0.0, 0.0)  # [m] (x, z)
    initial_pitch_offset: float = 0.0  # [rad]
    use_estimate: bool = False
    estimator: str = "ekf"

    def __post_init__(self) -> None:
        _finite("arm_mass_scale", self.arm_mass_scale, positive=True)
        for name in ("gust_amplitude", "gust_rate", "position_noise", "attitude_noise",
                     "gyro_noise"):
            _finite(name, getattr(self, name), nonneg=True)
        for name in ("gust_duration", "position_rate", "attitude_rate"):
            _finite(name, getattr(self, name), positive=True)
        _finite("initial_pitch_offset", self.initial_pitch_offset)
        for name in ("wind_force", "initial_offset"):
            v = getattr(self, name)
            if len(v) != 2:
                raise SimulationError(f"disturbance: {name} must be a pair (x, z), got {v!r}")
            for c in v:
                _finite(name, c)
            object.__setattr__(self, name, (float(v[0]), float(v[1])))
        if not isinstance(self.use_estimate, bool):
            raise SimulationError(f"disturbance: use_estimate must be true or false, got "
                                  f"{self.use_estimate!r}")
        if self.estimator not in ESTIMATORS:
            raise SimulationError(f"disturbance: estimator {self.estimator!r} is not one of "
                                  f"{', '.join(ESTIMATORS)}")

    @classmethod
    def from_spec(cls, spec, **overrides) -> Disturbance:
        """From a scenario's ``[disturbance]`` section (a ``DisturbanceSpec``), with overrides."""
        kw = {f: getattr(spec, f) for f in cls.__dataclass_fields__ if hasattr(spec, f)}
        kw.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**kw)


def generators(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent generators (wind, sensors) spawned from ``seed``."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise SimulationError(f"seed must be an integer >= 0, got {seed!r}")
    wind, sensors = np.random.SeedSequence(int(seed)).spawn(2)
    return np.random.default_rng(wind), np.random.default_rng(sensors)


def wind_profile(d: Disturbance, t: NDArray[np.float64],
                 rng: np.random.Generator) -> NDArray[np.float64]:
    """Wind force (len(t), 2) [N] on the body at times ``t`` [s] (module docstring).

    Gust arrivals are drawn over ``[t[0] - gust_duration, t[-1]]`` so that a gust may already be
    blowing at the start.
    """
    t = np.asarray(t, dtype=float)
    out = np.empty((t.size, 2))
    out[:] = d.wind_force
    if d.gust_rate <= 0.0 or d.gust_amplitude <= 0.0 or t.size == 0:
        return out
    t0, t1 = float(t[0]) - d.gust_duration, float(t[-1])
    n = int(rng.poisson(d.gust_rate * (t1 - t0)))
    starts = np.sort(rng.uniform(t0, t1, n))
    peaks = d.gust_amplitude * rng.uniform(0.5, 1.0, n)
    angles = rng.uniform(-_GUST_CONE, _GUST_CONE, n) + np.pi * (rng.random(n) < 0.5)
    for ts, a, ang in zip(starts, peaks, angles, strict=True):
        s = (t - ts) / d.gust_duration
        on = (s >= 0.0) & (s <= 1.0)
        shape = 0.5 * a * (1.0 - np.cos(2.0 * np.pi * s[on]))
        out[on, 0] += shape * math.cos(ang)
        out[on, 1] += shape * math.sin(ang)
    return out


class Sensors:
    """Noisy measurements of the base: position (x, z) [m], pitch [rad] and pitch rate [rad/s]
    (the inertial unit's gyroscope).

    Parameters
    ----------
    d
        The noise levels (``position_noise``, ``attitude_noise``, ``gyro_noise``).
    rng
        The generator of every noise sample.
    """

    def __init__(self, d: Disturbance, rng: np.random.Generator) -> None:
        self.position_sigma = float(d.position_noise)  # [m]
        self.attitude_sigma = float(d.attitude_noise)  # [rad]
        self.gyro_sigma = float(d.gyro_noise)  # [rad/s]
        self._rng = rng

    def position(self, q_base: NDArray[np.float64]) -> NDArray[np.float64]:
        """A measurement (2,) [m] of the true position ``q_base[:2]``."""
        return q_base[:2] + self.position_sigma * self._rng.standard_normal(2)

    def attitude(self, q_base: NDArray[np.float64]) -> float:
        """A measurement [rad] of the true pitch ``q_base[2]``."""
        return float(q_base[2] + self.attitude_sigma * self._rng.standard_normal())

    def gyro(self, v_base: NDArray[np.float64]) -> float:
        """A measurement [rad/s] of the true pitch rate ``v_base[2]``."""
        return float(v_base[2] + self.gyro_sigma * self._rng.standard_normal())


def scale_arm_mass(robot: AerialManipulator, scale: float) -> AerialManipulator:
    """The same robot with every arm link's mass and inertia multiplied by ``scale``.

    The URDF file is read again and edited (``<mass>`` and ``<inertia>`` of every link below the
    first arm joint), so the result is a fresh :class:`AerialManipulator` built by Pinocchio
    like any other variant; ``scale == 1`` returns a copy of ``robot`` with its own Pinocchio
    data and buffers, so that no two runs share the state of one robot object.

    Raises
    ------
    ModelError
        When the robot was not loaded from a file (nothing to re-read), or for a bad scale.
    """
    if not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0):
        raise ModelError(f"arm mass scale must be > 0, got {scale!r}")
    if scale == 1.0:
        return copy.deepcopy(robot)
    path = Path(robot.source)
    if not path.is_file():
        raise ModelError(f"{robot.source}: the arm mass can only be scaled for a robot loaded "
                         f"from a URDF file")
    root = ET.fromstring(path.read_text(encoding="utf-8"))
    joints = {j.get("name"): j for j in root.iter("joint")}
    children: dict[str, list[str]] = {}
    for j in joints.values():
        parent, child = j.find("parent"), j.find("child")
        if parent is not None and child is not None:
            children.setdefault(parent.get("link"), []).append(child.get("link"))
    first = joints[robot.arm_joints[0].name].find("child").get("link")
    arm_links, todo = set(), [first]
    while todo:
        link = todo.pop()
        arm_links.add(link)
        todo.extend(children.get(link, []))
    for link in root.iter("link"):
        if link.get("name") not in arm_links:
            continue
        inertial = link.find("inertial")
        if inertial is None:
            continue
        mass = inertial.find("mass")
        if mass is not None:
            mass.set("value", repr(float(mass.get("value")) * scale))
        inertia = inertial.find("inertia")
        if inertia is not None:
            for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                if inertia.get(key) is not None:
                    inertia.set(key, repr(float(inertia.get(key)) * scale))
    text = ET.tostring(root, encoding="unicode")
    return AerialManipulator.from_xml(text, ee_frame=robot.ee_frame, thrust=robot.thrust,
                                      source=f"{robot.source} (arm mass x{scale:g})",
                                      lock=dict(robot.locked))


# ---------------------------------------------------------------------- named conditions
HEAVY_SCALE = 2.0  # [-] the heavy arm: link masses doubled (urdf quadrotor_2link_heavy)

#: The named conditions: (name, base mode, arm mass factor, changes to the scenario's
#: ``[disturbance]``).
CONDITIONS: tuple[tuple[str, str, float, dict[str, Any]], ...] = (
    ("prescribed", "prescribed", 1.0, {}),
    ("free", "free", 1.0, {}),
    ("free, heavy arm", "free", HEAVY_SCALE, {}),
    ("free, gusts", "free", 1.0, {"gust_amplitude": 2.0, "gust_rate": 0.5,
                                  "gust_duration": 0.5}),
    ("free, noisy estimate", "free", 1.0, {"position_noise": 0.01, "attitude_noise": 0.005,
                                           "use_estimate": True}),
)
CONDITION_NAMES: tuple[str, ...] = tuple(c[0] for c in CONDITIONS)


def condition_setup(scenario, condition: str) -> tuple[str, Disturbance]:
    """The base mode and the disturbance of the condition named ``condition`` on ``scenario``
    (its ``[disturbance]``, the arm mass scaled by the condition's factor).

    Raises
    ------
    SimulationError
        For a name not among :data:`CONDITIONS`.
    """
    named = {c[0]: c for c in CONDITIONS}
    if condition not in named:
        raise SimulationError(f"condition {condition!r} is not one of {', '.join(named)}")
    _, mode, factor, changes = named[condition]
    d0 = Disturbance.from_spec(scenario.disturbance)
    return mode, replace(d0, arm_mass_scale=d0.arm_mass_scale * factor, **changes)
