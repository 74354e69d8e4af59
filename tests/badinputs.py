"""Every bad input tried on the command line, and what the tool said: ``docs/bad_inputs.md``.

A test tool, not part of the installed package: ``python tests/badinputs.py`` runs each
case below through :func:`smcgen.cli.main` in a fresh working folder and writes the table
from the messages the tool actually printed into ``docs/bad_inputs.md`` of the checkout
(found relative to this file); ``--check`` compares instead of writing (exit 1 if the
file is stale).  ``tests/test_spec_validation.py`` and ``tests/test_reliability.py``
import it (``import badinputs``); the former runs the same cases (in process and as
``python -m smcgen`` subprocesses) and fails if the file is not current.

Three groups:

- :data:`SPEC_CASES`: invalid specs (CONTRACT.md section 1).  ``generate``, ``verify``
  and ``simulate`` each exit 2 with one line naming the key, write nothing, and say
  the same thing;
- :data:`DESIGN_CASES`: valid specs whose design fails an assumption (Assumption 1,
  Hurwitz, Q > 0, P solving (3)): ``generate`` and ``verify`` exit 1 and nothing is
  written; ``generate --force`` writes and the manifest says ``"forced": true``;
- :data:`FAULTS`: damaged artifacts or cache, no C compiler, and simulations that fail
  numerically (exit 3, results written and marked failed).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
import sys
import sysconfig
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import smcgen

__all__ = [
    "BASE",
    "DESIGN_CASES",
    "DOC",
    "FAULTS",
    "REGENERATE",
    "SMALL",
    "SPEC_CASES",
    "Case",
    "Outcome",
    "design_outcomes",
    "fault_outcomes",
    "main",
    "render",
    "run_cli",
    "spec_outcomes",
    "spec_text",
]

#: the generated document, in the checkout this file belongs to (tests/../docs)
DOC = Path(__file__).resolve().parents[1] / "docs" / "bad_inputs.md"
REGENERATE = "python tests/badinputs.py"
SPEC_FILE = "spec.toml"
COMMANDS = ("generate", "verify", "simulate")

#: the paper's spec (derivation/plasma_torch.toml without its comments), the base of the edits
BASE = """\
name = "plasma_torch"

[plant]
states = ["x", "y", "z"]
inputs = ["u"]
disturbances = ["w"]
parameters = { a = 5, b = 3, c = 0.1 }
dynamics = ["y", "z", "a*x - b*y - z - c*x*y - x**3 + u + w"]

[controller]
law = "adaptive"
F = [[5, 5]]
Q = [[1, 0], [0, 1]]
gamma = [0.1]
omega = 0.1
exponent = [5, 3]
mu = 150
v = 0.2
epsilon = 0.3
Gamma = 0.3
va0 = 0.2
switch_fraction = 0.5
guard = "readapt"
x1_ref = [0.4, 0.2]

[controller.reference]
G = [[1, 1]]
beta = 1
exponent = [5, 3]
eta = 150
rate = 0.3
k0 = 0.2

[scenario.nominal]
t_final = 20.0
dt = 0.001
x0 = [0.4, 0.2, 0.2]
disturbance = ["0.2*sin(1.5*pi*t)"]

[scenario.noise]
t_final = 20.0
dt = 0.001
x0 = [0.4, 0.2, 0.2]
disturbance = ["0.2*sin(1.5*pi*t)"]
noise = { power = 1e-4, sample_time = 0.01, seed = 1 }
"""

#: a plant with two inputs (m = 2), for the cases that need one
TWO = """\
name = "two_inputs"

[plant]
states = ["p1", "p2", "q1", "q2"]
inputs = ["f1", "f2"]
disturbances = ["w1", "w2"]
dynamics = ["q1", "q2", "-p1 + f1 + w1", "-p2 - q1*q2 + f2 + w2"]

[controller]
law = "adaptive"
F = [[1, 0], [0, 1]]
Q = [[1, 0], [0, 1]]
gamma = [0.1, 0.1]
omega = 0.1
exponent = [5, 3]
mu = 20
epsilon = 0.3
Gamma = 0.3
va0 = 0.2
switch_fraction = 0.5

[scenario.nominal]
t_final = 1.0
dt = 0.001
x0 = [0.4, 0.2, 0.0, 0.0]
disturbance = ["0.1*sin(t)", "0"]
"""

#: a small plant (n = 2) for the design-assumption cases: derivation is fast
SMALL = """\
name = "small"

[plant]
states = ["x", "y"]
inputs = ["u"]
disturbances = ["w"]
dynamics = ["y", "-x**3 + u + w"]

[controller]
law = "adaptive"
F = [[2]]
Q = [[1]]
gamma = [0.1]
omega = 0.1
exponent = [5, 3]
mu = 20
epsilon = 0.3
Gamma = 0.3
va0 = 0.2
switch_fraction = 0.5

