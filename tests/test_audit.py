"""docs/paper_audit.md is current and complete; the open-loop analysis is right where the answer is known."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import sympy as sp

from conftest import PAPER_SPEC, ROOT, run_once
from smcgen.apps.paper import audit
from smcgen.apps.paper.chaos import lyapunov_spectrum, open_loop
from smcgen.model.spec import load_spec, parse_spec

REQUIRED = {
    "P",
    "assumption1",
    "mu_bound",
    "no_chattering",
    "eq32_m",
    "f_shape",
    "phi_vector",
    "c_and_ab",
    "tbar",
    "eq20",
    "noise",
    "eq9",
    "eq31",
    "eq28",
    "vpsb0",
    "fraktur",
    "kappa",
    "chaos",
}


@pytest.fixture(scope="module")
def items(tmp_path_factory):
    # built once per session (conftest.run_once): both xdist workers read the same items
    return run_once(tmp_path_factory, "paper_audit", lambda _folder: audit.build_audit(PAPER_SPEC))


_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def _comparable(text: str) -> tuple[list[str], list[float]]:
    """Text skeleton and numbers; the escape times of the chaotic transient (the lines about them
    and the last cell of the chaos table's rows) are left out, since those amplify last-bit
    differences of libm and SciPy between machines and installs (the audit says they are
    ill-conditioned: DOP853 at rtol 1e-8 gave 385.1 on one install and 325.1 on another)."""
    lines = [ln for ln in text.splitlines() if "escape" not in ln]
    lines = [ln.rsplit("|", 2)[0] if "DOP853 rtol=" in ln and ln.startswith("|") else ln for ln in lines]
    body = "\n".join(lines)
    return _NUMBER.sub("#", body).splitlines(), [float(x) for x in _NUMBER.findall(body)]


def test_committed_audit_is_current(items):
    committed = (ROOT / "docs" / "paper_audit.md").read_text()
    fresh = audit.render(items)
    if committed == fresh:
        return
    (sk_c, num_c), (sk_f, num_f) = _comparable(committed), _comparable(fresh)
    hint = f"docs/paper_audit.md differs from what the generator gives: run `{audit.MODULE}`"
    assert sk_c == sk_f, hint
    # rounding-level differences between machines are allowed, nothing more
    np.testing.assert_allclose(num_c, num_f, rtol=1e-6, atol=1e-12, err_msg=hint)


def test_audit_lists_every_required_item_with_evidence(items):
    keys = {it.key for it in items}
    assert REQUIRED <= keys, REQUIRED - keys
    for it in items:
        assert it.paper and it.tool and it.decision and it.evidence, it.key
        assert all(e.startswith(("smcgen ", "python -m smcgen", "grep ")) for e in it.evidence), it.evidence


def test_audit_numbers_are_computed(items):
    by = {it.key: it for it in items}
    # P: the exact solution of (3) and of the transposed equation, from SymPy
    assert "[[11/10, 1/10], [1/10, 3/25]]" in by["P"].tool
    assert "[[31/50, -1/2], [-1/2, 3/5]]" in by["P"].tool  # what MATLAB's lyap(A, I) gives
    # noise: std = sqrt(power / sample_time) of the spec's noise table
    nz = load_spec(PAPER_SPEC).scenarios["noise"].noise
    assert f"std = {math.sqrt(nz.power[0] / nz.sample_time):.4g}" in by["noise"].tool
    # chaos: the trace check is in the table
    assert "mean tr J" in by["chaos"].table


def test_item_command_and_unknown_item(capsys):
    assert audit.main(["--item", "fraktur"]) == 0
    assert "Gamma" in capsys.readouterr().out
    assert audit.main(["--item", "nope"]) == 2
    assert "unknown item" in capsys.readouterr().err


def test_check_mode_detects_a_stale_file(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(audit, "ITEMS", {"fraktur": audit.ITEMS["fraktur"]})
    out = tmp_path / "audit.md"
    assert audit.main(["--check", "-o", str(out)]) == 1
    assert audit.main(["-o", str(out)]) == 0
    assert audit.main(["--check", "-o", str(out)]) == 0
    out.write_text(out.read_text() + "edited by hand\n")
    assert audit.main(["--check", "-o", str(out)]) == 1


# --------------------------------------------------------------------------- the open-loop analysis


def test_benettin_on_a_linear_plant_gives_its_eigenvalues():
    """x'' = -2x - 3x': exponents -1 and -2 exactly, their sum the trace -3."""
    raw = {
        "name": "lin",
        "plant": {
            "states": ["x", "y"],
            "inputs": ["u"],
            "disturbances": ["w"],
            "dynamics": ["y", "-2*x - 3*y + u + w"],
        },
        "controller": {
            "law": "fixed",
            "F": [[1]],
            "Q": [[1]],
            "gamma": [0],
            "omega": 0.1,
            "exponent": [5, 3],
            "mu": 1,
            "v": 0,
            "epsilon": 0.1,
            "Gamma": 0,
            "va0": 0,
        },
        "scenario": {"nominal": {"t_final": 1.0, "dt": 0.01, "x0": [1.0, 0.5], "disturbance": ["0"]}},
    }
    r = open_loop(parse_spec(raw), t_final=200.0, dt=0.01, renorm_steps=10)
    assert r.escape_time is None
    np.testing.assert_allclose(np.sort(r.exponents)[::-1], [-1.0, -2.0], atol=0.01)
    assert abs(r.exponent_sum + 3.0) < 1e-7 and abs(r.divergence_mean + 3.0) < 1e-10  # RK4 error at dt = 0.01


def test_benettin_on_lorenz():
    """The Lorenz system (not in regular form, so through lyapunov_spectrum): lambda1 ~ 0.906, sum -(10 + 1 + 8/3)."""
    x, y, z = sp.symbols("x y z", real=True)
    rhs = sp.Matrix([10 * (y - x), x * (28 - z) - y, x * y - sp.Rational(8, 3) * z])
    r = lyapunov_spectrum(
        rhs, (x, y, z), [1.0, 1.0, 1.0], t_final=400.0, dt=0.005, box_radius=1e3, escape_radius=1e4, reference_rtols=()
    )
    lam = np.sort(r.exponents)[::-1]
    assert abs(lam[0] - 0.906) < 0.08 and abs(lam[1]) < 0.03
    assert abs(r.exponent_sum + 41 / 3) < 5e-5  # RK4 error with |lambda3| dt = 0.07
    assert abs(r.divergence_mean + 41 / 3) < 1e-9
    assert r.verdict().startswith("chaotic")


def test_paper_plant_forced_escapes_and_trace_matches():
    r = open_loop(load_spec(PAPER_SPEC), forced=True, t_final=60.0)
    times = [t for t in r.escape_times.values()]
    assert all(t is not None for t in times) and max(times) - min(times) < 0.02 * min(times)
    assert r.horizon < min(times) and r.largest > 0
    assert r.trace_gap < 1e-8 and abs(r.divergence_mean + 1) < 1e-12  # tr J = -1 for (34)
    assert "escapes to infinity" in r.verdict()


def test_the_quasi_sliding_band_is_not_quoted_as_covering_the_noise(items):
    """verify's band check is noise-free; where the audit quotes it, it says what it leaves out (no self-contradiction)."""
    by = {it.key: it for it in items}
    nz = load_spec(PAPER_SPEC).scenarios["noise"].noise
    for key in ("tbar", "dt"):
        tool = by[key].tool
        assert "quasi_sliding_band" in tool
        if "measurement noise" not in tool.split("quasi_sliding_band", 1)[1].split("Note:")[0]:
            assert "Note: that band is noise-free" in tool, key
            assert "noise: std(s) = " in tool and "the guard engages" in tool, key
    assert nz is not None
