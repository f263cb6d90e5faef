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
   v += dt a, p += dt v. The fitted vehicle of the real-time SITL adds ArduPilot SITL's aerodynamics
   (all zero for the paper vehicle, which then takes none of this arithmetic): the inflow loss
   T <- max(0, T - k_in v_in^2), v_in = max(0, -b3 . v) the climb speed along the thrust axis b3
   (body z in NED, the attitude at the start of the step); the momentum drag -c_m sqrt(T / m g) v
   with that thrust; the body drag -k_q v_i |v_i| on each NED axis.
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
_ONES3 = np.ones(3)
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


class _ScalarConstants:
    """Plain-float constants of a one-vehicle batch, for :meth:`QuadBatch._step_one`."""

    def __init__(self, b: QuadBatch, p: VehicleParams, J: FloatArray) -> None:
        gains = b.gains
        self.rate_gain = 2.0 * gains.kp / gains.kd
        self.rate_limit = gains.max_rate_radps
        self.rate_limit2 = gains.max_rate_radps ** 2
        self.kdJ = tuple((gains.kd * b._J_ctrl).ravel().tolist())
        self.quarter_full = 0.25 * b._full_thrust_n
        self.half_arm = 0.5 / b._arm_ctrl
        self.yaw_quarter = 0.25 / b._yaw_m
        self.omega_max = float(p.omega_max_radps)
        self.alpha = float(b._alpha_motor[0])
        self.kf = float(p.kf)
        self.arm = float(p.arm_m)
        self.yaw_per_n = float(p.kt / p.kf)
        self.J = tuple(J.ravel().tolist())
        self.J_inv = tuple(np.linalg.inv(J).ravel().tolist())
        self.drag_h = float(p.drag_n_per_mps)
        self.drag_v = float(p.drag_vertical_n_per_mps)
        self.aero = bool(b._aero)
        self.k_in = float(p.inflow_loss_n_per_mps2)
        self.c_mom = float(p.momentum_drag_n_per_mps)
        self.k_q = float(p.drag_quadratic_n_per_mps2)
        self.inv_weight = 1.0 / (p.mass_kg * p.gravity_mps2)
        self.inv_mass = 1.0 / p.mass_kg
        self.g = float(p.gravity_mps2)
        self.weight = p.mass_kg * p.gravity_mps2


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

    ``scalar_path``: a batch of ONE vehicle is stepped by a plain-float implementation of the same
    step (about 4 x faster than numpy on one vehicle, for the real-time SITL); False forces numpy.
    The two are tested against each other.
    """

    def __init__(self, params: Sequence[VehicleParams], gains: AttitudeGains = ARDUCOPTER_LIKE,
                 dt_s: float = DEFAULT_DT_S, p0_ned: npt.ArrayLike | None = None,
                 v0_ned: npt.ArrayLike | None = None, q0_frd2ned: npt.ArrayLike | None = None,
                 throttle0: float | npt.ArrayLike = 0.0, scalar_path: bool = True) -> None:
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
        # ArduPilot SITL's aerodynamics of the fitted vehicle (module docstring, step 5)
        self._k_in = col("inflow_loss_n_per_mps2")
        self._c_mom = col("momentum_drag_n_per_mps")
        self._k_q = col("drag_quadratic_n_per_mps2")
        self._inv_weight = 1.0 / (self._mass * self._g)
        self._aero = bool(np.any(self._k_in) or np.any(self._c_mom) or np.any(self._k_q))
        # _WRENCH @ f_rotor times this gives (tau_x, tau_y, tau_z, thrust) (k_t omega^2 = k_t/k_f F)
        self._wrench_scale = np.stack([self._arm, self._arm, self._kt / self._kf, np.ones(n)])
        J = np.stack([p.J_kgm2 for p in params])
        self._J = np.ascontiguousarray(J.transpose(1, 2, 0))                 # (3, 3, n)
        self._J_inv = np.ascontiguousarray(np.linalg.inv(J).transpose(1, 2, 0))
        self._scalar = bool(scalar_path) and n == 1
        if self._scalar:
            self._one = _ScalarConstants(self, params[0], J[0])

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
        if self._scalar:
            self._step_one(qt, thr, f_ext)
            return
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
        if self._aero:
            v_in = np.maximum(0.0, -np.dot(_ONES3, b3 * v))
            thrust = np.maximum(0.0, thrust - self._k_in * (v_in * v_in))
            wrench[3] = thrust
            force = (b3 * -thrust - (self._drag + self._c_mom * np.sqrt(thrust * self._inv_weight)) * v
                     - self._k_q * np.abs(v) * v)
        else:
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

    def _step_one(self, qt_cf: FloatArray, thr_n: FloatArray, f_cf: FloatArray | None) -> None:
        """The same step as :meth:`step` for n = 1, in plain floats (same order of operations)."""
        c = self._one
        dt = self.dt_s
        qw, qx, qy, qz = self._q[:, 0].tolist()
        wx, wy, wz = self._w[:, 0].tolist()
        vx, vy, vz = self._v[:, 0].tolist()
        px, py, pz = self._p[:, 0].tolist()
        landed = bool(self.landed[0])
        tw, tx, ty, tz = qt_cf[:, 0].tolist()
        thr = float(thr_n[0])

        # 1. autopilot. Attitude error conj(q) (x) q_target -> rate target -> torque demand.
        if landed:
            ux = uy = uz = 0.0
        else:
            ew = qw * tw + qx * tx + qy * ty + qz * tz
            gain = math.copysign(c.rate_gain, ew)
            rx = (qw * tx - qx * tw - (qy * tz - qz * ty)) * gain
            ry = (qw * ty - qy * tw - (qz * tx - qx * tz)) * gain
            rz = (qw * tz - qz * tw - (qx * ty - qy * tx)) * gain
            n2 = rx * rx + ry * ry + rz * rz
            if n2 > c.rate_limit2:
                k = c.rate_limit / math.sqrt(n2)
                rx, ry, rz = rx * k, ry * k, rz * k
            dx, dy, dz = rx - wx, ry - wy, rz - wz
            K = c.kdJ
            ux = K[0] * dx + K[1] * dy + K[2] * dz
            uy = K[3] * dx + K[4] * dy + K[5] * dz
            uz = K[6] * dx + K[7] * dy + K[8] * dz
        col = thr * c.quarter_full
        hx, hy, yq = c.half_arm * ux, c.half_arm * uy, c.yaw_quarter * uz
        f0, f1, f2, f3 = col + hy - yq, col - hx + yq, col - hy - yq, col + hx + yq
        fmax = self._rotor_max_n
        if min(f0, f1, f2, f3) < 0.0 or max(f0, f1, f2, f3) > fmax:
            f0, f1, f2, f3 = mix_plus_cf(np.array([4.0 * col]), np.array([[ux], [uy], [uz]]),
                                         self._arm_ctrl, self._yaw_m, fmax)[:, 0].tolist()
        inv_kf = 1.0 / KF_NOMINAL
        cmd = [math.sqrt(f0 * inv_kf), math.sqrt(f1 * inv_kf), math.sqrt(f2 * inv_kf), math.sqrt(f3 * inv_kf)]
        if self._omega_clip:
            cmd = [min(x, c.omega_max) for x in cmd]
        # 2. motors
        a = c.alpha
        o0, o1, o2, o3 = (o + a * (m - o) for o, m in zip(self._omega[:, 0].tolist(), cmd, strict=True))
        # 3. true forces and torques
        kf = c.kf
        s0, s1, s2, s3 = o0 * o0, o1 * o1, o2 * o2, o3 * o3
        F0, F1, F2, F3 = kf * s0, kf * s1, kf * s2, kf * s3
        tqx = c.arm * (F3 - F1)
        tqy = c.arm * (F0 - F2)
        tqz = c.yaw_per_n * (F1 + F3 - F0 - F2)
        thrust = F0 + F1 + F2 + F3
        # 4. rotation
        J, Ji = c.J, c.J_inv
        jx = J[0] * wx + J[1] * wy + J[2] * wz
        jy = J[3] * wx + J[4] * wy + J[5] * wz
        jz = J[6] * wx + J[7] * wy + J[8] * wz
        gx, gy, gz = tqx - (wy * jz - wz * jy), tqy - (wz * jx - wx * jz), tqz - (wx * jy - wy * jx)
        nwx = wx + dt * (Ji[0] * gx + Ji[1] * gy + Ji[2] * gz)
        nwy = wy + dt * (Ji[3] * gx + Ji[4] * gy + Ji[5] * gz)
        nwz = wz + dt * (Ji[6] * gx + Ji[7] * gy + Ji[8] * gz)
        hx, hy, hz = nwx * (0.5 * dt), nwy * (0.5 * dt), nwz * (0.5 * dt)
        nqw = qw - qx * hx - qy * hy - qz * hz
        nqx = qx + qw * hx + (qy * hz - qz * hy)
        nqy = qy + qw * hy + (qz * hx - qx * hz)
        nqz = qz + qw * hz + (qx * hy - qy * hx)
        k = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
        nqw, nqx, nqy, nqz = nqw * k, nqx * k, nqy * k, nqz * k
        # 5. translation (body z axis of the attitude at the start of the step)
        bx = 2.0 * (qx * qz + qw * qy)
        by = 2.0 * (qy * qz - qw * qx)
        bz = qw * qw - qx * qx - qy * qy + qz * qz
        if c.aero:
            v_in = -(bx * vx + by * vy + bz * vz)
            if v_in > 0.0:
                thrust = max(0.0, thrust - c.k_in * v_in * v_in)
            cm = c.c_mom * math.sqrt(thrust * c.inv_weight)
            kq = c.k_q
            fx = bx * -thrust - (c.drag_h + cm) * vx - kq * abs(vx) * vx
            fy = by * -thrust - (c.drag_h + cm) * vy - kq * abs(vy) * vy
            fz = bz * -thrust - (c.drag_v + cm) * vz - kq * abs(vz) * vz
        else:
            fx, fy = bx * -thrust - c.drag_h * vx, by * -thrust - c.drag_h * vy
            fz = bz * -thrust - c.drag_v * vz
        if f_cf is not None:
            ex, ey, ez = f_cf[:, 0].tolist()
            fx, fy, fz = fx + ex, fy + ey, fz + ez
        ax, ay, az = fx * c.inv_mass, fy * c.inv_mass, fz * c.inv_mass + c.g
        nvx, nvy, nvz = vx + dt * ax, vy + dt * ay, vz + dt * az
        npx, npy, npz = px + dt * nvx, py + dt * nvy, pz + dt * nvz
        # 6. ground contact
        if landed or npz >= 0.0:
            down = fz + c.weight
            if landed:
                if down >= 0.0:  # stays
                    npx, npy, npz = px, py, pz
                    nvx = nvy = nvz = nwx = nwy = nwz = ax = ay = az = 0.0
                    nqw, nqx, nqy, nqz = qw, qx, qy, qz
                else:
                    landed = False
            else:  # touches
                npz = 0.0
                nvz = min(nvz, 0.0)
                if down >= 0.0:
                    landed = True
                    nvx = nvy = nvz = nwx = nwy = nwz = ax = ay = az = 0.0
                    half_yaw = 0.5 * math.atan2(2.0 * (nqw * nqz + nqx * nqy),
                                                1.0 - 2.0 * (nqy * nqy + nqz * nqz))
                    nqw, nqx, nqy, nqz = math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw)
            self.landed = np.array([landed])

        self._p = np.array([[npx], [npy], [npz]])
        self._v = np.array([[nvx], [nvy], [nvz]])
        self._q = np.array([[nqw], [nqx], [nqy], [nqz]])
        self._w = np.array([[nwx], [nwy], [nwz]])
        self._omega = np.array([[o0], [o1], [o2], [o3]])
        self._accel = np.array([[ax], [ay], [az]])
        self._wrench = np.array([[tqx], [tqy], [tqz], [thrust]])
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
                 throttle0: float = 0.0, scalar_path: bool = True) -> None:
        self.batch = QuadBatch([params if params is not None else nominal_params()], gains, dt_s,
                               p0_ned, v0_ned, q0_frd2ned, throttle0, scalar_path)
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
