"""The simulated quadrotor's parameters: the paper's Table 1 (Section 4.1) and its uncertainty.

The nominal vehicle is the midpoint of every interval of Table 1:

* mass m = 1 kg, arm (frame radius) l = 0.2 m, motor time constant tau = 0.01 s,
  omega_max = 10000 rpm;
* J = (J_min + J_max) / 2 = diag(0.020, 0.020, 0.030) kg m^2 (the off-diagonal intervals are
  symmetric about 0);
* k_f = 3.13e-5 N s^2 (midpoint of U(2.09, 4.17) 1e-5), k_t = 7.5e-7 N m s^2 (midpoint of
  U(5, 10) 1e-7).

Throttle. Normalized throttle t in [0, 1] gives a total thrust that is linear in t, with
``full_throttle_thrust_n`` = 2.5 x the NOMINAL vehicle's weight at t = 1 (ArduPilot's thrust
linearisation and a thrust-to-weight ratio of 2.5, typical of ArduCopter frames). The ESC turns a
thrust demand into a rotor speed with the NOMINAL k_f, so a vehicle whose true k_f was drawn
differently produces k_f / k_f_nominal times the demanded thrust and its true hover throttle is
``0.4 * k_f_nominal / k_f`` (the paper's parametric uncertainty). The paper's k_f together with
omega_max would allow a thrust-to-weight ratio of 9 to 18; full throttle here needs
omega = sqrt(24.525 / 4 / 3.13e-5) = 442.6 rad/s = 4227 rpm, well under omega_max, which is kept
as a hard clip on the rotor speed.

Drag of the paper vehicle (``nominal_params``, what the Monte Carlo flies). A linear aerodynamic
drag in NED axes (independent of attitude, so it never turns forward speed into a vertical force):
``drag_n_per_mps`` = ``DRAG_N_PER_MPS`` = 0.1 N s/m on the N and E velocity (0.3 N at the paper's
3 m/s reference speed, well inside the MPC's 1 N lateral authority, so the MPC's drag-free design
model stays a fair model of the vehicle) and ``drag_vertical_n_per_mps`` = 0.85 N s/m on the D
velocity (an earlier fit of the climb: v(3 s) = (F / c)(1 - exp(-c t / m)) = 7.98 m/s at throttle
0.7). The three terms below are zero for it.

The real-time SITL's vehicle (:func:`sitl_params`) is fitted to real ArduCopter SITL (V4.7.0-dev,
``--model +``, default parameters; the project's measurements, GUID_OPTIONS = 8) with the terms
ArduPilot's own SITL uses (libraries/SITL/SIM_Motor.cpp, SIM_Frame.cpp), all off for the paper
vehicle:

* hover. Real SITL hovers at throttle 0.369 (MOT_THST_HOVER 0.39): ``SITL_HOVER_THROTTLE``. The
  paper's frame with the same rotors and thrust curve but a mass of 0.369 / 0.4 kg = 0.9225 kg
  (``SITL_MASS_KG``) does; the thrust margin of a throttle step is then the real one
  (0.7 / 0.369 = 1.90 weights, 8.80 m/s^2 of excess acceleration at 0.7 from hover).
* inflow ``inflow_loss_n_per_mps2``: a rotor climbing into its own inflow loses thrust,
  T = T_static - k_in v_in^2 with v_in = max(0, climb speed along the thrust axis) (SIM_Motor's
  0.5 rho A (v_out^2 - v_in^2); ArduPilot's thrust curve MOT_THST_EXPO 0.65 is exactly undone by
  the autopilot's linearisation, as our ESC's sqrt undoes k_f omega^2, so the static thrust stays
  linear in the throttle).
* momentum drag ``momentum_drag_n_per_mps``: -c_m sqrt(T / m g) v on every NED axis (SIM_Motor:
  per rotor proportional to v sqrt(thrust)); c_m is its value at hover thrust.
* body drag ``drag_quadratic_n_per_mps2``: -k_q v_i |v_i| on each NED axis (SIM_Frame's areaCd).

Fitted (per kg: c_m / m = 0.24 /s, k_q / m = 0.033 /m, k_in / m = 0.016 /m; the split of the
quadratic part between body drag and inflow is ArduPilot's default frame's, 2 : 1, whose own
figures are 0.245, 0.033 and 0.017) to two measured curves at once: from hover, throttle 0.7 for
3 s climbs at 2.05 / 3.88 / 6.88 / 9.43 / 10.20 m/s after 0.25 / 0.5 / 1.05 / 2.05 / 3.05 s (a
first-order-like approach to ~10.7 m/s: a(v) = 8.80 - 0.33 v - 0.049 v^2 m/s^2 at that thrust);
pitch -15 deg with thrust hover / cos 15 deg (angle boost on) reaches 3.71 m/s after 2 s while
climbing at 0.53 m/s. Ours (``tests/sitl/test_realism.py``): 1.95 / 3.81 / 6.85 / 9.47 / 10.25 m/s,
3.65 m/s at 0.53 m/s. With the motors off only the body drag is left: a free fall's terminal speed
is sqrt(g / 0.033 m^-1) = 17 m/s.

MOT_THST_HOVER. Real ArduCopter SITL reports MOT_THST_HOVER 0.39 while it hovers at 0.369: its true
hover throttle is ``TRUE_HOVER_PER_MOT_THST_HOVER`` = 0.369 / 0.39 = 0.946 of the parameter. The
SITL's MOT_THST_HOVER is therefore the vehicle's true hover throttle divided by that (0.39 for
:func:`sitl_params`, 0.423 for the paper vehicle) unless asked to make them equal.

Uncertainty (``sample_params``). The six upper-triangle entries of J are drawn from
U(J_min_ij, J_max_ij) in the order J11, J22, J33, J12, J13, J23, mirrored, and the whole draw of
six is repeated until J is positive definite; then k_f, then k_t, from one ``numpy`` Generator.
Everything else stays nominal. In fact every matrix of Table 1's box is positive definite (the
smallest eigenvalue is concave in J, so its minimum over the box is at a vertex: 0.00145 kg m^2 at
J_min itself), so the redraw is a safeguard that never fires with Table 1's bounds. The paper asks
only for PD; the triangle inequalities of a real rigid body's principal moments (J1 + J2 >= J3,
...) are not enforced (a drawn J33 up to 0.037 with J11 = J22 = 0.013 violates them), as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
import numpy.typing as npt

from mavguide.config import GRAVITY_MPS2

FloatArray = npt.NDArray[np.float64]

MASS_KG = 1.0
ARM_M = 0.2
MOTOR_TAU_S = 0.01
OMEGA_MAX_RADPS = 10000.0 * 2.0 * math.pi / 60.0
J_MIN_KGM2 = np.array([[0.013, -0.007, -0.007], [-0.007, 0.013, -0.007], [-0.007, -0.007, 0.023]])
J_MAX_KGM2 = np.array([[0.027, 0.007, 0.007], [0.007, 0.027, 0.007], [0.007, 0.007, 0.037]])
KF_RANGE = (2.09e-5, 4.17e-5)
KT_RANGE = (5.00e-7, 10.00e-7)
KF_NOMINAL = 0.5 * (KF_RANGE[0] + KF_RANGE[1])
KT_NOMINAL = 0.5 * (KT_RANGE[0] + KT_RANGE[1])
THRUST_TO_WEIGHT = 2.5
DRAG_N_PER_MPS = 0.1
DRAG_VERTICAL_N_PER_MPS = 0.85
#: the real-time SITL's vehicle (:func:`sitl_params`, module docstring), fitted to real ArduCopter SITL:
#: its true hover throttle (measured 0.369), hence its mass, and its drag and inflow per kg
SITL_HOVER_THROTTLE = 0.369
SITL_MASS_KG = MASS_KG * SITL_HOVER_THROTTLE / (1.0 / THRUST_TO_WEIGHT)
SITL_MOMENTUM_DRAG_PER_S = 0.24
SITL_BODY_DRAG_PER_M = 0.033
SITL_INFLOW_LOSS_PER_M = 0.016
#: ``--drag``'s default: the horizontal linear drag that the fitted vehicle's drag amounts to at the
#: speeds of the -15 deg pitch step (3.8 m/s after 2 s); any other value flies the paper vehicle with
#: that horizontal linear drag (see :func:`sitl_params`)
DRAG_SITL_N_PER_MPS = 0.35
#: true hover throttle / MOT_THST_HOVER on real ArduCopter SITL: 0.369 / 0.39
TRUE_HOVER_PER_MOT_THST_HOVER = 0.369 / 0.39

# Order in which sample_params draws the upper triangle of J.
_J_UPPER = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def _frozen_matrix(a: npt.ArrayLike) -> FloatArray:
    m = np.array(a, dtype=float).reshape(3, 3)
    m.setflags(write=False)
    return m


@dataclass(frozen=True, eq=False)
class VehicleParams:
    """One quadrotor (SI units, body FRD). Equality compares every field (arrays by value).

    mass_kg: m. J_kgm2: the full 3x3 inertia matrix about the centre of mass in body FRD (read-only).
    kf: rotor thrust constant, thrust = kf omega^2 (N s^2/rad^2). kt: rotor drag-torque constant,
    torque = kt omega^2 (N m s^2/rad^2). arm_m: centre-to-rotor distance l. motor_tau_s: first-order
    lag of the rotor speed. omega_max_radps: hard limit of the rotor speed. drag_n_per_mps /
    drag_vertical_n_per_mps: linear drag on horizontal / vertical NED velocity (N per m/s).
    momentum_drag_n_per_mps: rotor momentum drag at hover thrust, on every NED axis, scaled by
    sqrt(thrust / weight) (N per m/s). drag_quadratic_n_per_mps2: body drag k v_i |v_i| on each NED
    axis (N per (m/s)^2). inflow_loss_n_per_mps2: thrust lost climbing into the rotors' inflow, k v_in^2
    (N per (m/s)^2). The last three are 0 for the paper vehicle (module docstring).
    full_throttle_thrust_n: total thrust the ESCs command at throttle 1 (computed with the nominal
    kf, so the true thrust is kf / KF_NOMINAL times it). gravity_mps2: g.
    """

    mass_kg: float = MASS_KG
    J_kgm2: FloatArray = field(default_factory=lambda: _frozen_matrix(0.5 * (J_MIN_KGM2 + J_MAX_KGM2)))
    kf: float = KF_NOMINAL
    kt: float = KT_NOMINAL
    arm_m: float = ARM_M
    motor_tau_s: float = MOTOR_TAU_S
    omega_max_radps: float = OMEGA_MAX_RADPS
    drag_n_per_mps: float = DRAG_N_PER_MPS
    drag_vertical_n_per_mps: float = DRAG_VERTICAL_N_PER_MPS
    momentum_drag_n_per_mps: float = 0.0
    drag_quadratic_n_per_mps2: float = 0.0
    inflow_loss_n_per_mps2: float = 0.0
    full_throttle_thrust_n: float = THRUST_TO_WEIGHT * MASS_KG * GRAVITY_MPS2
    gravity_mps2: float = GRAVITY_MPS2

    def __post_init__(self) -> None:
        object.__setattr__(self, "J_kgm2", _frozen_matrix(self.J_kgm2))
        for name in ("mass_kg", "kf", "kt", "arm_m", "motor_tau_s", "omega_max_radps",
                     "full_throttle_thrust_n", "gravity_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"VehicleParams.{name} must be a positive finite number, got {value!r}")
        for name in ("drag_n_per_mps", "drag_vertical_n_per_mps", "momentum_drag_n_per_mps",
                     "drag_quadratic_n_per_mps2", "inflow_loss_n_per_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"VehicleParams.{name} must be >= 0, got {value!r}")
        if not np.allclose(self.J_kgm2, self.J_kgm2.T) or np.linalg.eigvalsh(self.J_kgm2)[0] <= 0.0:
            raise ValueError("VehicleParams.J_kgm2 must be symmetric positive definite")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, VehicleParams):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self))

    def __hash__(self) -> int:
        return hash(tuple(self.J_kgm2.ravel()) + tuple(
            getattr(self, f.name) for f in fields(self) if f.name != "J_kgm2"))

    @property
    def weight_n(self) -> float:
        """m g."""
        return self.mass_kg * self.gravity_mps2

    @property
    def true_full_throttle_thrust_n(self) -> float:
        """The thrust this vehicle really produces at throttle 1 (the ESC assumed the nominal kf)."""
        return self.full_throttle_thrust_n * self.kf / KF_NOMINAL

    @property
    def hover_throttle(self) -> float:
        """The TRUE hover throttle of this vehicle: m g / (full-throttle thrust x kf / kf_nominal).

        0.4 for the nominal vehicle; a weaker drawn kf needs more throttle. Within Table 1 it lies
        between 0.4 x 3.13 / 4.17 = 0.300 and 0.4 x 3.13 / 2.09 = 0.599. Above 1 the vehicle
        cannot hover.
        """
        return self.weight_n / self.true_full_throttle_thrust_n


def nominal_params() -> VehicleParams:
    """The midpoint of the paper's Table 1 (see the module docstring)."""
    return VehicleParams()


