"""Cases with hidden effects on another engine (MuJoCo), to tune and to validate the diagnosis.

Each case is a hanging log (base clamped, 40 s) and a squat log (foot on the ground, no rail
encoder, 40 s), both the thesis's experiment settings (:func:`calib.synth.synthesize`), run in
MuJoCo with the hidden effects. Three separate sets:

- :data:`TUNING`: what the thresholds of :func:`calib.diagnose.diagnose` were chosen on;
- :data:`VALIDATION`: other seeds and other effect values, never used for tuning: the figures
  reported in the README come from this set;
- :data:`PROBE`: made afterwards by a reviewer who did not tune anything, with effects and
  settings neither set has: values near the practical minimums and large ones, effects the
  other sets never hide (joint viscous friction, backlash), a 1-period delay that must not be
  reported, three-effect combinations, other sensor noise and other log lengths.

:func:`check` compares a diagnosis with the truth: exactly the hidden effects found, their values
within a tolerance, and the residual after the correction against the noise floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hopper_rt.calib.synth import synthesize, truth_robot, write_synth
from hopper_rt.core.effects import EFFECTS
from hopper_rt.core.robot import RobotConfig
from hopper_rt.core.sensors import SensorNoise

__all__ = ["Case", "TUNING", "VALIDATION", "PROBE", "SETS", "generate", "check", "CI_CASES",
           "PROBE_CI_CASES", "PROBE_KNOWN_LIMITS", "engine_robot", "ENGINE_CANNOT_EXPRESS",
           "expected_effects"]


@dataclass(frozen=True)
class Case:
    """One data set: hidden effects and seeds.

    Attributes:
        name: short name.
        hidden: effect -> parameters added to the robot file's model (the truth).
        seed: seed of the hanging log; the squat log uses ``seed + 500``.
        seconds: length of each log [s] (of the hanging log when ``squat_seconds`` is set).
        squat_seconds: length of the squat log [s] (None: ``seconds``).
        noise: the sensors' noise (None: the engine's default; MuJoCo and PyBullet: 17-bit
            encoders, 0.01 rad/s, 0.3 N m).
        engine: ``mujoco``, or ``pybullet`` (a third engine; the hanging log only).

    """

    name: str
    hidden: dict[str, dict[str, float]] = field(default_factory=dict)
    seed: int = 1
    seconds: float = 40.0
    squat_seconds: float | None = None
    noise: SensorNoise | None = None
    engine: str = "mujoco"

    @property
    def experiments(self) -> tuple[str, ...]:
        """The experiments logged (PyBullet: hanging only)."""
        return ("hanging",) if self.engine == "pybullet" else ("hanging", "squat")


ENGINE_CANNOT_EXPRESS: dict[str, tuple[str, ...]] = {"pybullet": ("armature",)}
"""Nominal effects an engine's model format cannot hold (a URDF has no reflected rotor
inertia): that engine's rig, and the model it is analysed with, go without them."""


def engine_robot(robot: RobotConfig, engine: str) -> RobotConfig:
    """Return the robot as ``engine`` can model it: the robot file less what it cannot express.

    That is the engine's nominal rig and the model a user analyses its logs with (for PyBullet,
    ``hopper model copy ghent`` with the ``[effects.armature]`` table deleted).
    """
    drop = ENGINE_CANNOT_EXPRESS.get(engine, ())
    if not drop:
        return robot
    return robot.with_effects({k: v for k, v in robot.effects.to_table().items()
                               if k not in drop})


