"""CONTRACT.md 5.11: the implicit multiplier of every law satisfies its one-step inclusion (docs/laws.md, (I1)-(I7)).

Whatever the spec's own switching, every artifact set carries switching code 3, so this check
always runs: each law's expressions are evaluated (SymPy's ``lambdify``, the parameter vector with
switching = 3) at random measurements and controller states, with sigma placed on both sides of
the layer dt K and the sample time at dt and 10 dt of the first scenario.  At each point the
nominal (w = 0) one-step prediction is formed *here*, from the spec's ODE text along the law's u and
the targets of :mod:`smcgen.verify.base` (s of (4), sigma of (12)), not from the law module:

* proposed laws (13), (21)-(24), (29): sigma' = s' + omega sig(s)^(a/b) along the ODEs; the
  multiplier is lam = -sigma' / K with K = vhat + mu (the logged vhat), the prediction
  sigma+ = sigma + dt sigma'.  Needed: |lam| <= 1; lam = sigma+/|sigma+| where sigma+ != 0 (I1).
* the method of [1]: sigma_r' = zeta' + (e/beta)|zeta'|^(e-1) zeta'' per channel, lam_i =
  -sigma_r,i' / ((e/beta)|zeta'_i|^(e-1) K): the inclusion channel by channel (I4).
* super-twisting (5.1): lam = (z - z+) / (dt k2), s+ = s + dt s' along the ODEs; needed
  lam in Sgn(s+) per channel and s' = -k1 sig(s+)^(1/2) + z+ (I5).

A multiplier that misses the inclusion (a wrong layer, the explicit sgn, a sign) fails: sigma+ is
then not 0 where |lam| < 1, or lam is not the sign of sigma+ where it is not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import sympy as sp

from ..derivation.design import Design
from ..laws import REGISTRY, LogLayout
from .base import SEED, Check, check, lambdify, memo, numeric_values, targets
from .reaching import _sdot

#: sigma+ counts as 0 below ZERO_TOL (1 + |sigma|) (the cancellation sigma - dt K lam of doubles)
ZERO_TOL = 1e-9
#: |lam| <= 1 + TOL and |lam - sigma+/|sigma+|| <= TOL
TOL = 1e-7
#: points where cond_1(B(y)) exceeds this are skipped (counted in the detail)
COND_MAX = 1e8
N_POINTS = 40


def _spow(z: np.ndarray, e: float) -> np.ndarray:
    return cast(np.ndarray, np.sign(z) * np.abs(z) ** e)


def _inclusion(lam: np.ndarray, nxt: np.ndarray, scale: float, ball: bool) -> tuple[float, bool]:
    """The worst violation of lam in Sgn(nxt) (unit ball, or channel by channel), and whether nxt = 0 somewhere."""
    groups = [np.arange(lam.size)] if ball else [np.array([i]) for i in range(lam.size)]
    worst, zero = 0.0, False
    for g in groups:
        lg, ng = lam[g], nxt[g]
        over = max(float(np.linalg.norm(lg)) - 1.0, 0.0)
        nn = float(np.linalg.norm(ng))
        if nn <= ZERO_TOL * (1.0 + scale):
            zero = True
            worst = max(worst, over)
        else:
            worst = max(worst, over, float(np.max(np.abs(lg - ng / nn))))
    return worst, zero


@dataclass(frozen=True)
class _Setup:
    """What every point shares: the design's numbers ``vals`` and p (switching = 3), the spec's ODEs (``rhs``
    lambdified, the constant blocks A11, A12 at the parameters' values), s of (4) and s' along the ODEs
    lambdified, and the partition r = n - m."""

    d: Design
    vals: dict[Any, Any]
    p: np.ndarray
    rhs: Callable[..., np.ndarray]
    A11: np.ndarray
    A12: np.ndarray
    sdot_fn: Callable[..., Any]
    s_fn: Callable[..., Any]
    r: int

    @property
    def m(self) -> int:
        return self.d.spec.plant.m

    def value(self, name: str) -> float:
        """The design's number of the controller symbol ``name`` (mu, omega)."""
        return float(self.vals[self.d.sym[name]])


@dataclass(frozen=True)
class _Law:
    """One law with an implicit multiplier: its registry entry, the inclusion it declares (laws.base.IMPLICIT:
    never its name), its table, its independent evaluation and its state's names."""

    name: str
    owner: Any
    kind: str
    table: Any
    fn: Callable[..., np.ndarray]
    state: list[str]


@dataclass(frozen=True)
class _Draw:
    """A sampled point: y, the controller state xc (placed by :func:`_place`), s(y) and dt."""

    y: np.ndarray
    xc: np.ndarray
    s: np.ndarray
    dt: float


@dataclass(frozen=True)
class _Point(_Draw):
    """A point evaluated: the law's outputs there and s' along its u (w = 0)."""

    out: np.ndarray
    sdot: np.ndarray


_Outcome = tuple[float, bool, np.ndarray, np.ndarray]  # the violation, sigma+ = 0, lam, sigma+


def _setup(d: Design) -> _Setup:
    from .independent import independent

    pl = d.spec.plant
    r = pl.n - pl.m
    ref = independent(d)
    vals = numeric_values(d)
    p = np.array([float(vals[s]) if vals.get(s) is not None else 0.0 for s in ref.params])
    p[ref.params.index(d.sym["switching"])] = 3.0  # the implicit branch, whatever the spec's switching
    theta = {s: float(vals[s]) for s in pl.theta}
    dyn = sp.Matrix(list(pl.dynamics)).xreplace(theta)
    A11 = np.array(dyn[:r, :].jacobian(sp.Matrix(pl.x[:r])), float)
    A12 = np.array(dyn[:r, :].jacobian(sp.Matrix(pl.x[r:])), float)
    rhs = ref.rhs()
    T = targets(d)
    sdot_fn = memo(
        d,
        "implicit_sdot",
        lambda: lambdify([*pl.x, *pl.u, *pl.w, *ref.params], list(_sdot(d)), modules="numpy"),
    )
    s_fn = memo(d, "implicit_s", lambda: lambdify([*pl.x, *ref.params], list(T.s), modules="numpy"))
    return _Setup(d, vals, p, rhs, A11, A12, sdot_fn, s_fn, r)


def _place(su: _Setup, law: _Law, rng: np.random.Generator, pt: _Draw) -> None:
    """Place the law's state so that both cases of its inclusion are reached (none for [1]'s channels)."""
    m, y, xc, s, dt = su.m, pt.y, pt.xc, pt.s, pt.dt
    lay = LogLayout(m)
    if law.kind == "ball":
        # place sigma = s + omega I at |sigma| / (dt K) log-uniform in [1e-2, 1e2]: both cases of (I3)
        out = law.fn(y, xc, su.p, dt)
        K = out[lay.vhat] + su.value("mu")
        target = rng.standard_normal(m)
        target *= dt * K * np.exp(rng.uniform(np.log(1e-2), np.log(1e2))) / np.linalg.norm(target)
        xc[:m] = (target - s) / su.value("omega")
    elif law.kind == "twisting":
        # place p = s + dt z at |p| / (dt^2 k2) log-uniform in [1e-2, 1e2]: both cases of (I6)
        if "alpha1" in law.state:  # adapted gains: positive (alpha > 0 by 5.7)
            xc[m : 2 * m] = np.abs(xc[m : 2 * m]) + 0.1
        _, k2v = law.owner.implicit_gains(law.table, xc, m)
        target = rng.standard_normal(m)
        scale_p = dt**2 * k2v * np.exp(rng.uniform(np.log(1e-2), np.log(1e2), size=m))
        xc[:m] = (np.sign(target) * scale_p - s) / dt


def _ill_conditioned(su: _Setup, y: np.ndarray) -> bool:
    """B(y) from the spec's ODEs (affine in u): where it is ill-conditioned (5.4: u is NaN below rcond 1e-12)
    the prediction formed here loses its digits, so the point says nothing about the multiplier."""
    m, r, w0 = su.m, su.r, np.zeros(su.m)
    base = su.rhs(y, np.zeros(m), w0, su.p)[r:]
    By = np.column_stack([su.rhs(y, np.eye(m)[j], w0, su.p)[r:] - base for j in range(m)])
    return bool(not np.all(np.isfinite(By)) or np.linalg.cond(By, 1) > COND_MAX)


def _ball(su: _Setup, law: _Law, pt: _Point) -> _Outcome:
    """The proposed laws: lam = -sigma'/K, sigma+ = sigma + dt sigma' (I1)-(I3)."""
    lay = LogLayout(su.m)
    a, b = su.d.spec.controller.exponent  # type: ignore[misc]
    sig = pt.out[lay.sigma]
    K = pt.out[lay.vhat] + su.value("mu")
    sigdot = pt.sdot + su.value("omega") * _spow(pt.s, a / b)
    lam, nxt = -sigdot / K, sig + pt.dt * sigdot
    err, zero = _inclusion(lam, nxt, float(np.linalg.norm(sig)), ball=True)
    return err, zero, lam, nxt


def _channels(su: _Setup, law: _Law, pt: _Point) -> _Outcome:
    """The method of [1]: the inclusion channel by channel (I4)."""
    lay, r = LogLayout(su.m), su.r
    rt = law.table
    assert rt is not None
    sig = pt.out[lay.sigma]
    e = rt.exponent[0] / rt.exponent[1]
    G = np.array(rt.G.tolist(), float)
    xdot = su.rhs(pt.y, pt.out[lay.u], np.zeros(su.m), su.p)
    zd = G @ xdot[:r]
    zdd = G @ (su.A11 @ xdot[:r] + su.A12 @ xdot[r:])
    gain = e / float(rt.beta) * np.abs(zd) ** (e - 1) * (pt.out[lay.vhat] + float(rt.eta))
    sigdot = zd + e / float(rt.beta) * np.abs(zd) ** (e - 1) * zdd
    lam = np.where(gain > 0, -sigdot / np.where(gain > 0, gain, 1.0), np.sign(sig))
    nxt = sig + pt.dt * sigdot
    err, zero = _inclusion(lam, nxt, float(np.linalg.norm(sig)), ball=False)
    return err, zero, lam, nxt


def _twisting(su: _Setup, law: _Law, pt: _Point) -> _Outcome:
    """The implicit super-twisting step, with the law's gains at xc (I5)-(I6)."""
    m, lay = su.m, LogLayout(su.m)
    s, sdot = pt.s, pt.sdot
    k1, k2 = law.owner.implicit_gains(law.table, pt.xc, m)
    z, z_next = pt.xc[:m], pt.out[lay.base : lay.base + m]
    lam, nxt = (z - z_next) / (pt.dt * k2), s + pt.dt * sdot
    err, zero = _inclusion(lam, nxt, float(np.linalg.norm(s)), ball=False)
    # s+ where it is 0 up to rounding taken as 0 (the square root would magnify the rounding)
    landed = np.where(np.abs(nxt) <= ZERO_TOL * (1.0 + np.abs(s)), 0.0, nxt)
    consistent = float(np.max(np.abs(sdot - (-k1 * _spow(landed, 0.5) + z_next))))
    err = max(err, consistent / (1.0 + float(np.max(np.abs(sdot)))))
    return err, zero, lam, nxt


#: the evaluation of each inclusion a law declares (laws.base.IMPLICIT)
_INCLUSIONS: dict[str, Callable[[_Setup, _Law, _Point], _Outcome]] = {"ball": _ball, "channels": _channels}


def _laws(d: Design) -> list[_Law]:
    """The design's laws with an implicit multiplier, in the design's order."""
    from .independent import independent

    c, ref = d.spec.controller, independent(d)
    out = []
    for law, ex in d.laws.items():
        owner = REGISTRY[law]
        kind = owner.implicit  # the inclusion the law declares (laws.base.IMPLICIT): never its name
        if kind is None:
            continue
        table = c.tables.get(owner.table) if owner.table is not None else None
        out.append(_Law(law, owner, kind, table, ref.law(law, False), [str(s) for s in ex["state"]]))
    return out


@check
def implicit_inclusion_5_11(d: Design) -> Check:
    """5.11: the implicit multiplier (switching code 3) solves lam in Sgn(sigma+) at sampled states, every law."""
    from .artifacts import state_point

    eq = "CONTRACT 5.11, (I1)-(I7)"
    su = _setup(d)
    n, m = d.spec.plant.n, d.spec.plant.m
    sc = d.spec.scenario()
    x0 = np.asarray(sc.x0, float)
    scale = max(float(np.abs(x0).max(initial=0.0)), 0.1)
    rng = np.random.default_rng(SEED + 511)
    lay = LogLayout(m)  # the reference law's vector: the log's fields, then state_next
    worst, where = 0.0, ""
    inside = outside = skipped = 0
    for law in _laws(d):
        for j in range(N_POINTS):
            dt = float(sc.dt) * (1.0, 10.0)[j % 2]
            y = rng.standard_normal(n) * scale * (0.05, 0.5, 2.0)[j % 3]
            xc = state_point(rng, law.state, j, scale)
            s = np.array([float(v) for v in su.s_fn(*y, *su.p)])
            _place(su, law, rng, _Draw(y, xc, s, dt))
            if _ill_conditioned(su, y):
                skipped += 1
                continue
            out = law.fn(y, xc, su.p, dt)
            sdot = np.array([float(v) for v in su.sdot_fn(*y, *out[lay.u], *np.zeros(m), *su.p)])
            pt = _Point(y, xc, s, dt, out, sdot)
            err, zero, lam, nxt = _INCLUSIONS.get(law.kind, _twisting)(su, law, pt)
            inside += zero
            outside += not zero
            if not np.isfinite(err):
                err = np.inf
            if err > worst:
                at = f"law {law.name} at y = {np.array2string(y, precision=4)}, dt = {dt:g}"
                worst, where = (
                    err,
                    f"{at}: lam = {np.array2string(lam, precision=10)}, sigma+ = " + np.array2string(nxt, precision=10),
                )
    placed = any(REGISTRY[law].implicit in ("ball", "twisting") for law in d.laws)  # [1]'s is not placed
    ok = worst <= TOL and (not placed or (inside > 0 and outside > 0))
    if ok:
        detail = (
            f"{inside + outside} evaluations of the laws {', '.join(d.laws)} with switching code 3 "
            f"(dt = {float(sc.dt):g} "
            f"and 10 dt): the multiplier solves the implicit inclusion lam in Sgn(sigma+) of the nominal one-step "
            f"prediction (sigma+ from the spec's ODEs along u, w = 0): sigma+ = 0 with |lam| <= 1 at {inside} points, "
            f"lam = sigma+/|sigma+| at {outside}; worst violation {worst:.2g} (need <= {TOL:g})"
            + (f"; {skipped} points skipped where cond_1(B(y)) > {COND_MAX:g}" if skipped else "")
        )
    elif worst > TOL:
        detail = f"the implicit multiplier misses its inclusion by {worst:.3g}; {where}"
    else:
        detail = f"the samples did not reach both cases of the inclusion ({inside} with sigma+ = 0, {outside} without)"
    return Check("implicit_inclusion_5_11", eq, ok, detail, residual=worst, method="samples", kind="design")
