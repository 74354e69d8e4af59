"""The measured tables of docs/normal_form.md: ``python tests/normal_form_tables.py`` prints both (about 30 s).

1. The discrete differentiator's accuracy against dt and noise (smcgen.model.observer.accuracy, L = 1).
2. The paper's plant measuring x only (tests/specs/plasma_x_only.toml) per observer kind and L,
   against the same spec without [observer].
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import smcgen
from smcgen.core._toml import read_toml
from smcgen.model.observer import accuracy
from smcgen.model.spec import parse_spec
from smcgen.verify.artifacts import memory_artifacts

SPEC = Path(__file__).parent / "specs" / "plasma_x_only.toml"


def accuracy_table() -> None:
    print("| k | dt | noise | max error z_0 .. z_k after convergence (f^(k+1) = L/2, L = 1) |")
    print("|---|---|---|---|")
    for k in (1, 2, 3):
        rows = {}
        for dt in (1e-2, 5e-3, 2.5e-3, 1.25e-3):
            rows[(dt, 0.0)] = accuracy(k, 1.0, dt, [(0.0, k + 1)])[0]
        for eps, v in zip((1e-2, 1e-3, 1e-4), accuracy(k, 1.0, 1e-3, [(e, k + 1) for e in (1e-2, 1e-3, 1e-4)])):
            rows[(1e-3, eps)] = v
        for (dt, eps), v in rows.items():
            print(f"| {k} | {dt:g} | {eps:g} | " + ", ".join(f"{e:.2e}" for e in v) + " |")
        a, b = rows[(2.5e-3, 0.0)], rows[(1.25e-3, 0.0)]
        print(
            f"| {k} | order in dt | | "
            + ", ".join(f"{math.log2(x / y):.2f} (theory {k + 1 - j})" for j, (x, y) in enumerate(zip(a, b)))
            + " |"
        )
        a, b = rows[(1e-3, 1e-2)], rows[(1e-3, 1e-4)]
        print(
            f"| {k} | order in noise | | "
            + ", ".join(
                f"{math.log(x / y) / math.log(100):.2f} (theory {(k + 1 - j) / (k + 1):.2f})"
                for j, (x, y) in enumerate(zip(a, b))
            )
            + " |"
        )


def paper_table() -> None:
    base = read_toml(SPEC)

    def run(raw: dict) -> tuple:
        r = smcgen.simulate(memory_artifacts(smcgen.derive(parse_spec(raw))), force=True)
        s = r.summary()
        return s["verdict"], s["iae"], s.get("peak_abs_u")

    full = copy.deepcopy(base)
    full.pop("observer")
    v, iae0, pk = run(full)
    print(f"| full state (plant.output, no observer) | - | {v} | {iae0:.4f} | 1.00 | {pk:.4g} |")
    for kind, L in (
        ("levant_input", 5.0),
        ("levant_input", 20.0),
        ("levant_input", 100.0),
        ("levant", 100.0),
        ("levant", 200.0),
        ("levant", 300.0),
        ("levant", 1000.0),
    ):
        raw = copy.deepcopy(base)
        raw["observer"]["kind"] = kind
        raw["observer"]["L"] = L
        v, iae, pk = run(raw)
        print(f"| {kind} | {L:g} | {v} | {iae:.4g} | {iae / iae0:.2f} | {pk:.4g} |")


if __name__ == "__main__":
    accuracy_table()
    print()
    paper_table()
