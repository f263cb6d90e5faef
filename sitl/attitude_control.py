"""The inner attitude loop (the paper's saturated PD, Section 4.1), the "plus" mixer, quaternion helpers.

Everything here works on batches of n vehicles with no Python loop per vehicle. Functions ending in
``_cf`` take component-first arrays (k, n), the layout :mod:`sitl.physics` steps in; the others
take the usual row-major (n, k) or (..., k) arrays.

Attitude loop. With the attitude error e (body FRD, rad) taken from q_err = q^-1 (x) q_target as
e = 2 sign(q_err_w) vec(q_err) (the rotation vector for small errors, 2 sin(angle/2) along the axis
for large ones) and the body rates w (rad/s), the loop is a PD written as a cascade, exactly as
ArduCopter's angle P -> rate target -> rate loop:

    rate_target = sat(kp / kd * e, max_rate_radps)        (norm saturation)
    alpha_demand = kd * (rate_target - w)                  (= kp e - kd w while unsaturated)
    torque_demand = J_nominal alpha_demand

The autopilot knows only the NOMINAL inertia (the true J of a drawn vehicle differs, that is the
paper's uncertainty). The second saturation is what the rotors can deliver, in :func:`mix_plus_cf`:
each rotor's thrust stays in [0, full-throttle thrust / 4], with roll/pitch before collective thrust
before yaw, as in ArduCopter's mixer.

Rotors ("plus" frame, body FRD, looking down from above with the nose up the page):

    index  position     spin (seen from above)  ArduPilot motor  thrust makes
    0      front (+x)   clockwise               3                pitch up (+tau_y)
    1      right (+y)   counter-clockwise       1                roll left (-tau_x)
    2      back  (-x)   clockwise               4                pitch down (-tau_y)
    3      left  (-y)   counter-clockwise       2                roll right (+tau_x)

A rotor's drag torque reacts on the body against its spin: a counter-clockwise rotor (seen from
above) pushes the body clockwise seen from above, which is +tau_z in FRD (nose right). So
tau = (l (F3 - F1), l (F0 - F2), k_t (w1^2 + w3^2 - w0^2 - w2^2)) with F_i = k_f w_i^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Spin sign per rotor: +1 counter-clockwise seen from above (its reaction yaws the body right).
YAW_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])
ROTOR_NAMES = ("front", "right", "back", "left")


@dataclass(frozen=True)
class AttitudeGains:
    """Gains of the saturated PD attitude loop, read as angular-acceleration gains.

    kp: s^-2 (rad/s^2 of angular-acceleration demand per rad of attitude error).
    kd: s^-1 (rad/s^2 per rad/s of body rate). The closed loop of each axis (nominal J, motor lag
    neglected) is theta'' + kd theta' + kp theta = kp theta_target.
    max_rate_radps: the rate target kp/kd e is saturated to this norm (the "saturated" of the PD).
    """

    kp: float
    kd: float
    max_rate_radps: float = 3.5

    def __post_init__(self) -> None:
        if not (self.kp > 0.0 and self.kd > 0.0 and self.max_rate_radps > 0.0):
            raise ValueError(f"AttitudeGains must be positive, got {self}")


# Default: ArduCopter-like. kp = 100 s^-2, kd = 20 s^-1 put a double pole at -10 rad/s (critically
# damped): a step settles to 2 % in about 0.58 s (1 - (1 + 10 t) e^(-10 t) = 0.98 at t = 0.58 s),
# like ArduCopter's attitude loop (input time constant ATC_INPUT_TC about 0.15 s). As a cascade
# its angle gain is kp / kd = 5 s^-1 (ArduCopter ATC_ANG_RLL_P default 4.5) and its rate loop has a
# 50 ms time constant. With it the paper's MPC (whose design model has no attitude dynamics) flies
# cleanly; with the paper's gains read the same way it oscillated (see issue 3).
ARDUCOPTER_LIKE = AttitudeGains(kp=100.0, kd=20.0)

# The paper's Kp = 20, Kd = 8 (Section 4.1, no units given), read as angular-acceleration gains:
# poles -4 +/- 2j (s^-1), a step settles to 2 % in about 1.1 s.
PAPER = AttitudeGains(kp=20.0, kd=8.0)

# The batch functions below take COMPONENT-FIRST arrays, shape (k, n) (a quaternion batch is (4, n),
# vectors (3, n)), which keeps every numpy call on contiguous rows: the physics steps 100 vehicles
# at 500 Hz and is limited by the number of numpy calls, not by arithmetic.

# Hamilton product as a bilinear map: (p (x) q)_k = sum_ij _QPROD[k, 4 i + j] p_i q_j.
_ONES3 = np.ones(3)
_QP_I = np.repeat(np.arange(4), 4)
_QP_J = np.tile(np.arange(4), 4)


def _hamilton(p: FloatArray, q: FloatArray) -> FloatArray:
    """p (x) q for single quaternions (4,): the definition the tables below are built from."""
    pw, pv, qw, qv = p[0], p[1:], q[0], q[1:]
    return np.concatenate([[pw * qw - pv @ qv], pw * qv + qw * pv + np.cross(pv, qv)])


_QPROD = np.stack([_hamilton(np.eye(4)[i], np.eye(4)[j]) for i, j in zip(_QP_I, _QP_J, strict=True)],
                  axis=1)
_QPROD_CONJ = _QPROD * np.array([1.0, -1.0, -1.0, -1.0])[_QP_I]  # conj(p) (x) q
_CROSS_I = np.array([1, 2, 0, 2, 0, 1])
_CROSS_J = np.array([2, 0, 1, 1, 2, 0])
_CROSS = np.hstack([np.eye(3), -np.eye(3)])  # a x b = _CROSS @ (a[_CROSS_I] * b[_CROSS_J])


def quat_mul_cf(p: FloatArray, q: FloatArray) -> FloatArray:
    """Hamilton product p (x) q of component-first batches (4, n)."""
    return _QPROD @ (p[_QP_I] * q[_QP_J])


def quat_conj_mul_cf(p: FloatArray, q: FloatArray) -> FloatArray:
    """conj(p) (x) q (the rotation from p to q, in p's frame) of component-first batches (4, n)."""
    return _QPROD_CONJ @ (p[_QP_I] * q[_QP_J])


def cross_cf(a: FloatArray, b: FloatArray) -> FloatArray:
    """a x b of component-first batches (3, n)."""
    return _CROSS @ (a[_CROSS_I] * b[_CROSS_J])


def quat_mul(p: npt.ArrayLike, q: npt.ArrayLike) -> FloatArray:
    """Hamilton product p (x) q of (..., 4) quaternions (w, x, y, z) (convenience, row-major)."""
    pa, qa = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    return np.einsum("kij,...i,...j->...k", _QPROD.reshape(4, 4, 4), pa, qa)


def quat_from_rpy(roll: npt.ArrayLike, pitch: npt.ArrayLike, yaw: npt.ArrayLike) -> FloatArray:
    """q_frd2ned from ZYX Euler angles (rad), as MAVLink's ATTITUDE reports them; shape (..., 4)."""
    r, p, y = (np.asarray(a, dtype=float) * 0.5 for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([cr * cp * cy + sr * sp * sy,
                     sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy], axis=-1)


def rpy_from_quat(q: npt.ArrayLike) -> FloatArray:
    """ZYX Euler angles (roll, pitch, yaw) in rad of q_frd2ned (..., 4) -> (..., 3)."""
    a = np.asarray(q, dtype=float)
    w, x, y, z = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_to_rotmat(q: npt.ArrayLike) -> FloatArray:
    """Rotation matrix R (..., 3, 3) with v_ned = R v_frd, from q_frd2ned (..., 4) (unit)."""
    a = np.asarray(q, dtype=float)
    w, x, y, z = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def attitude_rate_target_cf(q_frd2ned: FloatArray, q_target_frd2ned: FloatArray,
                            gains: AttitudeGains) -> FloatArray:
    """The P part of the saturated PD: sat(kp / kd * e, max_rate), component-first (4, n) -> (3, n).

    e = 2 sign(w) vec(q^-1 (x) q_target), the rotation (body FRD, rad) from the attitude to the
    target, the shortest way round; the norm saturation keeps the direction of e.
    """
    qe = quat_conj_mul_cf(q_frd2ned, q_target_frd2ned)
    gain = 2.0 * gains.kp / gains.kd
    rate = qe[1:] * np.copysign(gain, qe[0])
    norm2 = np.dot(_ONES3, rate * rate)
    limit2 = gains.max_rate_radps * gains.max_rate_radps
    if np.maximum.reduce(norm2) > limit2:
        rate = rate * np.minimum(1.0, gains.max_rate_radps / np.sqrt(np.maximum(norm2, 1e-300)))
    return rate


def attitude_torque_demand_cf(q_frd2ned: FloatArray, w_frd: FloatArray, q_target_frd2ned: FloatArray,
                              gains: AttitudeGains, J_ctrl_kgm2: FloatArray) -> FloatArray:
    """The saturated PD of Section 4.1 (module docstring): torque demand (3, n), N m, body FRD.

    torque = J_ctrl kd (rate_target - w); J_ctrl_kgm2 (3, 3) is the inertia the autopilot assumes.
    """
    rate = attitude_rate_target_cf(q_frd2ned, q_target_frd2ned, gains)
    return (gains.kd * J_ctrl_kgm2) @ (rate - w_frd)


def attitude_torque_demand(q_frd2ned: npt.ArrayLike, w_frd: npt.ArrayLike, q_target_frd2ned: npt.ArrayLike,
                           gains: AttitudeGains, J_ctrl_kgm2: npt.ArrayLike) -> FloatArray:
    """Row-major convenience form of :func:`attitude_torque_demand_cf`: (n, 4), (n, 3) -> (n, 3)."""
    q = np.atleast_2d(np.asarray(q_frd2ned, dtype=float)).T
    qt = np.atleast_2d(np.asarray(q_target_frd2ned, dtype=float)).T
    w = np.atleast_2d(np.asarray(w_frd, dtype=float)).T
    return attitude_torque_demand_cf(q, w, qt, gains, np.asarray(J_ctrl_kgm2, dtype=float)).T


def mix_plus_cf(thrust_n: FloatArray, torque_nm: FloatArray, arm_m: float, yaw_m: float,
                rotor_max_n: float) -> FloatArray:
    """Rotor thrusts (4, n) in [0, rotor_max_n] for total thrust_n (n,) and torque_nm (3, n).

    yaw_m = k_t / k_f (yaw torque per newton of rotor thrust). Unsaturated, rotor i gets
    T / 4 + rp_i + s_i y with the roll/pitch part rp = (ty, -tx, -ty, tx), tx = tau_x / (2 l),
    ty = tau_y / (2 l), the yaw part y = tau_z / (4 yaw_m) and s = YAW_SIGN. When that does not
    fit in [0, rotor_max_n] (only those vehicles; the others get exactly that), the priority is
    ArduCopter's (yaw lowest):

    1. roll and pitch: scaled down together (keeping their ratio) only if even they alone do not
       fit in one rotor's range (span 2 max(|tx|, |ty|) > rotor_max_n);
    2. collective thrust: kept at T / 4 per rotor if roll/pitch fit around it, otherwise moved just
       enough to make room for them (so a full-throttle or zero-throttle command can still roll);
    3. yaw: clipped to the room left around the collective and roll/pitch.
    """
    half = 0.5 / arm_m
    tx = torque_nm[0] * half
    ty = torque_nm[1] * half
    y = torque_nm[2] * (0.25 / yaw_m)
    plain = np.stack([ty - y, y - tx, -ty - y, tx + y]) + thrust_n * 0.25
    fits = (np.minimum.reduce(plain, axis=0) >= 0.0) & (np.maximum.reduce(plain, axis=0) <= rotor_max_n)
    if np.count_nonzero(fits) == fits.size:
        return plain
    ax, ay = np.abs(tx), np.abs(ty)
    a_max = np.maximum(ax, ay)
    if np.count_nonzero(2.0 * a_max > rotor_max_n):
        k_rp = np.minimum(1.0, (0.5 * rotor_max_n) / np.maximum(a_max, 1e-300))
        tx, ty, ax, ay, a_max = tx * k_rp, ty * k_rp, ax * k_rp, ay * k_rp, a_max * k_rp
    c = np.minimum(np.maximum(thrust_n * 0.25, a_max), rotor_max_n - a_max)
    # rotors with s = +1 (right, left) carry rp in [-ax, ax], those with s = -1 (front, back) [-ay, ay]
    y_hi = np.minimum(rotor_max_n - c - ax, c - ay)
    y_lo = -np.minimum(c - ax, rotor_max_n - c - ay)
    y = np.minimum(np.maximum(y, y_lo), y_hi)
    out = np.stack([ty - y, y - tx, -ty - y, tx + y]) + c
    return np.where(fits, plain, np.minimum(np.maximum(out, 0.0), rotor_max_n))


def mix_plus(thrust_n: npt.ArrayLike, torque_nm: npt.ArrayLike, arm_m: float, yaw_m: float,
             rotor_max_n: float) -> FloatArray:
    """Row-major convenience form of :func:`mix_plus_cf`: thrust (n,), torque (n, 3) -> (n, 4)."""
    t = np.atleast_1d(np.asarray(thrust_n, dtype=float))
    tau = np.atleast_2d(np.asarray(torque_nm, dtype=float)).T
    return mix_plus_cf(t, tau, arm_m, yaw_m, rotor_max_n).T


def mixer_matrix(arm_m: float, yaw_m: float) -> FloatArray:
    """(4, 3): the unsaturated mixer, rotor thrusts = T / 4 + M @ torque (rotor order as above)."""
    half = 0.5 / arm_m
    q = 0.25 / yaw_m
    return np.array([[0.0, half, -q], [-half, 0.0, q], [0.0, -half, -q], [half, 0.0, q]])
