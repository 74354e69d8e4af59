"""The paper scenario as a plain NumPy loop: what one writes without a code generator.

Same semantics as benchmarks/paper_floor.c (CONTRACT.md section 3, law "adaptive",
sign switching, guard "readapt", no noise), written with NumPy vectors and
matrices in the regular form (1)-(2), one sample per Python iteration.
"""

from __future__ import annotations

import math

import numpy as np

# plasma torch (34) in the regular form: x1 = (x, y), x2 = z
A11 = np.array([[0.0, 1.0], [0.0, 0.0]])
A12 = np.array([[0.0], [1.0]])


def run(N: int, dt: float, x0: np.ndarray, prm: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """X (N + 1, 3) and LOG (N, 7) = u, s, sigma, vhat, mode, guard, switched."""
    a, b, c = prm["a"], prm["b"], prm["c"]
    A21 = np.array([[a, -b]])
    A22 = np.array([[-1.0]])
    F = np.array([[prm["F1"], prm["F2"]]])
    P = np.array([[prm["P11"], prm["P12"]], [prm["P12"], prm["P22"]]])
    A12TP = A12.T @ P
    gamma, omega, mu, eps = prm["gamma"], prm["omega"], prm["mu"], prm["epsilon"]
    Gamma, sf, ref2, e = prm["Gamma"], prm["switch_fraction"], prm["x1_ref_sq"], prm["exponent"]
    amp, freq = prm["w_amp"], prm["w_freq"]

    def f(x: np.ndarray) -> np.ndarray:
        return np.array([-c * x[0] * x[1] - x[0] ** 3])

    def rhs(x: np.ndarray, u: np.ndarray, w: float) -> np.ndarray:
        x1, x2 = x[:2], x[2:]
        return np.concatenate([A11 @ x1 + A12 @ x2, A21 @ x1 + A22 @ x2 + f(x) + u + w])

    X = np.empty((N + 1, 3))
    LOG = np.empty((N, 7))
    X[0] = x0
    I, va, mode = np.zeros(1), prm["va0"], 0
    for k in range(N):
        x = X[k]
        x1, x2 = x[:2], x[2:]
        phi = np.array([-gamma * math.exp(-float(x1 @ x1) / ref2)])
        x1dot = A11 @ x1 + A12 @ x2
        dphi = phi * (-2.0 * float(x1 @ x1dot) / ref2)
        C1 = F - np.diag(phi) @ A12TP
        s = C1 @ x1 + x2
        sigma = s + omega * I
        spow = np.sign(s) * np.abs(s) ** e
        nsig = float(np.linalg.norm(sigma))
        guard = 0
        if mode == 0:
            vhat = va
        elif nsig < eps:
            vhat = nsig / (eps - nsig)
        else:
            guard, vhat = 1, va
        u = -(
            (C1 @ A11 + A21 - np.diag(dphi) @ A12TP) @ x1
            + (C1 @ A12 + A22) @ x2
            + f(x)
            + omega * spow
            + (vhat + mu) * np.sign(sigma)
        )
        t = k * dt
        w0, wh, w1 = (amp * math.sin(freq * tt) for tt in (t, (k + 0.5) * dt, (k + 1) * dt))
        k1 = rhs(x, u, w0)
        k2 = rhs(x + dt / 2 * k1, u, wh)
        k3 = rhs(x + dt / 2 * k2, u, wh)
        k4 = rhs(x + dt * k3, u, w1)
        X[k + 1] = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        switched = 0
        LOG[k] = (u[0], s[0], sigma[0], vhat, mode, guard, 0)
        I = I + dt * spow
        if mode == 0:
            va += dt * Gamma * nsig
            if sf > 0 and nsig <= sf * eps:
                mode, switched = 1, 1
        elif guard:
            mode = 0
        LOG[k, 6] = switched
    return X, LOG
