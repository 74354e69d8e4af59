"""The tuned variables of ``smcgen tune`` and their reparametrisation theta (the package docstring)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from smcgen import LAW_REGISTRY as REGISTRY
from smcgen import SpecError
from smcgen.apps.sweep import split_interval

#: default bounds of a positive variable: its baseline divided and multiplied by this factor
BOUND_FACTOR = 100.0
#: default bounds of switch_fraction
FRACTION_BOUNDS = (0.01, 0.99)
#: variables by domain: "positive" and "nonneg" are tuned by their logarithm, "fraction" by its logit
DOMAINS = {
    "mu": "positive",
    "epsilon": "positive",
    "omega": "positive",
    "v_max": "positive",
    "boundary_layer": "positive",
    "Gamma": "nonneg",
    "va0": "nonneg",
    "v": "nonneg",
    "gamma": "nonneg",
    "switch_fraction": "fraction",
    "F": "matrix",
    # each law's scalar table keys by their rule (smcgen.laws: reference.eta, super_twisting.k1, ...)
    **{
        law.key(q.key): {"positives": "positive"}.get(q.kind, q.kind)
        for law in REGISTRY.values()
        for q in law.params
        if q.role != "structural" and q.kind in ("positive", "positives", "nonneg")
    },
}
#: keys that set the initial controller state only (not an entry of p)
INITIAL_STATE_KEYS = ("va0", *(law.key(q.key) for law in REGISTRY.values() for q in law.params if q.role == "initial"))
#: the surface's numbers every law reads
SURFACE_KEYS = ("F", "gamma", "boundary_layer")


def _interval(text: str, what: str) -> tuple[float, float]:
    lo, hi = split_interval(text, what)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise SpecError(f"{what}: expected finite numbers with LO < HI, found {text!r}")
    return lo, hi


def parse_vary(items: Sequence[str] | str) -> dict[str, tuple[float, float] | None]:
    """``--vary NAME[=LO:HI][,NAME[=LO:HI]...]`` (one string or several) -> {name: bounds or None}."""
    out: dict[str, tuple[float, float] | None] = {}
    for item in [items] if isinstance(items, str) else items:
        for raw_part in item.split(","):
            part = raw_part.strip()
            name, sep, iv = part.partition("=")
            name = name.strip()
            if name.startswith("controller."):
                name = name[len("controller.") :]
            if not name:
                raise SpecError(f"--vary: expected NAME[=LO:HI][,NAME[=LO:HI]...], found {item!r}")
            if name in out:
                raise SpecError(f"--vary {name}: given twice")
            out[name] = _interval(iv.strip(), f"--vary {part}") if sep else None
    if not out:
        raise SpecError("--vary: expected at least one NAME")
    return out


def _logit(p: np.ndarray) -> np.ndarray:
    return np.asarray(np.log(p / (1 - p)), float)


def _coefficients(A11: np.ndarray, A12: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The coefficients c of det(sI - A11 + A12 F) = s^r + c_1 s^(r-1) + ... (r <= 2)."""
    Acl = A11 - A12 @ F
    if Acl.shape[0] == 1:
        return np.array([-Acl[0, 0]])
    return np.array([-np.trace(Acl), np.linalg.det(Acl)])


#: P from (3) in double precision must be this close to the exact P (relative, Frobenius), with margin under
#: the 1e-12 of the design assumption p_solves_3 of ``smcgen verify`` / ``generate`` (the gate accepts 1e-9)
P_EXACT_TOLERANCE = 5e-13


def _fraction_solve(A: list[list[Any]], b: list[Any]) -> list[Any] | None:
    """Gaussian elimination in exact rational arithmetic (``fractions.Fraction``); None if singular."""
    n = len(b)
    M = [[*row, rhs] for row, rhs in zip(A, b, strict=True)]
    for c in range(n):
        piv = next((r for r in range(c, n) if M[r][c] != 0), None)
        if piv is None:
            return None
        M[c], M[piv] = M[piv], M[c]
        for r in range(n):
            if r != c and M[r][c] != 0:
                f = M[r][c] / M[c][c]
                M[r] = [a - f * bb for a, bb in zip(M[r], M[c], strict=True)]
    return [M[i][n] / M[i][i] for i in range(n)]