def sample_inertia(rng: np.random.Generator) -> FloatArray:
    """J from Table 1: six upper-triangle entries U(J_min, J_max), mirrored, redrawn until PD."""
    lo = np.array([J_MIN_KGM2[i, j] for i, j in _J_UPPER])
    hi = np.array([J_MAX_KGM2[i, j] for i, j in _J_UPPER])
    while True:
        entries = rng.uniform(lo, hi)
        J = np.empty((3, 3))
        for (i, j), value in zip(_J_UPPER, entries, strict=True):
            J[i, j] = J[j, i] = value
        if np.linalg.eigvalsh(J)[0] > 0.0:
            return J


def sample_params(rng: np.random.Generator, base: VehicleParams | None = None) -> VehicleParams:
    """A vehicle drawn from Table 1's uncertainty: J (see :func:`sample_inertia`), then kf, then kt.

    Every other field is copied from ``base`` (default: the nominal vehicle).
    """
    J = sample_inertia(rng)
    kf = float(rng.uniform(*KF_RANGE))
    kt = float(rng.uniform(*KT_RANGE))
    return replace(base if base is not None else nominal_params(), J_kgm2=J, kf=kf, kt=kt)


def params_for_seed(seed: int, base: VehicleParams | None = None) -> VehicleParams:
    """``sample_params(np.random.default_rng(seed), base)``: same seed, same vehicle."""
    return sample_params(np.random.default_rng(seed), base)


