"""From a log to analysis samples.

Derivatives come from Savitzky-Golay filters (zero phase) of the positions; the torques go through
the same smoother so the equation stays aligned in time. Without a rail encoder the rail height is
reconstructed from the kinematics in stance (the foot is on the ground). Samples within
``guard_s`` of a contact change (impacts, switch bounce) are excluded.

The sensor noise of each raw channel is estimated from the log itself (:func:`noise_std`), and
the noise gains of the filters are kept, so the residual's noise floor can be computed
(:mod:`calib.residual`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import correlate1d
from scipy.signal import savgol_coeffs, savgol_filter

from hopper_rt.control.controller import Phase
from hopper_rt.core.effects import Samples
from hopper_rt.core.errors import CalibrationError
from hopper_rt.core.model import HopperModel
from hopper_rt.logs.store import LogData

__all__ = ["Segment", "SensorNoiseEstimate", "prepare", "noise_std", "PHASES"]

PHASES = ("hanging", "flight", "touchdown", "liftoff", "stance")


@dataclass(frozen=True)
class SensorNoiseEstimate:
    """Sensor noise of one log and the noise gains of the analysis filters.

    The noise is estimated from the log's own high-frequency content; a gain is what a unit
    white noise becomes after the filter.

    Attributes:
        q_rad: white-noise standard deviation of the hip and knee angles [rad] (2,).
        tau_nm: of the measured hip and knee torques [N m] (2,).
        tau_source: how ``tau_nm`` was estimated (``measured - commanded``: the torque's own
            noise; ``measured``: an upper bound, it includes torque the controller really
            applied in response to velocity noise).
        tau_applied_nm: high-frequency torque the drives really applied (the controller's
            response to the sensor noise: the commanded torque's own noise) [N m] (2,); zero
            when the command is not logged.
        gain_q_to_v: standard deviation of the filtered velocity per unit angle noise [1/s].
        gain_q_to_a: of the filtered acceleration [1/s^2].
        gain_tau: of the smoothed torque (ZOH re-centring included) [-].
        gain_applied: of the equation's mismatch for a white torque the plant really receives:
            the plant's response goes through the second-derivative filter, the logged torque
            through the smoother, and the two pass it differently within the window [-].

    """

    q_rad: np.ndarray
    tau_nm: np.ndarray
    tau_source: str
    gain_q_to_v: float
    gain_q_to_a: float
    gain_tau: float
    tau_applied_nm: np.ndarray = field(default_factory=lambda: np.zeros(2))
    gain_applied: float = 0.0


def noise_std(x: np.ndarray) -> float:
    """White-noise standard deviation of a sampled signal from its 4th differences.

    For a signal smooth at the sampling rate the 4th difference is noise only, with variance
    ``70 sigma^2``. Its RMS is taken over the differences within 8 robust standard deviations
    (median absolute deviation) of the median, so the rare steps (impacts, controller
    switches) do not count; the RMS itself, not the MAD, because on a quantized signal (an
    encoder) the MAD jumps between multiples of the quantization step.
    """
    d = np.diff(np.asarray(x, dtype=float)[np.isfinite(x)], 4)
    if d.size < 10:
        return 0.0
    dev = np.abs(d - np.median(d))
    mad = float(np.median(dev))
    scale = 1.4826 * mad if mad > 0 else float(np.sqrt(np.mean(dev ** 2)))
    kept = d[dev <= 8.0 * scale] if scale > 0 else d
    return float(np.sqrt(np.mean(kept ** 2)) / math.sqrt(70.0))


def _estimate_noise(log: LogData, dt: float, win: int, zoh_torque: bool) -> SensorNoiseEstimate:
    q_std = np.array([noise_std(log.q[:, 1]), noise_std(log.q[:, 2])])
    tau_std = np.array([noise_std(log.tau[:, 0]), noise_std(log.tau[:, 1])])
    applied = np.zeros(2)
    source = "measured"
    if log.tau_cmd is not None and np.all(np.isfinite(log.tau_cmd)):
        applied = np.array([noise_std(log.tau_cmd[:, 0]), noise_std(log.tau_cmd[:, 1])])
        # the measured torque of row k is the command of row k-1 plus the drive's noise (the
        # logging convention); the other alignment is tried too, the smaller one is the noise
        for j in (0, 1):
            held = noise_std(log.tau[1:, j] - log.tau_cmd[:-1, j])
            same = noise_std(log.tau[:, j] - log.tau_cmd[:, j])
            tau_std[j] = min(tau_std[j], held, same)
        source = "measured - commanded"
    kernel = torque_kernel(dt, win, zoh_torque)
    h1 = savgol_coeffs(win, 3, deriv=1, delta=dt)
    h2 = savgol_coeffs(win, 3, deriv=2, delta=dt)
    return SensorNoiseEstimate(q_rad=q_std, tau_nm=tau_std, tau_source=source,
                               gain_q_to_v=float(np.linalg.norm(h1)),
                               gain_q_to_a=float(np.linalg.norm(h2)),
                               gain_tau=float(np.linalg.norm(kernel)), tau_applied_nm=applied,
                               gain_applied=_applied_torque_gain(dt, win, kernel))


def _plant_response(dt: float, win: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Return a unit command held over one period (row k0) on a unit inertia, filtered.

    Exact zero-order hold: the command sequence, the acceleration filter's output, and k0.
    """
    n, k0 = 8 * win + 1, 4 * win
    cmd = np.zeros(n)
    cmd[k0] = 1.0
    q = np.zeros(n)
    v = 0.0
    for k in range(n - 1):  # the command of row k acts over [t_k, t_k+1)
        q[k + 1] = q[k] + v * dt + 0.5 * cmd[k] * dt * dt
        v += cmd[k] * dt
    return cmd, _sg(q, dt, win, 2), k0


def torque_kernel(dt: float, win: int, held_before: bool = True) -> np.ndarray:
    """Return the filter a logged torque goes through so the equation stays exact.

    The acceleration is the Savitzky-Golay second derivative of the measured angles, so a torque
    reaches the equation through the plant (it is held over a period and integrated twice) and
    that filter. Filtering the logged torque with the same path keeps ``M a = tau`` exact for a
    rigid body at every frequency (a plain smoother does not: the controller's high-frequency
    torque then leaves a residual that torque-scale and inertia terms could fit). ``held_before``:
    the torque of row k was held over ``[t_k-1, t_k]`` (the logging convention); else over
    ``[t_k, t_k+1)``. Returns the kernel ``K[d]``, d = -L..L: ``tau_eq[i] = sum K[d] tau[i-d]``.
    """
    _, a, k0 = _plant_response(dt, win)
    L = win // 2 + 2
    j0 = k0 + (1 if held_before else 0)
    return np.array([a[j0 + d] for d in range(-L, L + 1)])


def apply_kernel(x: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``sum_d kernel[d] x[i-d]`` along the first axis (ends held)."""
    return correlate1d(np.asarray(x, dtype=float), kernel[::-1], axis=0, mode="nearest")


def _applied_torque_gain(dt: float, win: int, kernel: np.ndarray) -> float:
    """Return the norm of the equation's response to a unit torque the plant receives.

    The plant's response through the acceleration filter minus the logged torque through
    ``kernel``: zero (to rounding) with :func:`torque_kernel`, the analysis' own filter.
    """
    cmd, a, _ = _plant_response(dt, win)
    logged = np.concatenate(([0.0], cmd[:-1]))  # row k reports the torque of row k-1
    return float(np.linalg.norm(a - apply_kernel(logged, kernel)))


@dataclass
class Segment:
    """Analysis samples of one log.

    Attributes:
        name: the log's path.
        samples: q, v, a (filtered), tau (smoothed measured torque), t.
        phase: per-sample label from :data:`PHASES`.
        use: samples to analyse (False near contact changes and at the ends).
        kind: ``hanging``, ``stance`` or ``jumping``.
        has_rail: the rail coordinate is measured (or reconstructed exactly).
        noise: the log's sensor noise and the filters' noise gains.
        rail_from_joints: (N, 2) d q_rail / d (q_hip, q_knee) where the rail height is
            reconstructed from the joint angles (zero where it is measured or clamped): how a
            shift of a measured angle moves the reconstructed height.

    """

    name: str
    samples: Samples
    phase: np.ndarray
    use: np.ndarray
    kind: str
    has_rail: bool
    noise: SensorNoiseEstimate | None = None
    rail_from_joints: np.ndarray | None = None
    filter_window: int = 0

    @property
    def t_s(self) -> np.ndarray:
        """The sample times (N,) [s]."""
        if self.samples.t is None:
            raise CalibrationError(f"{self.name}: samples without times")
        return self.samples.t

    def acceleration_of(self, x: np.ndarray) -> np.ndarray:
        """Second derivative of ``x`` (N, ...) by the same filter as the accelerations."""
        dt = float(np.median(np.diff(self.t_s)))
        return _sg(x, dt, self.filter_window, 2)

    def smoothed(self, x: np.ndarray) -> np.ndarray:
        """Pass a force sampled at the rows ``x`` (N, ...) through the plant and its filter.

        That is how a force that changes within the filter window appears in the analysed
        equations (:func:`torque_kernel`, for a force acting around each sample time).
        """
        dt = float(np.median(np.diff(self.t_s)))
        k = 0.5 * (torque_kernel(dt, self.filter_window, True)
                   + torque_kernel(dt, self.filter_window, False))
        return apply_kernel(x, k)


def _sg(x: np.ndarray, dt: float, window: int, deriv: int) -> np.ndarray:
    return savgol_filter(x, window, 3, deriv=deriv, delta=dt, axis=0, mode="interp")


def prepare(log: LogData, model: HopperModel, *, window_s: float = 0.031,
            guard_s: float = 0.03, zoh_torque: bool = True, step_nm: float = 15.0) -> Segment:
    """Analysis samples of ``log`` (see the module docstring).

    ``zoh_torque``: the logged torque of a row is the one held over the preceding period (the
    runtime logs the measurement, then writes the new command); the torque is filtered along
    the plant's path to the filtered acceleration (:func:`torque_kernel`), so the equation stays
    exact at every frequency.
    ``step_nm``: samples within the filter window of a torque step larger than this per sample
    are skipped, like those around contact changes.

    Raises:
        CalibrationError: too short, or a stance log whose rail height cannot be reconstructed.

    """
    t = log.t
    n = len(t)
    dt = float(np.median(np.diff(t)))
    win = max(5, int(round(window_s / dt)) | 1)
    if n < 3 * win:
        raise CalibrationError(f"{log.path}: {n} samples is too short for the analysis")
    q = log.q.copy()
    rail_from_joints = None
    contact = (log.contact > 0.5) if log.contact is not None else None
    finite = np.all(np.isfinite(q[:, 1:]), axis=1) & np.all(np.isfinite(log.tau), axis=1)
    if not finite.all():
        # interpolate over the (few) bad samples so the filters keep their length
        idx = np.arange(n)
        for k in (1, 2):
            q[:, k] = np.interp(idx, idx[finite], q[finite, k])
    tau0 = np.where(np.isfinite(log.tau), log.tau, 0.0)
    for e in model.robot.effects.of_kind("sensing"):  # how the encoders read: undo it
        q[:, 1:] -= (e.measured(q.T, tau0.T).T - q)[:, 1:]
    if log.hanging:
        kind = "hanging"
        phase = np.array(["hanging"] * n, dtype=object)
        has_rail = True
    else:
        if contact is None:
            raise CalibrationError(f"{log.path}: a log with a moving rail needs the contact column")
        kind = "stance" if contact.all() else "jumping"
        phase = np.where(contact, "stance", "flight").astype(object)
        if "phase" in log.columns:
            code = log.columns["phase"]
            phase = np.where(code == Phase.TOUCHDOWN, "touchdown",
                             np.where(code == Phase.LIFTOFF, "liftoff", phase))
        has_rail = log.has_rail
        if not has_rail:
            # reconstruct q_rail in stance from the kinematics: the foot is on the ground
            q3 = np.zeros(3)
            rail = np.full(n, np.nan)
            rail_from_joints = np.zeros((n, 2))
            for i in np.flatnonzero(contact):
                q3[1:] = q[i, 1:]
                foot, J = model.foot_in_hip_and_jacobian(q3)
                rail[i] = -foot[1]  # the hip height above the foot (thesis eq. 3.2)
                # the foot is pinned: d(hip height)/dq = -(d foot_y / dq) for the joints
                rail_from_joints[i] = -J[1, 1:]
            q[:, 0] = rail
            has_rail = bool(contact.all())
    qf = q.copy()
    if not np.all(np.isfinite(qf[:, 0])):
        qf[:, 0] = np.nan_to_num(qf[:, 0])
    v = _sg(qf, dt, win, 1)
    a = _sg(qf, dt, win, 2)
    qs = _sg(qf, dt, win, 0)
    if not log.hanging and not log.has_rail:
        qs[:, 0] = np.where(np.isfinite(q[:, 0]), qs[:, 0], np.nan)
    tau_raw = np.where(np.isfinite(log.tau), log.tau, 0.0)
    # The torque in row i was held over the period that ended at t_i (the logging convention):
    # it goes through the plant's path to the filtered acceleration (torque_kernel)
    tau = apply_kernel(tau_raw, torque_kernel(dt, win, zoh_torque))
    use = np.ones(n, dtype=bool) & finite
    use[:win] = False
    use[-win:] = False
    if contact is not None and not log.hanging:
        edges = list(np.flatnonzero(np.diff(contact.astype(int)) != 0))
        if "phase" in log.columns:  # controller switches step the torque: guard them too
            edges += list(np.flatnonzero(np.diff(log.columns["phase"]) != 0))
        # torque steps (controller branch switches) smear through the filters: guard them
        steps = np.max(np.abs(np.diff(tau_raw, axis=0)), axis=1)
        edges += list(np.flatnonzero(steps > step_nm))
        g = int(round(guard_s / dt)) + win // 2
        for edge in edges:
            use[max(0, edge - g): edge + g + 1] = False
    if log.hanging:
        v[:, 0] = 0.0
        a[:, 0] = 0.0
    return Segment(name=log.path, samples=Samples(qs, v, a, tau, t.copy()), phase=phase,
                   use=use, kind=kind, has_rail=has_rail,
                   noise=_estimate_noise(log, dt, win, zoh_torque),
                   rail_from_joints=rail_from_joints, filter_window=win)