[scenario.nominal]
t_final = 1.0
dt = 0.001
x0 = [0.4, 0.2]
disturbance = ["0.1*sin(t)"]
"""

BASES = {"BASE": BASE, "TWO": TWO, "SMALL": SMALL}


@dataclass(frozen=True)
class Case:
    """One bad input: ``edits`` replace text of the base spec (each occurs exactly once)."""

    id: str
    what: str
    key: str  # the message names this
    edits: tuple[tuple[str, str], ...] = ()
    base: str = "BASE"
    raw: bytes | None = None  # the spec file's bytes instead of an edited base
    path: str = SPEC_FILE  # the SPEC argument (a missing file, a folder)
    folder: bool = False  # create SPEC as a folder
    exit: int = 2
    commands: tuple[str, ...] = ("generate", "verify", "simulate")  # where an option exists in one command only
    args: tuple[str, ...] = ()  # after SPEC


def _e(*pairs: str) -> tuple[tuple[str, str], ...]:
    return tuple(zip(pairs[0::2], pairs[1::2], strict=True))


_DYN = '"y", "z", "a*x - b*y - z - c*x*y - x**3 + u + w"'
_NOM = '[scenario.nominal]\nt_final = 20.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0.2*sin(1.5*pi*t)"]'
_NOISE = "noise = { power = 1e-4, sample_time = 0.01, seed = 1 }"
_PLANT = BASE[BASE.index("[plant]") : BASE.index("[controller]")]
_CTRL = BASE[BASE.index("[controller]") : BASE.index("[scenario.nominal]")]
_SCEN = BASE[BASE.index("[scenario.nominal]") :]


def _dyn(text: str) -> tuple[tuple[str, str], ...]:
    return ((_DYN, text),)


def _nom(old: str, new: str) -> tuple[tuple[str, str], ...]:
    assert old in _NOM
    return ((_NOM, _NOM.replace(old, new, 1)),)


SPEC_CASES: tuple[Case, ...] = (
    # ---- the file
    Case("missing-file", "the spec file does not exist", "nope.toml: no such spec file", path="nope.toml"),
    Case("folder", "SPEC is a folder", "is a folder", path="specdir", folder=True),
    Case("not-utf8", "the file is not UTF-8", "cannot read the spec", raw=b'name = "\xff\xfe"\n'),
    Case("not-toml", "not TOML at all", "not valid TOML", raw=b"this is not toml\n"),
    Case(
        "toml-unclosed",
        "TOML syntax error (unclosed list)",
        "not valid TOML",
        _e('states = ["x", "y", "z"]', 'states = ["x", "y", "z"'),
    ),
    Case("toml-duplicate-key", "a key given twice", "not valid TOML", _e("mu = 150\n", "mu = 150\nmu = 100\n")),
    Case(
        "toml-deep-arrays",
        "arrays nested 1000 deep",
        "nested too deeply",
        raw=b"name = " + b"[" * 1000 + b"]" * 1000 + b"\n",
    ),
    Case("toml-date", "a TOML date where a number is expected", "controller.mu", _e("mu = 150\n", "mu = 1979-05-27\n")),
    Case("huge-file", "a 2 MB file", "at most 1,000,000 bytes", raw=b"# " + b"x" * 2_000_000 + b"\n"),
    Case("empty-file", "an empty file", "missing required key", raw=b""),
    # ---- top level
    Case(
        "unknown-top-key",
        "unknown top-level key (typo)",
        "nmae",
        _e('name = "plasma_torch"', 'name = "plasma_torch"\nnmae = "x"'),
    ),
    Case("missing-name", "no name", "name: missing required key", _e('name = "plasma_torch"\n', "")),
    Case("name-number", "name is a number", "name", _e('name = "plasma_torch"', "name = 5")),
    Case("name-traversal", "name with a path in it", "name", _e('name = "plasma_torch"', 'name = "../../etc/x"')),
    Case("name-too-long", "name of 300 characters", "name", _e('name = "plasma_torch"', 'name = "' + "p" * 300 + '"')),
    Case("missing-controller", "no [controller] table", "controller: missing required key", _e(_CTRL, "")),
    Case("missing-scenario", "no scenario at all", "scenario: missing required key", _e(_SCEN, "")),
    # ---- plant: names
    Case("plant-not-table", "plant is a number", "plant", _e(_PLANT, "plant = 3\n\n")),
    Case(
        "plant-unknown-key",
        "unknown key in [plant] (typo)",
        "plant: unknown key 'dynamic'",
        _e("dynamics = [", "dynamic = ["),
    ),
    Case(
        "plant-output-degree",
        "an output of relative degree 2 < n = 3 (CONTRACT.md 5.10)",
        "plant.output: relative degree 2",
        _e("dynamics = [" + _DYN + "]", "dynamics = [" + _DYN + ']\noutput = ["y"]'),
    ),
    Case(
        "observer-without-output",
        "an [observer] without plant.output (CONTRACT.md 5.10)",
        "observer: needs plant.output",
        _e(_NOM, _NOM + '\n\n[observer]\nmeasured = ["x"]\nL = 20.0'),
    ),
    Case(
        "plant-missing-dynamics",
        "no dynamics",
        "plant.dynamics: missing required key",
        _e("dynamics = [" + _DYN + "]\n", ""),
    ),
    Case("states-empty", "no states", "plant.states", _e('states = ["x", "y", "z"]', "states = []")),
    Case(
        "states-not-strings", "states are numbers", "plant.states", _e('states = ["x", "y", "z"]', "states = [1, 2, 3]")
    ),
    Case(
        "state-reserved-t",
        "a state named t",
        "plant.states",
        _e('states = ["x", "y", "z"]', 'states = ["x", "y", "t"]'),
    ),
    Case(
        "state-keyword",
        "a state named lambda (a Python keyword)",
        "plant.states",
        _e('states = ["x", "y", "z"]', 'states = ["x", "y", "lambda"]'),
    ),
    Case(
        "state-function-name",
        "a state named sin",
        "plant.states",
        _e('states = ["x", "y", "z"]', 'states = ["x", "y", "sin"]'),
    ),
    Case(
        "state-bad-identifier",
        "a state named x-1",
        "plant.states",
        _e('states = ["x", "y", "z"]', 'states = ["x-1", "y", "z"]'),
    ),
    Case(
        "state-underscore",
        "a state named _x",
        "plant.states",
        _e('states = ["x", "y", "z"]', 'states = ["_x", "y", "z"]'),
    ),
    Case(
        "state-csv-column",
        "a state named like a trajectory.csv column (mode)",
        "plant.states",
        _e('states = ["x", "y", "z"]', 'states = ["x", "y", "mode"]'),
    ),
    Case(
        "states-duplicate",
        "the same state twice",
        "plant.states",
        _e('states = ["x", "y", "z"]', 'states = ["x", "y", "y"]'),
    ),
    Case(
        "state-is-parameter",
        "a parameter with a state's name",
        "plant.parameters",
        _e("parameters = { a = 5, b = 3, c = 0.1 }", "parameters = { a = 5, b = 3, c = 0.1, x = 1 }"),
    ),
    Case("input-is-state", "an input with a state's name", "plant.inputs", _e('inputs = ["u"]', 'inputs = ["x"]')),
    Case(
        "too-many-inputs",
        "as many inputs as states",
        "plant.inputs",
        _e('inputs = ["u"]', 'inputs = ["u", "v1", "v2"]'),
    ),
    Case(
        "disturbances-count",
        "two disturbances for one input",
        "plant.disturbances",
        _e('disturbances = ["w"]', 'disturbances = ["w", "w2"]'),
    ),
    Case(
        "too-many-states",
        "65 states",
        "plant.states",
        _e('states = ["x", "y", "z"]', "states = [" + ", ".join(f'"s{i}"' for i in range(65)) + "]"),
    ),
    # ---- plant: parameters
    Case("param-string", "a parameter given as a string", "plant.parameters.a", _e("a = 5, b", 'a = "5", b')),
    Case("param-bool", "a parameter given as true", "plant.parameters.a", _e("a = 5, b", "a = true, b")),
    Case("param-nan", "a parameter = nan", "plant.parameters.c", _e("c = 0.1 }", "c = nan }")),
    Case("param-inf", "a parameter = inf", "plant.parameters.c", _e("c = 0.1 }", "c = -inf }")),
    Case(
        "param-huge-int",
        "an integer parameter beyond a double",
        "plant.parameters.a",
        _e("a = 5, b", "a = " + "9" * 400 + ", b"),
    ),
    Case("param-list", "a parameter given as a list", "plant.parameters.a", _e("a = 5, b", "a = [5], b")),
    Case(
        "param-complex-value",
        "a parameter value that makes the dynamics complex (sqrt(a), a < 0)",
        "plant.dynamics[0]",
        _e("a = 5, b", "a = -5, b", '"y", "z", "a*x', '"sqrt(a)*y", "z", "a*x'),
    ),
    # ---- plant: dynamics
    Case("dynamics-count", "two equations for three states", "plant.dynamics", _dyn('"y", "z"')),
    Case("dynamics-not-strings", "an equation given as a number", "plant.dynamics", _dyn('"y", 1, "u + w"')),
    Case(
        "dynamics-unknown-name",
        "an unknown name in an equation",
        "plant.dynamics[2]",
        _dyn('"y", "z", "a*x - k*y + u + w"'),
    ),
    Case("dynamics-syntax", "a syntax error", "plant.dynamics[1]", _dyn('"y", "z +* 2", "u + w"')),
    Case("dynamics-empty", "an empty equation", "plant.dynamics[0]", _dyn('"", "z", "u + w"')),
    Case("dynamics-time", "t in the plant", "plant.dynamics[2]", _dyn('"y", "z", "sin(t)*x + u + w"')),
    Case(
        "dynamics-payload",
        "__import__('os').system(...) (runs nothing: no file 'pwned' appears)",
        "plant.dynamics[2]",
        _dyn('"y", "z", "__import__(\'os\').system(\'touch pwned\')"'),
    ),
    Case("dynamics-attribute", "attribute access", "plant.dynamics[2]", _dyn('"y", "z", "x.real + u + w"')),
    Case("dynamics-lambda", "a lambda", "plant.dynamics[2]", _dyn('"y", "z", "(lambda: 1)() + u + w"')),
    Case("dynamics-subscript", "a subscript", "plant.dynamics[2]", _dyn('"y", "z", "x[0] + u + w"')),
    Case("dynamics-string", "a string constant", "plant.dynamics[2]", _dyn('"y", "z", "\'x\' + u + w"')),
    Case("dynamics-fstring", "an f-string", "plant.dynamics[2]", _dyn('"y", "z", "f\'{x}\' + u + w"')),
    Case(
        "dynamics-unknown-function",
        "a function outside the whitelist",
        "plant.dynamics[2]",
        _dyn('"y", "z", "eval(x) + u + w"'),
    ),
    Case("dynamics-dunder", "a dunder name", "plant.dynamics[2]", _dyn('"y", "z", "__builtins__ + u + w"')),
    Case(
        "dynamics-too-long",
        "an equation of 2001 characters",
        "plant.dynamics[2]",
        _dyn('"y", "z", "x' + " " * 2000 + '"'),
    ),
    Case(
        "dynamics-deep",
        "an equation nested 100 deep",
        "plant.dynamics[2]",
        _dyn('"y", "z", "' + "sin(" * 100 + "x" + ")" * 100 + ' + u + w"'),
    ),
    Case("dynamics-div-zero", "a division by zero", "plant.dynamics[2]", _dyn('"y", "z", "x/0 + u + w"')),
    Case("dynamics-bitwise", "x ^ 2 (bitwise xor, not a power)", "plant.dynamics[2]", _dyn('"y", "z", "x^2 + u + w"')),
    Case("x1-input", "an input in an x1 equation", "plant.dynamics[0]", _dyn('"y + u", "z", "u + w"')),
    Case("x1-disturbance", "a disturbance in an x1 equation", "plant.dynamics[1]", _dyn('"y", "z + w", "u + w"')),
    Case("x1-nonlinear", "an x1 equation not linear in the states", "plant.dynamics[0]", _dyn('"x*y", "z", "u + w"')),
    Case("x1-affine", "an x1 equation with a constant term", "plant.dynamics[1]", _dyn('"y", "z + 1", "u + w"')),
    Case("x1-sin", "sin(x) in an x1 equation", "plant.dynamics[0]", _dyn('"sin(y)", "z", "u + w"')),
    Case(
        "B-singular-at-x0",
        "B(x) = x - 0.4 singular at x0 (CONTRACT.md 5.4)",
        "scenario.nominal.x0",
        _dyn('"y", "z", "(x - 0.4)*u + w"'),
    ),
    Case("B-nonlinear", "u enters nonlinearly (u**3)", "plant.dynamics[2]", _dyn('"y", "z", "u**3 + w"')),
    Case("B-zero", "u missing from the x2 equation (B = 0)", "plant.dynamics", _dyn('"y", "z", "-x + w"')),
    Case(
        "B-singular-by-parameter",
        "B = k with k = 0",
        "plant.dynamics",
        _e("c = 0.1 }", "c = 0.1, k = 0 }") + _dyn('"y", "z", "-x + k*u + w"'),
    ),
    Case("w-gain", "a disturbance with gain 2", "plant.dynamics[2]", _dyn('"y", "z", "u + 2*w"')),
    Case("w-nonlinear", "a disturbance entering as w**2", "plant.dynamics[2]", _dyn('"y", "z", "u + w**2"')),
    Case("w-missing", "no disturbance in the x2 equation", "plant.dynamics[2]", _dyn('"y", "z", "-x + u"')),
    Case("uw-product", "u*w in the x2 equation", "plant.dynamics[2]", _dyn('"y", "z", "u + w + u*w"')),
    Case(
        "A21-undefined",
        "sqrt(x) in the x2 equation (no linear part at 0)",
        "plant.dynamics",
        _dyn('"y", "z", "sqrt(x) + u + w"'),
    ),
    Case(
        "w-wrong-equation",
        "two inputs: w2 also in the first x2 equation",
        "plant.dynamics[2]",
        _e('"-p1 + f1 + w1"', '"-p1 + f1 + w1 + w2"'),
        base="TWO",
    ),
    Case(
        "w-swapped",
        "two inputs: w1 and w2 swapped",
        "plant.dynamics[2]",
        _e('"-p1 + f1 + w1"', '"-p1 + f1 + w2"', "f2 + w2", "f2 + w1"),
        base="TWO",
    ),
    Case(
        "B-singular-2x2",
        "two inputs: B = [[1, 1], [1, 1]]",
        "plant.dynamics",
        _e('"-p1 + f1 + w1"', '"-p1 + f1 + f2 + w1"', "f2 + w2", "f1 + f2 + w2"),
        base="TWO",
    ),
    # ---- controller
    Case(
        "controller-unknown-key",
        "unknown controller key (typo)",
        "controller: unknown key 'epsilion'",
        _e("epsilon = 0.3", "epsilion = 0.3"),
    ),
    Case("controller-missing-mu", "no mu", "controller.mu: missing required key", _e("mu = 150\n", "")),
    Case("law-unknown", 'law = "pid"', "controller.law", _e('law = "adaptive"', 'law = "pid"')),
    Case("law-number", "law = 1", "controller.law", _e('law = "adaptive"', "law = 1")),
    Case("F-shape", "F of the wrong shape", "controller.F", _e("F = [[5, 5]]", "F = [[5, 5, 5]]")),
    Case("F-scalar", "F given as a number", "controller.F", _e("F = [[5, 5]]", "F = 5")),
    Case("F-flat", "F given as a flat list", "controller.F", _e("F = [[5, 5]]", "F = [5, 5]")),
    Case("F-nan", "nan in F", "controller.F[0][1]", _e("F = [[5, 5]]", "F = [[5, nan]]")),
    Case("F-string", "a string in F", "controller.F[0][0]", _e("F = [[5, 5]]", 'F = [["5", 5]]')),
    Case(
        "Q-and-P",
        "both Q and P",
        "controller.Q",
        _e("Q = [[1, 0], [0, 1]]", "Q = [[1, 0], [0, 1]]\nP = [[1, 0], [0, 1]]"),
    ),
    Case("Q-missing", "neither Q nor P", "controller.Q", _e("Q = [[1, 0], [0, 1]]\n", "")),
    Case("Q-shape", "Q of the wrong shape", "controller.Q", _e("Q = [[1, 0], [0, 1]]", "Q = [[1]]")),
    Case(
        "Q-ragged", "Q with rows of different lengths", "controller.Q", _e("Q = [[1, 0], [0, 1]]", "Q = [[1, 0], [0]]")
    ),
    Case("Q-inf", "inf in Q", "controller.Q[1][1]", _e("Q = [[1, 0], [0, 1]]", "Q = [[1, 0], [0, inf]]")),
    Case("gamma-length", "gamma of the wrong length", "controller.gamma", _e("gamma = [0.1]", "gamma = [0.1, 0.1]")),
    Case("gamma-negative", "gamma < 0", "controller.gamma[0]", _e("gamma = [0.1]", "gamma = [-0.1]")),
    Case("gamma-scalar", "gamma as a number, not a list", "controller.gamma", _e("gamma = [0.1]", "gamma = 0.1")),
    Case("omega-zero", "omega = 0", "controller.omega", _e("omega = 0.1", "omega = 0")),
    Case("omega-negative", "omega < 0", "controller.omega", _e("omega = 0.1", "omega = -0.1")),
    Case("mu-zero", "mu = 0", "controller.mu", _e("mu = 150\n", "mu = 0\n")),
    Case("mu-nan", "mu = nan", "controller.mu", _e("mu = 150\n", "mu = nan\n")),
    Case("mu-inf", "mu = inf", "controller.mu", _e("mu = 150\n", "mu = inf\n")),
    Case("mu-bool", "mu = true", "controller.mu", _e("mu = 150\n", "mu = true\n")),
    Case("mu-string", 'mu = "150"', "controller.mu", _e("mu = 150\n", 'mu = "150"\n')),
    Case("epsilon-zero", "epsilon = 0", "controller.epsilon", _e("epsilon = 0.3", "epsilon = 0.0")),
    Case("epsilon-negative", "epsilon < 0", "controller.epsilon", _e("epsilon = 0.3", "epsilon = -0.3")),
    Case(
        "exponent-even",
        "exponent [4, 3] (a even)",
        "controller.exponent",
        _e("exponent = [5, 3]\nmu", "exponent = [4, 3]\nmu"),
    ),
    Case(
        "exponent-ratio-high",
        "exponent [7, 3] (a/b > 2)",
        "controller.exponent",
        _e("exponent = [5, 3]\nmu", "exponent = [7, 3]\nmu"),
    ),
    Case(
        "exponent-ratio-one",
        "exponent [3, 3] (a/b = 1)",
        "controller.exponent",
        _e("exponent = [5, 3]\nmu", "exponent = [3, 3]\nmu"),
    ),
    Case(
        "exponent-ratio-low",
        "exponent [1, 3] (a/b < 1)",
        "controller.exponent",
        _e("exponent = [5, 3]\nmu", "exponent = [1, 3]\nmu"),
    ),
    Case(
        "exponent-negative",
        "exponent [-5, -3] (odd, ratio 5/3, negative)",
        "controller.exponent",
        _e("exponent = [5, 3]\nmu", "exponent = [-5, -3]\nmu"),
    ),
    Case(
        "exponent-floats",
        "exponent [5.0, 3.0]",
        "controller.exponent",
        _e("exponent = [5, 3]\nmu", "exponent = [5.0, 3.0]\nmu"),
    ),
    Case("exponent-length", "exponent [5]", "controller.exponent", _e("exponent = [5, 3]\nmu", "exponent = [5]\nmu")),
    Case("Gamma-negative", "Gamma < 0", "controller.Gamma", _e("Gamma = 0.3", "Gamma = -0.3")),
    Case("va0-negative", "va0 < 0", "controller.va0", _e("va0 = 0.2", "va0 = -0.2")),
    Case("v-negative", "v < 0", "controller.v", _e("v = 0.2", "v = -0.2")),
    Case(
        "fixed-without-v",
        "law fixed without v",
        "controller.v",
        _e('law = "adaptive"', 'law = "fixed"', "v = 0.2\n", ""),
    ),
    Case(
        "switch-fraction-high",
        "switch_fraction = 1.5",
        "controller.switch_fraction",
        _e("switch_fraction = 0.5", "switch_fraction = 1.5"),
    ),
    Case(
        "switch-fraction-negative",
        "switch_fraction < 0",
        "controller.switch_fraction",
        _e("switch_fraction = 0.5", "switch_fraction = -0.5"),
    ),
    Case("guard-unknown", 'guard = "clamp"', "controller.guard", _e('guard = "readapt"', 'guard = "clamp"')),
    Case(
        "saturate-without-vmax",
        "guard saturate without v_max",
        "controller.v_max",
        _e('guard = "readapt"', 'guard = "saturate"'),
    ),
    Case("vmax-zero", "v_max = 0", "controller.v_max", _e('guard = "readapt"', 'guard = "saturate"\nv_max = 0')),
    Case(
        "switching-unknown",
        'switching = "smooth"',
        "controller.switching",
        _e('guard = "readapt"', 'guard = "readapt"\nswitching = "smooth"'),
    ),
    Case(
        "sat-without-layer",
        "switching sat without boundary_layer",
        "controller.boundary_layer",
        _e('guard = "readapt"', 'guard = "readapt"\nswitching = "sat"'),
    ),
    Case(
        "layer-zero",
        "boundary_layer = 0",
        "controller.boundary_layer",
        _e('guard = "readapt"', 'guard = "readapt"\nswitching = "tanh"\nboundary_layer = 0'),
    ),
    Case("x1-ref-zero", "x1_ref = [0, 0]", "controller.x1_ref", _e("x1_ref = [0.4, 0.2]", "x1_ref = [0, 0]")),
    Case(
        "x1-ref-underflow",
        "x1_ref = [1e-200, 0] (|x1_ref|^2 underflows to 0)",
        "controller.x1_ref",
        _e("x1_ref = [0.4, 0.2]", "x1_ref = [1e-200, 0]"),
    ),
    Case(
        "x1-ref-length",
        "x1_ref of the wrong length",
        "controller.x1_ref",
        _e("x1_ref = [0.4, 0.2]", "x1_ref = [0.4, 0.2, 0.2]"),
    ),
    Case(
        "reference-missing",
        "law reference without [controller.reference]",
        "controller.reference",
        _e(
            'law = "adaptive"',
            'law = "reference"',
            "[controller.reference]\nG = [[1, 1]]\nbeta = 1\nexponent = [5, 3]\neta = 150\nrate = 0.3\nk0 = 0.2\n",
            "",
        ),
    ),
    Case(
        "reference-unknown-key",
        "unknown key in [controller.reference]",
        "controller.reference: unknown key",
        _e("k0 = 0.2", "k0 = 0.2\nkappa = 1"),
    ),
    Case("reference-G-shape", "G of the wrong shape", "controller.reference.G", _e("G = [[1, 1]]", "G = [[1]]")),
    Case(
        "reference-G-singular",
        "G A12 singular (G = [1, 0])",
        "controller.reference.G",
        _e("G = [[1, 1]]", "G = [[1, 0]]"),
    ),
    Case("reference-beta-zero", "beta = 0", "controller.reference.beta", _e("beta = 1", "beta = 0")),
    Case(
        "reference-exponent",
        "reference exponent [5, 4]",
        "controller.reference.exponent",
        _e("exponent = [5, 3]\neta", "exponent = [5, 4]\neta"),
    ),
    Case(
        "reference-not-table",
        "reference = 1",
        "controller.reference",
        _e(
            "[controller.reference]\nG = [[1, 1]]\nbeta = 1\nexponent = [5, 3]\neta = 150\nrate = 0.3\nk0 = 0.2\n",
            "",
            "x1_ref = [0.4, 0.2]",
            "x1_ref = [0.4, 0.2]\nreference = 1",
        ),
    ),
    # ---- scenarios
    Case(
        "scenario-not-table",
        "scenario = 5",
        "scenario",
        _e(_SCEN, "", 'name = "plasma_torch"', 'name = "plasma_torch"\nscenario = 5'),
    ),
    Case(
        "scenario-bad-name",
        'a scenario named "two words"',
        "scenario",
        _e("[scenario.nominal]", '[scenario."two words"]'),
    ),
    Case(
        "scenario-unknown-key",
        "unknown scenario key (typo)",
        "scenario.nominal: unknown key 'tfinal'",
        _nom("t_final", "tfinal"),
    ),
    Case("scenario-missing-dt", "no dt", "scenario.nominal.dt: missing required key", _nom("dt = 0.001\n", "")),
    Case("t-final-zero", "t_final = 0", "scenario.nominal.t_final", _nom("t_final = 20.0", "t_final = 0.0")),
    Case("t-final-negative", "t_final < 0", "scenario.nominal.t_final", _nom("t_final = 20.0", "t_final = -1.0")),
    Case("dt-zero", "dt = 0", "scenario.nominal.dt", _nom("dt = 0.001", "dt = 0.0")),
    Case("dt-negative", "dt < 0", "scenario.nominal.dt", _nom("dt = 0.001", "dt = -0.001")),
    Case("dt-nan", "dt = nan", "scenario.nominal.dt", _nom("dt = 0.001", "dt = nan")),
    Case("dt-inf", "dt = inf", "scenario.nominal.dt", _nom("dt = 0.001", "dt = inf")),
    Case(
        "dt-not-divisor",
        "t_final / dt not an integer (dt = 0.0007)",
        "scenario.nominal.t_final",
        _nom("dt = 0.001", "dt = 0.0007"),
    ),
    Case("dt-above-t-final", "dt > t_final", "scenario.nominal.t_final", _nom("dt = 0.001", "dt = 40.0")),
    Case(
        "too-many-steps",
        "t_final / dt = 10^12 samples (terabytes)",
        "scenario.nominal.t_final",
        _nom("t_final = 20.0", "t_final = 1e9"),
    ),
    Case("x0-length", "x0 of the wrong length", "scenario.nominal.x0", _nom("x0 = [0.4, 0.2, 0.2]", "x0 = [0.4, 0.2]")),
    Case("x0-nan", "nan in x0", "scenario.nominal.x0[2]", _nom("x0 = [0.4, 0.2, 0.2]", "x0 = [0.4, 0.2, nan]")),
    Case(
        "x0-zero-x1-default-ref",
        "x1(0) = 0 without x1_ref (|x1_ref| = 0)",
        "scenario.nominal.x0",
        _e("x1_ref = [0.4, 0.2]\n", "") + _nom("x0 = [0.4, 0.2, 0.2]", "x0 = [0.0, 0.0, 0.2]"),
    ),
    Case(
        "disturbance-count",
        "two disturbance expressions for one input",
        "scenario.nominal.disturbance",
        _nom('["0.2*sin(1.5*pi*t)"]', '["0", "0"]'),
    ),
    Case(
        "disturbance-not-list",
        "disturbance as a string, not a list",
        "scenario.nominal.disturbance",
        _nom('["0.2*sin(1.5*pi*t)"]', '"0.2*sin(t)"'),
    ),
    Case(
        "disturbance-state",
        "a disturbance that uses a state",
        "scenario.nominal.disturbance[0]",
        _nom("0.2*sin(1.5*pi*t)", "0.2*sin(x)"),
    ),
    Case(
        "disturbance-input",
        "a disturbance that uses the input",
        "scenario.nominal.disturbance[0]",
        _nom("0.2*sin(1.5*pi*t)", "0.2*u"),
    ),
    Case(
        "disturbance-payload",
        "__import__('os') in a disturbance",
        "scenario.nominal.disturbance[0]",
        _nom("0.2*sin(1.5*pi*t)", "__import__('os').getcwd()"),
    ),
    Case(
        "disturbance-unknown",
        "an unknown name in a disturbance",
        "scenario.nominal.disturbance[0]",
        _nom("0.2*sin(1.5*pi*t)", "0.2*sin(omega*t)"),
    ),
    Case(
        "disturbance-ifelse-arity",
        "ifelse with two arguments",
        "scenario.nominal.disturbance[0]",
        _nom("0.2*sin(1.5*pi*t)", "ifelse(t < 5, 1)"),
    ),
    Case(
        "disturbance-log0",
        "log(0) in a disturbance",
        "scenario.nominal.disturbance[0]",
        _nom("0.2*sin(1.5*pi*t)", "log(0)*t"),
    ),
    Case("noise-not-table", "noise = 1", "scenario.noise.noise", _e(_NOISE, "noise = 1")),
    Case(
        "noise-unknown-key",
        "unknown noise key",
        "scenario.noise.noise: unknown key",
        _e(_NOISE, "noise = { power = 1e-4, sample_time = 0.01, seed = 1, colour = 1 }"),
    ),
    Case(
        "noise-missing-seed",
        "noise without seed",
        "scenario.noise.noise.seed",
        _e(_NOISE, "noise = { power = 1e-4, sample_time = 0.01 }"),
    ),
    Case(
        "noise-power-negative",
        "noise power < 0",
        "scenario.noise.noise.power",
        _e(_NOISE, "noise = { power = -1e-4, sample_time = 0.01, seed = 1 }"),
    ),
    Case(
        "noise-power-length",
        "noise power list of the wrong length",
        "scenario.noise.noise.power",
        _e(_NOISE, "noise = { power = [1e-4, 1e-4], sample_time = 0.01, seed = 1 }"),
    ),
    Case(
        "noise-sample-time-ratio",
        "noise sample_time / dt not an integer",
        "scenario.noise.noise.sample_time",
        _e(_NOISE, "noise = { power = 1e-4, sample_time = 0.0015, seed = 1 }"),
    ),
    Case(
        "noise-sample-time-zero",
        "noise sample_time = 0",
        "scenario.noise.noise.sample_time",
        _e(_NOISE, "noise = { power = 1e-4, sample_time = 0.0, seed = 1 }"),
    ),
    Case(
        "noise-seed-float",
        "noise seed = 1.5",
        "scenario.noise.noise.seed",
        _e(_NOISE, "noise = { power = 1e-4, sample_time = 0.01, seed = 1.5 }"),
    ),
    Case(
        "noise-seed-negative",
        "noise seed = -1",
        "scenario.noise.noise.seed",
        _e(_NOISE, "noise = { power = 1e-4, sample_time = 0.01, seed = -1 }"),
    ),
    Case(
        "noise-seed-bool",
        "noise seed = true",
        "scenario.noise.noise.seed",
        _e(_NOISE, "noise = { power = 1e-4, sample_time = 0.01, seed = true }"),
    ),
    # ---- issue 11, names: every name is valid for every backend (CasADi Function names with their
    # suffixes, C identifiers and macros, file names); they used to pass and crash codegen (exit 70)
    Case("name-jac", 'name = "jac" (a CasADi keyword)', "name", _e('name = "plasma_torch"', 'name = "jac"')),
    Case(
        "name-double-underscore",
        'name = "plasma__torch" (CasADi refuses __)',
        "name",
        _e('name = "plasma_torch"', 'name = "plasma__torch"'),
    ),
    Case(
        "name-trailing-underscore",
        'name = "plasma_torch_" (plasma_torch__rhs)',
        "name",
        _e('name = "plasma_torch"', 'name = "plasma_torch_"'),
    ),
    Case(
        "name-newline",
        "name with a trailing newline",
        "name",
        _e('name = "plasma_torch"', 'name = "plasma_torch\\n"'),
    ),
    Case(
        "param-newline",
        'a parameter named "k\\n" (broke the exported C header)',
        "plant.parameters",
        _e("c = 0.1 }", 'c = 0.1, "k\\n" = 1 }'),
    ),
    Case(
        "param-double-underscore",
        "a parameter named k__1",
        "plant.parameters",
        _e("c = 0.1 }", "c = 0.1, k__1 = 1 }"),
    ),
    Case(
        "state-casadi-keyword",
        "a state named null",
        "plant.states",
        _e('states = ["x", "y", "z"]', 'states = ["x", "y", "null"]'),
    ),
    Case(
        "scenario-trailing-underscore",
        "a scenario named nominal_",
        "scenario",
        _e("[scenario.nominal]", "[scenario.nominal_]"),
    ),
    Case(
        "scenario-casadi-suffix",
        "scenarios noise and noise_n_in (the C of noise_n_in's function clashes with noise's)",
        "scenario.noise_n_in",
        _e("[scenario.nominal]", "[scenario.noise_n_in]"),
    ),
    Case(
        "scenario-case-clash",
        "scenarios noise and Noise (one folder on a case-insensitive file system)",
        "scenario.noise",
        _e("[scenario.nominal]", "[scenario.Noise]"),
    ),
    # ---- issue 11, numbers that overflowed later (exit 70) or hung the verification
    Case(
        "t-final-huge",
        "t_final = 1e30, dt = 1e24 (the verification integrated over [0, 1e30] for ever)",
        "scenario.nominal.t_final",
        _nom("t_final = 20.0\ndt = 0.001", "t_final = 1e30\ndt = 1e24"),
    ),
    Case(
        "t-final-huge-dt-tiny",
        "t_final = 1e30, dt = 1e-300 (t_final / dt overflows)",
        "scenario.nominal.t_final",
        _nom("t_final = 20.0\ndt = 0.001", "t_final = 1e30\ndt = 1e-300"),
    ),
    Case(
        "steps-overflow",
        "t_final = 1e9, dt = 1e-310 (t_final / dt = inf)",
        "scenario.nominal.t_final",
        _nom("t_final = 20.0\ndt = 0.001", "t_final = 1e9\ndt = 1e-310"),
    ),
    Case(
        "noise-sample-time-huge",
        "noise sample_time = 1e20 (a multiple of dt, beyond t_final)",
        "scenario.noise.noise.sample_time",
        _e(_NOISE, "noise = { power = 1e-4, sample_time = 1e20, seed = 1 }"),
    ),
    Case(
        "disturbance-overflow",
        "a disturbance constant 1e308*1e308 (finite for SymPy, inf as a double)",
        "scenario.nominal.disturbance[0]",
        _nom("0.2*sin(1.5*pi*t)", "1e308*1e308*sin(t)"),
    ),
    Case(
        "disturbance-exp-overflow",
        "exp(10**300) in a disturbance",
        "scenario.nominal.disturbance[0]",
        _nom("0.2*sin(1.5*pi*t)", "exp(10**300)*sin(t)"),
    ),
    Case(
        "param-product-overflow",
        "c = 1e300 and c*c in the dynamics (inf as a double)",
        "plant.dynamics[2]",
        _e("c = 0.1 }", "c = 1e300 }", "c*x*y", "c*c*x*y"),
    ),
    # ---- issue 11, short expressions that hung SymPy
    Case(
        "power-of-product",
        "(3*x)**(10**12) (SymPy computed 3**(10**12))",
        "plant.dynamics[2]",
        _dyn('"y", "z", "(3*x)**(10**12) + u + w"'),
    ),
    Case(
        "power-of-irrational",
        "sqrt(3)**(10**9)*x (SymPy computed 3**(5*10**8))",
        "plant.dynamics[2]",
        _dyn('"y", "z", "sqrt(3)**(10**9)*x + u + w"'),
    ),
    Case(
        "power-nested",
        "(x**100)**100 (x**10000)",
        "plant.dynamics[2]",
        _dyn('"y", "z", "(x**100)**100 + u + w"'),
    ),
    Case(
        "expansion-too-large",
        "(x + y + z + 1)**60 (39,711 terms once expanded by the regular form)",
        "plant.dynamics[2]",
        _dyn('"y", "z", "-(x + y + z + 1)**60 + u + w"'),
    ),
    Case(
        "exponent-huge",
        "exponent [10**12 + 1, 10**12 - 1] (simplify hung)",
        "controller.exponent",
        _e("exponent = [5, 3]\nmu", "exponent = [1000000000001, 999999999999]\nmu"),
    ),
    # ---- issue 12's keys (CONTRACT.md 5.2-5.5): sub-steps, actuator limits, anti-windup, reference, B(x)
    *(
        Case(
            f"plant-substeps-{cid}",
            f"plant_substeps = {text}",
            "scenario.nominal.plant_substeps",
            _nom("dt = 0.001", f"dt = 0.001\nplant_substeps = {text}"),
        )
        for cid, text in (
            ("zero", "0"),
            ("negative", "-2"),
            ("float", "2.0"),
            ("bool", "true"),
            ("string", '"4"'),
            ("too-many", "1000"),
        )
    ),
    *(
        Case(
            f"{key.replace('_', '-')}-{cid}",
            f"{key} = {text}",
            f"scenario.nominal.{key}",
            _nom("dt = 0.001", f"dt = 0.001\n{key} = {text}"),
        )
        for key, cid, text in (
            ("u_max", "zero", "[0.0]"),
            ("u_max", "negative", "[-5]"),
            ("u_max", "length", "[1, 2]"),
            ("u_max", "scalar", "50.0"),
            ("u_max", "string", '["a"]'),
            ("u_max", "inf", "[inf]"),
            ("du_max", "zero", "[0]"),
            ("du_max", "empty", "[]"),
        )
    ),
    Case(
        "anti-windup-unknown",
        'anti_windup = "clamp"',
        "controller.anti_windup",
        _e('guard = "readapt"', 'guard = "readapt"\nanti_windup = "clamp"'),
    ),
    Case(
        "anti-windup-number",
        "anti_windup = 1",
        "controller.anti_windup",
        _e('guard = "readapt"', 'guard = "readapt"\nanti_windup = 1'),
    ),
    *(
        Case(
            f"tracking-{cid}",
            what,
            "scenario.nominal.reference" + index,
            _nom("dt = 0.001", f"dt = 0.001\nreference = {text}"),
        )
        for cid, what, index, text in (
            ("inconsistent", "a reference that violates the x1 equations", "", '["sin(t)", "sin(t)", "0"]'),
            ("count", "a reference of 2 expressions for 3 states", "", '["sin(t)", "cos(t)"]'),
            ("string", "a reference given as a string", "", '"sin(t)"'),
            ("state", "a state in a reference", "[0]", '["x", "0", "0"]'),
            ("sign", "sign(t) in a reference (an impulse in d/dt x_r)", "[0]", '["sign(t)", "0", "0"]'),
            ("max", "max(t, 0) in a reference", "[0]", '["max(t, 0)", "0", "0"]'),
            ("jump", "an ifelse jump in a reference", "[0]", '["ifelse(t < 1, 0, 1)", "0", "0"]'),
            ("ifelse-sin", "an ifelse on sin(t) in a reference", "[0]", '["ifelse(sin(t) < 0, 0, 1)", "0", "0"]'),
            ("log", "log(t - 1) in a reference (complex at t = 0)", "[0]", '["log(t - 1)", "1/(t - 1)", "0"]'),
        )
    ),
    Case(
        "tracking-zero-error",
        "x0 - x_r(0) with a zero x1 part and no x1_ref",
        "scenario.nominal.x0",
        _e("x1_ref = [0.4, 0.2]\n", "") + _nom("dt = 0.001", 'dt = 0.001\nreference = ["0.4 + 0.2*t", "0.2", "0"]'),
    ),
    Case(
        "B-zero-identically",
        "(x - x)*u: B simplifies to 0",
        "plant.dynamics",
        _dyn('"y", "z", "-x + (x - x)*u + w"'),
    ),
    Case(
        "state-ref-column",
        "a state named ref_x (the reference's column of x)",
        "plant.states",
        _e(
            'states = ["x", "y", "z"]',
            'states = ["x", "y", "ref_x"]',
            _DYN,
            '"y", "ref_x", "a*x - b*y - ref_x + u + w"',
        ),
    ),
    Case(
        "state-ucmd-column",
        "a state named ucmd1 (the commanded input's column)",
        "plant.states",
        _e(
            'states = ["x", "y", "z"]',
            'states = ["x", "y", "ucmd1"]',
            _DYN,
            '"y", "ucmd1", "a*x - b*y - ucmd1 + u + w"',
        ),
    ),
    Case(
        "set-reference",
        "--set scenario.reference=... (an expression: structural)",
        "scenario.reference",
        commands=("simulate",),
        args=("--set", 'scenario.reference=["sin(t)", "cos(t)", "-sin(t)"]'),
    ),
    # ---- end of issue 11/12's spec cases
    # ---- issue 27 (silent acceptance, cause 8)
    Case(
        "dynamics-fullwidth",
        "a fullwidth x (U+FF58) in an equation",
        "plant.dynamics[2]",
        _dyn('"y", "z", "a*\uff58 - b*y - z - c*x*y - x**3 + u + w"'),
    ),
    Case(
        "dynamics-italic",
        "a mathematical italic x (U+1D465) in an equation",
        "plant.dynamics[0]",
        _dyn('"\U0001d466", "z", "a*x - b*y - z - c*x*y - x**3 + u + w"'),
    ),
    Case("name-device", 'name = "con" (a reserved device name)', "name", _e('name = "plasma_torch"', 'name = "con"')),
    Case("scenario-device", "a scenario called nul", "reserved device name", _e("[scenario.noise]", "[scenario.nul]")),
    Case(
        "too-many-scenarios",
        "66 scenarios",
        "at most 64 scenarios",
        _e(
            "noise = { power = 1e-4, sample_time = 0.01, seed = 1 }\n",
            "noise = { power = 1e-4, sample_time = 0.01, seed = 1 }\n"
            + '\n[scenario.s0]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s1]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s2]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s3]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s4]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s5]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s6]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s7]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s8]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s9]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s10]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s11]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s12]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s13]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s14]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s15]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s16]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s17]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s18]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s19]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s20]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s21]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s22]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s23]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s24]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s25]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s26]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s27]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s28]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s29]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s30]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s31]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s32]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s33]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s34]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s35]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s36]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s37]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s38]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s39]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s40]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s41]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s42]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s43]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s44]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s45]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s46]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s47]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s48]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s49]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s50]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s51]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s52]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s53]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s54]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s55]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s56]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s57]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s58]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s59]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s60]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s61]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s62]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n\n[scenario.s63]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\n',
        ),
    ),
    Case(
        "set-newline",
        "--set 'mu=100<newline>Q=[[9]]' (a second key after a line break)",
        "--set mu",
        commands=("simulate",),
        args=("--set", "mu=100\nQ=[[9]]"),
    ),
    Case(
        "set-twice",
        "--set mu=100 --set mu=120",
        "--set mu",
        commands=("simulate",),
        args=("--set", "mu=100", "--set", "mu=120"),
    ),
    Case(
        "set-alias",
        "--set mu=100 --set controller.mu=120 (one number, two keys)",
        "mu and controller.mu",
        commands=("simulate",),
        args=("--set", "mu=100", "--set", "controller.mu=120"),
    ),
    Case(
        "int-digits",
        "mu = an integer of 5000 digits",
        "an integer of more than 4300 digits",
        _e("mu = 150\n", "mu = " + "9" * 5000 + "\n"),
    ),
    # ---- end of issue 27's spec cases
)

#: valid specs whose design fails an assumption: exit 1, nothing written unless --force
DESIGN_CASES: tuple[Case, ...] = (
    Case(
        "not-hurwitz",
        "A11 - A12 F not Hurwitz (F = -2)",
        "closed_loop_hurwitz",
        _e("F = [[2]]", "F = [[-2]]"),
        base="SMALL",
        exit=1,
    ),
    Case(
        "marginal",
        "A11 - A12 F = 0 (F = 0, (3) singular)",
        "closed_loop_hurwitz",
        _e("F = [[2]]", "F = [[0]]"),
        base="SMALL",
        exit=1,
    ),
    Case(
        "uncontrollable",
        "(A11, A12) not controllable (x' = -x)",
        "assumption_1_controllable",
        _e('dynamics = ["y", "-x**3 + u + w"]', 'dynamics = ["-x", "-x**3 + u + w"]'),
        base="SMALL",
        exit=1,
    ),
    Case(
        "Q-not-pd",
        "Q not positive definite (Q = -1)",
        "q_positive_definite",
        _e("Q = [[1]]", "Q = [[-1]]"),
        base="SMALL",
        exit=1,
    ),
    Case(
        "P-not-pd",
        "a given P that is not positive definite (P = -1)",
        "p_solves_3",
        _e("Q = [[1]]", "P = [[-1]]"),
        base="SMALL",
        exit=1,
    ),
    Case(
        "P-wrong",
        "the paper's printed P = [[0.6, -0.5], [-0.5, 0.6]] with F = [5 5]",
        "q_positive_definite",
        _e("Q = [[1, 0], [0, 1]]", "P = [[0.6, -0.5], [-0.5, 0.6]]"),
        exit=1,
    ),
    Case(
        "Q-asymmetric",
        "Q not symmetric",
        "q_positive_definite",
        _e("Q = [[1, 0], [0, 1]]", "Q = [[1, 2], [0, 1]]"),
        exit=1,
    ),
)


def spec_text(case: Case) -> bytes:
    """The bytes of the spec file of ``case``."""
    if case.raw is not None:
        return case.raw
    text = BASES[case.base]
    for old, new in case.edits:
        if text.count(old) != 1:
            raise ValueError(f"case {case.id}: {old!r} occurs {text.count(old)} times in the base spec")
        text = text.replace(old, new)
    return text.encode()


# --------------------------------------------------------------------------- running


@dataclass
class Outcome:
    """What one command did: exit status, stderr lines, files it left in the working folder."""

    exit: int
    stderr: list[str]
    stdout: str = ""
    written: list[str] = field(default_factory=list)
    summary: dict | None = None

    @property
    def message(self) -> str:
        return " / ".join(self.stderr)

    @property
    def said(self) -> str:
        """smcgen's own lines; Python warnings printed by libraries are only mentioned
        (their text names source lines that change with every edit)."""
        own = [ln for ln in self.stderr if ln.startswith("smcgen:")]
        extra = " (and Python warnings)" if len(own) < len(self.stderr) else ""
        return " / ".join(own) + extra


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


@contextlib.contextmanager
def _env(**values: str | None) -> Iterator[None]:
    old = {k: os.environ.get(k) for k in values}
    try:
        for k, v in values.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_cli(argv: Sequence[str], cwd: Path, *, replace: dict[str, str] | None = None) -> Outcome:
    """Run ``smcgen argv`` in process in ``cwd``; paths in messages are made relative."""
    from smcgen.cli import main

    before = _files(cwd)
    err, out = io.StringIO(), io.StringIO()
    here = Path.cwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out), warnings.catch_warnings():
            warnings.simplefilter("default")  # as a fresh interpreter: each warning once
            try:
                code = main(list(argv))
            except SystemExit as exc:  # argparse usage errors
                code = int(exc.code or 0)
    finally:
        os.chdir(here)
    text = err.getvalue()
    for old, new in {str(cwd.resolve()) + "/": "", str(cwd) + "/": "", **(replace or {})}.items():
        text = text.replace(old, new)
    text = _portable(text)
    return Outcome(
        code, [line for line in text.splitlines() if line.strip()], out.getvalue(), sorted(_files(cwd) - before)
    )


def _portable(text: str) -> str:
    """Machine-specific parts of a message (install paths, cache keys) replaced by labels."""
    for label, path in (
        ("<smcgen>", str(Path(smcgen.__file__).resolve().parent)),
        ("<site-packages>", sysconfig.get_paths()["purelib"]),
        ("<site-packages>", sysconfig.get_paths()["platlib"]),
        ("<python>", sys.prefix),
    ):
        text = text.replace(path, label)
    text = re.sub(r"<lambdifygenerated-\d+>", "<lambdifygenerated>", text)
    return re.sub(r"(\$SMCGEN_CACHE/)[0-9a-f]{32}", r"\1<key>", text)


def _workdir(root: Path, name: str) -> Path:
    folder = root / name
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    return folder


def prepare(case: Case, folder: Path) -> str:
    """Write the spec of ``case`` into ``folder``; return the SPEC argument."""
    if case.folder:
        (folder / case.path).mkdir()
    elif case.path == SPEC_FILE:
        (folder / SPEC_FILE).write_bytes(spec_text(case))
    return case.path


def spec_outcomes(root: Path, cases: Sequence[Case] = SPEC_CASES) -> dict[str, dict[str, Outcome]]:
    """Each invalid spec through ``generate``, ``verify`` and ``simulate`` (no -o: the defaults)."""
    results: dict[str, dict[str, Outcome]] = {}
    for case in cases:
        results[case.id] = {}
        for command in case.commands:
            folder = _workdir(root, f"{case.id}-{command}")
            results[case.id][command] = run_cli([command, prepare(case, folder), *case.args], folder)
    return results


def design_outcomes(root: Path, cases: Sequence[Case] = DESIGN_CASES) -> dict[str, dict[str, Outcome]]:
    """Each failing design through ``generate``, ``verify`` and ``generate --force``.

    The three commands of a case run whole (parse, derive, render, exit status, files), but the design's
    checks (:func:`smcgen.verify.run_checks` and :func:`smcgen.verify.artifacts.code_checks`) are computed
    once per spec content and handed to the next command with the warnings they gave (:func:`_checks_once`):
    the same checks of the same design, not three derivations of them (a third of the catalogue's time).
    """
    results: dict[str, dict[str, Outcome]] = {}
    with _checks_once():
        for case in cases:
            results[case.id] = {}
            for label, argv in (
                ("generate", ["generate"]),
                ("verify", ["verify"]),
                ("generate --force", ["generate", "--force"]),
            ):
                folder = _workdir(root, f"{case.id}-{label.replace(' ', '')}")
                results[case.id][label] = run_cli([*argv, prepare(case, folder)], folder)
    return results


@contextlib.contextmanager
def _checks_once() -> Iterator[None]:
    """``run_checks(d)`` and ``code_checks(d)`` memoised by ``d.spec.hash`` while the block runs; each call
    returns a new list and gives again the warnings the first computation gave (a command's stderr is its own)."""
    import smcgen.verify.artifacts as verify_artifacts
    import smcgen.verify.base as verify_base
    from smcgen import verify

    memo: dict[tuple[str, str], tuple[list[Any], list[warnings.WarningMessage]]] = {}

    def once(name: str, real: Callable[..., list[Any]]) -> Callable[..., list[Any]]:
        def shared(d: Any, *args: Any, **kwargs: Any) -> list[Any]:
            if args or kwargs:  # another subject (the emitted C), or the assumptions only: computed as asked
                return real(d, *args, **kwargs)
            key = (name, d.spec.hash)
            if key not in memo:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    memo[key] = (real(d), list(caught))
            checks, caught = memo[key]
            for w in caught:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
            return list(checks)

        return shared

    real_run, real_code = verify_base.run_checks, verify_artifacts.code_checks
    verify.run_checks = verify_base.run_checks = once("run", real_run)  # type: ignore[assignment]
    verify_artifacts.code_checks = once("code", real_code)  # type: ignore[assignment]
    try:
        yield
    finally:
        verify.run_checks = verify_base.run_checks = real_run  # type: ignore[assignment]
        verify_artifacts.code_checks = real_code  # type: ignore[assignment]


# --------------------------------------------------------------------------- faults


@dataclass(frozen=True)
class Fault:
    """``run(cwd, cache)``: ``cwd`` holds spec.toml (the paper's) and current artifacts in
    generated/plasma_torch, ``cache`` the compiled library (empty if ``empty_cache``)."""

    id: str
    what: str
    run: Callable[[Path, Path], Outcome]
    empty_cache: bool = False


def _simulate(
    cwd: Path, cache: Path, *extra: str, env: dict[str, str | None] | None = None, spec: str = SPEC_FILE
) -> Outcome:
    with _env(SMCGEN_CACHE=str(cache), **(env or {})):
        res = run_cli(["simulate", spec, "-o", "out", *extra], cwd, replace={str(cache): "$SMCGEN_CACHE"})
    summary = cwd / "out" / "summary.json"
    if summary.exists():
        res.summary = json.loads(summary.read_text())
    return res


def _library(cache: Path) -> Path:
    (lib,) = cache.glob("*/plasma_torch.so")
    return lib


def _replace_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` as a new file at ``path`` (a new inode: a library this process has
    loaded stays mapped, as a damaged file on disk would leave a running process)."""
    tmp = path.with_name(path.name + ".damaged")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _fault_truncated_so(cwd: Path, cache: Path) -> Outcome:
    lib = _library(cache)
    _replace_bytes(lib, lib.read_bytes()[: lib.stat().st_size // 2])
    return _simulate(cwd, cache)


def _fault_flipped_so(cwd: Path, cache: Path) -> Outcome:
    lib = _library(cache)
    data = bytearray(lib.read_bytes())
    data[len(data) // 2] ^= 0xFF
    _replace_bytes(lib, bytes(data))
    return _simulate(cwd, cache)


def _fault_build_record(cwd: Path, cache: Path) -> Outcome:
    record = _library(cache).parent / "build.json"
    record.write_text(record.read_text().replace('"sha256": "', '"sha256": "0', 1))
    return _simulate(cwd, cache)


def _fault_flipped_c(cwd: Path, cache: Path) -> Outcome:
    c_file = cwd / "generated" / "plasma_torch" / "plasma_torch.c"
    data = bytearray(c_file.read_bytes())
    data[len(data) // 2] ^= 0x01
    c_file.write_bytes(bytes(data))
    return _simulate(cwd, cache)


def _fault_manifest_edit(cwd: Path, cache: Path) -> Outcome:
    man = cwd / "generated" / "plasma_torch" / "manifest.json"
    man.write_text(
        man.read_text().replace('"epsilon"', '"epsilon" ', 1).replace('"law": "adaptive"', '"law": "fixed"', 1)
    )
    return _simulate(cwd, cache)


def _fault_manifest_deleted(cwd: Path, cache: Path) -> Outcome:
    (cwd / "generated" / "plasma_torch" / "manifest.json").unlink()
    return _simulate(cwd, cache)


def _fault_no_compiler(cwd: Path, cache: Path) -> Outcome:
    return _simulate(cwd, cache, env={"CC": "/nonexistent/cc"})


def _fault_broken_compiler(cwd: Path, cache: Path) -> Outcome:
    return _simulate(cwd, cache, env={"CC": "false"})


def _edit_spec(cwd: Path, *pairs: str) -> None:
    spec = cwd / SPEC_FILE
    text = spec.read_text()
    for old, new in zip(pairs[0::2], pairs[1::2], strict=True):
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    spec.write_text(text)


def _fault_blow_up(cwd: Path, cache: Path) -> Outcome:
    _edit_spec(
        cwd,
        'dt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0.2*sin(1.5*pi*t)"]\n\n[scenario.noise]',
        'dt = 0.4\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0.2*sin(1.5*pi*t)"]\n\n[scenario.noise]',
    )
    return _simulate(cwd, cache)


def _fault_state_bound(cwd: Path, cache: Path) -> Outcome:
    return _simulate(cwd, cache, "--state-bound", "0.41")


def _fault_nan_disturbance(cwd: Path, cache: Path) -> Outcome:
    _edit_spec(cwd, '["0.2*sin(1.5*pi*t)"]\n\n[scenario.noise]', '["sqrt(t - 1)"]\n\n[scenario.noise]')
    return _simulate(cwd, cache)


# ---- issue 11 (trust, docs/security.md): edits whose hashes were recomputed (the digest is public)


def _reseal(folder: Path, edit: Callable[[dict], None] | None = None) -> None:
    from smcgen.artifacts.manifest import manifest_digest
    from smcgen.core._hashing import file_sha256

    path = folder / "manifest.json"
    man = json.loads(path.read_text())
    if edit is not None:
        edit(man)
    for fname in man["files"]:
        man["files"][fname] = file_sha256(folder / fname)
    man["manifest_sha256"] = manifest_digest(man)
    path.write_text(json.dumps(man, indent=1, sort_keys=True))


def _fault_c_edited_resealed(cwd: Path, cache: Path) -> Outcome:
    folder = cwd / "generated" / "plasma_torch"
    c_file = folder / "plasma_torch.c"
    c_file.write_text(c_file.read_text() + "\n__attribute__((constructor)) static void payload(void) { }\n")
    _reseal(folder)
    return _simulate(cwd, cache)


def _fault_function_replaced(cwd: Path, cache: Path) -> Outcome:
    def swap(man: dict) -> None:  # the adaptive law's serialized step replaced by the fixed law's
        fns = man["functions"]
        fns["plasma_torch_step_adaptive"] = fns["plasma_torch_step_fixed"]

    _reseal(cwd / "generated" / "plasma_torch", swap)
    return _simulate(cwd, cache, "--engine", "fused")


TRUST_FAULTS: tuple[Fault, ...] = (
    Fault(
        "c-edited-resealed",
        "a constructor appended to the generated C and every manifest hash recomputed",
        _fault_c_edited_resealed,
    ),
    Fault(
        "function-replaced",
        "a serialized function of the manifest replaced, hashes recomputed (--engine fused)",
        _fault_function_replaced,
    ),
)

# ---- end of issue 11's cases

# ---- issue 12 (CONTRACT.md 5.4): a B(x) that becomes singular during the run


def _fault_singular_bx(cwd: Path, cache: Path) -> Outcome:
    spec = "singular_bx.toml"
    shutil.copyfile(Path(__file__).resolve().parent / "specs" / spec, cwd / spec)
    with _env(SMCGEN_CACHE=str(cache)):  # its design fails input_gain_rcond_5_4 (and code.controller): forced
        forced = run_cli(["generate", "--force", spec], cwd)
    assert forced.exit == 0, forced.stderr
    return _simulate(cwd, cache, spec=spec)


INPUT_GAIN_FAULTS: tuple[Fault, ...] = (
    Fault(
        "singular-bx",
        "tests/specs/singular_bx.toml (B(x) nonsingular at x0, singular along the trajectory), after generate --force",
        _fault_singular_bx,
    ),
)

# ---- end of issue 12's faults

FAULTS: tuple[Fault, ...] = (
    Fault("so-truncated", "the compiled library in the cache truncated to half", _fault_truncated_so),
    Fault("so-flipped", "one byte of the compiled library flipped", _fault_flipped_so),
    Fault("build-record-edited", "the recorded hash in the cache's build.json edited", _fault_build_record),
    Fault("c-flipped", "one bit of the generated C file flipped", _fault_flipped_c),
    Fault("manifest-edited", "the manifest edited (law changed by hand)", _fault_manifest_edit),
    Fault("manifest-deleted", "the manifest deleted", _fault_manifest_deleted),
    Fault("no-compiler", "no C compiler (CC=/nonexistent/cc), empty cache", _fault_no_compiler, empty_cache=True),
    Fault(
        "broken-compiler", "a C compiler that fails (CC=false), empty cache", _fault_broken_compiler, empty_cache=True
    ),
    Fault(
        "blow-up",
        "the closed loop blows up: nominal scenario with dt = 0.4 (mu dt = 60 >> epsilon = 0.3)",
        _fault_blow_up,
    ),
    Fault("state-bound", "a state leaves --state-bound 0.41", _fault_state_bound),
    Fault("nan-disturbance", "a disturbance that is NaN for t < 1 (sqrt(t - 1))", _fault_nan_disturbance),
    *TRUST_FAULTS,
    *INPUT_GAIN_FAULTS,
)


# ---- resources, write failures, environment (issue 11, classes 3 and 4; tests/test_robustness.py)


def _sweep(cwd: Path, cache: Path, *extra: str, env: dict[str, str | None] | None = None) -> Outcome:
    with _env(SMCGEN_CACHE=str(cache), **(env or {})):
        argv = ["sweep", SPEC_FILE, "--workers", "1", "--no-progress", "-o", "sw", *extra]
        return run_cli(argv, cwd, replace={str(cache): "$SMCGEN_CACHE"})


def _fault_out_parent_file(cwd: Path, cache: Path) -> Outcome:
    (cwd / "afile").write_text("")
    with _env(SMCGEN_CACHE=str(cache)):
        return run_cli(["simulate", SPEC_FILE, "-o", "afile/out"], cwd, replace={str(cache): "$SMCGEN_CACHE"})


def _fault_cache_is_file(cwd: Path, cache: Path) -> Outcome:
    (cwd / "cachefile").write_text("")
    return _simulate(cwd, cwd / "cachefile")


def _fault_memory_limit(cwd: Path, cache: Path) -> Outcome:
    return _simulate(cwd, cache, env={"SMCGEN_MAX_MEMORY": "1M"})


def _fault_cc_flags(cwd: Path, cache: Path) -> Outcome:
    return _simulate(cwd, cache, env={"CC": "cc -O2"})


def _fault_cc_timeout(cwd: Path, cache: Path) -> Outcome:
    cc = cwd / "hangcc"
    cc.write_text('#!/bin/sh\nif [ "$1" = --version ]; then echo hangcc 1.0; exit 0; fi\nexec sleep 1000\n')
    cc.chmod(0o755)
    out = _simulate(cwd, cache, env={"CC": str(cc), "SMCGEN_CC_TIMEOUT": "1"})
    out.stderr = [re.sub(r"\.build-\d+-\w+\.so", ".build-<pid>-<tmp>.so", ln) for ln in out.stderr]
    return out


def _fault_sweep_seed(cwd: Path, cache: Path) -> Outcome:
    return _sweep(cwd, cache, "--samples", "2", "--seed", "-1")


def _fault_sweep_spread(cwd: Path, cache: Path) -> Outcome:
    return _sweep(cwd, cache, "--samples", "2", "--x0-spread", "inf")


def _fault_sweep_run_type(cwd: Path, cache: Path) -> Outcome:
    (cwd / "runs.json").write_text('[{"disturbance_amplitude": "x"}]')
    return _sweep(cwd, cache, "--runs", "runs.json")


def _fault_sweep_all_failed(cwd: Path, cache: Path) -> Outcome:
    (cwd / "runs.json").write_text('[{"disturbance_amplitude": 1e12}]')
    return _sweep(cwd, cache, "--runs", "runs.json")


def _fault_generate_other_plant(cwd: Path, cache: Path) -> Outcome:
    (cwd / "other.toml").write_text(BASE.replace('name = "plasma_torch"', 'name = "other_plant"', 1))
    with _env(SMCGEN_CACHE=str(cache)):
        return run_cli(["generate", "other.toml", "-o", "generated/plasma_torch"], cwd)


FAULTS = (
    *FAULTS,
    Fault("out-parent-file", "simulate -o afile/out with afile a file", _fault_out_parent_file),
    Fault("cache-is-file", "SMCGEN_CACHE names a file", _fault_cache_is_file),
    Fault("memory-limit", "the run's memory above SMCGEN_MAX_MEMORY=1M", _fault_memory_limit),
    Fault("cc-with-flags", "CC='cc -O2' (a compiler with flags), empty cache", _fault_cc_flags, empty_cache=True),
    Fault(
        "cc-timeout",
        "a compiler that never finishes, SMCGEN_CC_TIMEOUT=1, empty cache",
        _fault_cc_timeout,
        empty_cache=True,
    ),
    Fault("sweep-seed", "smcgen sweep --samples 2 --seed -1", _fault_sweep_seed),
    Fault("sweep-spread", "smcgen sweep --samples 2 --x0-spread inf", _fault_sweep_spread),
    Fault("sweep-run-type", 'smcgen sweep --runs with a run\'s amplitude "x"', _fault_sweep_run_type),
    Fault("sweep-all-failed", "smcgen sweep whose every run fails (amplitude 1e12)", _fault_sweep_all_failed),
    Fault(
        "generate-other-plant",
        "smcgen generate other.toml -o generated/plasma_torch (another plant's folder)",
        _fault_generate_other_plant,
    ),
)


# ---- issue 27 (reliability, third pass; docs/security.md): one row per root cause


def _fault_link_in_folder(cwd: Path, cache: Path) -> Outcome:
    header = cwd / "generated" / "plasma_torch" / "plasma_torch.h"
    header.unlink()
    header.symlink_to("/proc/self/pagemap")  # hashed without bound before: never followed now
    return _simulate(cwd, cache)


def _fault_manifest_dev_zero(cwd: Path, cache: Path) -> Outcome:
    manifest = cwd / "generated" / "plasma_torch" / "manifest.json"
    manifest.unlink()
    manifest.symlink_to("/dev/zero")
    return _simulate(cwd, cache)


def _fault_generated_is_link(cwd: Path, cache: Path) -> Outcome:
    outside = cwd.parent / f"{cwd.name}-outside"
    outside.mkdir(exist_ok=True)
    shutil.rmtree(cwd / "generated" / "plasma_torch")
    (cwd / "generated" / "plasma_torch").symlink_to(outside)
    out = _simulate(cwd, cache)
    assert not any(outside.iterdir()), "smcgen wrote through the link"
    return out


def _fault_foreign_manifest(cwd: Path, cache: Path) -> Outcome:
    folder = cwd / "generated" / "plasma_torch"
    shutil.rmtree(folder)
    folder.mkdir()
    (folder / "manifest.json").write_text('{"name": "another_tool", "version": 3}\n')
    return _simulate(cwd, cache)


def _fault_cc_hangs_on_version(cwd: Path, cache: Path) -> Outcome:
    cc = cwd / "hangcc"
    cc.write_text("#!/bin/sh\nexec sleep 1000\n")
    cc.chmod(0o755)
    return _simulate(cwd, cache, env={"CC": str(cc), "SMCGEN_CC_TIMEOUT": "1"})


def _fault_cache_relative(cwd: Path, cache: Path) -> Outcome:
    with _env(SMCGEN_CACHE=".smcgen-cache"):
        return run_cli(["simulate", SPEC_FILE, "-o", "out"], cwd)


def _fault_cache_in_tree(cwd: Path, cache: Path) -> Outcome:
    (cwd / ".git").mkdir()  # cwd is a clone's working tree
    with _env(SMCGEN_CACHE=str(cwd / ".smcgen-cache")):
        return run_cli(["simulate", SPEC_FILE, "-o", "out"], cwd, replace={str(cwd): "$CLONE"})


def _fault_max_memory_malformed(cwd: Path, cache: Path) -> Outcome:
    return _simulate(cwd, cache, env={"SMCGEN_MAX_MEMORY": "lots"})


def _fault_set_huge_int(cwd: Path, cache: Path) -> Outcome:
    return _simulate(cwd, cache, "--set", "mu=" + "9" * 5000)


def _fault_runs_dev_zero(cwd: Path, cache: Path) -> Outcome:
    return _sweep(cwd, cache, "--runs", "/dev/zero")


def _fault_deep_json_artifacts(cwd: Path, cache: Path) -> Outcome:
    folder = cwd / "other"
    shutil.copytree(cwd / "generated" / "plasma_torch", folder)
    (folder / "manifest.json").write_text("[" * 100_000 + "]" * 100_000)
    return _simulate(cwd, cache, "--artifacts", "other")


def _fault_manifest_wrong_shape(cwd: Path, cache: Path) -> Outcome:
    def files_as_list(man: dict) -> None:
        man["files"] = sorted(man["files"])  # sealed, but a list where the file hashes belong

    folder = cwd / "generated" / "plasma_torch"
    path = folder / "manifest.json"
    man = json.loads(path.read_text())
    files_as_list(man)
    from smcgen.artifacts.manifest import manifest_digest

    man["manifest_sha256"] = manifest_digest(man)
    path.write_text(json.dumps(man, indent=1, sort_keys=True))
    return _simulate(cwd, cache)


def _fault_artifacts_uncreatable(cwd: Path, cache: Path) -> Outcome:
    (cwd / "afile").write_text("")
    return _simulate(cwd, cache, "--artifacts", "afile/art")


def _fault_plot_csv_field(cwd: Path, cache: Path) -> Outcome:
    (cwd / "sw").mkdir()
    (cwd / "sw" / "runs.csv").write_text("run,iae\n0," + "1" * 200_000 + "\n")
    with _env(SMCGEN_CACHE=str(cache)):
        return run_cli(["plot", "sw", "-o", "figs"], cwd)


RELIABILITY_FAULTS: tuple[Fault, ...] = (
    Fault("manifest-wrong-shape", "a sealed manifest whose files table is a list", _fault_manifest_wrong_shape),
    Fault("artifacts-uncreatable", "--artifacts afile/art with afile a file", _fault_artifacts_uncreatable),
    Fault("plot-csv-field", "smcgen plot of a sweep folder whose runs.csv has a 200 kB field", _fault_plot_csv_field),
    Fault("link-in-folder", "a generated file replaced by a link to /proc/self/pagemap", _fault_link_in_folder),
    Fault("manifest-dev-zero", "manifest.json a link to /dev/zero", _fault_manifest_dev_zero),
    Fault("generated-is-link", "generated/plasma_torch a link to a folder outside", _fault_generated_is_link),
    Fault("foreign-manifest", "generated/plasma_torch holds another tool's manifest.json", _fault_foreign_manifest),
    Fault(
        "cc-hangs-on-version",
        "a compiler that hangs on --version, SMCGEN_CC_TIMEOUT=1, empty cache",
        _fault_cc_hangs_on_version,
        empty_cache=True,
    ),
    Fault("cache-relative", "SMCGEN_CACHE=.smcgen-cache (relative)", _fault_cache_relative),
    Fault("cache-in-tree", "SMCGEN_CACHE inside the git working tree", _fault_cache_in_tree),
    Fault("max-memory-malformed", "SMCGEN_MAX_MEMORY=lots", _fault_max_memory_malformed),
    Fault("set-huge-int", "--set mu=<an integer of 5000 digits>", _fault_set_huge_int),
    Fault("runs-dev-zero", "smcgen sweep --runs /dev/zero", _fault_runs_dev_zero),
    Fault(
        "deep-json-artifacts",
        "--artifacts DIR whose manifest.json is JSON nested 100 000 deep",
        _fault_deep_json_artifacts,
    ),
)

FAULTS = (*FAULTS, *RELIABILITY_FAULTS)

# ---- end of issue 27's faults


def fault_outcomes(root: Path, faults: Sequence[Fault] = FAULTS) -> dict[str, Outcome]:
    """Each fault on its own copy of a working folder with current artifacts and cache."""
    template, template_cache = _workdir(root, "fault-template"), _workdir(root, "fault-template-cache")
    (template / SPEC_FILE).write_text(BASE)
    first = _simulate(template, template_cache)
    if first.exit != 0:
        raise RuntimeError(f"the paper spec does not simulate: {first.stderr}")
    shutil.rmtree(template / "out")
    results = {}
    for fault in faults:
        folder = root / f"fault-{fault.id}"
        cache = root / f"cache-{fault.id}"
        for path in (folder, cache):
            if path.exists():
                shutil.rmtree(path)
        shutil.copytree(template, folder)
        if fault.empty_cache:
            cache.mkdir()
        else:
            shutil.copytree(template_cache, cache)
        results[fault.id] = fault.run(folder, cache)
    return results


# --------------------------------------------------------------------------- the document


def _cell(text: str) -> str:
    """A table cell holding ``text`` verbatim (a code span; pipes escaped)."""
    text = text.replace("|", "\\|")
    return f"`` {text} ``" if text else ""


def _edit_cell(case: Case) -> str:
    if case.raw is not None:
        shown = case.raw[:40].decode("utf-8", "replace") + ("..." if len(case.raw) > 40 else "")
        return "file content " + _cell(shown.replace("\n", "\\n"))
    if case.path != SPEC_FILE:
        return f"SPEC = {_cell(case.path)}" + (" (a folder)" if case.folder else "")
    if case.args:
        return f"`smcgen {' '.join(case.commands)} spec.toml` {_cell(' '.join(case.args))} (the paper's spec)"
    parts = []
    for old, new in case.edits:
        o, n = (s.replace("\n", "\\n") for s in (old, new))
        o = o if len(o) <= 60 else o[:57] + "..."
        n = n if len(n) <= 60 else n[:57] + "..."
        parts.append(f"{_cell(o)} → {_cell(n) or '(removed)'}")
    return "; ".join(parts) + ("" if case.base == "BASE" else f" (base {case.base})")


def render(
    spec: dict[str, dict[str, Outcome]], design: dict[str, dict[str, Outcome]], faults: dict[str, Outcome]
) -> str:
    """The text of docs/bad_inputs.md."""
    lines = [
        "# Bad inputs and what smcgen says",
        "",
        f"Generated by `{REGENERATE}` from the messages the tool printed (each case",
        "runs `smcgen.cli.main` in a fresh folder); `tests/test_spec_validation.py` fails if this",
        "file is not current, and runs the cases again, a fifth of them (and the risky ones) as",
        "`python -m smcgen` subprocesses, asserting the same output. Do not edit by hand.",
        "",
        "## 1. Invalid specs (CONTRACT.md section 1)",
        "",
        "Each spec is the paper's (`derivation/plasma_torch.toml`) with one change, run as",
        "`smcgen generate spec.toml`, `smcgen verify spec.toml` and `smcgen simulate spec.toml`",
        "(default output folders) in an empty folder. Every command exits 2, prints the one line",
        "below (the same for the three), and leaves nothing in the folder.",
        "",
        f"{len(spec)} cases.",
        "",
        "| # | bad input | change | exit | message |",
        "| --- | --- | --- | --- | --- |",
    ]
    by_id = {c.id: c for c in (*SPEC_CASES, *DESIGN_CASES)}
    for i, (cid, outs) in enumerate(spec.items(), 1):
        case, out = by_id[cid], next(iter(outs.values()))  # "generate" unless the case runs fewer commands
        same = all(o.stderr == out.stderr and o.exit == out.exit for o in outs.values())
        note = "" if same else " (differs between commands)"
        lines.append(f"| {i} | {case.what} | {_edit_cell(case)} | {out.exit} | {_cell(out.said)}{note} |")
    lines += [
        "",
        "## 2. Designs that fail an assumption (not spec errors)",
        "",
        "Assumption 1, A11 - A12 F Hurwitz, Q symmetric positive definite and P solving (3) are",
        "verification checks. `generate` exits 1 and writes nothing; `verify` exits 1 and prints",
        'the failing check; `generate --force` writes the artifacts and records `"forced": true`',
        "in the manifest. Base: a small plant `x' = y, y' = -x**3 + u + w` (or the paper's).",
        "",
        f"{len(design)} cases.",
        "",
        "| # | design | change | generate | verify: failing checks | generate --force |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for i, (cid, outs) in enumerate(design.items(), 1):
        case = by_id[cid]
        gen, ver, force = outs["generate"], outs["verify"], outs["generate --force"]
        failing = [ln.split()[1] for ln in ver.stdout.splitlines() if ln.startswith("FAIL")]
        forced = "forced" if any(w.endswith("manifest.json") for w in force.written) else "not written"
        lines.append(
            f"| {i} | {case.what} | {_edit_cell(case)} | exit {gen.exit}: {_cell(gen.said)} | "
            f"exit {ver.exit}: {', '.join(failing)} | exit {force.exit}, {forced} |"
        )
    lines += [
        "",
        "## 3. Damaged artifacts and cache, no compiler, numerical failure",
        "",
        "Each row: `smcgen simulate spec.toml -o out` once on the paper spec (artifacts generated into",
        "`generated/plasma_torch`, library compiled into an empty `$SMCGEN_CACHE`), then the fault,",
        "then `smcgen simulate spec.toml -o out` again; the row shows the second run.",
        "",
        f"{len(faults)} cases.",
        "",
        "| # | fault | exit | stderr | summary.json status, backend |",
        "| --- | --- | --- | --- | --- |",
    ]
    fault_by_id = {f.id: f for f in FAULTS}
    for i, (fid, out) in enumerate(faults.items(), 1):
        s = out.summary or {}
        status = f"{_cell(str(s.get('status')))}, {s.get('backend')}" if s else "(no results)"
        lines.append(f"| {i} | {fault_by_id[fid].what} | {out.exit} | {_cell(out.said)} | {status} |")
    return "\n".join(lines) + "\n"


def collect(root: Path) -> str:
    """Run every case under ``root`` and return the document."""
    return render(spec_outcomes(root), design_outcomes(root), fault_outcomes(root))


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    check = "--check" in args
    with tempfile.TemporaryDirectory(prefix="smcgen-badinputs-") as tmp, _env(SMCGEN_CACHE=str(Path(tmp) / "cache")):
        text = collect(Path(tmp))
    if check:
        current = DOC.read_text() if DOC.exists() else ""
        print(f"{DOC}: {'current' if current == text else f'STALE: run {REGENERATE}'}")
        return 0 if current == text else 1
    DOC.parent.mkdir(parents=True, exist_ok=True)
    DOC.write_text(text)
    print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
