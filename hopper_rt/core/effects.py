"""The physical-effect library, shared by the simulator and by calibration.

Equation of motion, with q = (q_rail, q_hip, q_knee) and S selecting the actuated rows::

    M(q) a + h(q, v) = S^T tau + sum_e Q_e(q, v, a, tau) (+ J^T lambda in contact)

Every effect contributes a generalized force ``Q_e`` (shape ``(..., 3)``, SI units: N on the rail
row, N m on the joint rows). For effects linear in their parameters, ``Q_e = Y theta + c`` where
``Y = regressor(...)`` has shape ``(..., 3, p)`` and ``c = offset(...)``. Calibration fits those
to the residual ``M a + h - S^T tau - sum Q_model``, which is exactly the missing generalized force.

How the simulator applies an effect depends on its ``kind``:

- ``force``: added to the generalized force every integration stage;
- ``inertial``: built into the Pinocchio model (armature, payload mass);
- ``actuation``: acts on the torque path between the drive's reported torque and the joint
  (scale, delay, clutch saturation);
- ``sensing``: acts on the measurements (encoder offset, backlash seen by motor-side encoders).

For ``actuation`` and ``sensing`` effects the generalized force is the equivalent one seen in the
inverse-dynamics residual (exact for torque effects, first order for the sensing effects).

Parameters of per-joint effects use the keys ``hip`` and ``knee``.
"""

from __future__ import annotations

import math
from abc import ABC
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, TypeVar

import numpy as np

from hopper_rt.core.errors import ModelFileError, OptionError

__all__ = [
    "Param",
    "Samples",
    "Effect",
    "EffectSet",
    "EFFECTS",
    "make_effect",
    "make_effects",
    "validate_effects",
    "total_force",
]

RAIL, HIP, KNEE = 0, 1, 2


class DynamicsModel(Protocol):
    """What an effect's regressor asks of the rigid-body model.

    :class:`hopper_rt.core.model.HopperModel` provides it.
    """

    gravity: float

    def inverse_dynamics_dq(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """d(RNEA)/dq at (q, v, a)."""
        ...

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """The joint-space mass matrix at q."""
        ...
_JOINT_ROW = {"hip": HIP, "knee": KNEE}


@dataclass(frozen=True)
class Param:
    """One parameter of an effect."""

    name: str
    unit: str
    nominal: float = 0.0
    """The value meaning 'no effect' (0 for most, 1 for a torque scale)."""
    min: float = -math.inf
    max: float = math.inf


@dataclass
class Samples:
    """A batch of states (N samples), the input of every effect function.

    Attributes:
        q: positions (N, 3) [m, rad, rad].
        v: velocities (N, 3).
        a: accelerations (N, 3).
        tau: actuator torques (N, 2) at the output [N m], hip then knee, as the drive reports
            them (before the physical actuation effects).
        t: sample times (N,) [s]; needed by ``delay``.

    """

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    t: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.q.shape[0])

    def subset(self, index: np.ndarray) -> Samples:
        """The samples at ``index`` (a boolean mask or integer index)."""
        t = None if self.t is None else self.t[index]
        return Samples(self.q[index], self.v[index], self.a[index], self.tau[index], t)


