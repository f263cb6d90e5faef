"""6-DOF quadrotor physics for n vehicles at once (pure numpy, no I/O, no clock).

State of vehicle k (arrays of shape (n, ...), SI units):

* ``p_ned``, ``v_ned``: position and velocity of the centre of mass in local NED (z down);
* ``q_frd2ned``: unit quaternion (w, x, y, z) rotating body FRD into NED;
* ``w_frd``: body angular velocity in FRD (rad/s);
* ``omega_radps``: rotor speeds (n, 4), rotor order front, right, back, left (see
  :mod:`sitl.attitude_control` for positions and spin directions);
* ``landed``: on the ground and held there; ``t_s``: simulated time (shared).

One step of ``dt_s`` (default 1/500 s), inputs held over the step:

1. Autopilot: attitude torque demand from the saturated PD (nominal J; zero while landed), the
   collective thrust ``throttle * full_throttle_thrust_n``, the plus mixer, each rotor in
   [0, full_throttle_thrust_n / 4], priority roll/pitch > collective > yaw
   (:func:`sitl.attitude_control.mix_plus_cf`), and the ESC: rotor speed command
   omega_cmd = sqrt(F_cmd / k_f_nominal), clipped to omega_max.
2. Motors: first-order lag discretised exactly, omega += (1 - exp(-dt / tau)) (omega_cmd - omega).
   This is the exact solution for a command held over the step, so it is stable and exact for any
   dt (no overshoot of omega_cmd even if dt were > tau); at dt = 2 ms = tau / 5 it also resolves the
   lag's effect on the attitude loop (the loop's poles, <= 10 rad/s, are 10 x slower than 1 / tau).
3. Forces and torques of the TRUE vehicle: F_i = k_f omega_i^2, thrust -sum F_i along body z,
   tau = (l (F3 - F1), l (F0 - F2), k_t (omega1^2 + omega3^2 - omega0^2 - omega2^2)).
4. Rotation, semi-implicit Euler: Euler's equation J w' = tau - w x J w with the full 3x3 J,
   w += dt w', then q <- q (x) (1, w dt / 2) at the new rate, renormalised (the rotation angle is
   2 atan(|w| dt / 2): relatively (|w| dt)^2 / 12 short, 3e-6 at 3.5 rad/s).
   dt |lambda| stays below 0.05 for the loop poles and the body rates the loop allows (<= 3.5 rad/s
   target, rotor torque bounded), far inside the stability region.
5. Translation, semi-implicit Euler: the paper's (1)-(2) in NED, m a = m g e3 + R(q) (0, 0, -T)
   + f_ext, plus a linear drag -(c_h v_N, c_h v_E, c_v v_D) in NED axes (see :mod:`sitl.params`);
   v += dt a, p += dt v.
6. Ground at D = 0, flat, with friction: a landed vehicle stays put (p, v = 0, w = 0, level at its
   yaw) until the upward force (thrust + external) exceeds its weight; then it takes off. An
   airborne vehicle that reaches D >= 0 is stopped there (no sinking, no bounce: the downward speed
   is removed) and lands if the net force points down; touching down also stops its horizontal
   motion and sets it level on its legs at its current yaw.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from sitl.attitude_control import (
    ARDUCOPTER_LIKE,
    YAW_SIGN,
    AttitudeGains,
    attitude_torque_demand_cf,
    cross_cf,
    mix_plus_cf,
    mixer_matrix,
    quat_mul_cf,
    quat_to_rotmat,
)
from sitl.params import KF_NOMINAL, KT_NOMINAL, VehicleParams, nominal_params

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

DEFAULT_DT_S = 1.0 / 500.0
_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
_ONES4 = np.ones(4)
_MIN = np.minimum.reduce  # faster than ndarray.min on small arrays
_MAX = np.maximum.reduce
# Rotor thrusts (front, right, back, left) -> (roll / l, pitch / l, yaw / (k_t / k_f), total).
_WRENCH = np.array([[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, -1.0, 0.0], YAW_SIGN, [1.0, 1.0, 1.0, 1.0]])
# Body z axis in NED (third column of R(q)) as a linear map of products of q's components.
_B3_I = np.array([1, 0, 2, 0, 0, 1, 2, 3])
_B3_J = np.array([3, 2, 3, 1, 0, 1, 2, 3])
_B3 = np.array([[2.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],      # 2 (xz + wy)
                [0.0, 0.0, 2.0, -2.0, 0.0, 0.0, 0.0, 0.0],     # 2 (yz - wx)
                [0.0, 0.0, 0.0, 0.0, 1.0, -1.0, -1.0, 1.0]])   # w^2 - x^2 - y^2 + z^2


def _rows(a: npt.ArrayLike | None, n: int, width: int, default: npt.ArrayLike, name: str) -> FloatArray:
    """A component-first (width, n) float array from None (default), one row (width,) or (n, width)."""
    arr = np.asarray(default if a is None else a, dtype=float)
    if arr.shape == (width,):
        arr = np.broadcast_to(arr, (n, width))
    if arr.shape != (n, width):
        raise ValueError(f"{name} must have shape ({width},) or ({n}, {width}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return np.array(arr.T, dtype=float, order="C")


def _level_at_yaw(q: FloatArray) -> FloatArray:
    """Component-first (4, m): level attitudes keeping the yaw of q."""
    w, x, y, z = q
    half_yaw = 0.5 * np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    out = np.zeros_like(q)
    out[0] = np.cos(half_yaw)
    out[3] = np.sin(half_yaw)
    return out


class QuadBatch:
    """n quadrotors stepped together (see the module docstring for the model and the step).

    ``params``: one VehicleParams per vehicle (the TRUE vehicles). The autopilot part (attitude loop,
    mixer, ESC) uses the nominal vehicle's J, k_f, k_t and full-throttle thrust for all of them, as a
    real autopilot tuned for the nominal frame would.

    Initial state: ``p0_ned`` (3,) or (n, 3), default the origin; a vehicle starting at D >= 0 starts
    landed (at D = 0). ``v0_ned`` default zero, ``q0_frd2ned`` default level facing North.
    ``throttle0``: rotor speeds start as if this throttle had been held level (default 0: stopped),
    e.g. ``hover_throttle`` of the nominal vehicle for a start in hover.

    State attributes (``p_ned``, ``v_ned``, ``q_frd2ned``, ``w_frd``, ``omega_radps``) are (n, k)
    views of component-first internal arrays (the step is faster that way): read them, copy them
    to keep them, and assign a whole new (n, k) array to change a state.
    """

    def __init__(self, params: Sequence[VehicleParams], gains: AttitudeGains = ARDUCOPTER_LIKE,
                 dt_s: float = DEFAULT_DT_S, p0_ned: npt.ArrayLike | None = None,
                 v0_ned: npt.ArrayLike | None = None, q0_frd2ned: npt.ArrayLike | None = None,
                 throttle0: float | npt.ArrayLike = 0.0) -> None:
        params = list(params)
        if not params:
            raise ValueError("QuadBatch needs at least one vehicle")
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= 1.0 / 500.0):
            raise ValueError(f"dt_s must be in (0, 1/500] s (>= 500 Hz), got {dt_s!r}")
        n = len(params)
        self.n = n
        self.params: tuple[VehicleParams, ...] = tuple(params)
        self.gains = gains
        self.dt_s = float(dt_s)
        self.t_s = 0.0
        self.steps = 0

        nominal = nominal_params()
        self._J_ctrl = np.array(nominal.J_kgm2)
        self._rotor_max_n = nominal.full_throttle_thrust_n / 4.0
        self._full_thrust_n = nominal.full_throttle_thrust_n
        self._yaw_m = KT_NOMINAL / KF_NOMINAL
        self._arm_ctrl = nominal.arm_m
        self._mixer = mixer_matrix(self._arm_ctrl, self._yaw_m)

        def col(name: str) -> FloatArray:
            return np.array([getattr(p, name) for p in params], dtype=float)

        self._mass = col("mass_kg")
        self._inv_mass = 1.0 / self._mass
        self._g = col("gravity_mps2")
        self._kf = col("kf")
        self._kt = col("kt")
        self._arm = col("arm_m")
        self._alpha_motor = 1.0 - np.exp(-self.dt_s / col("motor_tau_s"))
        self._omega_max = col("omega_max_radps")
        self._omega_clip = bool((np.sqrt(self._rotor_max_n / KF_NOMINAL) > self._omega_max).any())
        self._c_h = col("drag_n_per_mps")
        self._drag = np.stack([self._c_h, self._c_h, col("drag_vertical_n_per_mps")])  # (3, n)
        # _WRENCH @ f_rotor times this gives (tau_x, tau_y, tau_z, thrust) (k_t omega^2 = k_t/k_f F)
        self._wrench_scale = np.stack([self._arm, self._arm, self._kt / self._kf, np.ones(n)])
        J = np.stack([p.J_kgm2 for p in params])
        self._J = np.ascontiguousarray(J.transpose(1, 2, 0))                 # (3, 3, n)
        self._J_inv = np.ascontiguousarray(np.linalg.inv(J).transpose(1, 2, 0))

        self._p = _rows(p0_ned, n, 3, np.zeros(3), "p0_ned")
        self._v = _rows(v0_ned, n, 3, np.zeros(3), "v0_ned")
        q0 = _rows(q0_frd2ned, n, 4, _LEVEL, "q0_frd2ned")
        self._q = q0 / np.sqrt((q0 * q0).sum(axis=0))
        self._w = np.zeros((3, n))
        t0 = np.clip(np.broadcast_to(np.asarray(throttle0, dtype=float), (n,)), 0.0, 1.0)
        self._omega = np.repeat(self._esc(t0 * self._rotor_max_n)[None, :], 4, axis=0)
        self.landed: BoolArray = self._p[2] >= 0.0
        if self.landed.any():
            self._p[2, self.landed] = 0.0
            self._v[:, self.landed] = 0.0
            self._q[:, self.landed] = _level_at_yaw(self._q[:, self.landed])
        self._accel = np.zeros((3, n))
        self._wrench = np.zeros((4, n))

    # -- state views -------------------------------------------------------------------------------
    def _set(self, name: str, value: npt.ArrayLike, width: int) -> None:
        setattr(self, name, _rows(value, self.n, width, np.zeros(width), name.lstrip("_")))

    p_ned = property(lambda self: self._p.T, lambda self, v: self._set("_p", v, 3),
                     doc="(n, 3) position, NED m")
    v_ned = property(lambda self: self._v.T, lambda self, v: self._set("_v", v, 3),
                     doc="(n, 3) velocity, NED m/s")
    q_frd2ned = property(lambda self: self._q.T, lambda self, v: self._set("_q", v, 4),
                         doc="(n, 4) attitude quaternion (w, x, y, z), body FRD -> NED")
    w_frd = property(lambda self: self._w.T, lambda self, v: self._set("_w", v, 3),
                     doc="(n, 3) body angular velocity, FRD rad/s")
    omega_radps = property(lambda self: self._omega.T, lambda self, v: self._set("_omega", v, 4),
                           doc="(n, 4) rotor speeds rad/s (front, right, back, left)")

    # -- helpers -----------------------------------------------------------------------------------
    def _esc(self, rotor_thrust_n: FloatArray) -> FloatArray:
        """ESC: the rotor speed that gives the demanded thrust with the NOMINAL k_f, clipped."""
        return np.minimum(np.sqrt(rotor_thrust_n * (1.0 / KF_NOMINAL)), self._omega_max)

    def _inputs(self, q_target: npt.ArrayLike, throttle: npt.ArrayLike,
                f_ext: npt.ArrayLike | None) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """Component-first (4, n) q_target, (n,) throttle in [0, 1], (3, n) force or None."""
        n = self.n
        qt = np.asarray(q_target, dtype=float)
        if qt.shape == (4,):
            qt = np.repeat(qt[:, None], n, axis=1)
        elif qt.shape == (n, 4):
            qt = qt.T
        else:
            raise ValueError(f"q_target must have shape (4,) or ({n}, 4), got {qt.shape}")
        thr = np.asarray(throttle, dtype=float)
        if thr.shape != (n,):
            if thr.size != 1:
                raise ValueError(f"throttle must be a scalar or have shape ({n},), got {thr.shape}")
            thr = np.full(n, float(thr.reshape(())))
        thr = np.minimum(np.maximum(thr, 0.0), 1.0)
        f = None
        if f_ext is not None:
            f = np.asarray(f_ext, dtype=float)
            if f.shape == (3,):
                f = np.repeat(f[:, None], n, axis=1)
            elif f.shape == (n, 3):
                f = f.T
            else:
                raise ValueError(f"f_ext must have shape (3,) or ({n}, 3), got {f.shape}")
        return qt, thr, f

    # -- the step ----------------------------------------------------------------------------------
    def step(self, q_target_frd2ned: npt.ArrayLike, throttle: npt.ArrayLike,
             f_ext_ned: npt.ArrayLike | None = None) -> None:
        """Advance every vehicle by dt_s with the attitude target, throttle and external force held.

        The translational part is the paper's (1)-(2) (plus drag and ground contact), see the module
        docstring for the whole step.

        q_target_frd2ned: (n, 4) or (4,), unit norm (it is not renormalised here, to save time:
        the autopilot rejects non-unit targets as ArduCopter does; a norm off by d scales the attitude
        error by 1 + d); throttle: (n,) or scalar, clipped to [0, 1]; f_ext_ned: external force
        (wind, disturbance) in N, (n, 3) or (3,), or None.
        """
        qt, thr, f_ext = self._inputs(q_target_frd2ned, throttle, f_ext_ned)
        dt = self.dt_s
        q, w, v, p = self._q, self._w, self._v, self._p
        landed = self.landed
        any_landed = np.count_nonzero(landed) > 0

        # 1. autopilot: attitude loop, mixer, ESC (nominal model)
        tau_dem = attitude_torque_demand_cf(q, w, qt, self.gains, self._J_ctrl)
        if any_landed:
            tau_dem[:, landed] = 0.0
        collective = thr * (0.25 * self._full_thrust_n)
        rotor_cmd = self._mixer @ tau_dem + collective
        if _MIN(rotor_cmd, axis=None) < 0.0 or _MAX(rotor_cmd, axis=None) > self._rotor_max_n:
            rotor_cmd = mix_plus_cf(4.0 * collective, tau_dem, self._arm_ctrl, self._yaw_m,
                                    self._rotor_max_n)
        omega_cmd = np.sqrt(rotor_cmd * (1.0 / KF_NOMINAL))
        if self._omega_clip:
            omega_cmd = np.minimum(omega_cmd, self._omega_max)
        # 2. motors: exact discretisation of the first-order lag
        omega = self._omega + self._alpha_motor * (omega_cmd - self._omega)
        # 3. true forces and torques: rows tau_x, tau_y, tau_z, thrust
        wrench = (_WRENCH @ (self._kf * (omega * omega))) * self._wrench_scale
        thrust = wrench[3]
        # 4. rotation: Euler's equation with the full J, then the exact rotation at the new rate
        gyro = cross_cf(w, np.einsum("ijn,jn->in", self._J, w))
        w_new = w + dt * np.einsum("ijn,jn->in", self._J_inv, wrench[:3] - gyro)
        # q (x) (1, w dt / 2), renormalised: a rotation about w by 2 atan(|w| dt / 2) instead of
        # |w| dt, a relative error of (|w| dt)^2 / 12 (3e-6 at 3.5 rad/s, 3e-5 at 10 rad/s).
        dq = np.empty((4, self.n))
        dq[0] = 1.0
        dq[1:] = w_new * (0.5 * dt)
        q_new = quat_mul_cf(q, dq)
        q_new *= 1.0 / np.sqrt(np.dot(_ONES4, q_new * q_new))
        # 5. translation: gravity, thrust along -body z, linear drag in NED axes, external force
        b3 = _B3 @ (q[_B3_I] * q[_B3_J])
        force = b3 * -thrust - self._drag * v
        if f_ext is not None:
            force += f_ext
        accel = force * self._inv_mass
        accel[2] += self._g
        v_new = v + dt * accel
        p_new = p + dt * v_new

        # 6. ground contact
        if any_landed or _MAX(p_new[2]) >= 0.0:
            down_force = force[2] + self._mass * self._g  # net force along D
            stays = landed & (down_force >= 0.0)
            touch = ~landed & (p_new[2] >= 0.0)
            new_landed = stays
            if np.count_nonzero(touch):
                p_new[2, touch] = 0.0
                v_new[2, touch] = np.minimum(v_new[2, touch], 0.0)
                lands = touch & (down_force >= 0.0)
                if np.count_nonzero(lands):
                    v_new[:, lands] = 0.0
                    w_new[:, lands] = 0.0
                    q_new[:, lands] = _level_at_yaw(q_new[:, lands])
                    accel[:, lands] = 0.0
                    new_landed = stays | lands
            if np.count_nonzero(stays):
                p_new[:, stays] = p[:, stays]
                v_new[:, stays] = 0.0
                w_new[:, stays] = 0.0
                q_new[:, stays] = q[:, stays]
                accel[:, stays] = 0.0
            self.landed = new_landed

        self._p, self._v, self._q, self._w, self._omega = p_new, v_new, q_new, w_new, omega
        self._accel = accel
        self._wrench = wrench
        self.steps += 1
        self.t_s = self.steps * dt

    def run(self, duration_s: float, q_target_frd2ned: npt.ArrayLike, throttle: npt.ArrayLike,
            f_ext_ned: npt.ArrayLike | None = None) -> None:
        """round(duration_s / dt_s) steps with the same inputs."""
        for _ in range(round(duration_s / self.dt_s)):
            self.step(q_target_frd2ned, throttle, f_ext_ned)

    # -- outputs -----------------------------------------------------------------------------------
    @property
    def accel_ned(self) -> FloatArray:
        """(n, 3) kinematic acceleration of the last step, NED m/s^2 (+g down in free fall, 0 at rest)."""
        return self._accel.T

    @property
    def specific_force_frd(self) -> FloatArray:
        """(n, 3) what an accelerometer reads, body FRD m/s^2: R^T (a - g e3) (-g along z at rest)."""
        a = self._accel.T.copy()
        a[:, 2] -= self._g
        return np.einsum("nji,nj->ni", quat_to_rotmat(self._q.T), a)

    @property
    def thrust_n(self) -> FloatArray:
        """(n,) true total rotor thrust of the last step, N."""
        return self._wrench[3]

    @property
    def torque_frd(self) -> FloatArray:
        """(n, 3) true rotor torque of the last step, N m, body FRD."""
        return self._wrench[:3].T


class Quad:
    """One vehicle: a QuadBatch of one with (3,)-shaped state and scalar inputs."""

    def __init__(self, params: VehicleParams | None = None, gains: AttitudeGains = ARDUCOPTER_LIKE,
                 dt_s: float = DEFAULT_DT_S, p0_ned: npt.ArrayLike | None = None,
                 v0_ned: npt.ArrayLike | None = None, q0_frd2ned: npt.ArrayLike | None = None,
                 throttle0: float = 0.0) -> None:
        self.batch = QuadBatch([params if params is not None else nominal_params()], gains, dt_s,
                               p0_ned, v0_ned, q0_frd2ned, throttle0)
        self.params = self.batch.params[0]
        self.dt_s = self.batch.dt_s

    def step(self, q_target_frd2ned: npt.ArrayLike, throttle: float,
             f_ext_ned: npt.ArrayLike | None = None) -> None:
        """One step; q_target (4,), throttle in [0, 1], f_ext (3,) N or None."""
        self.batch.step(np.asarray(q_target_frd2ned, dtype=float).reshape(1, 4), throttle,
                        None if f_ext_ned is None else np.asarray(f_ext_ned, dtype=float).reshape(1, 3))

    def run(self, duration_s: float, q_target_frd2ned: npt.ArrayLike, throttle: float,
            f_ext_ned: npt.ArrayLike | None = None) -> None:
        """round(duration_s / dt_s) steps with the same inputs."""
        for _ in range(round(duration_s / self.dt_s)):
            self.step(q_target_frd2ned, throttle, f_ext_ned)

    t_s = property(lambda self: self.batch.t_s, doc="simulated time, s")
    p_ned = property(lambda self: self.batch.p_ned[0].copy(), doc="position, NED m")
    v_ned = property(lambda self: self.batch.v_ned[0].copy(), doc="velocity, NED m/s")
    q_frd2ned = property(lambda self: self.batch.q_frd2ned[0].copy(), doc="attitude (w, x, y, z)")
    w_frd = property(lambda self: self.batch.w_frd[0].copy(), doc="body rates, FRD rad/s")
    omega_radps = property(lambda self: self.batch.omega_radps[0].copy(), doc="rotor speeds (4,)")
    landed = property(lambda self: bool(self.batch.landed[0]), doc="on the ground")
    accel_ned = property(lambda self: self.batch.accel_ned[0].copy(), doc="acceleration, NED m/s^2")
    specific_force_frd = property(lambda self: self.batch.specific_force_frd[0],
                                  doc="accelerometer reading, FRD m/s^2")
