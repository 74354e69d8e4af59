"""The ``[observer]`` table (CONTRACT.md 5.10): Levant's robust exact differentiator, discretised, in the controller.

With ``plant.output`` the design coordinates are z_i = (h_i, h_i', ..., h_i^(r_i - 1)) per output
(:mod:`smcgen.model.normal_form`).  With ``[observer]`` the controller measures h_i only and estimates
the derivatives by the differentiator of order k = r_i - 1 (Levant 2003), in its non-recursive form::

    z_j' = -lt_(k-j) L^((j+1)/(k+1)) |e|^((k-j)/(k+1)) sign(e) + z_(j+1),  j < k,   e = z_0 - f
    z_k' = -lt_0 L sign(e)

(f = h_i(y), L a bound on |h_i^(r_i)|), discretised as Livne and Levant (2014) do, with the Taylor
terms that keep the differentiator exact on polynomials of degree k at every sampling step::

    z_j(t + dt) = z_j + sum_(l=1..k-j) dt^l / l! z_(j+l) - dt lt_(k-j) L^((j+1)/(k+1)) |e|^((k-j)/(k+1)) sign(e)

The gains lt are those of the recursive form, lambda = (1.1, 1.5, 2, 3, 5, 8) (Levant 2003, valid up to
k = 5), carried over: lt_k = lambda_k, lt_q = lambda_q lt_(q+1)^(q/(q+1)).  Accuracy after the finite
convergence time: |z_j - f^(j)| <= mu_j L dt^(k+1-j) without noise, mu_j L^(j/(k+1)) eps^((k+1-j)/(k+1))
with noise of size eps (measured in docs/normal_form.md).

In the loop (decided here, docs/normal_form.md): the controller state holds the estimates zhat (n
numbers, in the order of the z-plant's states) and a flag ``started``; at sample k the law runs at
zhat_k, which depends on y_0..y_(k-1) only (no algebraic loop), and at the first sample (started = 0)
at (h(y_0), 0, ..., 0): the differentiator starts from the first measurement with zero derivatives.
Then zhat_(k+1) from zhat_k and f_k = h(y_k) as above; started = 1.  Anti-windup and actuator limits do
not touch the estimates (they are not integrators of the law).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import sympy as sp

from ..core.errors import SpecError

__all__ = ["LAMBDA", "Differentiator", "Observer", "differentiator_step", "gains", "parse_observer"]

#: Levant's (2003) gains of the recursive form, lambda_0 .. lambda_5
LAMBDA = (1.1, 1.5, 2.0, 3.0, 5.0, 8.0)
KINDS = ("levant", "levant_input")


def gains(k: int) -> tuple[float, ...]:
    """lt_0 .. lt_k of the non-recursive form of order k, from :data:`LAMBDA`."""
    if not 0 <= k < len(LAMBDA):
        raise ValueError(f"differentiator order {k}: gains known up to {len(LAMBDA) - 1}")
    lt = [0.0] * (k + 1)
    lt[k] = LAMBDA[k]
    for q in range(k - 1, -1, -1):
        lt[q] = LAMBDA[q] * lt[q + 1] ** (q / (q + 1))
    return tuple(lt)


@dataclass(frozen=True)
class Observer:
    """The spec's ``[observer]``: per output the measured expression, its order k = r - 1 and L."""

    measured: tuple[sp.Expr, ...]
    measured_text: tuple[str, ...]
    kind: str
    L: tuple[float, ...]
    orders: tuple[int, ...]


def parse_observer(raw: Any, plant: Any, nf: Any) -> Observer:
    """Validate ``[observer]`` against the plant and its normal form."""
    from ..core.rules import check_keys, show

    if not isinstance(raw, dict):
        raise SpecError(f"observer: expected a table, found {show(raw)}")
    check_keys(raw, "observer", {"measured", "kind", "L"}, {"measured", "L"})
    if nf is None:
        raise SpecError(
            "observer: needs plant.output (the differentiator estimates the outputs' derivatives, the coordinates "
            "of the normal form); add plant.output = [...] with the measured outputs"
        )
    kind = raw.get("kind", "levant")
    if kind not in KINDS:
        raise SpecError(f"observer.kind: expected one of {list(KINDS)}, found {show(kind)}")
    exprs, meas = _measured(raw["measured"], plant, nf)
    Ls = _bounds(raw["L"], len(nf.outputs))
    return Observer(tuple(exprs), tuple(meas), kind, tuple(float(v) for v in Ls), _orders(nf))