class Effect(ABC):
    """One physical effect with its parameters.

    Subclasses set ``name``, ``kind``, ``params`` (the fitted parameters), ``options`` (settings
    with their defaults, not fitted) and implement :meth:`force`; linear ones also
    :meth:`regressor` (and :meth:`offset` when affine).
    """

    name: ClassVar[str]
    kind: ClassVar[str]
    params: ClassVar[tuple[Param, ...]]
    options: ClassVar[dict[str, Any]] = {}
    linear: ClassVar[bool] = True
    needs_history: ClassVar[bool] = False
    """The generalized force needs each log's whole time history (delay, backlash)."""
    doc: ClassVar[str] = ""
    practical_min: ClassVar[dict[str, float]] = {}
    """Smallest change of each parameter (from the model's value, SI) that counts as a finding:
    ``hopper diagnose`` reports an effect as missing only if at least one of its parameters
    moves by more than this. Parameters not listed are not checked."""
    practical_reason: ClassVar[str] = ""
    """The physical reason for :attr:`practical_min`, shown in the diagnosis."""
    variants: ClassVar[tuple[str, ...]] = ()
    """Allowed values of the ``variant`` option (effects that have one)."""

    def __init__(self, values: dict[str, float] | None = None, **options: Any) -> None:
        values = dict(values or {})
        self.values = {p.name: float(values.pop(p.name, p.nominal)) for p in self.params}
        if values:
            raise OptionError(f"effect '{self.name}': unknown parameters {sorted(values)}; "
                              f"it has {[p.name for p in self.params]}")
        unknown = set(options) - set(self.options)
        if unknown:
            raise OptionError(f"effect '{self.name}': unknown options {sorted(unknown)}; "
                              f"it has {sorted(self.options)}")
        self.opts = {**self.options, **options}

    # --- parameters -------------------------------------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        """Parameter vector in the order of ``params``."""
        return np.array([self.values[p.name] for p in self.params])

    def with_theta(self, theta: np.ndarray) -> Effect:
        """A copy with the parameter vector ``theta``."""
        return type(self)(dict(zip([p.name for p in self.params], map(float, theta),
                                   strict=True)), **self.opts)

    def to_table(self) -> dict[str, Any]:
        """The robot-file table of this effect."""
        table: dict[str, Any] = {k: round(v, 9) for k, v in self.values.items()}
        for k, v in self.opts.items():
            if v != self.options[k]:
                table[k] = v
        return table

    # --- physics ----------------------------------------------------------------------------
    def force(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        """Generalized force (N, 3). Linear effects: ``Y theta + c``."""
        y = self.regressor(s, model)
        return np.einsum("nij,j->ni", y, self.theta) + self.offset(s, model)

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        """Derivative of the force by the parameters, d force / d theta, (N, 3, p).

        Only for linear effects.
        """
        raise NotImplementedError(f"effect '{self.name}' is not linear in its parameters")

    def offset(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        """The parameter-free part ``c`` of an affine effect (N, 3)."""
        return np.zeros_like(s.q)

    def regressor_at(self, s: Samples, model: DynamicsModel | None, index: np.ndarray
                     ) -> np.ndarray:
        """:meth:`regressor` at the samples ``index`` of a whole time history ``s``."""
        return self.regressor(s, model)[index]

    # --- what the simulator, controller, estimator and URDF export ask of an effect -----------
    # Each effect answers for itself; the defaults say "this effect does not contribute".
    def viscous_damping(self) -> tuple[float, float, float]:
        """Its viscous damping of (rail, hip, knee) [N s/m, N m s/rad, N m s/rad]."""
        return (0.0, 0.0, 0.0)

    def reflected_inertia(self) -> tuple[float, float, float]:
        """Its inertia added to the diagonal of the mass matrix (rail, hip, knee) [kg, kg m^2]."""
        return (0.0, 0.0, 0.0)

    def compiled_form(self) -> tuple[str, tuple[float, ...]] | None:
        """Its force law as the simulator's compiled step computes it, or None if it has none.

        Returns ``(law, numbers)``: ``"viscous"`` (in :meth:`viscous_damping`, nothing more),
        ``"joint_coulomb"`` (F_hip, F_knee [N m], velocity_scale [rad/s], stiction (1 or 0),
        stiction_ratio, stribeck_velocity [rad/s]), ``"rail_coulomb"`` (f [N],
        velocity_scale [m/s]) or ``"joint_spring"`` (k_hip, k_knee [N m/rad], rest_hip,
        rest_knee [rad]); hopper_rt/core/_simcore.cpp holds the same laws.
        """
        return None

    def base_mass_kg(self) -> float:
        """Mass it adds to the hip base [kg]."""
        return 0.0

    def delay_s(self) -> float:
        """Its actuation latency [s]."""
        return 0.0

    def apply(self, tau: np.ndarray) -> np.ndarray:
        """The torque (hip, knee) [N m] that reaches the joints, from the commanded one."""
        return tau

    def measured(self, q: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Positions (rail, hip, knee) as the sensors report them, from the true ones."""
        return q

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Effect) and type(other) is type(self)
                and other.values == self.values and other.opts == self.opts)

    def __hash__(self) -> int:
        return hash((self.name, tuple(self.values.items())))

    def __repr__(self) -> str:
        vals = ", ".join(f"{k}={v:g}" for k, v in self.values.items())
        return f"{self.name}({vals})"


def _per_joint(unit: str, nominal: float = 0.0, lo: float = -math.inf,
               hi: float = math.inf) -> tuple[Param, ...]:
    return (Param("hip", unit, nominal, lo, hi), Param("knee", unit, nominal, lo, hi))


def _joint_columns(values_hip: np.ndarray, values_knee: np.ndarray) -> np.ndarray:
    n = values_hip.shape[0]
    y = np.zeros((n, 3, 2))
    y[:, HIP, 0] = values_hip
    y[:, KNEE, 1] = values_knee
    return y


class JointViscous(Effect):
    """Viscous friction in the hip and knee: ``Q_j = -c_j v_j``."""

    name = "joint_viscous"
    kind = "force"
    params = _per_joint("N m s/rad", 0.0, 0.0)
    practical_min = {"hip": 0.5, "knee": 0.5}
    practical_reason = ("10 % of the actuators' nominal 5 N m s/rad: joint damping moves by more "
                        "than that with temperature and lubrication")

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        return _joint_columns(-s.v[:, HIP], -s.v[:, KNEE])

    def viscous_damping(self) -> tuple[float, float, float]:
        return (0.0, self.values["hip"], self.values["knee"])

    def compiled_form(self) -> tuple[str, tuple[float, ...]] | None:
        """In the viscous damping (:meth:`Effect.compiled_form`)."""
        return ("viscous", ())


def _coulomb_shape(v: np.ndarray, opts: dict[str, Any]) -> np.ndarray:
    """The sign function of Coulomb friction, smoothed; with a Stribeck peak for 'stiction'.

    The ``constraint`` variant integrates with the smooth law (an ODE integrator without friction
    constraints has nothing closer); its inverse-dynamics form is :func:`_sliding_shape` plus
    :meth:`JointCoulomb.stick_bound`.
    """
    shape = np.tanh(v / opts["velocity_scale"])
    if opts["variant"] == "stiction":
        vs = opts["stribeck_velocity"]
        shape = shape * (1.0 + (opts["stiction_ratio"] - 1.0) * np.exp(-(v / vs) ** 2))
    return shape


def _sliding_shape(v: np.ndarray, stick_velocity: float) -> np.ndarray:
    """sign(v) where the coordinate slides (|v| >= stick_velocity), 0 where it is at rest."""
    return np.where(np.abs(v) >= stick_velocity, np.sign(v), 0.0)


class _CoulombBase(Effect):
    """Shared form of joint and rail Coulomb friction (see :class:`JointCoulomb`)."""

    variants: ClassVar[tuple[str, ...]] = ("smooth", "stiction", "constraint")
    coordinates: ClassVar[tuple[int, ...]] = ()
    """The generalized coordinates the friction acts on, in parameter order."""

    @property
    def constraint(self) -> bool:
        """Constraint-type friction (a physics engine's friction loss).

        While a coordinate is at rest its friction force is whatever holds it, up to the Coulomb
        force.
        """
        return self.opts["variant"] == "constraint"

    def _shape(self, v: np.ndarray) -> np.ndarray:
        return _coulomb_shape(v, self.opts)

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        y = np.zeros((len(s), 3, len(self.coordinates)))
        for k, row in enumerate(self.coordinates):
            y[:, row, k] = -self._shape(s.v[:, row])
        return y

    def sliding_regressor(self, s: Samples) -> np.ndarray:
        """Inverse-dynamics regressor of the constraint variant (N, 3, p).

        ``-sign(v)`` while sliding, 0 at rest (there the force is bounded, not known:
        :meth:`stick_bound`).
        """
        y = np.zeros((len(s), 3, len(self.coordinates)))
        for k, row in enumerate(self.coordinates):
            y[:, row, k] = -_sliding_shape(s.v[:, row], self.opts["stick_velocity"])
        return y

    def stick_mask(self, s: Samples) -> np.ndarray:
        """(N, 3): the coordinate this effect acts on is at rest (|v| < stick_velocity)."""
        m = np.zeros(s.q.shape, dtype=bool)
        for row in self.coordinates:
            m[:, row] = np.abs(s.v[:, row]) < self.opts["stick_velocity"]
        return m

    def stick_bound(self, s: Samples) -> np.ndarray:
        """(N, 3): the largest friction force a coordinate at rest can hold.

        0 while sliding, and always 0 for the smooth variants.
        """
        b = np.zeros_like(s.q)
        if not self.constraint:
            return b
        m = self.stick_mask(s)
        for k, row in enumerate(self.coordinates):
            b[:, row] = np.where(m[:, row], abs(self.theta[k]), 0.0)
        return b


class JointCoulomb(_CoulombBase):
    """Coulomb friction in the hip and knee: ``Q_j = -F_j sigma(v_j)``.

    ``variant = "smooth"``: sigma = tanh(v / velocity_scale). ``variant = "stiction"``: the same
    times a Stribeck peak ``1 + (stiction_ratio - 1) exp(-(v/stribeck_velocity)^2)``, so the
    breakaway force is ``stiction_ratio`` times the sliding one. ``variant = "constraint"``: a
    physics engine's friction loss, ``-F_j sign(v_j)`` while the joint slides and anything in
    ``[-F_j, F_j]`` while it is at rest or reversing (``|v_j| < stick_velocity``): the force that
    holds it. Dry friction does not flip the instant the velocity does: it ramps over a
    pre-sliding displacement (a physics engine's soft friction constraint ramps over its time
    constant, MuJoCo's 20 ms by default); at the reversal accelerations of the test motions
    (~10 rad/s^2) a 1 mrad pre-sliding displacement lasts until ~0.15 rad/s, the default.
    """

    name = "joint_coulomb"
    kind = "force"
    params = _per_joint("N m", 0.0, 0.0)
    options = {"variant": "smooth", "velocity_scale": 0.01, "stiction_ratio": 1.5,
               "stribeck_velocity": 0.05, "stick_velocity": 0.15}
    practical_min = {"hip": 0.3, "knee": 0.3}
    practical_reason = ("the drives' torque noise (0.3 N m) and about 1 % of a hanging-test "
                        "torque: less cannot be told from torque-sensor offset and ripple")
    coordinates = (HIP, KNEE)

    def compiled_form(self) -> tuple[str, tuple[float, ...]] | None:
        """The smooth or stiction law (:meth:`Effect.compiled_form`).

        ``constraint`` integrates as ``smooth``, as in the Python simulator.
        """
        o = self.opts
        return (self.name, (self.values["hip"], self.values["knee"], o["velocity_scale"],
                            1.0 if o["variant"] == "stiction" else 0.0, o["stiction_ratio"],
                            o["stribeck_velocity"]))


class RailViscous(Effect):
    """Viscous friction of the linear rail: ``Q_rail = -b v_rail`` (thesis eq. 3.3)."""

    name = "rail_viscous"
    kind = "force"
    params = (Param("b", "N s/m", 0.0, 0.0),)
    practical_min = {"b": 0.5}
    practical_reason = ("at squat rail speeds (< 0.5 m/s) 0.5 N s/m is under 0.25 N, 0.2 % of "
                        "the leg's weight; the rail's friction changes more between assemblies "
                        "(thesis 6.1.4)")

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        y = np.zeros((len(s), 3, 1))
        y[:, RAIL, 0] = -s.v[:, RAIL]
        return y

    def viscous_damping(self) -> tuple[float, float, float]:
        return (self.values["b"], 0.0, 0.0)

    def compiled_form(self) -> tuple[str, tuple[float, ...]] | None:
        """In the viscous damping (:meth:`Effect.compiled_form`)."""
        return ("viscous", ())


class RailCoulomb(_CoulombBase):
    """Coulomb friction of the linear rail: ``Q_rail = -f tanh(v_rail / velocity_scale)``.

    Variants as :class:`JointCoulomb` (``constraint``: held at rest below ``stick_velocity``
    [m/s]); no ``stiction`` peak for the rail.
    """

    name = "rail_coulomb"
    kind = "force"
    params = (Param("f", "N", 0.0, 0.0),)
    options = {"variant": "smooth", "velocity_scale": 0.005, "stick_velocity": 0.05}
    variants = ("smooth", "constraint")
    practical_min = {"f": 1.0}
    practical_reason = ("under 1 % of the 130 N weight: cable drag and carriage preload vary by "
                        "that much")
    coordinates = (RAIL,)

    def _shape(self, v: np.ndarray) -> np.ndarray:
        return np.tanh(v / self.opts["velocity_scale"])

    def compiled_form(self) -> tuple[str, tuple[float, ...]] | None:
        """The smooth law (:meth:`Effect.compiled_form`)."""
        return (self.name, (self.values["f"], self.opts["velocity_scale"]))


class Armature(Effect):
    """Reflected actuator inertia at the hip and knee: ``Q_j = -I_j a_j``."""

    name = "armature"
    kind = "inertial"
    params = _per_joint("kg m^2", 0.0, 0.0)
    practical_min = {"hip": 0.02, "knee": 0.02}
    practical_reason = ("5 % of the 0.43 kg m^2 reflected rotor inertia: the gear ratio squared "
                        "makes rotor-inertia figures that uncertain")

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        return _joint_columns(-s.a[:, HIP], -s.a[:, KNEE])

    def reflected_inertia(self) -> tuple[float, float, float]:
        return (0.0, self.values["hip"], self.values["knee"])


class Payload(Effect):
    """Mass added to the hip base (at the hip axis): ``Q_rail = -m (a_rail + g)``."""

    name = "payload"
    kind = "inertial"
    params = (Param("mass", "kg", 0.0, 0.0),)
    options = {"gravity": 9.81}
    practical_min = {"mass": 0.2}
    practical_reason = ("1.5 % of the 13.2 kg leg: cables, bolts and the rail carriage are not "
                        "weighed more precisely")

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        g = model.gravity if model is not None else self.opts["gravity"]
        y = np.zeros((len(s), 3, 1))
        y[:, RAIL, 0] = -(s.a[:, RAIL] + g)
        return y

    def base_mass_kg(self) -> float:
        return self.values["mass"]


class TorqueScale(Effect):
    """Torque-constant error: the joint receives ``k_j tau_j`` when the drive reports ``tau_j``."""

    name = "torque_scale"
    kind = "actuation"
    params = _per_joint("-", 1.0, 0.0, 10.0)
    practical_min = {"hip": 0.02, "knee": 0.02}
    practical_reason = ("2 %: drive torque constants and current-sensor gains are specified to a "
                        "few percent; a smaller difference is calibration tolerance")

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        return _joint_columns(s.tau[:, 0], s.tau[:, 1])

    def offset(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        c = np.zeros_like(s.q)
        c[:, HIP] = -s.tau[:, 0]
        c[:, KNEE] = -s.tau[:, 1]
        return c

    def apply(self, tau: np.ndarray) -> np.ndarray:
        """The torque that reaches the joints."""
        return tau * np.array([self.values["hip"], self.values["knee"]])


class Delay(Effect):
    """Actuation latency: the joints receive ``tau(t - seconds)``."""

    name = "delay"
    kind = "actuation"
    params = (Param("seconds", "s", 0.0, 0.0, 0.5),)
    linear = False
    needs_history = True
    practical_min = {"seconds": 0.002}
    practical_reason = ("2 control periods: which period a logged torque belongs to (the "
                        "logging convention) and the analysis filters can shift it by one")

    def delay_s(self) -> float:
        return self.values["seconds"]

    def force(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        if s.t is None:
            raise ValueError("effect 'delay' needs sample times")
        d = self.values["seconds"]
        q = np.zeros_like(s.q)
        for j, row in ((0, HIP), (1, KNEE)):
            delayed = np.interp(s.t - d, s.t, s.tau[:, j], left=s.tau[0, j])
            q[:, row] = delayed - s.tau[:, j]
        return q


class JointSpring(Effect):
    """A spring at the hip and knee (e.g. cable drag): ``Q_j = -k_j (q_j - rest_j)``.

    Linear in (k_hip, k_knee, k_hip rest_hip, k_knee rest_knee); :meth:`regressor` is over
    ``params`` linearised at the current rest angles, and the fit parameterisation used by
    calibration is ``(k, k rest)`` (see :meth:`from_fit`).
    """

    name = "joint_spring"
    kind = "force"
    params = (Param("hip", "N m/rad", 0.0, 0.0), Param("knee", "N m/rad", 0.0, 0.0),
              Param("rest_hip", "rad", 0.0, -math.pi, math.pi),
              Param("rest_knee", "rad", 0.0, -math.pi, math.pi))
    practical_min = {"hip": 1.0, "knee": 1.0}
    practical_reason = ("over the tests' +-0.5 rad swings 1 N m/rad is 0.5 N m, the size of cable "
                        "drag and torque noise")

    def compiled_form(self) -> tuple[str, tuple[float, ...]] | None:
        """The linear spring (:meth:`Effect.compiled_form`)."""
        v = self.values
        return (self.name, (v["hip"], v["knee"], v["rest_hip"], v["rest_knee"]))

    def force(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        v = self.values
        q = np.zeros_like(s.q)
        q[:, HIP] = -v["hip"] * (s.q[:, HIP] - v["rest_hip"])
        q[:, KNEE] = -v["knee"] * (s.q[:, KNEE] - v["rest_knee"])
        return q

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        v = self.values
        y = np.zeros((len(s), 3, 4))
        y[:, HIP, 0] = -(s.q[:, HIP] - v["rest_hip"])
        y[:, KNEE, 1] = -(s.q[:, KNEE] - v["rest_knee"])
        y[:, HIP, 2] = v["hip"]
        y[:, KNEE, 3] = v["knee"]
        return y

    @staticmethod
    def fit_regressor(s: Samples) -> np.ndarray:
        """Regressor over the linear parameterisation (k_h, k_k, k_h rest_h, k_k rest_k)."""
        y = np.zeros((len(s), 3, 4))
        y[:, HIP, 0] = -s.q[:, HIP]
        y[:, KNEE, 1] = -s.q[:, KNEE]
        y[:, HIP, 2] = 1.0
        y[:, KNEE, 3] = 1.0
        return y

    @staticmethod
    def from_fit(phi: np.ndarray) -> dict[str, float]:
        """Parameters from the linear parameterisation."""
        kh, kk, ch, ck = (float(x) for x in phi)
        return {"hip": kh, "knee": kk,
                "rest_hip": ch / kh if abs(kh) > 1e-9 else 0.0,
                "rest_knee": ck / kk if abs(kk) > 1e-9 else 0.0}


def _rnea_dq(s: Samples, model: DynamicsModel | None, cols: tuple[int, ...]) -> np.ndarray:
    if model is None:
        raise ValueError("this effect's regressor needs the model (inverse-dynamics derivative)")
    out = np.empty((len(s), 3, len(cols)))
    for i in range(len(s)):
        d = model.inverse_dynamics_dq(s.q[i], s.v[i], s.a[i])
        out[i] = d[:, cols]
    return out


class EncoderOffset(Effect):
    """Zero offset of the hip/knee encoders: measured q_j = true q_j + offset_j.

    Equivalent force (first order): ``Q = dID/dq[:, j] offset_j``.
    """

    name = "encoder_offset"
    kind = "sensing"
    params = _per_joint("rad", 0.0, -0.2, 0.2)  # beyond 11 deg it is a mounting error
    practical_min = {"hip": 0.005, "knee": 0.005}
    practical_reason = ("0.3 deg, the repeatability of zeroing in the reference pose (the "
                        "encoders resolve far less): more is a zeroing error")

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        return _rnea_dq(s, model, (HIP, KNEE))

    def measured(self, q: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Positions as the encoders report them, from the true ones."""
        out = q.copy()
        out[HIP] += self.values["hip"]
        out[KNEE] += self.values["knee"]
        return out


class Backlash(Effect):
    """Gear backlash seen by motor-side encoders.

    Under load the motor leads the output by half the gap in the direction of the torque:
    measured q_j = true q_j + (gap_j / 2) w_j with w_j = tanh(tau_j / torque_scale). The gaps
    ``hip``/``knee`` are in rad at the output. Equivalent force (first order):
    ``dID/dq_j (gap_j/2) w_j + M[:, j] (gap_j/2) d^2 w_j/dt^2``: the shift of the position and
    of the acceleration computed from it (the second term needs the time history: with sample
    times it is computed with the analysis' Savitzky-Golay differentiator).
    """

    name = "backlash"
    kind = "sensing"
    params = _per_joint("rad", 0.0, 0.0, 0.05)  # a gearbox with more than 3 deg is broken
    practical_min = {"hip": 0.002, "knee": 0.002}
    practical_reason = ("2 mrad (7 arcmin): a smaller torque-dependent position shift is the "
                        "size of the leg's and the contact's elastic deflection under the same "
                        "torque and of the filters' smoothing, which first-order backlash "
                        "cannot be told from")
    options = {"torque_scale": 2.0, "window_s": 0.031}
    needs_history = True

    def regressor(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        return self.regressor_at(s, model, np.arange(len(s)))

    def regressor_at(self, s: Samples, model: DynamicsModel | None, index: np.ndarray
                     ) -> np.ndarray:
        """The regressor at ``index``; the time history gives the acceleration term."""
        sub = s.subset(index)
        d = _rnea_dq(sub, model, (HIP, KNEE))
        w = 0.5 * np.tanh(s.tau / self.opts["torque_scale"])
        y = d * w[index][:, None, :]
        if s.t is not None and len(s) > 10 and model is not None:
            from scipy.signal import savgol_filter

            dt = float(np.median(np.diff(s.t)))
            win = max(5, int(round(self.opts["window_s"] / dt)) | 1)
            if len(s) > win:
                wdd = savgol_filter(w, win, 3, deriv=2, delta=dt, axis=0, mode="interp")[index]
                for i in range(len(sub)):
                    M = model.mass_matrix(sub.q[i])
                    y[i, :, 0] += M[:, HIP] * wdd[i, 0]
                    y[i, :, 1] += M[:, KNEE] * wdd[i, 1]
        return y

    def measured(self, q: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Positions as the motor-side encoders report them."""
        out = q.copy()
        w = 0.5 * np.tanh(tau / self.opts["torque_scale"])
        out[HIP] += self.values["hip"] * w[0]
        out[KNEE] += self.values["knee"] * w[1]
        return out


class TorqueSaturation(Effect):
    """Clutch slip: torque beyond ``hip``/``knee`` [N m] is not transmitted."""

    name = "torque_saturation"
    kind = "actuation"
    params = _per_joint("N m", math.inf, 0.0)
    linear = False
    practical_reason = ("a limit only counts inside the measured torque range: the search "
                        "tries limits below the largest measured torque")

    def force(self, s: Samples, model: DynamicsModel | None = None) -> np.ndarray:
        q = np.zeros_like(s.q)
        lim = np.array([self.values["hip"], self.values["knee"]])
        clipped = np.clip(s.tau, -lim, lim)
        q[:, HIP] = clipped[:, 0] - s.tau[:, 0]
        q[:, KNEE] = clipped[:, 1] - s.tau[:, 1]
        return q

    def apply(self, tau: np.ndarray) -> np.ndarray:
        """The torque that passes the clutch."""
        lim = np.array([self.values["hip"], self.values["knee"]])
        return np.clip(tau, -lim, lim)


EFFECTS: dict[str, type[Effect]] = {
    cls.name: cls
    for cls in (JointViscous, JointCoulomb, RailViscous, RailCoulomb, Armature, Payload,
                TorqueScale, Delay, JointSpring, EncoderOffset, Backlash, TorqueSaturation)
}
"""The effect library by name."""


def make_effect(name: str, table: dict[str, Any]) -> Effect:
    """An effect from its robot-file table (parameters and options mixed)."""
    cls = EFFECTS[name]
    pnames = {p.name for p in cls.params}
    values = {k: v for k, v in table.items() if k in pnames}
    opts = {k: v for k, v in table.items() if k not in pnames}
    return cls(values, **opts)


def make_effects(effects: EffectSet | dict[str, dict[str, Any]]) -> list[Effect]:
    """The effect objects of an ``effects`` table (or of a parsed set), in library order."""
    if isinstance(effects, EffectSet):
        return list(effects)
    return [make_effect(name, effects[name]) for name in EFFECTS if name in effects]


def validate_effects(effects: dict[str, Any], path: str) -> None:
    """Check a robot file's ``[effects]`` tables against the library.

    Raises:
        ModelFileError: unknown effect, unknown parameter, wrong type or out-of-range value.

    """
    for name, table in effects.items():
        key = f"effects.{name}"
        if name not in EFFECTS:
            raise ModelFileError(path, key, f"unknown effect; the library has {sorted(EFFECTS)}")
        if not isinstance(table, dict):
            raise ModelFileError(path, key, "expected a table of parameters")
        cls = EFFECTS[name]
        params = {p.name: p for p in cls.params}
        for k, v in table.items():
            if k in params:
                p = params[k]
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ModelFileError(path, f"{key}.{k}", f"expected a number, got {v!r}")
                if not (p.min <= float(v) <= p.max):
                    raise ModelFileError(path, f"{key}.{k}",
                                         f"value {v} {p.unit} outside [{p.min}, {p.max}]")
            elif k in cls.options:
                default = cls.options[k]
                if type(default) is float and isinstance(v, int) and not isinstance(v, bool):
                    v = float(v)
                if type(v) is not type(default):
                    raise ModelFileError(path, f"{key}.{k}",
                                         f"expected {type(default).__name__}, got {v!r}")
                if k == "variant" and v not in cls.variants:
                    raise ModelFileError(path, f"{key}.{k}",
                                         f"must be one of {', '.join(map(repr, cls.variants))}")
            else:
                raise ModelFileError(
                    path, f"{key}.{k}",
                    f"unknown parameter; '{name}' has {sorted(params) + sorted(cls.options)}")


E = TypeVar("E", bound=Effect)


class EffectSet:
    """The effects of one robot, parsed once from its ``[effects.*]`` tables (library order).

    Consumers ask the set (or its effect objects) for what they need, e.g.
    :meth:`viscous_damping` for the simulator, controller, estimator and URDF export, or
    ``effects.get(RailViscous)`` for one typed effect; no consumer reads a parameter by name.
    Immutable: :meth:`replaced` and :meth:`without` return new sets.
    """

    __slots__ = ("_effects",)

    def __init__(self, effects: Iterable[Effect] = ()) -> None:
        by_name = {e.name: e for e in effects}
        self._effects: tuple[Effect, ...] = tuple(by_name[n] for n in EFFECTS if n in by_name)

    @classmethod
    def parse_table(cls, table: EffectSet | dict[str, Any], path: str = "<in memory>",
                    key: str = "effects") -> EffectSet:
        """The set from a robot file's ``effects`` table, validated.

        Raises:
            ModelFileError: unknown effect, parameter or option, wrong type, value out of range.

        """
        if isinstance(table, EffectSet):
            return table
        if not isinstance(table, dict):
            raise ModelFileError(path, key, f"expected a table of effects, got {table!r}")
        validate_effects(table, path)
        return cls(make_effect(name, dict(t)) for name, t in table.items())

    def get(self, kind: type[E]) -> E | None:
        """The effect of class ``kind``, or None."""
        for e in self._effects:
            if type(e) is kind:
                return e
        return None

    def of_kind(self, kind: str) -> list[Effect]:
        """The effects of one kind (``force``, ``inertial``, ``actuation``, ``sensing``)."""
        return [e for e in self._effects if e.kind == kind]

    def replaced(self, *effects: Effect) -> EffectSet:
        """A set with ``effects`` added, replacing any of the same class."""
        names = {e.name for e in effects}
        return EffectSet([e for e in self._effects if e.name not in names] + list(effects))

    def without(self, *kinds: type[Effect]) -> EffectSet:
        """A set without the effects of the classes ``kinds``."""
        return EffectSet(e for e in self._effects if type(e) not in kinds)

    def viscous_damping(self) -> tuple[float, float, float]:
        """Total viscous damping of (rail, hip, knee) [N s/m, N m s/rad, N m s/rad]."""
        return _sum3(e.viscous_damping() for e in self._effects)

    def reflected_inertia(self) -> tuple[float, float, float]:
        """Total inertia on the mass matrix's diagonal (rail, hip, knee) [kg, kg m^2]."""
        return _sum3(e.reflected_inertia() for e in self._effects)

    def base_mass_kg(self) -> float:
        """Total mass added to the hip base [kg]."""
        return float(sum(e.base_mass_kg() for e in self._effects))

    def delay_s(self) -> float:
        """Total actuation latency [s]."""
        return float(sum(e.delay_s() for e in self._effects))

    def to_table(self) -> dict[str, dict[str, Any]]:
        """The ``effects`` tables of a robot file."""
        return {e.name: e.to_table() for e in self._effects}

    def names(self) -> list[str]:
        """The effects' library names, in library order."""
        return [e.name for e in self._effects]

    def __iter__(self) -> Iterator[Effect]:
        return iter(self._effects)

    def __len__(self) -> int:
        return len(self._effects)

    def __bool__(self) -> bool:
        return bool(self._effects)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, dict):
            other = EffectSet.parse_table(other)
        return isinstance(other, EffectSet) and self._effects == other._effects

    def __hash__(self) -> int:
        return hash(self._effects)

    def __repr__(self) -> str:
        return f"EffectSet({', '.join(map(repr, self._effects))})"


def _sum3(items: Iterable[tuple[float, float, float]]) -> tuple[float, float, float]:
    r = h = k = 0.0
    for a, b, c in items:
        r, h, k = r + a, h + b, k + c
    return (float(r), float(h), float(k))


def total_force(effects: Iterable[Effect], s: Samples, model: DynamicsModel | None = None,
                kinds: tuple[str, ...] = ("force", "inertial", "actuation", "sensing")
                ) -> np.ndarray:
    """Sum of the generalized forces of ``effects`` whose kind is in ``kinds`` (N, 3)."""
    out = np.zeros_like(s.q)
    for e in effects:
        if e.kind in kinds:
            out += e.force(s, model)
    return out
