"""Progress on stderr while generate/verify work (issue 22): shown where asked or where stderr is a terminal,
never on stdout; ``smcgen paper``'s bar has its total from the start."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import ROOT
from smcgen.core import progress

SPEC = ROOT / "tests" / "specs" / "double_integrator.toml"


def test_verify_progress_goes_to_stderr_only():
    run = [sys.executable, "-m", "smcgen", "verify", str(SPEC), "--json"]
    shown = subprocess.run([*run, "--progress"], capture_output=True, text=True)
    assert shown.returncode == 0, shown.stderr
    json.loads(shown.stdout)  # stdout is the one JSON object of CONTRACT.md section 4, nothing else
    assert "smcgen: verifying double_integrator" in shown.stderr and "smcgen: checks" in shown.stderr
    quiet = subprocess.run(run, capture_output=True, text=True)  # stderr is a pipe here: no bar by default
    assert quiet.returncode == 0 and "verifying" not in quiet.stderr
    assert json.loads(quiet.stdout)["checks"] == json.loads(shown.stdout)["checks"]


def test_progress_and_no_progress_exclude_each_other():
    out = subprocess.run([sys.executable, "-m", "smcgen", "verify", str(SPEC), "--progress", "--no-progress"],
                         capture_output=True, text=True)  # fmt: skip
    assert out.returncode == 2 and "not allowed with argument" in out.stderr


def test_task_is_silent_unless_configured(capsys):
    progress.configure(False)
    with progress.task("nothing", 3) as step:
        for k in range(3):
            step(f"step {k}")
    assert capsys.readouterr() == ("", "")


def test_task_counts_its_steps(capsys):
    progress.configure(True)
    try:
        with progress.task("counting", 3) as step:
            for k in range(3):
                step(f"step {k}")
    finally:
        progress.configure(False)
    err = capsys.readouterr().err
    assert "smcgen: counting 3/3" in err and "step 2" in err


class _Bar:
    """A tqdm stand-in whose total may not change after it was made (the bar of issue 22 jumped 72 -> 192)."""

    def __init__(self, total: int) -> None:
        self._total, self.n = total, 0

    @property
    def total(self) -> int:
        return self._total

    @total.setter
    def total(self, value: int) -> None:
        raise AssertionError(f"the bar's total changed from {self._total} to {value}")

    def update(self, k: int = 1) -> None:
        self.n += k

    def set_postfix_str(self, *a, **k) -> None:
        pass


def test_paper_bar_steps_do_not_depend_on_the_runs():
    """The matching is one step per law and measure however many bisection runs it takes, and the claims'
    sweep one step however many runs it holds: so the total the bar starts with is the one it ends with."""
    from smcgen.apps.paper import runner
    from smcgen.apps.paper.compare import baselines
    from smcgen.apps.paper.study import EFFORT_MEASURES

    class Ctx:
        def __init__(self) -> None:
            self.controller = {"reference": {"eta": 150.0}}
            self.mu = 150.0

    class FakeStore(runner.Store):
        def __init__(self) -> None:
            self.metrics, self.runs, self.results, self.calls = {}, {}, {}, 0

        def run_one(self, run, keep=False):  # the reference law's effort grows with eta, its IAE falls: eta = 150
            self.calls += 1
            eta = float(run.as_dict().get("reference.eta", 150.0))
            return {m: (150.0 / eta if m == "iae" else eta) for m in EFFORT_MEASURES}

    ctx, store = Ctx(), FakeStore()
    bar = _Bar(runner._steps(0, ctx, 0))
    matches = runner._matches(store, ctx, bar)
    assert bar.n == len(baselines(ctx)) * len(EFFORT_MEASURES) == len(matches)
    assert store.calls > bar.n  # the bisections ran many runs, the bar counted one step per match
    store.sweep([], bar)  # nothing left to run: still its one step
    assert bar.n == len(matches) + 1
    assert bar.total == len(matches) + 1 + 4 + 0 + 1  # + verification, audit, tables (2), figures, robustness
