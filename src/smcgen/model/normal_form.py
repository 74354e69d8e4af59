"""A plant in physical coordinates put in the regular form (1)-(2) by its outputs (CONTRACT.md 5.10).

With ``[plant] output = [h_1, ..., h_m]`` the plant as written, x' = f(x) + G(x) u + D(x) w, is
not required to be in form (1)-(2).  For every output the Lie derivatives are formed::

    z_i = (h_i, L_f h_i, ..., L_f^(r_i - 1) h_i),   r_i the first k with L_G L_f^(k-1) h_i != 0

(the relative degree).  Where r_1 + ... + r_m = n and the decoupling matrix
A(x) = [L_G L_f^(r_i - 1) h_i] is not identically singular, z = T(x) is a change of coordinates,
SymPy's ``solve`` gives its inverse x = T^-1(z) (the branch that maps T(x0) back to x0), and in z::

    z_i,j' = z_i,j+1                                     j < r_i - 1       (chains: form (1))
    z_i,r_i' = L_f^r_i h_i(T^-1 z) + A_i(T^-1 z) u + w_i                   (form (2))

The x1 block of (1)-(2) is every chain but its last coordinate (chain by chain), x2 the last
coordinates: A11, A12 are the shifts of the chains, B(z) = A(T^-1 z).  That *z-plant* is a
:class:`~smcgen.model.spec.Plant` like any other: the design, its checks and the generated laws work on
it unchanged.  The generated controller takes the physical measurement y and computes z = T(y)
first (:mod:`smcgen.emit.codegen`); the simulated plant is the physical one.

The disturbance of the z-plant enters z_i,r_i' with unit gain (section 2).  The physical w enters
where the spec writes it: its image in z, dT/dx D(x) w, is checked against that by
``normal_form_5_10`` (:mod:`smcgen.verify.normal_form`), a design-check failure where it differs
(w in an earlier derivative of an output, or a gain other than the identity: docs/normal_form.md).

What does not fit is refused (:class:`SpecError`, exit 2), with the numbers: an output whose
relative degree is not defined within n derivatives, relative degrees adding up to less than n
(the zero dynamics are named), an identically singular decoupling matrix, a map SymPy cannot
invert.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import sympy as sp

from ..core.errors import SpecError

__all__ = ["NormalForm", "design_x0", "normal_form", "parse_outputs"]

_SHOW = 160


def _short(e: Any, limit: int = _SHOW) -> str:
    text = sp.sstr(e) if isinstance(e, (sp.Basic, sp.MatrixBase)) else str(e)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class NormalForm:
    """The physical plant, its outputs and the change of coordinates z = T(x) (regular-form order)."""

    physical: Any  # smcgen.model.spec.Plant: the plant as written (simulated)
    outputs: tuple[sp.Expr, ...]
    output_text: tuple[str, ...]
    degrees: tuple[int, ...]  # r_i per output
    names: tuple[str, ...]  # the z-plant's state names, regular-form order
    T: tuple[sp.Expr, ...]  # z = T(x) in the physical symbols, regular-form order
    inverse: tuple[sp.Expr, ...]  # x = T^-1(z) in the z-plant's symbols (physical state order)
    decoupling: sp.Matrix  # A(x) = [L_G L_f^(r_i - 1) h_i]
    drift: tuple[sp.Expr, ...]  # L_f^r_i h_i(x)
    disturbance_gain: sp.Matrix  # E(x) = d(z_i,r_i')/dw in x
    early: tuple[tuple[int, int, sp.Expr], ...]  # (output, derivative k < r_i, L_D L_f^(k-1) h_i != 0)

    @property
    def z(self) -> tuple[sp.Symbol, ...]:
        return tuple(sp.Symbol(s, real=True) for s in self.names)

    def to_physical(self) -> dict[sp.Symbol, sp.Expr]:
        """z -> T(x): the substitution that writes an expression of the z-plant in the physical states."""
        return dict(zip(self.z, self.T, strict=True))

    @property
    def matched(self) -> bool:
        """w reaches each output's r_i-th derivative only, with unit gain (section 2 in z)."""
        return not self.early and self.disturbance_gain == sp.eye(len(self.degrees))


