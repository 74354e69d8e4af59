"""Hand-written plants in the regular form (1)-(2), their controllers and
scenarios, for the independent implementation (tests/independent.py).

Every block here is derived by hand from the ODE by the rule of CONTRACT.md
section 2: with r(x) = x2' - B u - w, A21 = dr/dx1 at 0, A22 = dr/dx2 at 0,
f(x) = r(x) - A21 x1 - A22 x2 (so f(0) = 0 and f has no linear part).

Cases (the TOML of (b)-(d) is in tests/specs/<name>.toml; the paper's is
derivation/plasma_torch.toml):
  (a) PAPER     the plasma torch jerk system (34)-(36), a = 5, b = 3, c = 0.1
  (b) COUPLED4  4 states, 2 inputs, non-identity B, product + sin in f, both
                disturbances; laws adaptive and reference
  (c) PENDULUM  2 states, 1 input, exponent 7/5, law fixed, x1_ref defaulted
  (d) DCMOTOR   3 states, 1 input, B = 1/L from the parameters, P given
                instead of Q, guard "saturate", switch_fraction = 1
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from independent import Plant

ROOT = Path(__file__).resolve().parent.parent
SPECS = Path(__file__).resolve().parent / "specs"


@dataclass
class Case:
    plant: Plant
    ctrl: dict
    scenarios: dict
    spec: Path
    laws: list = field(default_factory=list)  # the laws to compare with the toolchain


def _arr(*v) -> np.ndarray:
    return np.array(v, dtype=float)


# ---------------------------------------------------------------------------
# (a) the paper: plasma torch jerk chaotic system (34)
#     x' = y, y' = z, z' = a x - b y - z - c x y - x^3 + u + w
#     x1 = [x, y], x2 = z.  r = a x - b y - z - c x y - x^3:
#     A21 = [a, -b], A22 = [-1], f = -c x y - x^3, B = [1]     (35)-(36)
# ---------------------------------------------------------------------------
_a, _b, _c = 5.0, 3.0, 0.1


def _paper_rhs(x, u, w):
    X, Y, Z = x
    return _arr(Y, Z, _a * X - _b * Y - Z - _c * X * Y - X**3 + u[0] + w[0])


PAPER_PLANT = Plant(
    name="plasma_torch",
    states=["x", "y", "z"],
    A11=[[0.0, 1.0], [0.0, 0.0]],
    A12=[[0.0], [1.0]],
    A21=[[_a, -_b]],
    A22=[[-1.0]],
    B=[[1.0]],
    f=lambda x: _arr(-_c * x[0] * x[1] - x[0] ** 3),
    rhs=_paper_rhs,
)

PAPER_CTRL = {
    "law": "adaptive",
    "F": [[5.0, 5.0]],
    "Q": [[1.0, 0.0], [0.0, 1.0]],
    "gamma": [0.1],
    "omega": 0.1,
    "exponent": [5, 3],
    "mu": 150.0,
    "v": 0.2,
    "epsilon": 0.3,
    "Gamma": 0.3,
    "va0": 0.2,
    "switch_fraction": 0.5,
    "guard": "readapt",
    "x1_ref": [0.4, 0.2],
    "reference": {
        "G": [[1.0, 1.0]],
        "beta": 1.0,
        "exponent": [5, 3],
        "eta": 150.0,
        "rate": 0.3,
        "k0": 0.2,
    },
    "super_twisting": {"k1": 10.0, "k2": 40.0},
}


def _w_paper(t):
    return _arr(0.2 * math.sin(1.5 * math.pi * t))


def _w_paper_abrupt(t):
    # ifelse(5 < t < 10, 7.5*sin(1.5*pi*t), 0.2*sin(1.5*pi*t))
    amp = 7.5 if 5.0 < t < 10.0 else 0.2
    return _arr(amp * math.sin(1.5 * math.pi * t))


_NOISE = {"power": 1e-4, "sample_time": 0.01, "seed": 1}
_X0 = [0.4, 0.2, 0.2]

PAPER = Case(
    plant=PAPER_PLANT,
    ctrl=PAPER_CTRL,
    scenarios={
        "nominal": {"t_final": 20.0, "dt": 0.001, "x0": _X0, "disturbance": _w_paper, "noise": None},
        "noise": {"t_final": 20.0, "dt": 0.001, "x0": _X0, "disturbance": _w_paper, "noise": _NOISE},
        "abrupt": {"t_final": 20.0, "dt": 0.001, "x0": _X0, "disturbance": _w_paper_abrupt, "noise": None},
        "noise_abrupt": {
            "t_final": 20.0,
            "dt": 0.001,
            "x0": _X0,
            "disturbance": _w_paper_abrupt,
            "noise": _NOISE,
        },
    },
    spec=ROOT / "derivation" / "plasma_torch.toml",
    laws=["adaptive", "fixed", "barrier", "reference"],
)


# ---------------------------------------------------------------------------
# (b) coupled4: 4 states q1 q2 p1 p2, 2 inputs u1 u2, disturbances w1 w2
#     q1' = 0.2 q1 + 0.5 q2 + p1
#     q2' = -0.5 q1 + p1 + p2
#     p1' = -q1 + 0.5 q2 - 0.4 p1 + k1 q1 p2 + 2 u1 + 0.5 u2 + w1
#     p2' = 0.8 q1 - q2 + 0.2 p1 - 0.3 p2 + k2 sin(q2) - 0.4 u1 + 1.5 u2 + w2
#   x1 = [q1, q2] (linear, no input: form (1)), x2 = [p1, p2].
#   A11 = [[0.2, 0.5], [-0.5, 0]] (unstable: eigenvalues 0.1 +- 0.49i)
#   A12 = [[1, 0], [1, 1]] (full rank, so (A11, A12) is controllable)
#   B = [[2, 0.5], [-0.4, 1.5]] (det 3.2)
#   r1 = -q1 + 0.5 q2 - 0.4 p1 + k1 q1 p2      -> A21[0] = [-1, 0.5], A22[0] = [-0.4, 0]
#   r2 = 0.8 q1 - q2 + 0.2 p1 - 0.3 p2 + k2 sin(q2)
#        d/dq2 at 0 = -1 + k2                  -> A21[1] = [0.8, -1 + k2], A22[1] = [0.2, -0.3]
#   f = [k1 q1 p2, k2 (sin(q2) - q2)]
#   F = [[2, 0.5], [-2.5, 1.5]]: A12 F = [[2, 0.5], [-0.5, 2]],
#   A11 - A12 F = diag(-1.8, -2) (Hurwitz).
# ---------------------------------------------------------------------------
_k1, _k2 = 0.6, 0.5


def _coupled4_rhs(x, u, w):
    q1, q2, p1, p2 = x
    return _arr(
        0.2 * q1 + 0.5 * q2 + p1,
        -0.5 * q1 + p1 + p2,
        -q1 + 0.5 * q2 - 0.4 * p1 + _k1 * q1 * p2 + 2 * u[0] + 0.5 * u[1] + w[0],
        0.8 * q1 - q2 + 0.2 * p1 - 0.3 * p2 + _k2 * math.sin(q2) - 0.4 * u[0] + 1.5 * u[1] + w[1],
    )


COUPLED4_PLANT = Plant(
    name="coupled4",
    states=["q1", "q2", "p1", "p2"],
    A11=[[0.2, 0.5], [-0.5, 0.0]],
    A12=[[1.0, 0.0], [1.0, 1.0]],
    A21=[[-1.0, 0.5], [0.8, -1.0 + _k2]],
    A22=[[-0.4, 0.0], [0.2, -0.3]],
    B=[[2.0, 0.5], [-0.4, 1.5]],
    f=lambda x: _arr(_k1 * x[0] * x[3], _k2 * (math.sin(x[1]) - x[1])),
    rhs=_coupled4_rhs,
)

COUPLED4_CTRL = {
    "law": "adaptive",
    "F": [[2.0, 0.5], [-2.5, 1.5]],
    "Q": [[2.0, 0.5], [0.5, 1.0]],
    "gamma": [0.2, 0.1],
    "omega": 0.2,
    "exponent": [5, 3],
    "mu": 50.0,
    "v": 0.5,
    "epsilon": 0.3,
    "Gamma": 0.5,
    "va0": 0.1,
    "switch_fraction": 0.5,
    "guard": "readapt",
    "x1_ref": [0.5, -0.5],
    "reference": {
        # zeta = x1 itself; G A12 = A12 is nonsingular, and zeta -> 0 gives
        # x1 -> 0 and then x2 = A12^-1 (x1' - A11 x1) -> 0.
        "G": [[1.0, 0.0], [0.0, 1.0]],
        "beta": 2.0,
        "exponent": [5, 3],
        "eta": 50.0,
        "rate": 0.5,
        "k0": 0.1,
    },
    "super_twisting": {"k1": 5.0, "k2": 8.0},
}


def _w_coupled4(t):
    # ["0.2*sin(2*pi*t)", "0.15*cos(3*t) + ifelse(t > 1.2503, 0.1, 0)"]
    return _arr(0.2 * math.sin(2 * math.pi * t), 0.15 * math.cos(3 * t) + (0.1 if t > 1.2503 else 0.0))


COUPLED4 = Case(
    plant=COUPLED4_PLANT,
    ctrl=COUPLED4_CTRL,
    scenarios={
        "nominal": {
            "t_final": 4.0,
            "dt": 0.001,
            "x0": [0.5, -0.3, 0.2, 0.1],
            "disturbance": _w_coupled4,
            "noise": None,
        },
    },
    spec=SPECS / "coupled4.toml",
    laws=["adaptive", "reference", "super_twisting"],
)


# ---------------------------------------------------------------------------
# (c) pendulum: th' = om, om' = -k sin(th) - d om + u + w
#   x1 = [th], x2 = [om]; A11 = [0], A12 = [1] (controllable), B = [1]
#   r = -k sin(th) - d om -> A21 = [-k], A22 = [-d], f = -k (sin(th) - th)
#   F = [2]: A11 - A12 F = -2.  x1_ref is not given: it defaults to x1(0).
# ---------------------------------------------------------------------------
_kp, _dp = 4.0, 0.5


def _pendulum_rhs(x, u, w):
    th, om = x
    return _arr(om, -_kp * math.sin(th) - _dp * om + u[0] + w[0])


PENDULUM_PLANT = Plant(
    name="pendulum",
    states=["th", "om"],
    A11=[[0.0]],
    A12=[[1.0]],
    A21=[[-_kp]],
    A22=[[-_dp]],
    B=[[1.0]],
    f=lambda x: _arr(-_kp * (math.sin(x[0]) - x[0])),
    rhs=_pendulum_rhs,
)

PENDULUM_CTRL = {
    "law": "fixed",
    "F": [[2.0]],
    "Q": [[1.0]],
    "gamma": [0.5],
    "omega": 0.2,
    "exponent": [7, 5],
    "mu": 30.0,
    "v": 0.5,
    "epsilon": 0.2,
    "Gamma": 0.5,
    "va0": 0.1,
    "switch_fraction": 0.5,
    "guard": "readapt",
    "x1_ref": None,
}


def _w_pendulum(t):
    # ["0.3*sin(2*t) + 0.1"]
    return _arr(0.3 * math.sin(2 * t) + 0.1)


PENDULUM = Case(
    plant=PENDULUM_PLANT,
    ctrl=PENDULUM_CTRL,
    scenarios={
        "nominal": {"t_final": 4.0, "dt": 0.001, "x0": [0.6, 0.0], "disturbance": _w_pendulum, "noise": None},
        "noisy": {
            "t_final": 4.0,
            "dt": 0.001,
            "x0": [0.6, 0.0],
            "disturbance": _w_pendulum,
            "noise": {"power": [1e-6, 4e-6], "sample_time": 0.005, "seed": 7},
        },
    },
    spec=SPECS / "pendulum.toml",
    laws=["fixed", "adaptive"],
)


# ---------------------------------------------------------------------------
# (d) dcmotor: pos' = vel, vel' = -br vel + km cur,
#     cur' = (-R cur - ke vel + volt)/L - kc cur vel + 0.3 sin(pos) + w
#   x1 = [pos, vel], x2 = [cur]; A11 = [[0, 1], [0, -br]], A12 = [[0], [km]]
#   ([A12, A11 A12] = [[0, km], [km, -br km]], det -km^2: controllable)
#   B = [1/L] (from the parameters); r = (-R cur - ke vel)/L - kc cur vel + 0.3 sin(pos)
#   -> A21 = [0.3, -ke/L], A22 = [-R/L], f = -kc cur vel + 0.3 (sin(pos) - pos)
#   F = [[2, 1.375]]: A11 - A12 F = [[0, 1], [-4, -3]] (Hurwitz);
#   P = [[2.75, 0.25], [0.25, 0.5]] is given, (3) then holds with Q = diag(2, 2.5).
# ---------------------------------------------------------------------------
_km, _br, _R, _L, _ke, _kc = 2.0, 0.25, 1.5, 0.4, 0.5, 0.2


def _dcmotor_rhs(x, u, w):
    pos, vel, cur = x
    return _arr(
        vel,
        -_br * vel + _km * cur,
        (-_R * cur - _ke * vel + u[0]) / _L - _kc * cur * vel + 0.3 * math.sin(pos) + w[0],
    )


DCMOTOR_PLANT = Plant(
    name="dcmotor",
    states=["pos", "vel", "cur"],
    A11=[[0.0, 1.0], [0.0, -_br]],
    A12=[[0.0], [_km]],
    A21=[[0.3, -_ke / _L]],
    A22=[[-_R / _L]],
    B=[[1.0 / _L]],
    f=lambda x: _arr(-_kc * x[2] * x[1] + 0.3 * (math.sin(x[0]) - x[0])),
    rhs=_dcmotor_rhs,
)

DCMOTOR_CTRL = {
    "law": "adaptive",
    "F": [[2.0, 1.375]],
    "P": [[2.75, 0.25], [0.25, 0.5]],
    "gamma": [0.3],
    "omega": 0.05,
    "exponent": [9, 7],
    "mu": 25.0,
    "v": 0.3,
    "epsilon": 0.25,
    "Gamma": 1.0,
    "va0": 0.0,
    "switch_fraction": 1.0,
    "guard": "saturate",
    "v_max": 40.0,
    "x1_ref": [0.6, 0.3],
}


def _w_dcmotor(t):
    # ["0.2*sin(4*t) + 0.1*tanh(t - 1)"]
    return _arr(0.2 * math.sin(4 * t) + 0.1 * math.tanh(t - 1))


DCMOTOR = Case(
    plant=DCMOTOR_PLANT,
    ctrl=DCMOTOR_CTRL,
    scenarios={
        "nominal": {"t_final": 5.0, "dt": 0.002, "x0": [0.6, 0.0, 0.0], "disturbance": _w_dcmotor, "noise": None},
        "noisy": {
            "t_final": 5.0,
            "dt": 0.002,
            "x0": [0.6, 0.0, 0.0],
            "disturbance": _w_dcmotor,
            "noise": {"power": 2e-6, "sample_time": 0.01, "seed": 3},
        },
    },
    spec=SPECS / "dcmotor.toml",
    laws=["adaptive", "barrier"],
)


CASES = {
    "plasma_torch": PAPER,
    "coupled4": COUPLED4,
    "pendulum": PENDULUM,
    "dcmotor": DCMOTOR,
}


# ---------------------------------------------------------------------------
# CONTRACT.md 5.4: plants with a state-dependent input gain B(x) (tests/test_input_gain.py).
# Not in CASES: the arm has f(0) != 0 (gravity), which section 2 alone does not allow.
# ---------------------------------------------------------------------------


def _paper_bx_rhs(x, u, w):
    X, Y, Z = x
    return _arr(Y, Z, _a * X - _b * Y - Z - _c * X * Y - X**3 + (1 + 0.5 * X**2) * u[0] + w[0])


#   B(x) = 1 + 0.5 x^2; r = a x - b y - z - c x y - x^3 as for the paper
PAPER_BX_PLANT = Plant(
    name="plasma_bx",
    states=["x", "y", "z"],
    A11=[[0.0, 1.0], [0.0, 0.0]],
    A12=[[0.0], [1.0]],
    A21=[[_a, -_b]],
    A22=[[-1.0]],
    B=[[1.0]],
    f=lambda x: _arr(-_c * x[0] * x[1] - x[0] ** 3),
    rhs=_paper_bx_rhs,
    B_of_x=lambda x: np.array([[1 + 0.5 * x[0] ** 2]]),
)

PAPER_BX = Case(
    plant=PAPER_BX_PLANT,
    ctrl=PAPER_CTRL,
    scenarios={k: dict(v, t_final=2.0) for k, v in PAPER.scenarios.items()},
    spec=SPECS / "plasma_bx.toml",
    laws=["adaptive", "fixed", "reference", "super_twisting"],
)


def _c4_bx_B(x):
    return np.array([[2 + 0.5 * math.sin(x[0]), 0.5], [-0.4, 1.5 + 0.3 * math.cos(x[1])]])


def _coupled4_bx_rhs(x, u, w):
    q1, q2, p1, p2 = x
    Bu = _c4_bx_B(x) @ u
    return _arr(
        0.2 * q1 + 0.5 * q2 + p1,
        -0.5 * q1 + p1 + p2,
        -q1 + 0.5 * q2 - 0.4 * p1 + _k1 * q1 * p2 + Bu[0] + w[0],
        0.8 * q1 - q2 + 0.2 * p1 - 0.3 * p2 + _k2 * math.sin(q2) + Bu[1] + w[1],
    )


#   coupled4 with B(x) = [[2 + 0.5 sin(q1), 0.5], [-0.4, 1.5 + 0.3 cos(q2)]]; A21, A22, f as coupled4's
COUPLED4_BX = Case(
    plant=Plant(
        name="coupled4_bx",
        states=["q1", "q2", "p1", "p2"],
        A11=COUPLED4_PLANT.A11,
        A12=COUPLED4_PLANT.A12,
        A21=COUPLED4_PLANT.A21,
        A22=COUPLED4_PLANT.A22,
        B=[[2.5, 0.5], [-0.4, 1.8]],
        f=COUPLED4_PLANT.f,
        rhs=_coupled4_bx_rhs,
        B_of_x=_c4_bx_B,
    ),
    ctrl=COUPLED4_CTRL,
    scenarios=COUPLED4.scenarios,
    spec=SPECS / "coupled4_bx.toml",
    laws=["adaptive", "reference", "super_twisting"],
)


# the two-link arm of derivation/two_link_arm.toml, by hand:
#   M(q) = [[a1 + 2 a2 cos q2, a3 + a2 cos q2], [a3 + a2 cos q2, a3]]
#   c(q, dq) = a2 sin q2 [-(2 dq1 dq2 + dq2^2), dq1^2],  g(q) = [b1 cos q1 + b2 cos(q1 + q2), b2 cos(q1 + q2)]
#   x2' = M^-1 (tau - c - g) + w: B(x) = M(q)^-1, r = -M^-1 (c + g); dr/dx at 0 = 0 (sin 0 = 0 and c is
#   quadratic in dq), so A21 = A22 = 0 and f = r, f(0) = -M(0)^-1 g(0) != 0 (gravity, CONTRACT.md 5.4)
_A1, _A2, _A3, _B1, _B2 = 1.6666666666666667, 0.5, 0.3333333333333333, 14.715, 4.905


def _arm_M(x):
    c2 = math.cos(x[1])
    return np.array([[_A1 + 2 * _A2 * c2, _A3 + _A2 * c2], [_A3 + _A2 * c2, _A3]])


def _arm_cg(x):
    q1, q2, d1, d2 = x
    h = _A2 * math.sin(q2)
    c = np.array([-h * (2 * d1 * d2 + d2**2), h * d1**2])
    g = np.array([_B1 * math.cos(q1) + _B2 * math.cos(q1 + q2), _B2 * math.cos(q1 + q2)])
    return c + g


def _arm_rhs(x, u, w):
    acc = np.linalg.solve(_arm_M(x), np.asarray(u, float) - _arm_cg(x))
    return np.concatenate([x[2:], acc + w])


ARM_CTRL = {
    "law": "adaptive",
    "F": [[4.0, 0.0], [0.0, 4.0]],
    "Q": [[1.0, 0.0], [0.0, 1.0]],
    "gamma": [0.1, 0.1],
    "omega": 0.1,
    "exponent": [5, 3],
    "mu": 20.0,
    "epsilon": 0.3,
    "Gamma": 0.5,
    "va0": 0.1,
    "switch_fraction": 0.5,
    "switching": "tanh",
    "boundary_layer": 0.5,
    "anti_windup": "freeze",
    "x1_ref": [0.5, 0.3],
}


def _arm_w(t):
    return _arr(0.5 * math.sin(2 * t), 0.3 * math.cos(3 * t))


def _arm_ref(t):
    """x_r = [0.5 sin t, 0.3 cos t, 0.5 cos t, -0.3 sin t] and its derivative."""
    s, c = math.sin(t), math.cos(t)
    return _arr(0.5 * s, 0.3 * c, 0.5 * c, -0.3 * s), _arr(0.5 * c, -0.3 * s, -0.5 * s, -0.3 * c)


ARM = Case(
    plant=Plant(
        name="two_link_arm",
        states=["q1", "q2", "dq1", "dq2"],
        A11=np.zeros((2, 2)),
        A12=np.eye(2),
        A21=np.zeros((2, 2)),
        A22=np.zeros((2, 2)),
        B=np.linalg.inv(_arm_M(np.zeros(4))),
        f=lambda x: -np.linalg.solve(_arm_M(x), _arm_cg(x)),
        rhs=_arm_rhs,
        B_of_x=lambda x: np.linalg.inv(_arm_M(x)),
    ),
    ctrl=ARM_CTRL,
    scenarios={
        "track": {
            "t_final": 10.0,
            "dt": 0.001,
            "x0": [0.0, 0.0, 0.0, 0.0],
            "disturbance": _arm_w,
            "noise": None,
            "reference": _arm_ref,
            "u_max": [60.0, 25.0],
            "du_max": [5.0, 5.0],
        }
    },
    spec=ROOT / "derivation" / "two_link_arm.toml",
    laws=["adaptive"],
)

INPUT_GAIN_CASES = {"plasma_bx": PAPER_BX, "coupled4_bx": COUPLED4_BX, "two_link_arm": ARM}
