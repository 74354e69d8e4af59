"""``smcgen analyze`` (issue 22, item 5): the sliding-mode poles, the linearised loop, the equivalent loop's Bode."""

from __future__ import annotations

import json

import numpy as np

from conftest import needs_cc


@needs_cc
def test_analyze_finds_the_design_poles_in_the_linearised_loop(paper_artifacts, tmp_path) -> None:
    """The paper plant: A11 = [[0, 1], [0, 0]], A12 = [[0], [1]], F = [5 5] give eig = (-5 +- sqrt(5)) / 2, and the
    sampled closed loop linearised by python-control has the same two modes (ln(z) / dt) besides the reaching one."""
    from smcgen.apps.analyze import analyze

    rep = analyze(paper_artifacts, tmp_path, "adaptive", "nominal")
    want = sorted([(-5 - np.sqrt(5)) / 2, (-5 + np.sqrt(5)) / 2])
    got = sorted(p["re"] for p in rep["sliding_mode_poles"])
    np.testing.assert_allclose(got, want, rtol=1e-12)
    loop = rep["closed_loop_linearisation"]
    cont = [md["continuous_equivalent"]["re"] for md in loop["modes"] if md["continuous_equivalent"]]
    for pole in want:
        assert min(abs(c - pole) for c in cont) < 0.02 * abs(pole), (pole, cont)
    assert loop["stable"] and "implicit multiplier" in loop["note"]  # sgn linearised through 5.11's multiplier
    assert (tmp_path / "bode.png").stat().st_size > 10_000
    on_disk = json.loads((tmp_path / "analyze.json").read_text())
    assert on_disk["sliding_mode_poles"][0]["re"] == rep["sliding_mode_poles"][0]["re"]
    assert "Sliding-mode poles" in (tmp_path / "analyze.md").read_text()