TUNING: tuple[Case, ...] = (
    Case("clean-a", {}, 11),
    Case("clean-b", {}, 12),
    Case("coulomb", {"joint_coulomb": {"hip": 3.0, "knee": 5.0}}, 13),
    Case("small-coulomb", {"joint_coulomb": {"hip": 0.8, "knee": 0.8}}, 14),
    Case("payload", {"payload": {"mass": 4.0}}, 15),
    Case("rail-coulomb", {"rail_coulomb": {"f": 8.0}}, 16),
    Case("rail-viscous", {"rail_viscous": {"b": 20.0}}, 17),
    Case("spring", {"joint_spring": {"hip": 15.0, "knee": 10.0, "rest_hip": 0.3,
                                     "rest_knee": -1.0}}, 18),
    Case("delay", {"delay": {"seconds": 0.006}}, 19),
    Case("armature", {"armature": {"hip": 0.2, "knee": 0.15}}, 20),
    Case("torque-scale", {"torque_scale": {"hip": 1.1, "knee": 0.9}}, 21),
    Case("encoder-offset", {"encoder_offset": {"hip": 0.05}}, 22),
    Case("coulomb+payload", {"joint_coulomb": {"hip": 5.0, "knee": 5.0},
                             "payload": {"mass": 4.0}}, 23),
    Case("coulomb+armature+spring", {"joint_coulomb": {"hip": 3.0, "knee": 4.0},
                                     "armature": {"hip": 0.15, "knee": 0.1},
                                     "joint_spring": {"knee": 10.0, "rest_knee": -1.0}}, 24),
    Case("scale+rail-viscous", {"torque_scale": {"hip": 1.08, "knee": 1.08},
                                "rail_viscous": {"b": 15.0}}, 25),
    Case("offset+coulomb", {"encoder_offset": {"hip": 0.04}, "joint_coulomb":
                            {"hip": 2.0, "knee": 3.0}}, 26),
)
"""The tuning set (seeds 11-26)."""

VALIDATION: tuple[Case, ...] = (
    Case("clean-a", {}, 101),
    Case("clean-b", {}, 102),
    Case("coulomb", {"joint_coulomb": {"hip": 4.0, "knee": 2.5}}, 103),
    Case("small-coulomb", {"joint_coulomb": {"hip": 0.6, "knee": 1.0}}, 104),
    Case("payload", {"payload": {"mass": 2.5}}, 105),
    Case("rail-coulomb", {"rail_coulomb": {"f": 12.0}}, 106),
    Case("rail-viscous", {"rail_viscous": {"b": 12.0}}, 107),
    Case("spring", {"joint_spring": {"hip": 0.0, "knee": 8.0, "rest_knee": -0.9}}, 108),
    Case("delay", {"delay": {"seconds": 0.004}}, 109),
    Case("armature", {"armature": {"hip": 0.1, "knee": 0.25}}, 110),
    Case("torque-scale", {"torque_scale": {"hip": 0.92, "knee": 1.06}}, 111),
    Case("encoder-offset", {"encoder_offset": {"knee": -0.04}}, 112),
    Case("coulomb+payload", {"joint_coulomb": {"hip": 3.0, "knee": 4.0},
                             "payload": {"mass": 3.0}}, 113),
    Case("coulomb+armature+spring", {"joint_coulomb": {"hip": 2.0, "knee": 3.0},
                                     "armature": {"hip": 0.12, "knee": 0.12},
                                     "joint_spring": {"knee": 6.0, "rest_knee": -1.1}}, 114),
    Case("scale+rail-viscous", {"torque_scale": {"hip": 0.94, "knee": 0.94},
                                "rail_viscous": {"b": 10.0}}, 115),
    Case("offset+delay", {"encoder_offset": {"hip": 0.03}, "delay": {"seconds": 0.005}}, 116),
)
"""The validation set (seeds 101-116, other values): the README's figures."""

