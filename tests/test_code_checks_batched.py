"""The code checks' batched evaluation equals the point-by-point one bit for bit (smcgen.verify.artifacts).

The trajectory samples of the ``code.*`` / ``emitted.*`` checks evaluate the independent reference (SymPy's
lambdify on NumPy) at every sample of a trajectory at once, and the functions under test through CasADi's
``map``.  These tests hold the batched evaluation to the point-by-point one it replaced, compared by the
floats' bytes, on the paper design (every law, tracking off and on where the design has it, the RK4 of the
spec's text), and pin the two NumPy behaviours the batched printer works around.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from smcgen.verify.artifacts import _SpecRK4
from smcgen.verify.base import lambdify
from smcgen.verify.independent import _NUMPY, _NUMPY_MANY, _Independent, _power, _vector_printer, independent


class _PointByPoint(_Independent):
    """The independent evaluation as it was before the batched one: NumPy's own printer, called with NumPy
    scalars one point at a time (the reference the batched and the new point evaluation are held to)."""

    def _lam(self, key, args, exprs, *, arrays=False):
        return lambdify(args, exprs, modules=_NUMPY, cse=True)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.ascontiguousarray(a, float), np.ascontiguousarray(b, float)
    return a.shape == b.shape and bool(np.all(a.view(np.int64) == b.view(np.int64)))


@pytest.mark.parametrize("e", [2, 2.0, -1, -1.0, 0.5, 3, 5 / 7, -2])
def test_power_of_an_array_is_pow_of_each_scalar(e):
    """``_power`` on an array gives what ``np.float64 ** e`` (C's pow) gives for each element, where NumPy's
    array ``**`` may take its shortcuts (x*x for 2, 1/x for -1, sqrt for 0.5)."""
    x = np.abs(np.random.default_rng(3).standard_normal(20000)) * 3 + 1e-3
    want = np.array([np.float64(v) ** e for v in x])
    assert _same_bits(_power(x, e), want)
    assert _same_bits(np.array([_power(v, e) for v in x]), want)  # NumPy scalars (a 0-d array's power squares)
    assert _same_bits(np.array([_power(np.array([v]), e)[0] for v in x[:3000]]), want[:3000])  # one point


def test_vector_printer_mixes_arrays_and_scalars():
    """Min, Max, And, Or and Piecewise with one argument an array and another a number (NumPy's
    ``logical_and.reduce((array, True))`` cannot), each element as the point-by-point function gives it."""
    x, y = sp.symbols("x y", real=True)
    exprs = [
        sp.Min(sp.Max(x / y, -1), 1) * x**2,
        sp.Piecewise((x, (x > 0) & (y > 0)), (y**-1, (x < -1) | (y < 0)), (0.5, True)),
        sp.sign(x) * sp.Heaviside(y) + sp.sqrt(y**2 + 1),
        sp.Integer(3),  # a constant: repeated over the points
    ]
    many = lambdify([x, y], exprs, modules=_NUMPY_MANY, cse=True, printer=_vector_printer())
    one = lambdify([x, y], exprs, modules=[*_NUMPY_MANY[:1], "numpy"], cse=True)
    rng = np.random.default_rng(5)
    X, Y = rng.standard_normal(20000) * 2, rng.standard_normal(20000) * 2  # x*x and pow differ ~1 in 1000
    got = [np.broadcast_to(np.asarray(v, float), X.shape) for v in many(X, Y)]
    want = np.array([[float(v) for v in one(np.float64(a), np.float64(b))] for a, b in zip(X, Y, strict=True)])
    assert _same_bits(np.stack(got, axis=1), want)


def _points(rng: np.random.Generator, S: int, n: int, state: list) -> tuple[np.ndarray, np.ndarray]:
    from smcgen.verify.artifacts import state_point

    Y = rng.standard_normal((S, n)) * 0.5
    XC = np.stack([state_point(rng, state, j) for j in range(S)])
    return Y, XC


def test_the_laws_at_many_points_equal_them_point_by_point(paper_design):
    """Every law of the paper design: ``law_many``'s rows and ``law``'s result at each point are the point-by-point
    evaluation's with NumPy's own printer, every switching code of p (sgn, sat, tanh, implicit), bit for bit."""
    d = paper_design
    ref, old = independent(d), _PointByPoint(d)
    rng = np.random.default_rng(11)
    from smcgen.verify.artifacts import memory_artifacts

    art = memory_artifacts(d)
    offsets = {e.name: e.offset for e in art.manifest.parameters}
    assert len(d.laws) >= 4
    for law in d.laws:  # the laws' functions (barrier is adaptive's, tracking none in this spec)
        state = list(d.laws[law]["state"])
        was, one, many = old.law(law, False), ref.law(law, False), ref.law_many(law, False)
        p = art.parameter_vector(force=True)
        for code in (0, 1, 2, 3):
            pc = np.array(p, float)
            pc[offsets["switching"]] = float(code)
            pc[offsets["boundary_layer"]] = 0.3
            Y, XC = _points(rng, 33, d.n, state)
            want = np.stack([was(Y[j], XC[j], pc, 1e-3) for j in range(len(Y))])
            assert _same_bits(many(Y, XC, pc, 1e-3), want), (law, code)
            assert _same_bits(np.stack([one(Y[j], XC[j], pc, 1e-3) for j in range(len(Y))]), want), (law, code)


def test_the_rk4_of_the_spec_at_many_samples_equals_it_sample_by_sample(paper_design):
    """The RK4 of the spec's ODE text (K = 1 and 3 sub-steps, every scenario's w(t)) from many samples at once."""
    d = paper_design
    ref, old = independent(d), _PointByPoint(d)
    from smcgen.verify.artifacts import memory_artifacts

    p = memory_artifacts(d).parameter_vector(force=True)
    rng = np.random.default_rng(13)
    for scen in d.spec.scenarios:
        for K in (1, 3):
            rk4 = _SpecRK4(old.rhs(), old.disturbance(scen), 1e-3, K, ref.rhs_many(), ref.disturbance_many(scen))
            ks = np.sort(rng.choice(20000, 29, replace=False))
            X = rng.standard_normal((29, d.n))
            U = rng.standard_normal((29, d.m)) * 5
            want = np.stack([rk4(X[j], U[j], p, int(k)) for j, k in enumerate(ks)])
            got = rk4.many(np.ascontiguousarray(X.T), np.ascontiguousarray(U.T), p, ks).T
            assert _same_bits(got, want), (scen, K)


def test_lambdified_functions_are_shared_by_what_they_are_made_of():
    """``lambdify`` of equal expressions in fresh Dummies (two derivations of one plant structure) is one
    function; a Float printed at another precision, other modules or no CSE make another."""
    from smcgen.verify import base

    def make(prec: int = 15, modules=None, cse: bool = True):
        x, y = sp.Dummy("x", real=True), sp.Dummy("y", real=True)  # a design's symbols: fresh every derivation
        e = [sp.sin(x) * y**2 + sp.Float(0.30000000000000004, prec) * x, sp.exp(-(x**2))]
        return lambdify([x, y], e, modules=_NUMPY if modules is None else modules, cse=cse)

    first = make()
    assert make() is first  # other Dummies, the same renamed expressions
    assert make(prec=17) is not first  # 0.300000000000000 and 0.30000000000000004 are printed apart
    assert make(prec=17)(1.0, 0.0)[0] == 0.30000000000000004 and first(1.0, 0.0)[0] == 0.3
    assert make(modules="numpy") is not first
    assert make(cse=False) is not first
    assert len(base._LAMBDIFIED) <= base._LAMBDIFIED_MAX


def _paper_roll_inputs(art, law: str, scenario: str):
    from smcgen.engines.simulator import _disturbance_grid
    from smcgen.engines.steps import initial_state, structure_of
    from smcgen.verify.artifacts import _Inputs

    st = structure_of(art, law, 1, limits=False, freeze=False, track=False)
    rv = art.resolve(law, scenario, force=True)
    N, dt = rv.scenario.steps, rv.scenario.dt
    W = np.asarray(_disturbance_grid(art, art.scenario(scenario), N, dt, 1.0, 1.0, 1))
    x0, xc0 = np.asarray(rv.scenario.x0, float), initial_state(st, rv.xc0, 1)
    return st, (x0, xc0), _Inputs(p=rv.p, W=W, dt=dt, REF=None, lim=None)


def test_the_c_roll_of_a_step_is_casadis_roll_bit_for_bit(paper_artifacts):
    """verify's trajectories rolled by the compiled step in a C loop (engines.native.StepRoller) equal CasADi's
    mapaccum of the VM step over the whole paper horizon, every law of the spec."""
    from smcgen.engines.native import StepRoller
    from smcgen.verify.artifacts import _trajectory

    art = paper_artifacts
    man = art.manifest
    for law in man["laws"]:
        st, (x0, xc0), inp = _paper_roll_inputs(art, law, "abrupt")
        name = man["laws"][st.function]["step"]
        vm = man.deserialize(name)
        assert StepRoller.fits(vm)
        X, XC = StepRoller(art.library, name, vm).roll(x0, xc0, inp.p, inp.W, inp.dt)
        Xv, XCv = _trajectory(vm, x0, xc0, inp)
        assert len(Xv) == inp.W.shape[0] + 1
        assert _same_bits(X, Xv) and _same_bits(XC, XCv), law


def test_a_c_roll_that_is_not_the_subjects_trajectory_is_rolled_again(paper_artifacts, paper_design, monkeypatch):
    """The subject's step is evaluated at the C roll's samples; the row after one of them off by one bit and
    the C roll is not used (CasADi rolls the trajectory)."""
    from smcgen.engines import native
    from smcgen.verify import artifacts as A

    art = paper_artifacts
    st, start, inp = _paper_roll_inputs(art, "adaptive", "nominal")
    step = art.manifest.deserialize(art.manifest["laws"][st.function]["step"])
    sub = A._Subject(A.memory_artifacts(paper_design), "vm", True)
    run = A._Run(paper_design, independent(paper_design), sub, {}, None, roll_with=art.library)
    assert A._rolled(run, st, step, start, inp) is not None
    k = A._samples(inp.W.shape[0], inp.W.shape[0])[20]
    real = native.StepRoller.roll

    def off(self, *args):
        X, XC = real(self, *args)
        X[k + 1, 0] = np.nextafter(X[k + 1, 0], np.inf)
        return X, XC

    monkeypatch.setattr(native.StepRoller, "roll", off)
    assert A._rolled(run, st, step, start, inp) is None
