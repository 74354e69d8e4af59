"""An independent, hand-derived NumPy implementation of the sampled-data
sliding-mode controller of the paper (equations (1)-(36)), for tests only.

It deliberately does not use smcgen, SymPy or CasADi: the regular-form blocks
of every plant are written by hand (tests/plants.py), and the control laws are
coded straight from the paper and from CONTRACT.md section 3, one sample at a
time, so that it and the main toolchain check each other.

Plant (1)-(2), x1 = the first n-m states, x2 = the last m:
    x1' = A11 x1 + A12 x2
    x2' = A21 x1 + A22 x2 + f(x) + B u + w

Discrete-time semantics: CONTRACT.md section 3, followed literally (the step
numbers "step 1..5" in the comments are that section's).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Plant",
    "design_P",
    "lyapunov_P",
    "noise_sequence",
    "simulate",
    "simulate_adaptive_super_twisting",
    "simulate_true_plant",
    "summarize",
    "verdict",
]


@dataclass
class Plant:
    """A plant in the regular form (1)-(2), written by hand.

    ``rhs(x, u, w)`` is the ODE exactly as written in the spec (not assembled
    from the blocks); the blocks and ``f`` are what a person derives from it
    by the rule of CONTRACT.md section 2.
    """

    name: str
    states: list[str]
    A11: np.ndarray
    A12: np.ndarray
    A21: np.ndarray
    A22: np.ndarray
    B: np.ndarray
    f: Callable[[np.ndarray], np.ndarray]
    rhs: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    #: CONTRACT.md 5.4: B(x) where the input gain depends on the states (then ``B`` is B(0), unused)
    B_of_x: Callable[[np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        for name in ("A11", "A12", "A21", "A22", "B"):
            setattr(self, name, np.atleast_2d(np.asarray(getattr(self, name), dtype=float)))

    @property
    def m(self) -> int:
        return self.B.shape[0]

    @property
    def n(self) -> int:
        return self.A11.shape[0] + self.m

    def blocks_rhs(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(1)-(2) assembled from the blocks (to check them against rhs)."""
        x = np.asarray(x, dtype=float)
        x1, x2 = x[: self.n - self.m], x[self.n - self.m :]
        d1 = self.A11 @ x1 + self.A12 @ x2
        B = self.B if self.B_of_x is None else np.atleast_2d(self.B_of_x(x))
        d2 = self.A21 @ x1 + self.A22 @ x2 + self.f(x) + B @ u + w
        return np.concatenate([d1, d2])


# ---------------------------------------------------------------------------
# Design: the Lyapunov equation (3)
# ---------------------------------------------------------------------------


