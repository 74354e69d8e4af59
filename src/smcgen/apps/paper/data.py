"""The paper's spec, shipped with the package (``smcgen/apps/paper/plasma_torch.toml``), and what section 4 states.

The spec is a byte-identical copy of ``derivation/plasma_torch.toml`` (a test checks it), so that
``smcgen paper`` runs from an installed wheel far from any checkout.  The constants below are the
numbers section 4 prints about its scenarios (the bounds of w, the interval of the abrupt change),
shared by the runner, the claims and the figures.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from importlib import resources
from pathlib import Path

from smcgen import SpecError

__all__ = ["ABRUPT_WINDOW", "PAPER_P", "PAPER_SPEC", "SCENARIOS", "SPEC_RESOURCE", "TRUE_BOUND", "packaged_spec"]

#: where the spec lives in a checkout (shown in reports; the run uses the packaged copy)
PAPER_SPEC = Path("derivation") / "plasma_torch.toml"
#: the packaged copy's resource name
SPEC_RESOURCE = "plasma_torch.toml"
#: |w| <= bound as section 4 states it: 0.2 in 4.2, 7.5 during the abrupt change of 4.3 (b)
TRUE_BOUND = {"nominal": 0.2, "noise": 0.2, "abrupt": 7.5, "noise_abrupt": 7.5}
#: P as section 4.2 prints it (it does not solve (3): docs/paper_audit.md, item P)
PAPER_P = [[0.6, -0.5], [-0.5, 0.6]]
#: the interval of the abrupt change, 5 < t < 10 s (4.3)
ABRUPT_WINDOW = (5.0, 10.0)
#: the spec's scenarios of section 4: 4.2, 4.3 (a) noise, 4.3 (b) abrupt change, and both at once
SCENARIOS = ("nominal", "noise", "abrupt", "noise_abrupt")


@contextlib.contextmanager
def packaged_spec() -> Iterator[Path]:
    """The paper spec shipped with the package, as a file path for the duration of the ``with``."""
    resource = resources.files("smcgen.apps.paper") / SPEC_RESOURCE
    if not resource.is_file():
        raise SpecError(f"the paper spec {SPEC_RESOURCE} is missing from the installed package smcgen.apps.paper")
    with resources.as_file(resource) as path:
        yield Path(path)
