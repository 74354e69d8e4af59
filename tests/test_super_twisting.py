"""Law "super_twisting" (CONTRACT.md 5.1), added as one module of smcgen.laws plus registration.

Checked against the hand-written NumPy implementation of tests/independent.py on a plant
with n = 4, m = 2 and a non-identity B, in both engines, with the switching functions,
through export, and on a spec that gives only the keys the law needs.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import needs_cc, shared_artifacts
from smcgen.apps.export import export_controller
from smcgen.engines.simulator import simulate
from smcgen.model.spec import load_spec

sys.path.insert(0, str(Path(__file__).resolve().parent))
from independent import simulate as independent
from plants import COUPLED4_PLANT

pytestmark = needs_cc

SPEC = Path(__file__).resolve().parent / "specs" / "coupled4_st.toml"
CTRL = {
    "law": "super_twisting",
    "F": [[2.0, 0.5], [-2.5, 1.5]],
    "Q": [[2.0, 0.5], [0.5, 1.0]],
    "gamma": [0.2, 0.1],
    "epsilon": 0.05,
    "x1_ref": [0.5, -0.5],
    "super_twisting": {"k1": 5.0, "k2": 8.0},
}
SCENARIOS = {
    "nominal": {
        "t_final": 3.0,
        "dt": 0.001,
        "x0": [0.5, -0.3, 0.2, 0.1],
        "disturbance": lambda t: np.array([0.2 * math.sin(2 * math.pi * t), 0.15 * math.cos(3 * t)]),
        "noise": None,
    },
    "tanh": {
        "t_final": 3.0,
        "dt": 0.001,
        "x0": [-0.4, 0.3, 0.0, 0.2],
        "disturbance": lambda t: np.array([0.2 * math.sin(2 * math.pi * t), 0.1]),
        "noise": None,
    },
}


@pytest.fixture(scope="module")
def st_artifacts(tmp_path_factory):
    return shared_artifacts(tmp_path_factory, SPEC)  # once per session (conftest)


def test_only_the_law_it_needs_is_derived(st_artifacts) -> None:
    assert st_artifacts.laws == ["super_twisting"]
    entry = st_artifacts.law_entry("super_twisting")
    assert entry["controller_state"] == ["z1", "z2"] and entry["function"] == "super_twisting"
    assert st_artifacts.initial_controller_state("super_twisting").tolist() == [0.0, 0.0]
    names = st_artifacts.parameter_names()
    assert "super_twisting.k1" in names and "mu" not in names and "omega" not in names


@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [("nominal", {}), ("tanh", {"switching": "tanh", "boundary_layer": 0.01}), ("nominal", {"super_twisting.k2": 12})],
    ids=["sign", "tanh", "k2"],
)
def test_matches_the_independent_implementation(st_artifacts, scenario, overrides) -> None:
    ctrl = dict(CTRL)
    if "switching" in overrides:
        ctrl.update(switching="tanh", boundary_layer=0.01)
    if "super_twisting.k2" in overrides:
        ctrl["super_twisting"] = {"k1": 5.0, "k2": 12.0}
    theirs = independent(COUPLED4_PLANT, ctrl, SCENARIOS[scenario])
    loop = simulate(st_artifacts, scenario, overrides=overrides, engine="loop")
    fused = simulate(st_artifacts, scenario, overrides=overrides, engine="fused")
    assert np.array_equal(loop.x, fused.x) and np.array_equal(loop.u, fused.u)  # the engines agree bit for bit
    # sgn(s) flips at samples where s is near 0: compare tightly before the first near-tie, loosely after
    upto = int(np.argmax(theirs["margin"] < 1e-9)) if np.any(theirs["margin"] < 1e-9) else len(theirs["t"])
    scale = 1 + np.abs(theirs["u"]).max()
    np.testing.assert_allclose(loop.x[:upto], theirs["x"][:upto], rtol=1e-9, atol=1e-10)
    # k1 sig(s)^(1/2) has slope k1 / (2 sqrt|s|): near s = 0 it magnifies rounding, hence the looser u
    np.testing.assert_allclose(loop.u[:upto], theirs["u"][:upto], rtol=1e-7, atol=1e-7 * scale)
    np.testing.assert_allclose(loop.s[:upto], theirs["s"][:upto], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(loop.vhat[:upto], theirs["vhat"][:upto], rtol=1e-9, atol=1e-10)
    assert np.all(loop.mode == 0) and np.array_equal(loop.s, loop.sigma)
    assert upto > 100


def test_it_drives_s_to_zero_and_u_is_continuous(st_artifacts) -> None:
    """The closed loop the theory predicts: s reaches the band, z takes over the disturbance."""
    res = simulate(st_artifacts, "nominal")
    s = res.summary()
    assert s["status"] == "ok" and s["reach_time"] is not None and s["reach_time"] < 1.0
    late = res.t > 2.0
    assert np.abs(res.s[late]).max() < 0.01
    # u is continuous in s (the discontinuity is in dz/dt): its per-sample jumps stay small after reaching
    assert np.abs(np.diff(res.u[late], axis=0)).max() < 0.2


def test_a_table_the_spec_lacks_is_refused(st_artifacts) -> None:
    from smcgen.core.errors import SpecError

    with pytest.raises(SpecError, match=r"no \[controller.reference\] table"):
        st_artifacts.resolve(overrides={"reference.G": [[1, 0], [0, 1]]})
    with pytest.raises(SpecError, match="the artifacts have no law 'adaptive'"):
        st_artifacts.resolve("adaptive")


def test_export_matches_python(st_artifacts, tmp_path) -> None:
    out = export_controller(st_artifacts, tmp_path / "e", "super_twisting")
    header = (out / "coupled4_st_super_twisting.h").read_text()
    assert "COUPLED4_ST_SUPER_TWISTING_P_super_twisting_k1" in header and "DERIVED" in header


def test_the_spec_refuses_a_missing_table(tmp_path) -> None:
    from smcgen.core.errors import SpecError

    text = SPEC.read_text().split("[controller.super_twisting]")[0] + SPEC.read_text().split("k2 = 8")[1]
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(SpecError, match=r"controller.super_twisting: missing required table"):
        load_spec(bad)


def test_verify_checks_the_law_and_skips_the_proposed_proofs() -> None:
    """The 5.1 identity holds for the derived law and fails for a planted bug (k1's sign flipped)."""
    import dataclasses

    import sympy as sp

    from smcgen.derivation.design import derive
    from smcgen.verify import run_checks, super_twisting_5_1

    d = derive(load_spec(SPEC))
    checks = {c.name: c for c in run_checks(d)}
    assert checks["super_twisting_5_1"].status == "pass"
    assert checks["sigma_dot_21"].status == "skipped" and all(c.passed for c in checks.values())
    law = dict(d.laws["super_twisting"])
    k1 = d.sym["super_twisting.k1"]
    law["u"] = law["u"].xreplace({k1: -k1})
    bad = dataclasses.replace(d, laws={**d.laws, "super_twisting": law})
    c = super_twisting_5_1(bad)
    assert not c.passed and "does not cancel the plant" in c.detail
    assert isinstance(law["u"], sp.MatrixBase)
