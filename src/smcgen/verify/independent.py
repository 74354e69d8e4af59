"""The independent evaluation of a design (issue 10): its expressions and the spec's text, lambdified by SymPy.

What the code checks (:mod:`smcgen.verify.artifacts`) and several design checks compare the generated functions
with: every law's outputs, the plant's ODEs as written, the scenario's disturbance and reference, the blocks
A11, A12 and B(x), translated to NumPy by SymPy's own ``lambdify`` (its printer, not the code generator's).
One lambdified function serves a point (NumPy scalars) and many at once (a column of points an argument):
:func:`_power` and the printer of :data:`_NUMPY_MANY` make the second's rows the first's results bit for bit
(docs/verification.md, "the batched reference").
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, cast

import numpy as np
import sympy as sp

from ..derivation.design import Design
from ..laws import LogLayout
from ..laws.symbolic import replace
from .base import lambdify, memo

__all__ = ["code_independent", "independent"]

_NUMPY: list[Any] = [{"sign": np.sign, "Heaviside": lambda x, h=0.5: np.heaviside(x, h)}, "numpy"]


def _power(base: Any, exp: Any) -> Any:
    """``base ** exp`` as C's ``pow`` computes it, element by element, for arrays as for scalars.

    NumPy takes shortcuts for a scalar exponent (2: ``x*x``, -1: ``1/x``, 0.5: ``sqrt``) on an array, and on
    a 0-d array, which differ from ``pow`` in the last bit about once in a thousand; a NumPy scalar's ``**``
    (what the point-by-point evaluation computes) calls ``pow``, as the ufunc does with the exponent an array
    of its own (a copy: a broadcast view's zero stride is the scalar case again).
    """
    b, e = np.asarray(base, float), np.asarray(exp, float)
    if b.ndim == 0 and e.ndim == 0:
        return np.float64(b) ** np.float64(e)
    b, e = np.broadcast_arrays(b, e)
    return np.power(b, np.array(e))


def _vector_printer() -> Any:
    """A lambdify printer for :data:`_NUMPY_MANY`: see :func:`_vector_printer_class`."""
    return _vector_printer_class()({"fully_qualified_modules": False, "inline": True, "allow_unknown_functions": True,
                                    "user_functions": {k: k for k in _NUMPY_MANY[0]}})  # fmt: skip


@functools.cache
def _vector_printer_class() -> Any:
    """The lambdify printer of :data:`_NUMPY_MANY`: NumPy's, with the powers through :func:`_power` and And/Or
    written with the binary ufuncs (NumPy's ``logical_and.reduce((a, b))`` cannot mix an array and a scalar)."""
    from sympy.printing.numpy import NumPyPrinter

    class _VectorPrinter(NumPyPrinter):  # type: ignore[misc]  # SymPy's printers are untyped
        def _print_Pow(self, expr: Any, rational: bool = False) -> str:
            exp = expr.exp
            if not rational and (exp == sp.S.Half or (expr.is_commutative and -exp is sp.S.Half)):
                return cast(str, super()._print_Pow(expr, rational=rational))  # numpy.sqrt, 1/numpy.sqrt: as is
            if exp.is_integer and exp.is_negative:  # NumPyPrinter's float exponent (a negative integer power)
                exp = exp.evalf()
            return f"_smcgen_power({self._print(expr.base)}, {self._print(exp)})"

        def _binary(self, ufunc: str, args: Any) -> str:
            out = str(self._print(args[0]))
            for a in args[1:]:
                out = f"{self._module_format(self._module + '.' + ufunc)}({out}, {self._print(a)})"
            return out

        def _print_And(self, expr: Any) -> str:
            return self._binary("logical_and", expr.args)

        def _print_Or(self, expr: Any) -> str:
            return self._binary("logical_or", expr.args)

    return _VectorPrinter  # one class (the lambdified functions' memo knows a printer by its class and settings)


#: lambdify's modules for functions evaluated at many points at once (rows equal to :data:`_NUMPY`'s point by point)
_NUMPY_MANY: list[Any] = [{**_NUMPY[0], "_smcgen_power": _power}, "numpy"]


def _columns(A: np.ndarray) -> list[np.ndarray]:
    """The columns of the rows-of-points array ``A`` (S, k), each contiguous: one argument of a lambdified function."""
    return list(np.ascontiguousarray(np.asarray(A, float).T))


def _stack_rows(vals: Any, S: int) -> np.ndarray:
    """A lambdified function's outputs at S points as rows (S, outputs); a constant output is repeated."""
    return np.stack([np.broadcast_to(np.asarray(v, float), (S,)) for v in vals], axis=1)


def _columns_call(fn: Callable[..., Any]) -> Callable[..., np.ndarray]:
    """``(X, U, W, p) -> F`` for a lambdified ``f(*x, *u, *w, *p)`` at S points: X, U, W and F one column a point."""

    def call(X: np.ndarray, U: np.ndarray, W: np.ndarray, p: Any) -> np.ndarray:
        S = X.shape[1]
        with np.errstate(all="ignore"):
            vals = fn(*np.ascontiguousarray(X), *np.ascontiguousarray(U), *np.ascontiguousarray(W), *p)
            return _stack_rows(vals, S).T

    return call


class _Independent:
    """The design and the spec evaluated by SymPy's ``lambdify`` (NumPy), independently of the code generator."""

    def __init__(self, d: Design) -> None:
        self.d = d
        spec = d.spec
        self.plant = spec.plant
        self.params: list[sp.Symbol] = [s for par in d.params for s in par.symbols]
        self.t = sp.Symbol("t", real=True)
        self._cache: dict[tuple[Any, ...], Callable[..., Any]] = {}

    def _lam(
        self, key: tuple[Any, ...], args: list[Any], exprs: list[sp.Expr], *, arrays: bool = False
    ) -> Callable[..., Any]:
        """The lambdified ``exprs``, cached by ``key``: one function for a point (NumPy scalars) and for many at
        once (a column of points an argument), the rows of the second equal to the first's results bit for bit
        (:data:`_NUMPY_MANY`'s printer).  ``arrays``: NumPy's own printing, for a function that has always been
        called with arrays (``**`` with NumPy's array shortcuts; ``input_gain``)."""
        fn = self._cache.get((*key, arrays))
        if fn is None:
            if arrays:
                fn = lambdify(args, exprs, modules=_NUMPY, cse=True)
            else:
                fn = lambdify(args, exprs, modules=_NUMPY_MANY, cse=True, printer=_vector_printer())
            self._cache[(*key, arrays)] = fn
        return fn

    def _law_function(self, law: str, track: bool) -> Callable[..., Any]:
        """The lambdified law: its arguments y (or, tracking, y and the reference's row), xc, p, dt."""
        d, plant = self.d, self.plant
        if track:
            tr = d.tracking
            assert tr is not None
            ex = tr.laws[law]
        else:
            ex = d.laws[law]
        state = list(ex["state"])
        outs = [*ex["u"], *ex["s"], *ex["sigma"], ex["vhat"], ex["mode"], ex["guard"], ex["switched"]]
        outs += list(ex["state_next"])
        n, m = plant.n, plant.m
        if track:
            tr = d.tracking
            assert tr is not None
            yv, rv = sp.symbols(f"y0:{n}", real=True), sp.symbols(f"r0:{n + m}", real=True)
            sub = dict(zip(plant.x, yv, strict=True))
            sub.update({tr.e[i]: yv[i] - rv[i] for i in range(n)})
            sub.update({tr.xr[i]: rv[i] for i in range(n)})
            sub.update({tr.x2r_dot[i]: rv[n + i] for i in range(m)})
            # the laws' own substitution (smcgen.laws.symbolic.replace): the same tree, without SymPy re-evaluating
            # the unevaluated Min/Max of sat and (I3) (xreplace did: 6 of the 37 s of verify on plasma_ast.toml)
            outs = [replace(sp.sympify(o), sub) for o in outs]
            args = [*yv, *state, *self.params, d.dt, *rv]
        else:
            args = [*plant.x, *state, *self.params, d.dt]
        return self._lam(("law", law, track), args, [sp.sympify(o) for o in outs])

    def law(self, law: str, track: bool) -> Callable[..., np.ndarray]:
        """``(y, xc, p, dt[, ref]) -> [u, s, sigma, v_hat, mode, guard, switched, xc_next]`` of the design's law."""
        fn = self._law_function(law, track)

        def call(y: Any, xc: Any, p: Any, dt: float, ref: Any = ()) -> np.ndarray:
            with np.errstate(all="ignore"):  # a NaN or Inf is a finding of the comparison, not a warning
                vals = fn(
                    *np.asarray(y, float), *np.asarray(xc, float), *np.asarray(p, float), dt, *np.asarray(ref, float)
                )
                return np.array([float(v) for v in vals])

        return call

    def law_many(self, law: str, track: bool) -> Callable[..., np.ndarray]:
        """:meth:`law` at S points at once: ``(Y, XC, p, dt[, REF]) -> (S, outputs)``, rows of Y, XC and REF.

        The same lambdified function, called once with every point's column (NumPy evaluates each element
        as it evaluates a scalar: the rows equal :meth:`law`'s results bit for bit, tests/test_code_checks.py).
        """
        fn = self._law_function(law, track)

        def call(Y: np.ndarray, XC: np.ndarray, p: Any, dt: float, REF: np.ndarray | None = None) -> np.ndarray:
            S = Y.shape[0]
            ref_cols = () if REF is None else _columns(REF)
            with np.errstate(all="ignore"):
                vals = fn(*_columns(Y), *_columns(XC), *np.asarray(p, float), dt, *ref_cols)
                return _stack_rows(vals, S)

        return call

    def _ode(self) -> Callable[..., Any]:
        """The lambdified ODEs :meth:`rhs` evaluates: the spec's plant as written (a physical plant's
        subclass: its physical ODEs)."""
        pl = self.plant
        return self._lam(("rhs",), [*pl.x, *pl.u, *pl.w, *self.params], list(pl.dynamics))

    def rhs(self) -> Callable[..., np.ndarray]:
        """The spec's ODEs as written: ``(x, u, w, p) -> dx/dt``."""
        fn = self._ode()

        def call(x: Any, u: Any, w: Any, p: Any) -> np.ndarray:
            with np.errstate(all="ignore"):  # a NaN or Inf is a finding of the comparison, not a warning
                return np.array([float(v) for v in fn(*x, *u, *w, *p)])

        return call

    def rhs_many(self) -> Callable[..., np.ndarray]:
        """:meth:`rhs` at S points: ``(X, U, W, p) -> dX/dt``, all of shape (n or m, S), one column a point."""
        return _columns_call(self._ode())

    def disturbance_many(self, scenario: str) -> Callable[[np.ndarray, Any], np.ndarray]:
        """:meth:`disturbance` at S times: ``(t, p) -> W`` of shape (m, S)."""
        exprs = list(self.d.spec.scenarios[scenario].disturbance)
        fn = self._lam(("w", scenario), [self.t, *self.params], exprs)

        def call(t: np.ndarray, p: Any) -> np.ndarray:
            with np.errstate(all="ignore"):
                return np.stack([np.broadcast_to(np.asarray(v, float), t.shape) for v in fn(t, *p)])

        return call

    def disturbance(self, scenario: str) -> Callable[[float, Any], np.ndarray]:
        """The scenario's disturbance text: ``(t, p) -> w(t)`` with the plant parameters of ``p``."""
        exprs = list(self.d.spec.scenarios[scenario].disturbance)
        fn = self._lam(("w", scenario), [self.t, *self.params], exprs)

        def call(t: float, p: Any) -> np.ndarray:
            with np.errstate(all="ignore"):  # sqrt(t - 1) at t < 1 is NaN: the simulation's finding, not a warning
                return np.array([float(v) for v in fn(t, *p)], float)

        return call

    def reference(self, scenario: str) -> Callable[[float, Any], tuple[np.ndarray, np.ndarray]]:
        """x_r(t) and d/dt x_r(t), differentiated here from the reference's expressions."""
        ref = self.d.spec.scenarios[scenario].reference
        assert ref is not None
        exprs = list(ref.expressions)
        ders = [sp.diff(e, self.t) for e in exprs]
        fn = self._lam(("ref", scenario), [self.t, *self.params], exprs + ders)
        n = self.plant.n

        def call(t: float, p: Any) -> tuple[np.ndarray, np.ndarray]:
            v = np.array([float(x) for x in fn(t, *p)])
            return v[:n], v[n:]

        return call

    def blocks(self) -> Callable[[Any, Any], tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """A11 = d(x1')/dx1, A12 = d(x1')/dx2, B(x) = d(x2')/du of the spec's ODEs (section 2, 5.4)."""
        pl = self.plant
        r = pl.n - pl.m
        dyn = sp.Matrix(list(pl.dynamics))
        x1, x2 = sp.Matrix(pl.x[:r]), sp.Matrix(pl.x[r:])
        A11 = dyn[:r, :].jacobian(x1)
        A12 = dyn[:r, :].jacobian(x2)
        B = dyn[r:, :].jacobian(sp.Matrix(pl.u)).xreplace(dict.fromkeys(pl.u, 0))
        exprs = list(A11) + list(A12) + list(B)
        fn = self._lam(("blocks",), [*pl.x, *pl.w, *self.params], exprs)
        m = pl.m

        def call(x: Any, p: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            v = np.array([float(e) for e in fn(*x, *np.zeros(m), *p)])
            a, b = r * r, r * m
            return v[:a].reshape(r, r), v[a : a + b].reshape(r, m), v[a + b :].reshape(m, m)

        return call

    def input_gain(self) -> Callable[[np.ndarray, Any], np.ndarray]:
        """B(x) = d(x2')/du of the spec's ODEs at every row of X: shape (len(X), m, m)."""
        pl = self.plant
        r, m = pl.n - pl.m, pl.m
        dyn = sp.Matrix(list(pl.dynamics))
        B = dyn[r:, :].jacobian(sp.Matrix(pl.u)).xreplace(dict.fromkeys(pl.u, 0)).xreplace(dict.fromkeys(pl.w, 0))
        fn = self._lam(("B",), [*pl.x, *self.params], list(B), arrays=True)

        def call(X: np.ndarray, p: Any) -> np.ndarray:
            X = np.atleast_2d(np.asarray(X, float))
            vals = fn(*X.T, *p)
            return np.stack([np.broadcast_to(np.asarray(v, float), (len(X),)) for v in vals], axis=1).reshape(-1, m, m)

        return call


def independent(d: Design) -> _Independent:
    """The independent evaluation of ``d``, one per design: its lambdified functions are shared by the checks."""
    return memo(d, "independent", lambda: _Independent(d))


class _PhysicalIndependent(_Independent):
    """The generated functions' view of a design with ``plant.output`` (CONTRACT.md 5.10): the controller and
    the blocks take the physical state x and the design is evaluated at z = T(x), T lambdified by SymPy from
    the normal form's expressions; the plant is the physical ODE as written."""

    def __init__(self, d: Design) -> None:
        super().__init__(d)
        nf = d.spec.normal
        assert nf is not None
        self.physical = nf.physical
        self._T = lambdify([*nf.physical.x, *self.params], list(nf.T), modules=_NUMPY, cse=True)

    def to_design(self, X: Any, p: Any) -> np.ndarray:
        """Rows of physical states as rows of z = T(x)."""
        X = np.atleast_2d(np.asarray(X, float))
        with np.errstate(all="ignore"):
            vals = self._T(*X.T, *np.asarray(p, float))
        return np.stack([np.broadcast_to(np.asarray(v, float), (len(X),)) for v in vals], axis=1)

    def law(self, law: str, track: bool) -> Callable[..., np.ndarray]:
        inner = super().law(law, track)
        if self.d.spec.observer is not None:
            return self._observed(law, inner)

        def call(y: Any, xc: Any, p: Any, dt: float, ref: Any = ()) -> np.ndarray:
            return inner(self.to_design(y, p)[0], xc, p, dt, ref)

        return call

    def law_many(self, law: str, track: bool) -> Callable[..., np.ndarray]:
        if self.d.spec.observer is not None:  # the differentiator's update, point by point (as written in _observed)
            one = self.law(law, track)

            def each(Y: np.ndarray, XC: np.ndarray, p: Any, dt: float, REF: np.ndarray | None = None) -> np.ndarray:
                rows = [one(Y[i], XC[i], p, dt, () if REF is None else REF[i]) for i in range(Y.shape[0])]
                return np.stack(rows) if rows else np.zeros((0, 0))

            return each
        inner = super().law_many(law, track)

        def call(Y: np.ndarray, XC: np.ndarray, p: Any, dt: float, REF: np.ndarray | None = None) -> np.ndarray:
            return inner(self.to_design(Y, p), XC, p, dt, REF)

        return call

    def _observed(self, law: str, inner: Callable[..., np.ndarray]) -> Callable[..., np.ndarray]:
        """With ``[observer]`` (CONTRACT.md 5.10): the law at the estimates, and the differentiator written here
        again from Livne and Levant (2014)'s discretisation (not :func:`smcgen.model.observer.differentiator_step`)::

            zhat = (h(y), 0, ...) per output at started = 0, else the state's; e = zhat_0 - h(y)
            zhat_j+ = zhat_j + sum_l dt^l / l! zhat_(j+l) [+ dt^(k+1-j) / (k+1-j)! known]
                      - dt lt_(k-j) L^((j+1)/(k+1)) |e|^((k-j)/(k+1)) sgn(e)
        """
        from ..model.observer import chain_positions, gains

        d = self.d
        nf, ob = d.spec.normal, d.spec.observer
        assert nf is not None and ob is not None
        n, m = d.n, d.m
        nlaw = len(d.laws[law]["state"])
        chains = chain_positions(nf.degrees)
        fh = lambdify([*nf.physical.x, *self.params], list(ob.measured), modules=_NUMPY)
        zp = d.spec.plant
        tops = [zp.dynamics[c[-1]].xreplace(dict.fromkeys(zp.w, 0)) for c in chains]
        fk = lambdify([*zp.x, *zp.u, *self.params], tops, modules=_NUMPY)

        def call(y: Any, xc: Any, p: Any, dt: float, ref: Any = ()) -> np.ndarray:
            xc = np.asarray(xc, float)
            zo, started = xc[nlaw : nlaw + n], xc[nlaw + n]
            with np.errstate(all="ignore"):
                h = [float(v) for v in fh(*np.asarray(y, float), *np.asarray(p, float))]
            est = zo.copy()
            if not started > 0.5:
                est[:] = 0.0
                for i, c in enumerate(chains):
                    est[c[0]] = h[i]
            out = inner(est, xc[:nlaw], p, dt, ref)
            u = out[:m]
            with np.errstate(all="ignore"):
                known = [float(v) for v in fk(*est, *u, *np.asarray(p, float))]
            nxt = est.copy()
            for i, c in enumerate(chains):
                k, L = len(c) - 1, ob.L[i]
                lt = gains(k)
                e = est[c[0]] - h[i]
                for j in range(k + 1):
                    v = est[c[j]] + sum(dt**q / math.factorial(q) * est[c[j + q]] for q in range(1, k - j + 1))
                    if ob.kind == "levant_input":
                        v += dt ** (k + 1 - j) / math.factorial(k + 1 - j) * known[i]
                    v -= dt * lt[k - j] * L ** ((j + 1) / (k + 1)) * abs(e) ** ((k - j) / (k + 1)) * np.sign(e)
                    nxt[c[j]] = v
            nb = LogLayout(m).base  # the estimates after section 3's fields, as the generated log has them
            return np.concatenate([out[:nb], est, out[nb:], nxt, [1.0]])

        return call

    def _ode(self) -> Callable[..., Any]:
        pl = self.physical
        return self._lam(("rhs_physical",), [*pl.x, *pl.u, *pl.w, *self.params], list(pl.dynamics))

    def blocks(self) -> Callable[[Any, Any], tuple[np.ndarray, np.ndarray, np.ndarray]]:
        inner = super().blocks()
        return lambda x, p: inner(self.to_design(x, p)[0], p)

    def input_gain(self) -> Callable[[np.ndarray, Any], np.ndarray]:
        inner = super().input_gain()
        return lambda X, p: inner(self.to_design(X, p), p)


def code_independent(d: Design) -> _Independent:
    """The independent evaluation of the generated functions' inputs and outputs: :func:`independent`, or with
    ``plant.output`` its composition with z = T(x) (the functions take the physical state)."""
    if d.spec.normal is None:
        return independent(d)
    return memo(d, "code_independent", lambda: _PhysicalIndependent(d))