def p_exact_error(A11: np.ndarray, A12: np.ndarray, F: np.ndarray, Q: np.ndarray, P: np.ndarray) -> float:
    """Relative (Frobenius) distance of ``P`` from the exact solution of (3) with the numbers as written (decimal).

    The numbers are read as the exact rationals of their shortest decimal form, as ``smcgen verify``
    reads a spec; ``inf`` where (3) is singular.
    """
    from fractions import Fraction

    def q(v: float) -> Fraction:
        return Fraction(repr(float(v)))

    r = A11.shape[0]
    Acl = [
        [q(A11[i, j]) - sum((q(A12[i, k]) * q(F[k, j]) for k in range(A12.shape[1])), Fraction(0)) for j in range(r)]
        for i in range(r)
    ]
    # vec(Acl^T P + P Acl) = (I kron Acl^T + Acl^T kron I) vec(P), column-major vec: P[i, j] at j * r + i
    K = [[Fraction(0)] * (r * r) for _ in range(r * r)]
    for i in range(r):
        for j in range(r):
            row = j * r + i
            for k in range(r):
                K[row][j * r + k] += Acl[k][i]  # (Acl^T P)[i, j] = sum_k Acl[k, i] P[k, j]
                K[row][k * r + i] += Acl[k][j]  # (P Acl)[i, j] = sum_k P[i, k] Acl[k, j]
    sol = _fraction_solve(K, [-q(Q[i, j]) for j in range(r) for i in range(r)])
    if sol is None:
        return math.inf
    num = sum((Fraction(float(P[i, j])) - sol[j * r + i]) ** 2 for i in range(r) for j in range(r))
    den = sum(v**2 for v in sol)
    if den == 0 or not np.all(np.isfinite(P)):
        return math.inf
    return math.sqrt(float(num / den))


@dataclass
class Variable:
    """One tuned number of the design and its reparametrisation theta (see the module docstring).

    ``kind``: "log" (a positive number: theta = log value), "logit" (in (0, 1)), "hurwitz" (F with
    m = 1, r <= 2: theta = log of the coefficients of the characteristic polynomial of A11 - A12 F,
    affine in F: c = c0 + M vec(F)), "direct" (F entry by entry).
    """

    name: str
    kind: str
    shape: tuple[int, ...]
    baseline: Any
    bounds: tuple[float, float] | None
    lower: np.ndarray
    upper: np.ndarray
    start: np.ndarray
    c0: np.ndarray | None = None
    M: np.ndarray | None = None
    exact_box: bool = True

    @property
    def size(self) -> int:
        return len(self.lower)

    def flat(self, theta: np.ndarray) -> np.ndarray:
        """The value's entries (row-major) at ``theta``."""
        theta = np.asarray(theta, float)
        if self.kind == "log":
            return np.asarray(np.exp(theta), float)
        if self.kind == "logit":
            return np.asarray(1 / (1 + np.exp(-theta)), float)
        if self.kind == "hurwitz":
            assert self.c0 is not None and self.M is not None
            return np.asarray(np.linalg.solve(self.M, np.exp(theta) - self.c0), float)
        return theta.copy()

    def flat_ca(self, theta: Any) -> Any:
        """:meth:`flat` in CasADi."""
        if self.kind == "log":
            return ca.exp(theta)
        if self.kind == "logit":
            return 1 / (1 + ca.exp(-theta))
        if self.kind == "hurwitz":
            assert self.c0 is not None and self.M is not None
            return ca.mtimes(ca.DM(np.linalg.inv(self.M)), ca.exp(theta) - ca.DM(self.c0))
        return theta

    def value(self, theta: np.ndarray) -> Any:
        """The value as an override (a number, a list, a matrix as nested lists)."""
        f = self.flat(theta)
        if not self.shape:
            return float(f[0])
        if len(self.shape) == 1:
            return [float(v) for v in f]
        return [[float(v) for v in row] for row in f.reshape(self.shape)]

    def feasible(self, theta: np.ndarray) -> bool:
        """Within the bounds of the value (only the box of a "hurwitz" F that is not exact can fail)."""
        if self.exact_box or self.bounds is None:
            return True
        f = self.flat(theta)
        lo, hi = self.bounds
        return bool(np.all(f >= lo - 1e-12 * abs(lo)) and np.all(f <= hi + 1e-12 * abs(hi)))

    def at_bound(self, theta: np.ndarray) -> list[str | None]:
        """Per coordinate of theta: "lower" or "upper" where it sits on its bound (within 1e-3 of the box)."""
        tol = 1e-3 * np.maximum(self.upper - self.lower, 1e-300)
        th = np.asarray(theta, float)
        return [
            "lower" if t - lo <= e else "upper" if hi - t <= e else None
            for t, lo, hi, e in zip(th, self.lower, self.upper, tol, strict=True)
        ]

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "bounds": list(self.bounds) if self.bounds is not None else None,
            "parametrisation": {
                "log": "log(value)",
                "logit": "log(value / (1 - value))",
                "hurwitz": "log of the coefficients of det(sI - A11 + A12 F)",
                "direct": "the entries of F (a candidate that fails a design check is an evaluation error)",
            }[self.kind],
            "theta_bounds": [self.lower.tolist(), self.upper.tolist()],
        }