def parse_outputs(raw: Any, plant: Any) -> tuple[tuple[sp.Expr, ...], tuple[str, ...]]:
    """``plant.output``: m expressions in the states and parameters."""
    from ..core.rules import show
    from .expr import parse_expr

    m = plant.m
    if not isinstance(raw, list) or not all(isinstance(v, str) for v in raw):
        raise SpecError(f"plant.output: expected a list of {m} expression strings (one per input), found {show(raw)}")
    if len(raw) != m:
        raise SpecError(
            f"plant.output: expected {m} expression{'s' if m != 1 else ''} (one per input), found {len(raw)}"
        )
    names = {k: sp.Symbol(k, real=True) for k in (*plant.states, *plant.parameters)}
    out = []
    for i, text in enumerate(raw):
        e = parse_expr(text, names, where=f"plant.output[{i}]")
        if not e.free_symbols & set(plant.x):
            raise SpecError(f"plant.output[{i}]: expected an expression in the states, found {show(text)}")
        out.append(e)
    return tuple(out), tuple(raw)


def _zero(e: sp.Expr) -> bool:
    """``e`` is identically 0: expanded; else non-zero at a random point proves it is not; else ``simplify``."""
    e = sp.expand(e)
    if e == 0:
        return True
    import random

    rng = random.Random(5)
    for _ in range(3):
        at = {s: sp.Rational(rng.randint(1, 997), 331) for s in e.free_symbols}
        try:
            v = complex(sp.N(e.xreplace(at), 30))
        except (TypeError, ValueError):
            break
        if abs(v) > 1e-20:
            return False
    return bool(sp.simplify(e) == 0)


def _grad(e: sp.Expr, x: list[sp.Symbol]) -> sp.Matrix:
    return sp.Matrix([[sp.diff(e, v) for v in x]])


def _z_names(plant: Any, text: tuple[str, ...], degrees: tuple[int, ...]) -> list[list[str]]:
    """Per output: its name (a state's own name, else ``y<i>``) and ``_d1``, ``_d2``, ... for its derivatives."""
    taken = set(plant.states) | set(plant.inputs) | set(plant.disturbances) | set(plant.parameters)
    chains = []
    for i, (t, r) in enumerate(zip(text, degrees, strict=True)):
        base = t.strip() if t.strip() in plant.states else f"y{i + 1}"
        chain = [base] + [f"{base}_d{j}" for j in range(1, r)]
        for j, nm in enumerate(chain):
            if nm in taken and not (j == 0 and nm == t.strip()):
                raise SpecError(
                    f"plant.output[{i}]: its coordinates are named {chain}, but {nm!r} is already a name of the "
                    "plant; rename that state, input or parameter"
                )
        taken.update(chain)
        chains.append(chain)
    return chains


def _zero_dynamics(plant: Any, T: list[sp.Expr], drift: list[sp.Expr], A: sp.Matrix, degrees: list[int]) -> str:
    """The zero dynamics: the states left free on T(x) = 0, moving under the u that keeps the outputs at 0."""
    x = list(plant.x)
    n, r = len(x), len(T)
    rhs = sp.Matrix(list(plant.dynamics)).xreplace(dict.fromkeys(plant.w, 0))
    u = sp.Matrix(plant.u)
    # u*: the input that holds every output's r_i-th derivative at 0 (where A is invertible)
    ustar: sp.Matrix | None = None
    try:
        if A.shape[0] == A.shape[1] and A.shape[0] > 0 and not _zero(A.det()):
            ustar = -A.inv() * sp.Matrix(drift)
    except (ValueError, ZeroDivisionError, NotImplementedError):
        ustar = None
    for fixed in itertools.combinations(range(n), r):
        try:
            sols = sp.solve(T, [x[j] for j in fixed], dict=True)
        except (NotImplementedError, ValueError):
            continue
        sols = [q for q in sols if all(x[j] in q for j in fixed) and all(_zero(e.xreplace(q).xreplace(q)) for e in T)]
        if not sols:
            continue
        sol = sols[0]
        free = [j for j in range(n) if j not in fixed]
        f = rhs if ustar is None else rhs.xreplace(dict(zip(u, ustar, strict=True)))
        eqs = []
        for j in free:
            e = sp.simplify(f[j].xreplace(sol).xreplace(sol))
            eqs.append(f"{plant.states[j]}' = {_short(e, 80)}")
        held = ", ".join(f"{plant.states[j]} = {_short(sol.get(x[j], 0), 40)}" for j in fixed)
        how = "with u holding the outputs at 0" if ustar is not None else "u = 0"
        return f"on {held} ({how}): " + ", ".join(eqs)
    return "(SymPy cannot solve T(x) = 0 for the states it fixes)"


@dataclass(frozen=True)
class _Affine:
    """x' = f0(x) + G(x) u + D(x) w: the plant as written split into its drift and its input and disturbance
    gains."""

    f0: sp.Matrix
    G: sp.Matrix
    D: sp.Matrix