PROBE: tuple[Case, ...] = (
    Case("clean-quiet", {}, 201,
         noise=SensorNoise.encoder_bits(19, velocity_std_rad_s=0.003, torque_std_nm=0.1)),
    Case("clean-noisy", {}, 202,
         noise=SensorNoise.encoder_bits(14, velocity_std_rad_s=0.03, torque_std_nm=1.0)),
    Case("clean-20s-60s", {}, 203, seconds=20.0, squat_seconds=60.0),
    Case("joint-viscous", {"joint_viscous": {"hip": 2.0, "knee": 3.0}}, 204),
    Case("small-payload", {"payload": {"mass": 0.5}}, 205),
    Case("small-scale", {"torque_scale": {"knee": 0.96}}, 206),
    Case("small-armature", {"armature": {"hip": 0.06}}, 207),
    Case("small-offset", {"encoder_offset": {"hip": 0.015}}, 208),
    Case("delay-1", {"delay": {"seconds": 0.001}}, 209),
    Case("delay-3", {"delay": {"seconds": 0.003}}, 210),
    Case("backlash", {"backlash": {"hip": 0.006, "knee": 0.008}}, 211),
    Case("large-coulomb", {"joint_coulomb": {"hip": 12.0, "knee": 15.0}}, 212),
    Case("large-payload", {"payload": {"mass": 8.0}}, 213),
    Case("stiff-spring", {"joint_spring": {"hip": 30.0, "knee": 25.0, "rest_hip": 0.4,
                                           "rest_knee": -1.3}}, 214),
    Case("offset+payload+scale", {"encoder_offset": {"hip": 0.03},
                                  "payload": {"mass": 2.0},
                                  "torque_scale": {"hip": 0.95, "knee": 0.95}}, 215),
    Case("rail+joint-coulomb", {"rail_coulomb": {"f": 6.0},
                                "joint_coulomb": {"hip": 2.0, "knee": 1.5}}, 216),
    Case("delay-3+armature", {"delay": {"seconds": 0.003},
                              "armature": {"hip": 0.08, "knee": 0.1}}, 217),
    Case("viscous+spring-20s-60s", {"joint_viscous": {"hip": 1.5, "knee": 1.5},
                                    "joint_spring": {"knee": 4.0, "rest_knee": -1.0}},
         218, seconds=20.0, squat_seconds=60.0),
    # a third engine, Bullet (hanging logs only; analysed with the robot file less armature)
    Case("pb-clean-a", {}, 301, engine="pybullet"),
    Case("pb-clean-b", {}, 302, engine="pybullet"),
    Case("pb-coulomb", {"joint_coulomb": {"hip": 3.0, "knee": 2.0}}, 303, engine="pybullet"),
    Case("pb-torque-scale", {"torque_scale": {"hip": 0.93, "knee": 1.05}}, 304,
         engine="pybullet"),
    Case("pb-encoder-offset", {"encoder_offset": {"knee": 0.03}}, 305, engine="pybullet"),
)
"""The probe set (seeds 201-218 on MuJoCo, 301-305 on PyBullet): made by a reviewer after the
tuning, nothing chosen on it."""

PROBE_KNOWN_LIMITS: dict[str, str] = {
    "backlash": "the test plants apply the library's first-order backlash to the command torque "
                "within the tick: the encoder jumps across the gap whenever the noisy command "
                "crosses zero, which in the squat's stance impedance becomes a limit cycle and "
                "a floor 40 x too high; a real gap needs a plant with motor and link apart",
}
"""Probe cases the diagnosis is not validated on, and why (it must still invent nothing)."""

SETS: dict[str, tuple[Case, ...]] = {"tuning": TUNING, "validation": VALIDATION, "probe": PROBE}
"""The case sets by name."""

CI_CASES = ("clean-a", "coulomb+payload")
"""The representative validation cases that run in CI (all of them run under ``-m slow``)."""

PROBE_CI_CASES = ("offset+payload+scale",)
"""The representative probe case that runs in CI (all of them run under ``-m slow``)."""