def log_variable(
    name: str, kind: str, shape: tuple[int, ...], base: Any, bounds: tuple[float, float] | None
) -> Variable:
    flat = np.atleast_1d(np.asarray(base, float)).ravel()
    if kind == "fraction":
        if np.any(flat <= 0) or np.any(flat >= 1):
            raise SpecError(
                f"--vary {name}: the spec's value {base!r} is not inside (0, 1); {name} is tuned through its logit "
                "(give the spec a value strictly between 0 and 1)"
            )
        lo, hi = bounds if bounds is not None else FRACTION_BOUNDS
        if not 0 < lo < hi < 1:
            raise SpecError(f"--vary {name}={lo:g}:{hi:g}: expected 0 < LO < HI < 1 ({name} is a fraction)")
        lower, upper = np.full(flat.size, _logit(np.array(lo))), np.full(flat.size, _logit(np.array(hi)))
        start = np.clip(_logit(flat), lower, upper)
        return Variable(name, "logit", shape, base, bounds, lower, upper, start)
    if np.any(flat <= 0):
        what = "positive" if kind == "positive" else "non-negative, and tuned as positive"
        raise SpecError(
            f"--vary {name}: the spec's value {base!r} is not > 0; {name} is {what} and tuned through its logarithm "
            "(give the spec a positive value to start from)"
        )
    if bounds is not None:
        lo, hi = bounds
        if not lo > 0:
            raise SpecError(
                f"--vary {name}={lo:g}:{hi:g}: expected 0 < LO < HI ({name} is tuned as a positive number, through "
                "its logarithm)"
            )
        lower, upper = np.full(flat.size, math.log(lo)), np.full(flat.size, math.log(hi))
    else:
        lower, upper = np.log(flat / BOUND_FACTOR), np.log(flat * BOUND_FACTOR)
    start = np.clip(np.log(flat), lower, upper)
    return Variable(name, "log", shape, base, bounds, lower, upper, start)


def F_variable(
    name: str, F: np.ndarray, A11: np.ndarray, A12: np.ndarray, bounds: tuple[float, float] | None
) -> Variable:
    m, r = F.shape
    if m == 1 and r <= 2:
        c0 = _coefficients(A11, A12, np.zeros((1, r)))
        M = np.column_stack([_coefficients(A11, A12, np.eye(r)[j : j + 1]) - c0 for j in range(r)])
        if abs(np.linalg.det(M)) < 1e-12 * max(1.0, float(np.abs(M).max())) ** r:
            raise SpecError(f"--vary {name}: (A11, A12) is not controllable: F cannot place the poles")
        cb = _coefficients(A11, A12, F)
        if np.any(cb <= 0):
            raise SpecError(f"--vary {name}: the spec's F does not make A11 - A12 F Hurwitz")
        exact = bool(np.all((np.abs(M) > 0).sum(axis=0) == 1) and np.all((np.abs(M) > 0).sum(axis=1) == 1))
        if bounds is not None:
            lo, hi = bounds
            # the range of each coefficient over the box of F (interval arithmetic on c = c0 + M f)
            cmin = c0 + np.minimum(M * lo, M * hi).sum(axis=1)
            cmax = c0 + np.maximum(M * lo, M * hi).sum(axis=1)
            if np.any(cmax <= 0):
                raise SpecError(
                    f"--vary {name}={lo:g}:{hi:g}: no F in this box makes A11 - A12 F Hurwitz (the coefficients of "
                    "its characteristic polynomial cannot all be positive)"
                )
            floor = np.maximum(cmin, cmax * 1e-9)
            lower, upper = np.log(floor), np.log(cmax)
        else:
            lower, upper = np.log(cb / BOUND_FACTOR), np.log(cb * BOUND_FACTOR)
        start = np.clip(np.log(cb), lower, upper)
        return Variable(name, "hurwitz", F.shape, F.tolist(), bounds, lower, upper, start, c0=c0, M=M, exact_box=exact)
    flat = F.ravel()
    if bounds is not None:
        lower, upper = np.full(flat.size, bounds[0]), np.full(flat.size, bounds[1])
    else:
        width = np.maximum(10 * np.abs(flat), 1.0)
        lower, upper = flat - width, flat + width
    return Variable(name, "direct", F.shape, F.tolist(), bounds, lower, upper, np.clip(flat, lower, upper))