def _affine(plant: Any) -> _Affine:
    """The split of the plant's ODEs; refused where they are not affine in the inputs and the disturbances."""
    n = plant.n
    u, w = list(plant.u), list(plant.w)
    rhs = sp.Matrix(list(plant.dynamics))
    zero_uw = {**dict.fromkeys(u, 0), **dict.fromkeys(w, 0)}
    G = rhs.jacobian(sp.Matrix(u))
    D = rhs.jacobian(sp.Matrix(w))
    uw = set(u) | set(w)
    for i in range(n):
        if (G[i, :].free_symbols | D[i, :].free_symbols) & uw:
            raise SpecError(
                f"plant.dynamics[{i}]: with plant.output the plant must be affine in the inputs and the disturbances "
                f"(x' = f(x) + G(x) u + D(x) w), found {plant.dynamics_text[i]!r}"
            )
    f0 = rhs.xreplace(zero_uw)
    residual = (rhs - f0 - G * sp.Matrix(u) - D * sp.Matrix(w)).applyfunc(sp.expand)
    if any(e != 0 for e in residual):
        i = next(k for k in range(n) if residual[k] != 0)
        raise SpecError(
            f"plant.dynamics[{i}]: with plant.output the plant must be affine in the inputs and the disturbances, "
            f"found {plant.dynamics_text[i]!r}"
        )
    return _Affine(f0, G, D)


@dataclass
class _Chains:
    """Per output: its chain h, L_f h, ..., L_f^(r-1) h, its relative degree r, its row L_G L_f^(r-1) h of the
    decoupling matrix, its drift L_f^r h and its row L_D L_f^(r-1) h; ``early`` the disturbances that enter
    an earlier derivative (output, derivative, L_D L_f^(k-1) h)."""

    chains: list[list[sp.Expr]] = field(default_factory=list)
    degrees: list[int] = field(default_factory=list)
    rows: list[sp.Matrix] = field(default_factory=list)
    drift: list[sp.Expr] = field(default_factory=list)
    erows: list[sp.Matrix] = field(default_factory=list)
    early: list[tuple[int, int, sp.Expr]] = field(default_factory=list)


def _lie_chains(plant: Any, outputs: tuple[sp.Expr, ...], text: tuple[str, ...], aff: _Affine) -> _Chains:
    """The Lie derivatives of every output up to its relative degree; refused where it has none within n."""
    n, x = plant.n, list(plant.x)
    out = _Chains()
    for i, h in enumerate(outputs):
        phi, chain = h, []
        for k in range(n + 1):
            if k == n:
                raise SpecError(
                    f"plant.output[{i}]: {text[i]!r} has no relative degree: the input does not appear in its first "
                    f"{n} derivatives (L_G L_f^k h = 0 for k < {n}); it cannot be controlled by u"
                )
            chain.append(phi)
            grad = _grad(phi, x)
            if grad.has(sp.DiracDelta, sp.Subs, sp.Derivative):
                raise SpecError(
                    f"plant.output[{i}]: the derivative {k} of {text[i]!r} is not defined everywhere "
                    f"(found {_short(grad)}); write smooth dynamics and outputs"
                )
            lg = (grad * aff.G).applyfunc(sp.expand)
            ld = (grad * aff.D).applyfunc(sp.expand)
            lf = sp.expand((grad * aff.f0)[0])
            if any(not _zero(e) for e in lg):
                out.degrees.append(k + 1)
                out.rows.append(lg)
                out.drift.append(lf)
                out.erows.append(ld)
                break
            if any(not _zero(e) for e in ld):
                out.early.append((i, k + 1, ld))
            phi = lf
        out.chains.append(chain)
    return out


def _check_degrees(plant: Any, text: tuple[str, ...], ch: _Chains, A: sp.Matrix) -> None:
    """Refuse relative degrees that do not add up to n (the zero dynamics named) and a decoupling matrix A that
    is singular for every x."""
    n, m = plant.n, plant.m
    degrees = ch.degrees
    r = sum(degrees)
    T_flat = [e for c in ch.chains for e in c]
    if r < n:
        zd = _zero_dynamics(plant, T_flat, ch.drift, A, degrees)
        degs = ", ".join(f"{text[i]!r}: {degrees[i]}" for i in range(m))
        raise SpecError(
            f"plant.output: relative degree {r} ({degs}) is less than n = {n}: the design of (1)-(2) would control "
            f"{r} coordinates and leave zero dynamics of dimension {n - r}, {zd}"
        )
    if r > n:  # only where the decoupling matrix is singular (the z are then dependent)
        raise SpecError(
            f"plant.output: the relative degrees {degrees} add up to {r} > n = {n}: the coordinates are dependent "
            f"(the decoupling matrix [L_G L_f^(r_i-1) h_i] = {_short(A)} is singular)"
        )
    if _zero(A.det()):
        raise SpecError(
            f"plant.output: the decoupling matrix [L_G L_f^(r_i-1) h_i] = {_short(A)} is singular for every x "
            "(det = 0): the outputs cannot be steered independently"
        )