def _measured(meas: Any, plant: Any, nf: Any) -> tuple[list[sp.Expr], list[str]]:
    """``observer.measured``: one expression per output, each equal to its output of ``plant.output``."""
    from ..core.rules import show
    from .expr import parse_expr

    m = len(nf.outputs)
    if not isinstance(meas, list) or not all(isinstance(v, str) for v in meas) or len(meas) != m:
        raise SpecError(
            f"observer.measured: expected a list of {m} expression string{'s' if m != 1 else ''} (the outputs "
            f"{list(nf.output_text)}), found {show(meas)}"
        )
    names = {k: sp.Symbol(k, real=True) for k in (*plant.states, *plant.parameters)}
    exprs = []
    for i, text in enumerate(meas):
        e = parse_expr(text, names, where=f"observer.measured[{i}]")
        if sp.simplify(e - nf.outputs[i]) != 0:
            raise SpecError(
                f"observer.measured[{i}]: expected the output plant.output[{i}] = {nf.output_text[i]!r} (the signal "
                f"the differentiator of its derivatives reads), found {show(text)}"
            )
        exprs.append(e)
    return exprs, meas


def _bounds(Lraw: Any, m: int) -> list[Any]:
    """``observer.L``: one positive bound on |h^(r)| per output (a number: the same for every output)."""
    from ..core.rules import show

    Ls = Lraw if isinstance(Lraw, list) else [Lraw] * m
    if len(Ls) != m or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0 for v in Ls
    ):
        raise SpecError(
            f"observer.L: expected a positive number or {m} positive numbers (a bound on |h^(r)| of each output), "
            f"found {show(Lraw)}"
        )
    return Ls


def _orders(nf: Any) -> tuple[int, ...]:
    """The differentiator's order k = r - 1 per output: 1 to the order its gains are known for."""
    orders = tuple(r - 1 for r in nf.degrees)
    for i, k in enumerate(orders):
        if k < 1:
            raise SpecError(
                f"observer: output {nf.output_text[i]!r} has relative degree 1, so its coordinate is measured; "
                "an observer is for outputs of relative degree 2 or more"
            )
        if k >= len(LAMBDA):
            raise SpecError(
                f"observer: output {nf.output_text[i]!r} has relative degree {k + 1}: the differentiator's gains are "
                f"known up to order {len(LAMBDA) - 1} (relative degree {len(LAMBDA)})"
            )
    return orders


def chain_positions(degrees: Sequence[int]) -> list[list[int]]:
    """Per output, the positions of its chain (h, h', ...) in the z-plant's state order (x1 chains, then x2)."""
    m = len(degrees)
    order = [(i, j) for i in range(m) for j in range(degrees[i] - 1)] + [(i, degrees[i] - 1) for i in range(m)]
    pos = {ij: k for k, ij in enumerate(order)}
    return [[pos[(i, j)] for j in range(degrees[i])] for i in range(m)]


@dataclass(frozen=True)
class Differentiator:
    """One output's discrete differentiator: its bound ``L`` on |f^(k+1)|, the sample time ``dt`` (may be
    symbolic) and ``ops``, which gives ``fabs``, ``sign`` and ``pow`` (CasADi's, or NumPy's for the tests), so
    that the generated code and a plain evaluation use one formula (:func:`differentiator_step`)."""

    L: float
    dt: Any
    ops: Any