def lyapunov_P(Acl: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Solve Acl^T P + P Acl = -Q  (3) by vectorisation.

    With column-major vec: vec(Acl^T P) = (I kron Acl^T) vec(P) and
    vec(P Acl) = (Acl^T kron I) vec(P).
    """
    Acl = np.asarray(Acl, dtype=float)
    Q = np.asarray(Q, dtype=float)
    k = Acl.shape[0]
    eye = np.eye(k)
    L = np.kron(eye, Acl.T) + np.kron(Acl.T, eye)
    vecP = np.linalg.solve(L, -Q.reshape(-1, order="F"))
    P = vecP.reshape(k, k, order="F")
    return 0.5 * (P + P.T)


def design_P(plant: Plant, ctrl: dict) -> np.ndarray:
    """P from (3): solved from Q, or given as P (then (3) is checked)."""
    F = np.atleast_2d(np.asarray(ctrl["F"], dtype=float))
    Acl = plant.A11 - plant.A12 @ F
    if "P" in ctrl and ctrl["P"] is not None:
        P = np.atleast_2d(np.asarray(ctrl["P"], dtype=float))
        Qimplied = -(Acl.T @ P + P @ Acl)
        if not np.allclose(Qimplied, Qimplied.T, atol=1e-9):
            raise ValueError("given P gives a non-symmetric Q in (3)")
        if np.min(np.linalg.eigvalsh(0.5 * (Qimplied + Qimplied.T))) <= 0:
            raise ValueError("given P gives a Q in (3) that is not positive definite")
        return P
    return lyapunov_P(Acl, np.atleast_2d(np.asarray(ctrl["Q"], dtype=float)))


# ---------------------------------------------------------------------------
# Measurement noise (CONTRACT.md section 3, last paragraph)
# ---------------------------------------------------------------------------


def noise_sequence(scen: dict, N: int, n: int) -> np.ndarray:
    """n_k for k = 0..N-1: Simulink-style band-limited white noise."""
    spec = scen.get("noise")
    if not spec:
        return np.zeros((N, n))
    dt = float(scen["dt"])
    r = int(round(float(spec["sample_time"]) / dt))  # samples per draw
    rng = np.random.default_rng(spec["seed"])
    power = np.asarray(spec["power"], dtype=float)  # a number or n numbers
    draws = rng.standard_normal((math.ceil(N / r), n)) * np.sqrt(power / float(spec["sample_time"]))
    k = np.arange(N)
    return draws[k // r]


# ---------------------------------------------------------------------------
# The simulation
# ---------------------------------------------------------------------------


def _switch_fn(ctrl: dict) -> Callable[[np.ndarray], np.ndarray]:
    """sgn (the paper), or the optional sat / tanh boundary layer of section 1."""
    kind = ctrl.get("switching", "sign")
    if kind == "sign":
        return np.sign
    delta = float(ctrl["boundary_layer"])
    if kind == "sat":
        return lambda z: np.clip(z / delta, -1.0, 1.0)
    if kind == "tanh":
        return lambda z: np.tanh(z / delta)
    raise ValueError(f"unknown switching {kind!r}")


def rcond_1(B: np.ndarray) -> float:
    """1 / (|B|_1 |B^-1|_1), 0 for a singular B (CONTRACT.md 5.4)."""
    try:
        inv = np.linalg.inv(B)
    except np.linalg.LinAlgError:
        return 0.0
    return float(1.0 / (np.linalg.norm(B, 1) * np.linalg.norm(inv, 1)))


def _sig(z: np.ndarray, r: float) -> np.ndarray:
    """sig(z)^r = sign(z) |z|^r elementwise."""
    return np.sign(z) * np.abs(z) ** r


def simulate(plant: Plant, ctrl: dict, scen: dict, law: str | None = None) -> dict:
    """Simulate the sampled-data closed loop of CONTRACT.md section 3.

    ctrl: the spec's [controller] keys (F, Q or P, gamma, omega, exponent, mu,
    v, epsilon, Gamma, va0, switch_fraction, guard, v_max, x1_ref, switching,
    boundary_layer, and the "reference" sub-dict).
    scen: t_final, dt, x0, disturbance (callable t -> array of m), noise
    (None or {power, sample_time, seed}), plant_substeps (K, default 1), u_max and
    du_max (m numbers each, or None; CONTRACT.md 5.3); ctrl["anti_windup"] "none" | "freeze";
    reference (t -> (x_r(t), d/dt x_r(t)), hand-derived, or None; CONTRACT.md 5.2).
    law: "adaptive" | "fixed" | "barrier" | "reference" | "super_twisting" (default ctrl["law"]).

    Returns arrays over the samples k = 0..N-1: t, x (true x_k), y (measured),
    noise, u, s, sigma, vhat, mode, guard (engaged at k), switched (the switch
    rule of step 5 fired at k), va, I, margin (distance of sample k from the
    nearest discrete decision: a sign flip or a threshold), gap (eps - |sigma_k|
    where the barrier (24) is in use, else inf: near 0 the barrier gain
    amplifies any difference), plus x_final = x_N,
    N, dt, law, status.
    """
    law = law or ctrl.get("law", "adaptive")
    if law not in ("adaptive", "fixed", "barrier", "reference", "super_twisting"):
        raise ValueError(f"unknown law {law!r}")
    n, m = plant.n, plant.m
    n1 = n - m
    A11, A12, A21, A22, B = plant.A11, plant.A12, plant.A21, plant.A22, plant.B

    dt = float(scen["dt"])
    N = int(round(float(scen["t_final"]) / dt))
    x0 = np.asarray(scen["x0"], dtype=float)
    dist = scen["disturbance"]
    noise = noise_sequence(scen, N, n)
    sw = _switch_fn(ctrl)
    K = int(scen.get("plant_substeps", 1))  # CONTRACT.md 5.5: plant RK4 steps per sample
    h = dt / K
    # CONTRACT.md 5.3: actuator limits; each clip only where its key is given
    u_max = None if scen.get("u_max") is None else np.asarray(scen["u_max"], dtype=float)
    du_max = None if scen.get("du_max") is None else np.asarray(scen["du_max"], dtype=float)
    freeze = ctrl.get("anti_windup", "none") == "freeze"
    ubar_prev = np.zeros(m)  # ubar_{-1} = 0
    plant_step = scen.get("plant_step")  # CONTRACT.md 5.8: (k, x_k, ubar_k) -> x_{k+1}, see simulate_true_plant

    def limit(u: np.ndarray) -> tuple[np.ndarray, bool]:
        """ubar_k = clip(clip(u_k, ubar_{k-1} -+ du_max), -+u_max) and whether ubar_k != u_k."""
        nonlocal limit_margin
        ub = np.array(u, dtype=float)
        lo, hi = np.full(m, -np.inf), np.full(m, np.inf)  # ub != u exactly where u is outside [lo, hi]
        if du_max is not None:
            ub = np.clip(ub, ubar_prev - du_max, ubar_prev + du_max)
            lo, hi = np.maximum(lo, ubar_prev - du_max), np.minimum(hi, ubar_prev + du_max)
        if u_max is not None:
            ub = np.clip(ub, -u_max, u_max)
            lo, hi = np.maximum(lo, -u_max), np.minimum(hi, u_max)
        # how close the test ub != u (freeze's) is to deciding otherwise, for the comparisons' margin
        limit_margin = float(np.min(np.minimum(np.abs(u - lo), np.abs(u - hi))))
        return ub, bool(np.any(ub != u))

    limit_margin = np.inf

    # ----- constant design quantities -----
    F = np.atleast_2d(np.asarray(ctrl["F"], dtype=float))
    P = design_P(plant, ctrl)
    A12TP = A12.T @ P  # m x (n-m)
    gamma = np.asarray(ctrl["gamma"], dtype=float).reshape(m)
    reference = scen.get("reference")  # CONTRACT.md 5.2: t -> (x_r(t), d/dt x_r(t)), or None
    x1_ref = ctrl.get("x1_ref")
    if x1_ref is None:  # the x1 part of x0 (of x0 - x_r(0) with a reference)
        x1_ref = x0[:n1] if reference is None else x0[:n1] - np.asarray(reference(0.0)[0], dtype=float)[:n1]
    else:
        x1_ref = np.asarray(x1_ref, dtype=float)
    ref2 = float(x1_ref @ x1_ref)  # |x1_ref|^2
    omega = float(ctrl.get("omega", math.nan))  # super_twisting needs none of these five
    a_exp, b_exp = ctrl.get("exponent", (5, 3))
    ab = a_exp / b_exp
    mu = float(ctrl.get("mu", math.nan))
    eps = float(ctrl.get("epsilon", math.nan))
    Gamma = float(ctrl.get("Gamma", 0.0))
    sf = float(ctrl.get("switch_fraction", 0.0))
    guard_kind = ctrl.get("guard", "readapt")
    v_max = ctrl.get("v_max")

    if law == "reference":
        ref = ctrl["reference"]
        G = np.atleast_2d(np.asarray(ref["G"], dtype=float))  # m x (n-m)
        beta = float(ref["beta"])
        p_exp, q_exp = ref["exponent"]
        pq = p_exp / q_exp
        eta = float(ref["eta"])
        rate = float(ref["rate"])
        GA12B = G @ A12 @ B
        GA11 = G @ A11
        GA12 = G @ A12

    # ----- storage -----
    t = np.arange(N) * dt
    X = np.full((N + 1, n), np.nan)
    X[0] = x0
    XR = np.zeros((N + 1, n))  # x_r(t_k) (zeros without a reference)
    U = np.full((N, m), np.nan)  # the applied input (= the commanded one without limits)
    UCMD = np.full((N, m), np.nan)  # the commanded input
    S = np.full((N, m), np.nan)
    SIG = np.full((N, m), np.nan)
    VHAT = np.full(N, np.nan)
    MODE = np.zeros(N, dtype=int)
    GUARD = np.zeros(N, dtype=bool)
    SWITCHED = np.zeros(N, dtype=bool)
    VA = np.full(N, np.nan)
    II = np.full((N, m), np.nan)
    MARGIN = np.full(N, np.inf)
    GAP = np.full(N, np.inf)
    status = "ok"

    # ----- controller state -----
    I = np.zeros(m)  # integral of s^(a/b) in (12), I_0 = 0
    va = float(ctrl.get("va0", 0.0))  # v_a(0)
    mode = 1 if law == "barrier" else 0  # mode_0
    kref = float(ctrl["reference"]["k0"]) if law == "reference" else 0.0
    z = np.zeros(m)  # super_twisting: the integral term z, z_0 = 0 (CONTRACT.md 5.1)

    for k in range(N):
        tk = k * dt  # t_k = k dt, computed from k
        xk = X[k]
        yk = xk + noise[k]  # measurement y_k = x_k + n_k
        if reference is None:
            y1, y2 = yk[:n1], yk[n1:]
            fk = plant.f(yk)
        else:  # CONTRACT.md 5.2: e_k = y_k - x_r,k in place of y_k; f~ = f(y) + A21 x1r + A22 x2r - d/dt x2r
            xr, xrd = (np.asarray(v, dtype=float) for v in reference(tk))
            XR[k] = xr
            ek = yk - xr
            y1, y2 = ek[:n1], ek[n1:]
            fk = plant.f(yk) + A21 @ xr[:n1] + A22 @ xr[n1:] - xrd[n1:]
        margin = np.inf
        if plant.B_of_x is not None:  # CONTRACT.md 5.4: B(y_k) in every law; singular: the run fails here
            B = np.atleast_2d(np.asarray(plant.B_of_x(yk), dtype=float))
            if not rcond_1(B) >= 1e-12:
                status = f"failed: B(y) singular at sample {k}"
                break
            GA12B = G @ A12 @ B if law == "reference" else None

        if law == "super_twisting":
            # ---- CONTRACT.md 5.1: Levant's super-twisting algorithm on s of (4) ----
            st = ctrl["super_twisting"]
            k1, k2 = float(st["k1"]), float(st["k2"])
            phi = -gamma * math.exp(-float(y1 @ y1) / ref2)  # (5)-(6), as for the proposed laws
            x1dot = A11 @ y1 + A12 @ y2
            dphi = phi * (-2.0 * float(y1 @ x1dot) / ref2)
            C1 = F - np.diag(phi) @ A12TP
            s = C1 @ y1 + y2  # (4)
            u = -np.linalg.solve(
                B,
                (C1 @ A11 + A21 - np.diag(dphi) @ A12TP) @ y1
                + (C1 @ A12 + A22) @ y2
                + fk
                + k1 * np.sign(s) * np.sqrt(np.abs(s))
                - z,
            )
            if not np.all(np.isfinite(u)):
                status = f"failed: non-finite commanded u at sample {k}"
                break
            ubar, limited = limit(u)
            S[k], SIG[k], VHAT[k], MODE[k] = s, s, float(np.linalg.norm(z)), 0
            VA[k] = VHAT[k]
            II[k] = z
            if ctrl.get("switching", "sign") == "sign":
                margin = min(margin, float(np.min(np.abs(s))))
            if not (freeze and limited):  # "freeze": z_{k+1} = z_k where ubar_k != u_k
                z = z - dt * k2 * sw(s)  # z_{k+1} = z_k - dt k2 sgn(s_k)
        elif law == "reference":
            # ---- the method of [1], reconstructed ----
            x1dot = A11 @ y1 + A12 @ y2  # (1) with y
            zeta = G @ y1
            zdot = G @ x1dot
            sigma = zeta + (1.0 / beta) * _sig(zdot, pq)
            u = np.linalg.solve(
                GA12B,
                -beta * (q_exp / p_exp) * _sig(zdot, 2.0 - pq)
                - (kref + eta) * sw(sigma)
                - GA11 @ x1dot
                - GA12 @ (A21 @ y1 + A22 @ y2 + fk),
            )
            if not np.all(np.isfinite(u)):
                status = f"failed: non-finite commanded u at sample {k}"
                break
            ubar, limited = limit(u)  # k still adapts
            S[k], SIG[k], VHAT[k], MODE[k] = zeta, sigma, kref, 0
            VA[k] = kref
            II[k] = 0.0
            if ctrl.get("switching", "sign") == "sign":
                margin = min(margin, float(np.min(np.abs(sigma))))
            margin = min(margin, float(np.min(np.abs(zdot))))
            # k_{k+1} = k_k + dt rate |sigma_r,k|
            kref = kref + dt * rate * float(np.linalg.norm(sigma))
        else:
            # ---- step 1: sliding variables from y_k ----
            phi = -gamma * math.exp(-float(y1 @ y1) / ref2)  # (5)-(6)
            x1dot = A11 @ y1 + A12 @ y2  # (1) with y
            dphi = phi * (-2.0 * float(y1 @ x1dot) / ref2)  # d(phi)/dt along (1)
            C1 = F - np.diag(phi) @ A12TP  # C1 in (4)
            s = C1 @ y1 + y2  # (4)
            sigma = s + omega * I  # (12)
            spow = np.sign(s) * np.abs(s) ** ab  # s^(a/b), odd a, b
            nsig = float(np.linalg.norm(sigma))

            # ---- step 2: the gain vhat_k ----
            guard = False
            if law == "fixed":
                vhat = float(ctrl["v"])  # (13)
            elif mode == 0:
                vhat = va  # (22), t <= t_bar: (23)
                if sf > 0.0:
                    margin = min(margin, abs(nsig - sf * eps))
            else:
                margin = min(margin, abs(nsig - eps))
                if nsig < eps:
                    vhat = nsig / (eps - nsig)  # (24)
                    GAP[k] = eps - nsig
                else:
                    guard = True  # |sigma| >= epsilon in the barrier phase
                    if guard_kind == "readapt":
                        vhat = va
                    elif guard_kind == "saturate":
                        vhat = float(v_max)
                    else:
                        raise ValueError(f"unknown guard {guard_kind!r}")

            # ---- step 3: the control (13) / (21) / (29) ----
            u = -np.linalg.solve(
                B,
                (C1 @ A11 + A21 - np.diag(dphi) @ A12TP) @ y1
                + (C1 @ A12 + A22) @ y2
                + fk
                + omega * spow
                + (vhat + mu) * sw(sigma),
            )
            if not np.all(np.isfinite(u)):
                status = f"failed: non-finite commanded u at sample {k}"
                break
            ubar, limited = limit(u)
            if ctrl.get("switching", "sign") == "sign":
                margin = min(margin, float(np.min(np.abs(sigma))))

            S[k], SIG[k], VHAT[k], MODE[k], GUARD[k] = s, sigma, vhat, mode, guard
            VA[k] = va
            II[k] = I

            # ---- step 5: controller state update ----
            if not (freeze and limited):  # "freeze": I_{k+1} = I_k (all channels) where ubar_k != u_k
                I = I + dt * spow
            if law in ("adaptive", "barrier"):
                if mode == 0:
                    va = va + dt * Gamma * nsig  # (23)
                    if sf > 0.0 and nsig <= sf * eps:
                        mode = 1
                        SWITCHED[k] = True
                elif guard and guard_kind == "readapt":
                    mode = 0

        U[k] = ubar
        UCMD[k] = u
        ubar_prev = ubar
        MARGIN[k] = min(margin, limit_margin) if freeze else margin  # clip is continuous; freeze's test is not
        u = ubar  # the plant receives the applied input

        # ---- step 4: classic RK4, u_k held ----
        if plant_step is not None:  # CONTRACT.md 5.8: the plant that is not the model (simulate_true_plant)
            X[k + 1] = plant_step(k, xk, u)
        elif K == 1:  # one step over [t_k, t_k + dt]
            w1 = np.asarray(dist(tk), dtype=float)
            w2 = np.asarray(dist(tk + dt / 2), dtype=float)
            w4 = np.asarray(dist(tk + dt), dtype=float)
            k1 = plant.rhs(xk, u, w1)
            k2 = plant.rhs(xk + dt / 2 * k1, u, w2)
            k3 = plant.rhs(xk + dt / 2 * k2, u, w2)
            k4 = plant.rhs(xk + dt * k3, u, w4)
            X[k + 1] = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        else:  # CONTRACT.md 5.5: K steps of h = dt / K, sub-step j at (kK + j) h, (kK + j + 1/2) h, (kK + j + 1) h
            xj = xk
            for j in range(K):
                i = k * K + j
                w1 = np.asarray(dist(i * h), dtype=float)
                w2 = np.asarray(dist((i + 0.5) * h), dtype=float)
                w4 = np.asarray(dist((i + 1) * h), dtype=float)
                k1 = plant.rhs(xj, u, w1)
                k2 = plant.rhs(xj + h / 2 * k1, u, w2)
                k3 = plant.rhs(xj + h / 2 * k2, u, w2)
                k4 = plant.rhs(xj + h * k3, u, w4)
                xj = xj + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            X[k + 1] = xj
        if not np.all(np.isfinite(X[k + 1])) or not np.all(np.isfinite(u)):
            status = f"failed: non-finite state at sample {k + 1}"
            break

    if reference is not None:
        XR[N] = np.asarray(reference(N * dt)[0], dtype=float)
    return {
        "t": t,
        "x": X[:N],
        "x_final": X[N],
        "x_ref": XR[:N],
        "x_ref_final": XR[N],
        "y": X[:N] + noise,
        "noise": noise,
        "u": U,
        "u_cmd": UCMD,
        "s": S,
        "sigma": SIG,
        "vhat": VHAT,
        "mode": MODE,
        "guard": GUARD,
        "switched": SWITCHED,
        "va": VA,
        "I": II,
        "margin": MARGIN,
        "gap": GAP,
        "P": P,
        "N": N,
        "dt": dt,
        "law": law,
        "status": status,
    }


def summarize(res: dict, ctrl: dict) -> dict:
    """The summary.json quantities of CONTRACT.md section 4, from a run."""
    t, dt = res["t"], res["dt"]
    nsig = np.linalg.norm(res["sigma"], axis=1)
    eps = float(ctrl["epsilon"])
    reach = np.flatnonzero(nsig <= eps)
    reach_time = float(t[reach[0]]) if reach.size else None
    sw = np.flatnonzero(res["switched"])
    switch_time = float(t[sw[0]]) if sw.size else None
    if switch_time is not None:
        max_after = float(np.max(nsig[t >= switch_time]))
    else:
        max_after = None
    g = res["guard"]
    guard_events = [int(k) for k in np.flatnonzero(g)]
    episodes = int(np.count_nonzero(g & ~np.concatenate([[False], g[:-1]])))
    x, u = res["x"] - res["x_ref"], res["u"]  # the error x_k - x_r,k (CONTRACT.md 5.2)
    return {
        "law": res["law"],
        "steps": res["N"],
        "dt": dt,
        "status": res["status"],
        "reach_time": reach_time,
        "switch_time": switch_time,
        "final_state": [float(v) for v in res["x_final"]],
        "final_error": [float(v) for v in res["x_final"] - res["x_ref_final"]],
        "max_abs_sigma_after_switch": max_after,
        "guard_events": guard_events,
        "guard_episodes": episodes,
        "iae": float(dt * np.sum(np.abs(x))),
        "ise": float(dt * np.sum(x * x)),
        "control_energy": float(dt * np.sum(u * u)),
        "control_total_variation": float(np.sum(np.abs(np.diff(u, axis=0)))),
        "saturated_fraction": float(np.mean(np.any(u != res["u_cmd"], axis=1))),
    }


# --------------------------------------------------------------------------- CONTRACT.md 5.8


def true_plant_step(
    rhs: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    dist: Callable[[float], np.ndarray],
    dt: float,
    K: int,
    m: int,
    delay: int = 0,
    tau: np.ndarray | None = None,
) -> Callable[[int, np.ndarray, np.ndarray], np.ndarray]:
    """Step 4 of section 3 for the plant that is not the model, written from CONTRACT.md 5.8 alone.

    ``rhs(x, u, w)`` is the true plant (its own parameter values).  The applied input ubar_k (after
    the limits of 5.3) enters a line of ``delay`` samples: the plant, or its actuator, receives
    v_k = ubar_{k-delay} (0 for k < delay).  With ``tau`` a first-order actuator a' = (v_k - a) / tau
    (a_0 = 0) drives the plant, integrated with x in the same classic RK4 (K sub-steps of h = dt / K,
    the stage times of 5.5); without it the plant receives v_k directly.  Called once per sample,
    in order: the closure keeps the line and a.
    """
    h = dt / K
    line = [np.zeros(m) for _ in range(delay)]  # ubar_{k-1}, ..., ubar_{k-delay}
    a = np.zeros(m)

    def step(k: int, x: np.ndarray, ubar: np.ndarray) -> np.ndarray:
        nonlocal a
        if delay:
            v = line[-1]
            line.insert(0, np.array(ubar, dtype=float))
            line.pop()
        else:
            v = np.array(ubar, dtype=float)
        n = len(x)
        if tau is None:

            def f(z: np.ndarray, w: np.ndarray) -> np.ndarray:
                return np.asarray(rhs(z, v, w), dtype=float)

            z = np.array(x, dtype=float)
        else:
            tv = np.asarray(tau, dtype=float)

            def f(z: np.ndarray, w: np.ndarray) -> np.ndarray:
                return np.concatenate([np.asarray(rhs(z[:n], z[n:], w), dtype=float), (v - z[n:]) / tv])

            z = np.concatenate([np.array(x, dtype=float), a])
        for j in range(K):
            i = k * K + j
            w1 = np.asarray(dist(i * h), dtype=float)
            w2 = np.asarray(dist((i + 0.5) * h), dtype=float)
            w4 = np.asarray(dist((i + 1) * h), dtype=float)
            k1 = f(z, w1)
            k2 = f(z + h / 2 * k1, w2)
            k3 = f(z + h / 2 * k2, w2)
            k4 = f(z + h * k3, w4)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if tau is not None:
            a = z[n:]
        return z[:n]

    return step


def simulate_true_plant(
    plant: Plant,
    ctrl: dict,
    scen: dict,
    true_rhs: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
    delay: int = 0,
    tau: np.ndarray | None = None,
    law: str | None = None,
) -> dict:
    """:func:`simulate` with the controller designed on ``plant`` and the plant of CONTRACT.md 5.8 simulated.

    ``true_rhs`` defaults to ``plant.rhs`` (the model), ``delay`` whole samples, ``tau`` the actuator's
    m time constants (None: no actuator).
    """
    step = true_plant_step(true_rhs or plant.rhs, scen["disturbance"], float(scen["dt"]),
                           int(scen.get("plant_substeps", 1)), plant.m, delay, tau)  # fmt: skip
    return simulate(plant, ctrl, {**scen, "plant_step": step}, law)


# --------------------------------------------------------------------------- CONTRACT.md 5.9


def verdict(
    dt: float,
    error: np.ndarray,
    final_error: np.ndarray,
    status: str,
    scales: np.ndarray | None = None,
    band: np.ndarray | None = None,
    fraction: float = 0.05,
    window: float | None = None,
    state_bound: float = 1e8,
) -> str:
    """The verdict of CONTRACT.md 5.9 from the error rows e_k (k < N) and e_N, written from its text.

    failed: status not ok, unless a state is what failed (left the state bound, or not finite:
    diverged).  diverged: |e_N| > 10 |e_0|.  settled: every state's |e| stays within its band at the
    samples of the last window, k >= N - round(window / dt), and at N.  Default scale: the peak |e_i|
    over k = 0..N; band: 5 % of it; window: the last 10 % of the horizon.
    """
    if status != "ok":
        return "diverged" if "state" in status and "commanded" not in status else "failed"
    E = np.vstack([error, final_error])
    N = len(error)
    d = 1.0 if scales is None else np.asarray(scales, dtype=float)  # given scales: norms of e / scale
    if np.linalg.norm(final_error / d) > 10 * np.linalg.norm(error[0] / d) or np.any(np.abs(E) >= state_bound):
        return "diverged"
    sc = np.max(np.abs(E), axis=0) if scales is None else np.asarray(scales, dtype=float)
    b = fraction * sc if band is None else np.asarray(band, dtype=float)
    w = 0.1 * N * dt if window is None else window
    start = max(0, N - round(w / dt))
    return "settled" if bool(np.all(np.abs(E[start:]) <= b)) else "not settled"


# ---------------------------------------------------------------------------
# Law "adaptive_super_twisting" (CONTRACT.md 5.7; Shtessel, Taleb, Plestan 2012)
# ---------------------------------------------------------------------------


def simulate_adaptive_super_twisting(plant: Plant, ctrl: dict, scen: dict) -> dict:
    """The sampled-data loop of CONTRACT.md section 3 with the law of 5.7, written from its text.

    ctrl: F, Q or P, gamma, x1_ref (or None), switching and boundary_layer, anti_windup, and
    ctrl["adaptive_super_twisting"] = {alpha0 (a number or m), omega1, gamma1, band, alpha_min, eta,
    beta_gain}.  scen: t_final, dt, x0, disturbance (t -> m values), noise, plant_substeps, u_max,
    du_max (regulation only: no reference).  Per sample k, from y_k = x_k + n_k:

        phi, C1, s_k, dphi/dt as (4)-(6)
        u_k = -B^-1 [(C1 A11 + A21 - dPhi A12^T P) y1 + (C1 A12 + A22) y2 + f(y) + alpha_k sig(s_k)^(1/2) - z_k]
        z_{k+1} = z_k - dt beta_gain alpha_k sw(s_k)                  (held where "freeze" and ubar_k != u_k)
        alpha_{k+1,i} = alpha_k,i + dt omega1 sqrt(gamma1/2) sgn(|s_k,i| - band)  if alpha_k,i > alpha_min
                      = alpha_k,i + dt eta                                          otherwise

    Returns t, x, x_final, u (applied), u_cmd, s, sigma (= s), vhat = |alpha_k|, mode (0), z, alpha,
    margin (distance of sample k from the nearest discrete decision), N, dt, law, status.
    """
    n, m = plant.n, plant.m
    n1 = n - m
    A11, A12, A21, A22 = plant.A11, plant.A12, plant.A21, plant.A22
    g = ctrl["adaptive_super_twisting"]
    a0 = g["alpha0"]
    alpha = np.array(a0, dtype=float) if isinstance(a0, (list, tuple)) else np.full(m, float(a0))
    omega1, gamma1, band = float(g["omega1"]), float(g["gamma1"]), float(g["band"])
    alpha_min, eta, beta_gain = float(g["alpha_min"]), float(g["eta"]), float(g["beta_gain"])
    rate = omega1 * math.sqrt(gamma1 / 2.0)
    dt = float(scen["dt"])
    N = int(round(float(scen["t_final"]) / dt))
    K = int(scen.get("plant_substeps", 1))
    h = dt / K
    x0 = np.asarray(scen["x0"], dtype=float)
    noise = noise_sequence(scen, N, n)
    sw = _switch_fn(ctrl)
    sign_sw = ctrl.get("switching", "sign") == "sign"
    freeze = ctrl.get("anti_windup", "none") == "freeze"
    u_max = None if scen.get("u_max") is None else np.asarray(scen["u_max"], dtype=float)
    du_max = None if scen.get("du_max") is None else np.asarray(scen["du_max"], dtype=float)
    F = np.atleast_2d(np.asarray(ctrl["F"], dtype=float))
    P = design_P(plant, ctrl)
    A12TP = A12.T @ P
    gamma = np.asarray(ctrl["gamma"], dtype=float).reshape(m)
    x1_ref = x0[:n1] if ctrl.get("x1_ref") is None else np.asarray(ctrl["x1_ref"], dtype=float)
    ref2 = float(x1_ref @ x1_ref)

    X = np.full((N + 1, n), np.nan)
    X[0] = x0
    U, UCMD, S = (np.full((N, m), np.nan) for _ in range(3))
    Z, AL = np.full((N, m), np.nan), np.full((N, m), np.nan)
    VHAT, MARGIN = np.full(N, np.nan), np.full(N, np.inf)
    z = np.zeros(m)
    ubar_prev = np.zeros(m)
    status = "ok"
    for k in range(N):
        xk = X[k]
        yk = xk + noise[k]
        y1, y2 = yk[:n1], yk[n1:]
        B = plant.B if plant.B_of_x is None else np.atleast_2d(np.asarray(plant.B_of_x(yk), dtype=float))
        if not rcond_1(B) >= 1e-12:
            status = f"failed: B(y) singular at sample {k}"
            break
        phi = -gamma * math.exp(-float(y1 @ y1) / ref2)
        x1dot = A11 @ y1 + A12 @ y2
        dphi = phi * (-2.0 * float(y1 @ x1dot) / ref2)
        C1 = F - np.diag(phi) @ A12TP
        s = C1 @ y1 + y2
        model = (C1 @ A11 + A21 - np.diag(dphi) @ A12TP) @ y1 + (C1 @ A12 + A22) @ y2 + plant.f(yk)
        u = -np.linalg.solve(B, model + alpha * np.sign(s) * np.sqrt(np.abs(s)) - z)
        if not np.all(np.isfinite(u)):
            status = f"failed: non-finite commanded u at sample {k}"
            break
        ubar = u.copy()
        if du_max is not None:
            ubar = np.clip(ubar, ubar_prev - du_max, ubar_prev + du_max)
        if u_max is not None:
            ubar = np.clip(ubar, -u_max, u_max)
        limited = bool(np.any(ubar != u))
        S[k], Z[k], AL[k], VHAT[k] = s, z, alpha, float(np.linalg.norm(alpha))
        U[k], UCMD[k] = ubar, u
        # the decisions: sgn(s) in z (with "sign"), sgn(|s| - band) and alpha > alpha_min in alpha
        margin = min(float(np.min(np.abs(np.abs(s) - band))), float(np.min(np.abs(alpha - alpha_min))))
        if sign_sw:
            margin = min(margin, float(np.min(np.abs(s))))
        if freeze and u_max is not None:  # freeze's test ubar_k != u_k is a decision too
            margin = min(margin, float(np.min(np.abs(np.abs(u) - u_max))))
        MARGIN[k] = margin
        if not (freeze and limited):
            z = z - dt * beta_gain * alpha * sw(s)
        alpha = np.where(alpha > alpha_min, alpha + dt * rate * np.sign(np.abs(s) - band), alpha + dt * eta)
        ubar_prev = ubar
        xj = xk
        for j in range(K):  # classic RK4 of h = dt / K, sub-step j at (kK + j) h, (kK + j + 1/2) h, (kK + j + 1) h
            i = k * K + j
            w1, w2, w4 = (
                np.asarray(scen["disturbance"](tt), dtype=float) for tt in (i * h, (i + 0.5) * h, (i + 1) * h)
            )
            k1 = plant.rhs(xj, ubar, w1)
            k2 = plant.rhs(xj + h / 2 * k1, ubar, w2)
            k3 = plant.rhs(xj + h / 2 * k2, ubar, w2)
            k4 = plant.rhs(xj + h * k3, ubar, w4)
            xj = xj + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        X[k + 1] = xj
        if not np.all(np.isfinite(xj)):
            status = f"failed: non-finite state at sample {k + 1}"
            break
    return {
        "t": np.arange(N) * dt,
        "x": X[:N],
        "x_final": X[N],
        "u": U,
        "u_cmd": UCMD,
        "s": S,
        "sigma": S,
        "vhat": VHAT,
        "mode": np.zeros(N, dtype=int),
        "z": Z,
        "alpha": AL,
        "margin": MARGIN,
        "N": N,
        "dt": dt,
        "law": "adaptive_super_twisting",
        "status": status,
    }


# ---------------------------------------------------------------------------
# CONTRACT.md 5.11: switching = "implicit" (docs/laws.md (I1)-(I7)), written from the inclusion
# ---------------------------------------------------------------------------


def implicit_multiplier(sigma: np.ndarray, layer: float) -> np.ndarray:
    """lam in Sgn(sigma - layer lam) (unit ball): sigma / layer inside the ball |sigma| <= layer, else sigma / |sigma|."""
    sigma = np.asarray(sigma, dtype=float)
    norm = float(np.linalg.norm(sigma))
    if norm <= layer:
        return sigma / layer if layer > 0 else np.zeros_like(sigma)
    return sigma / norm


def implicit_channel_multiplier(sigma: np.ndarray, layers: np.ndarray) -> np.ndarray:
    """lam_i in Sgn(sigma_i - layer_i lam_i), channel by channel (the method of [1]; super-twisting)."""
    out = np.zeros(len(sigma))
    for i, (z, g) in enumerate(zip(np.asarray(sigma, float), np.asarray(layers, float), strict=True)):
        if abs(z) <= g:
            out[i] = z / g if g > 0 else 0.0
        else:
            out[i] = math.copysign(1.0, z)
    return out


def implicit_super_twisting(s: np.ndarray, z: np.ndarray, dt: float, k1: float, k2: float) -> tuple:
    """The backward-Euler super-twisting step (Brogliato, Polyakov, Efimov 2020), per channel, solved here.

    s+ + dt k1 sig(s+)^(1/2) + dt^2 k2 lam = s + dt z with lam in Sgn(s+): solved for r = |s+|^(1/2)
    by the quadratic formula. Returns (v, z+, s+) with v = -k1 sig(s+)^(1/2) + z+ (what u applies).
    """
    p = np.asarray(s, float) + dt * np.asarray(z, float)
    thr = dt * dt * k2
    lam = implicit_channel_multiplier(p, np.full(len(p), thr))
    s_next = np.zeros(len(p))
    for i, q in enumerate(p):
        if abs(q) > thr:
            c = abs(q) - thr
            r = (-dt * k1 + math.sqrt((dt * k1) ** 2 + 4.0 * c)) / 2.0
            s_next[i] = math.copysign(r * r, q)
    z_next = np.asarray(z, float) - dt * k2 * lam
    v = -k1 * np.sign(s_next) * np.sqrt(np.abs(s_next)) + z_next
    return v, z_next, s_next


def simulate_implicit(plant: Plant, ctrl: dict, scen: dict, law: str) -> dict:
    """The loop of CONTRACT.md section 3 with switching = "implicit" (5.11): regulation, no limits, K = 1.

    The laws fixed, adaptive, barrier (lam of (I3) with K = vhat + mu), reference (per channel with
    g_i = dt (e/beta)|zeta'_i|^(e-1)(k + eta)) and super_twisting ((I5)-(I7)). Returns t, x, u, s, sigma,
    vhat, mode and x_final.
    """
    n, m = plant.n, plant.m
    n1 = n - m
    A11, A12, A21, A22, B = plant.A11, plant.A12, plant.A21, plant.A22, plant.B
    dt = float(scen["dt"])
    N = int(round(float(scen["t_final"]) / dt))
    x0 = np.asarray(scen["x0"], dtype=float)
    dist = scen["disturbance"]
    noise = noise_sequence(scen, N, n)
    F = np.atleast_2d(np.asarray(ctrl["F"], dtype=float))
    P = design_P(plant, ctrl)
    A12TP = A12.T @ P
    gamma = np.asarray(ctrl["gamma"], dtype=float).reshape(m)
    x1_ref = np.asarray(ctrl["x1_ref"], float) if ctrl.get("x1_ref") is not None else x0[:n1]
    ref2 = float(x1_ref @ x1_ref)
    omega, mu = float(ctrl.get("omega", math.nan)), float(ctrl.get("mu", math.nan))
    a_exp, b_exp = ctrl.get("exponent", (5, 3))
    ab = a_exp / b_exp
    eps = float(ctrl.get("epsilon", math.nan))
    Gamma, sf = float(ctrl.get("Gamma", 0.0)), float(ctrl.get("switch_fraction", 0.0))
    X = np.full((N + 1, n), np.nan)
    X[0] = x0
    U, S, SIG = np.full((N, m), np.nan), np.full((N, m), np.nan), np.full((N, m), np.nan)
    VHAT, MODE = np.full(N, np.nan), np.zeros(N, dtype=int)
    I, z = np.zeros(m), np.zeros(m)
    va = float(ctrl.get("va0", 0.0))
    mode = 1 if law == "barrier" else 0
    kref = float(ctrl["reference"]["k0"]) if law == "reference" else 0.0
    for k in range(N):
        tk = k * dt
        xk = X[k]
        yk = xk + noise[k]
        y1, y2 = yk[:n1], yk[n1:]
        fk = plant.f(yk)
        phi = -gamma * math.exp(-float(y1 @ y1) / ref2)
        x1dot = A11 @ y1 + A12 @ y2
        dphi = phi * (-2.0 * float(y1 @ x1dot) / ref2)
        C1 = F - np.diag(phi) @ A12TP
        s = C1 @ y1 + y2
        model = (C1 @ A11 + A21 - np.diag(dphi) @ A12TP) @ y1 + (C1 @ A12 + A22) @ y2 + fk
        if law == "super_twisting":
            st = ctrl["super_twisting"]
            v, z_next, _ = implicit_super_twisting(s, z, dt, float(st["k1"]), float(st["k2"]))
            u = -np.linalg.solve(B, model - v)
            S[k], SIG[k], VHAT[k] = s, s, float(np.linalg.norm(z))
            z = z_next
        elif law == "reference":
            ref = ctrl["reference"]
            G = np.atleast_2d(np.asarray(ref["G"], dtype=float))
            beta, eta, rate = float(ref["beta"]), float(ref["eta"]), float(ref["rate"])
            pq = ref["exponent"][0] / ref["exponent"][1]
            zeta, zdot = G @ y1, G @ x1dot
            sigma = zeta + _sig(zdot, pq) / beta
            lam = implicit_channel_multiplier(sigma, dt * pq / beta * np.abs(zdot) ** (pq - 1) * (kref + eta))
            u = np.linalg.solve(
                G @ A12 @ B,
                -beta / pq * _sig(zdot, 2.0 - pq)
                - (kref + eta) * lam
                - G @ A11 @ x1dot
                - G @ A12 @ (A21 @ y1 + A22 @ y2 + fk),
            )
            S[k], SIG[k], VHAT[k] = zeta, sigma, kref
            kref = kref + dt * rate * float(np.linalg.norm(sigma))
        else:
            sigma = s + omega * I
            spow = np.sign(s) * np.abs(s) ** ab
            nsig = float(np.linalg.norm(sigma))
            guard = False
            if law == "fixed":
                vhat = float(ctrl["v"])
            elif mode == 0:
                vhat = va
            elif nsig < eps:
                vhat = nsig / (eps - nsig)
            else:
                guard = True
                vhat = va if ctrl.get("guard", "readapt") == "readapt" else float(ctrl["v_max"])
            lam = implicit_multiplier(sigma, dt * (vhat + mu))
            u = -np.linalg.solve(B, model + omega * spow + (vhat + mu) * lam)
            S[k], SIG[k], VHAT[k], MODE[k] = s, sigma, vhat, mode
            I = I + dt * spow
            if law in ("adaptive", "barrier"):
                if mode == 0:
                    va = va + dt * Gamma * nsig
                    if sf > 0.0 and nsig <= sf * eps:
                        mode = 1
                elif guard and ctrl.get("guard", "readapt") == "readapt":
                    mode = 0
        U[k] = u
        w1, w2, w4 = (np.asarray(dist(tt), dtype=float) for tt in (tk, tk + dt / 2, tk + dt))
        k1_ = plant.rhs(xk, u, w1)
        k2_ = plant.rhs(xk + dt / 2 * k1_, u, w2)
        k3_ = plant.rhs(xk + dt / 2 * k2_, u, w2)
        k4_ = plant.rhs(xk + dt * k3_, u, w4)
        X[k + 1] = xk + dt / 6 * (k1_ + 2 * k2_ + 2 * k3_ + k4_)
    return {
        "t": np.arange(N) * dt,
        "x": X[:N],
        "x_final": X[N],
        "u": U,
        "s": S,
        "sigma": SIG,
        "vhat": VHAT,
        "mode": MODE,
    }


# --------------------------------------------------------------------------- CONTRACT.md 5.10


def simulate_normal_form(
    zplant: Plant,
    ctrl: dict,
    scen: dict,
    phys_rhs: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    T: Callable[[np.ndarray], np.ndarray],
    T_inv: Callable[[np.ndarray], np.ndarray],
    law: str | None = None,
) -> dict:
    """The closed loop of a plant given in physical coordinates with ``plant.output`` (CONTRACT.md 5.10).

    The controller is :func:`simulate`'s on ``zplant``, the normal form (1)-(2) derived by hand, measuring
    z = T(x); the plant is ``phys_rhs`` integrated by RK4 in its own coordinates (``true_plant_step``):
    each sample maps z_k back to x_k = T_inv(z_k), steps the physical plant and maps x_{k+1} to z.
    ``scen["x0"]`` is the physical initial state.  Noise-free only (noise enters the physical
    measurement, before T).  Adds ``x_phys``, the physical states of the rows, and ``x_phys_final``.
    """
    if scen.get("noise") is not None:
        raise ValueError("simulate_normal_form: noise-free scenarios only")
    K = int(scen.get("plant_substeps", 1))
    phys_step = true_plant_step(phys_rhs, scen["disturbance"], float(scen["dt"]), K, zplant.m)

    def step(k: int, z: np.ndarray, ubar: np.ndarray) -> np.ndarray:
        return np.asarray(T(phys_step(k, np.asarray(T_inv(z), dtype=float), ubar)), dtype=float)

    x0 = np.asarray(scen["x0"], dtype=float)
    res = simulate(zplant, ctrl, {**scen, "x0": np.asarray(T(x0), dtype=float), "plant_step": step}, law)
    res["x_phys"] = np.array([T_inv(z) for z in res["x"]], dtype=float)
    res["x_phys_final"] = np.asarray(T_inv(res["x_final"]), dtype=float)
    return res


def levant_gains(k: int) -> list[float]:
    """Levant's (2003) differentiator of order k <= 5 in the non-recursive form: the gains of z_0..z_k.

    From the recursive form's lambda = (1.1, 1.5, 2, 3, 5, 8): z_0' = -lambda_k L^(1/(k+1)) |e|^(k/(k+1)) sgn(e) + z_1,
    then v_j = -lambda_(k-j) L^(1/(k-j+1)) |z_j - v_(j-1)|^((k-j)/(k-j+1)) sgn(.) + z_(j+1); on e alone the
    coefficient of z_j is c_j = lambda_(k-j) c_(j-1)^((k-j)/(k-j+1)), c_0 = lambda_k (k = 2: 2, 2.12, 1.1).
    """
    lam = [1.1, 1.5, 2.0, 3.0, 5.0, 8.0]
    c = [lam[k]]
    for j in range(1, k + 1):
        c.append(lam[k - j] * c[-1] ** ((k - j) / (k - j + 1)))
    return c


def levant_step(z: np.ndarray, f: float, L: float, dt: float, known: float | None = None) -> np.ndarray:
    """One sample of the discrete differentiator of Livne and Levant (2014), written from the paper's form:
    z_j+ = z_j + sum_(l=1..k-j) dt^l / l! z_(j+l) - dt c_j L^((j+1)/(k+1)) |e|^((k-j)/(k+1)) sgn(e), e = z_0 - f,
    with a known part of f^(k+1) entering z_j as dt^(k+1-j) / (k+1-j)! known (kind "levant_input")."""
    z = np.asarray(z, dtype=float)
    k = len(z) - 1
    c = levant_gains(k)
    e = z[0] - f
    out = np.empty_like(z)
    for j in range(k + 1):
        v = z[j]
        for q in range(1, k - j + 1):
            v += dt**q / math.factorial(q) * z[j + q]
        if known is not None:
            v += dt ** (k + 1 - j) / math.factorial(k + 1 - j) * known
        out[j] = v - dt * c[j] * L ** ((j + 1) / (k + 1)) * abs(e) ** ((k - j) / (k + 1)) * np.sign(e)
    return out