def _z_dynamics(plant: Any, ch: _Chains, order: list[tuple[int, int]], zs: list[sp.Symbol],
                to_z: dict[Any, sp.Expr]) -> list[sp.Expr]:  # fmt: skip
    """The z-plant's ODEs: the chains' shifts (form (1)), and L_f^r_i h_i + A_i u + w_i at x = T^-1(z) (form (2))."""
    u, w, m, degrees = list(plant.u), list(plant.w), plant.m, ch.degrees
    pos = {ij: k for k, ij in enumerate(order)}
    dyn: list[sp.Expr] = []
    for i, j in order:
        if j < degrees[i] - 1:
            dyn.append(zs[pos[(i, j + 1)]])
        else:
            a = ch.rows[i].xreplace(to_z).applyfunc(sp.expand)
            e = sp.expand(ch.drift[i].xreplace(to_z))
            dyn.append(sp.expand(e) + sum((a[q] * u[q] for q in range(m)), sp.S.Zero) + w[i])
    return dyn


def normal_form(plant: Any, raw_output: Any, x0s: list[tuple[float, ...]]) -> tuple[NormalForm, tuple[Any, ...]]:
    """The normal form of ``plant`` for ``plant.output`` and the z-plant's fields (those of
    :class:`smcgen.model.spec.Plant`, which builds it: this module does not import the spec's, no import circle).

    ``x0s`` are the scenarios' initial states as far as they could be read: the branch of T^-1 is the
    one that maps T(x0) back to x0 (checked for every scenario once they are validated, :func:`check_x0`).
    """
    outputs, text = parse_outputs(raw_output, plant)
    n, m = plant.n, plant.m
    x = list(plant.x)
    ch = _lie_chains(plant, outputs, text, _affine(plant))
    degrees = ch.degrees
    A = sp.Matrix.vstack(*ch.rows)
    _check_degrees(plant, text, ch, A)
    names = _z_names(plant, text, tuple(degrees))
    # regular-form order: x1 = every chain but its last coordinate, x2 = the last coordinates
    order = [(i, j) for i in range(m) for j in range(degrees[i] - 1)] + [(i, degrees[i] - 1) for i in range(m)]
    zn = [names[i][j] for i, j in order]
    T = [ch.chains[i][j] for i, j in order]
    zeta = [sp.Dummy(f"zeta{k}", real=True) for k in range(n)]
    inverse = _inverse(plant, T, zeta, x0s)
    zs = [sp.Symbol(s, real=True) for s in zn]
    back = dict(zip(zeta, zs, strict=True))
    to_z = {x[j]: inverse[j].xreplace(back) for j in range(n)}
    dyn = _z_dynamics(plant, ch, order, zs, to_z)
    zplant = (
        tuple(zn),
        tuple(plant.inputs),
        tuple(plant.disturbances),
        dict(plant.parameters),
        tuple(dyn),
        tuple(sp.sstr(e) for e in dyn),
    )
    nf = NormalForm(
        physical=plant,
        outputs=outputs,
        output_text=text,
        degrees=tuple(degrees),
        names=tuple(zn),
        T=tuple(T),
        inverse=tuple(inverse[j].xreplace(back) for j in range(n)),
        decoupling=A,
        drift=tuple(ch.drift),
        disturbance_gain=sp.Matrix.vstack(*ch.erows),
        early=tuple(ch.early),
    )
    return nf, zplant