def differentiator_step(z: Sequence[Any], f: Any, diff: Differentiator, known: Any = None) -> list[Any]:
    """One step of the discrete differentiator ``diff`` of order k = len(z) - 1 (Livne and Levant 2014).

    ``known`` (kind ``levant_input``): the model's part of f^(k+1) at the estimate, entering as the Taylor
    term of order k + 1 - j of z_j."""
    L, dt, ops = diff.L, diff.dt, diff.ops
    k = len(z) - 1
    lt = gains(k)
    e = z[0] - f
    ae, se = ops.fabs(e), ops.sign(e)
    out = []
    for j in range(k + 1):
        v = z[j]
        for l_ in range(1, k - j + 1):
            v = v + dt**l_ / math.factorial(l_) * z[j + l_]
        if known is not None:
            v = v + dt ** (k + 1 - j) / math.factorial(k + 1 - j) * known
        inj = lt[k - j] * L ** ((j + 1) / (k + 1))
        power = (k - j) / (k + 1)
        v = v - dt * inj * (ops.pow(ae, power) if power > 0 else 1.0) * se
        out.append(v)
    return out


def refuse_limits(raw: Any) -> None:
    """Actuator limits (CONTRACT.md 5.3) with an observer: not supported (their log layout and the estimates')."""
    for name, sc in (raw if isinstance(raw, dict) else {}).items():
        for key in ("u_max", "du_max"):
            if isinstance(sc, dict) and key in sc:
                raise SpecError(
                    f"scenario.{name}.{key}: actuator limits are not supported with [observer] (yet); "
                    "remove one of them"
                )


class _NumpyOps:
    """The operations of :func:`differentiator_step` in NumPy (elementwise: many runs side by side)."""

    @staticmethod
    def fabs(a: Any) -> Any:
        import numpy as np

        return np.abs(a)

    @staticmethod
    def sign(a: Any) -> Any:
        import numpy as np

        return np.sign(a)

    @staticmethod
    def pow(a: Any, q: float) -> Any:
        import numpy as np

        return np.power(a, q)


#: the polynomial of the accuracy runs: f(t) = 0.5 + 0.3 t - 0.2 t^2 + ..., its top coefficient set by L
_COEF = (0.5, 0.3, -0.2, 0.1, -0.05, 0.02, -0.01)


#: the seed of the accuracy runs' noise
_SEED = 1


def accuracy(
    k: int, L: float, dt: float, cases: Sequence[tuple[float, int]], t_final: float = 10.0
) -> list[list[float]]:
    """max |z_j - f^(j)| over the second half of [0, t_final] (after convergence), j = 0..k, per case
    ``(noise, degree)``: f sampled at dt, uniform noise in [-noise, noise] added, f the polynomial
    0.5 + 0.3 t - 0.2 t^2 + ... of that degree, with f^(k+1) = L / 2 where the degree is k + 1.  The
    differentiator of order k with bound L runs as in the controller (started from (f_0, 0, ...)); the
    cases run side by side (NumPy)."""
    import numpy as np

    rng = np.random.default_rng(_SEED)
    samples = round(t_final / dt)
    t = np.arange(samples) * dt
    polys, F = [], []
    for noise, deg in cases:
        coef = list(_COEF[: deg + 1]) + [0.0] * max(0, deg + 1 - len(_COEF))
        if deg == k + 1:
            coef[deg] = L / 2 / math.factorial(deg)
        poly = np.polynomial.Polynomial(coef)
        F.append(poly(t) + (rng.uniform(-noise, noise, samples) if noise > 0 else 0.0))
        polys.append(poly)
    Fm = np.array(F).T
    truth = [np.column_stack([p.deriv(j)(t) for p in polys]) for j in range(k + 1)]
    z = [Fm[0].copy()] + [np.zeros(len(cases)) for _ in range(k)]
    err = np.zeros((k + 1, len(cases)))
    for i in range(samples):
        if i >= samples // 2:
            for j in range(k + 1):
                err[j] = np.maximum(err[j], np.abs(z[j] - truth[j][i]))
        z = differentiator_step(z, Fm[i], Differentiator(L, dt, _NumpyOps))
    return [[float(err[j, c]) for j in range(k + 1)] for c in range(len(cases))]