def sitl_params(drag_n_per_mps: float | None = None) -> VehicleParams:
    """The real-time SITL's vehicle, fitted to real ArduCopter SITL (module docstring).

    The paper's frame (J, k_f, k_t, arm, motors, full-throttle thrust) with mass ``SITL_MASS_KG`` (true
    hover throttle 0.369), no linear drag, and the fitted momentum drag, body drag and inflow loss.
    ``drag_n_per_mps`` None or ``DRAG_SITL_N_PER_MPS`` (0.35, what the fitted drag amounts to at the
    -15 deg pitch step, ``--drag``'s default) gives this vehicle; any other value gives the paper
    vehicle (:func:`nominal_params`, linear drag only) with that horizontal drag, e.g. 0.1 the Monte
    Carlo's own. The Monte Carlo keeps flying :func:`nominal_params`.
    """
    if drag_n_per_mps is not None and float(drag_n_per_mps) != DRAG_SITL_N_PER_MPS:
        return replace(nominal_params(), drag_n_per_mps=float(drag_n_per_mps))
    m = SITL_MASS_KG
    return replace(
        nominal_params(),
        mass_kg=m,
        drag_n_per_mps=0.0,
        drag_vertical_n_per_mps=0.0,
        momentum_drag_n_per_mps=SITL_MOMENTUM_DRAG_PER_S * m,
        drag_quadratic_n_per_mps2=SITL_BODY_DRAG_PER_M * m,
        inflow_loss_n_per_mps2=SITL_INFLOW_LOSS_PER_M * m,
    )