def _inverse(plant: Any, T: list[sp.Expr], zeta: list[sp.Dummy], x0s: list[tuple[float, ...]]) -> list[sp.Expr]:
    """x = T^-1(zeta) by SymPy's solve; of several branches the one that maps T(x0) back to x0."""
    x = list(plant.x)
    eqs = [zeta[k] - T[k] for k in range(len(T))]
    try:
        sols = sp.solve(eqs, x, dict=True, check=False, simplify=False)  # checked below: T^-1(T(x0)) = x0
    except (NotImplementedError, ValueError) as exc:
        raise SpecError(
            f"plant.output: SymPy cannot invert the map z = T(x) = {_short(T)} ({type(exc).__name__}); "
            "write the plant so that the states follow from the outputs and their derivatives"
        ) from None
    sols = [s for s in sols if all(v in s for v in x)]
    if not sols:
        raise SpecError(
            f"plant.output: SymPy finds no inverse of the map z = T(x) = {_short(T)}; write the plant so that the "
            "states follow from the outputs and their derivatives"
        )
    for sol in sols:
        inv = [sp.sympify(sol[v]) for v in x]
        if not x0s or all(_roundtrip(plant, T, zeta, inv, x0) < 1e-9 for x0 in x0s):
            return inv
    raise SpecError(
        f"plant.output: no branch of the inverse of z = T(x) = {_short(T)} maps T(x0) back to the scenarios' x0 "
        f"(SymPy finds {len(sols)}: {_short([list(s.values()) for s in sols])})"
    )


def _roundtrip(plant: Any, T: list[sp.Expr], zeta: list[sp.Dummy], inv: list[sp.Expr], x0: tuple[float, ...]) -> float:
    """|T^-1(T(x0)) - x0| relative, with the plant's parameter values (inf where it cannot be evaluated)."""
    vals = plant.parameter_values
    x = list(plant.x)
    at = {**vals, **{x[j]: sp.Float(x0[j], 17) for j in range(len(x))}}
    try:
        z0 = [sp.N(e.xreplace(at), 17) for e in T]
        back = [complex(sp.N(e.xreplace(vals).xreplace(dict(zip(zeta, z0, strict=True))), 17)) for e in inv]
    except (TypeError, ValueError):
        return math.inf
    err = max((abs(b - x0[j]) / (1.0 + abs(x0[j])) for j, b in enumerate(back)), default=0.0)
    return err if math.isfinite(err) else math.inf


def design_x0(spec: Any, x0: Any) -> tuple[float, ...]:
    """The design coordinates of a physical state: z = T(x0) with the spec's parameter values (x0 itself
    without ``plant.output``)."""
    nf = getattr(spec, "normal", None)
    if nf is None:
        return tuple(float(v) for v in x0)
    pl = nf.physical
    at = {**pl.parameter_values, **{s: sp.Float(float(v), 17) for s, v in zip(pl.x, x0, strict=True)}}
    return tuple(float(sp.N(e.xreplace(at), 17)) for e in nf.T)


def check_x0(spec_plant: Any, nf: NormalForm, scenarios: dict[str, Any]) -> None:
    """Every scenario's x0 maps back onto itself through T^-1(T(x0)) (the branch of the inverse)."""
    zeta = list(nf.z)
    for name, sc in scenarios.items():
        err = _roundtrip(nf.physical, list(nf.T), zeta, list(nf.inverse), sc.x0)
        if not err < 1e-9:
            raise SpecError(
                f"scenario.{name}.x0: the inverse x = T^-1(z) of plant.output's coordinates does not map "
                f"T(x0) back to x0 (relative error {err:.3g}): the map is not invertible there"
            )


def scenario_x0s(raw: Any, n: int) -> list[tuple[float, ...]]:
    """The scenarios' x0 as far as they read as n finite numbers (they are validated later, one by one)."""
    out: list[tuple[float, ...]] = []
    if not isinstance(raw, dict):
        return out
    for sc in raw.values():
        x0 = sc.get("x0") if isinstance(sc, dict) else None
        if (
            isinstance(x0, list)
            and len(x0) == n
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in x0)
        ):
            out.append(tuple(float(v) for v in x0))
    return out


def refuse_reference(raw: Any) -> None:
    """A reference (CONTRACT.md 5.2) is a state trajectory of form (1)-(2): not supported with plant.output."""
    for name, sc in (raw if isinstance(raw, dict) else {}).items():
        if isinstance(sc, dict) and "reference" in sc:
            raise SpecError(
                f"scenario.{name}.reference: a reference is not supported with plant.output (the reference of "
                "CONTRACT.md 5.2 is a state trajectory of form (1)-(2)); remove one of them"
            )


def check_scenarios(nf: NormalForm, scenarios: dict[str, Any]) -> dict[str, Any]:
    """The scenarios with x0 in z (for the checks of the design coordinates, e.g. B(z0) nonsingular), after
    refusing an x0 at which T^-1(T(x0)) != x0."""
    import dataclasses

    check_x0(nf.physical, nf, scenarios)

    class _S:
        normal = nf

    return {k: dataclasses.replace(sc, x0=design_x0(_S, sc.x0)) for k, sc in scenarios.items()}
