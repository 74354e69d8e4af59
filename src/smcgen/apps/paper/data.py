"""The paper's spec, shipped with the package (``smcgen/apps/paper/plasma_torch.toml``).

A byte-identical copy of ``derivation/plasma_torch.toml`` (a test checks it), so that
``smcgen paper`` runs from an installed wheel far from any checkout.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from importlib import resources
from pathlib import Path

from smcgen.errors import SpecError

__all__ = ["PAPER_SPEC", "SPEC_RESOURCE", "packaged_spec"]

#: where the spec lives in a checkout (shown in reports; the run uses the packaged copy)
PAPER_SPEC = Path("derivation") / "plasma_torch.toml"
#: the packaged copy's resource name
SPEC_RESOURCE = "plasma_torch.toml"


@contextlib.contextmanager
def packaged_spec() -> Iterator[Path]:
    """The paper spec shipped with the package, as a file path for the duration of the ``with``."""
    resource = resources.files("smcgen.apps.paper") / SPEC_RESOURCE
    if not resource.is_file():
        raise SpecError(f"the paper spec {SPEC_RESOURCE} is missing from the installed package smcgen.apps.paper")
    with resources.as_file(resource) as path:
        yield Path(path)