def generate(case: Case, robot: RobotConfig, controller: Any, folder: str | Path,
             engine: str | None = None, *, limits: Any) -> list[Path]:
    """Write the case's logs (hanging, and squat) into ``folder``; returns their paths.

    ``engine``: None for the case's own. ``limits``: the safety supervisor's (the robot file's
    ground stage).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    engine = case.engine if engine is None else engine
    robot = engine_robot(robot, engine)
    paths = []
    squat_s = case.seconds if case.squat_seconds is None else case.squat_seconds
    runs = (("hanging", case.seed, case.seconds), ("squat", case.seed + 500, squat_s))
    for exp, seed, seconds in (r for r in runs if r[0] in case.experiments):
        cols = synthesize(robot, controller, exp, seconds, seed, case.hidden,
                          limits=limits, engine=engine, noise=case.noise)
        paths.append(write_synth(folder / f"{case.name}_{exp}.csv", cols))
    return paths


def _truth_values(robot: RobotConfig, case: Case) -> dict[str, dict[str, float]]:
    """Return the hidden effects' true totals (the robot file's value plus the hidden one)."""
    eff = truth_robot(robot, case.hidden).effects.to_table()
    return {name: {k: float(v) for k, v in eff[name].items()
                   if isinstance(v, (int, float)) and not isinstance(v, bool)}
            for name in case.hidden}


def expected_effects(case: Case, robot: RobotConfig) -> list[str]:
    """Return the hidden effects the diagnosis must report (sorted).

    Those with a parameter that moves from the robot file's value by at least the effect's
    declared practical minimum (:attr:`hopper_rt.core.effects.Effect.practical_min`).
    """
    base = robot.effects.to_table()
    truth = _truth_values(robot, case)
    out = []
    for name, params in truth.items():
        mins = EFFECTS[name].practical_min
        nominal = {p.name: p.nominal for p in EFFECTS[name].params} | {
            k: v for k, v in base.get(name, {}).items() if isinstance(v, (int, float))}
        if not mins or any(abs(params.get(k, nominal.get(k, 0.0)) - nominal.get(k, 0.0)) >= m
                           for k, m in mins.items()):
            out.append(name)
    return sorted(out)


def check(case: Case, robot: RobotConfig, diagnosis: Any, *, rel_tol: float = 0.25,
          floor_factor: float = 1.5) -> dict[str, Any]:
    """Compare a diagnosis with the case's truth.

    A hidden effect whose change is below the effect's practical minimum (a 1-period delay)
    must *not* be reported: ``expected`` lists the hidden effects above their minimums.

    Returns:
        ``found`` (effects reported missing), ``exact`` (exactly the expected ones), ``values``
        (per hidden parameter: true total, found total, error relative to the hidden change,
        e.g. 0.2 kg m^2 of armature on top of the nominal 0.43), ``values_ok`` (all within
        ``rel_tol``; a rest angle within 0.1 rad), ``after_vs_floor`` (per equation) and
        ``at_floor`` (all within ``floor_factor``).

    """
    found = sorted({c.effect for c in diagnosis.missing})
    hidden = sorted(case.hidden)
    expected = expected_effects(case, robot)
    truth = {k: v for k, v in _truth_values(robot, case).items() if k in expected}
    got = {c.effect: c.params for c in diagnosis.missing}
    values: dict[str, Any] = {}
    ok = True
    for name, params in truth.items():
        for k, v in params.items():
            if k not in case.hidden[name]:
                continue  # only the parameters the case sets
            f = got.get(name, {}).get(k, math.nan)
            if k.startswith("rest_"):
                if case.hidden[name].get(k.removeprefix("rest_"), 0.0) == 0.0:
                    continue  # no spring on that joint: its rest angle means nothing
                err = abs(f - v)
                good = err <= 0.1
            else:
                nominal = next(p.nominal for p in EFFECTS[name].params if p.name == k)
                ref = abs(case.hidden[name][k] - nominal)  # relative to the hidden change
                err = abs(f - v) / ref if ref > 0 else abs(f - v)
                good = err <= rel_tol
            values[f"{name}.{k}"] = {"true": v, "found": f, "error": err}
            ok = ok and bool(good)
    ratio = {k: diagnosis.residual_after[k] / diagnosis.floor[k] for k in diagnosis.floor}
    return {"case": case.name, "hidden": hidden, "expected": expected, "found": found,
            "exact": found == expected,
            "values": values, "values_ok": ok, "after_vs_floor": ratio,
            "at_floor": all(r <= floor_factor for r in ratio.values()),
            "verdict": diagnosis.verdict}
