"""The pipeline: spec -> design -> checks -> artifacts -> loaded runtime.

Each stage returns a new object.  :func:`ensure_artifacts` is what ``simulate``
uses: it regenerates only when the artifacts are missing or stale, and imports
the derivation (SymPy) only then.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any

from ._hashing import spec_hash
from ._toml import read_toml
from .errors import SmcgenWarning, VerificationError
from .runtime import Artifacts, load_artifacts, stale_reason

__all__ = ["default_artifact_dir", "ensure_artifacts", "generate"]

log = logging.getLogger(__name__)


def default_artifact_dir(name: str) -> Path:
    """``generated/<name>`` under the current folder (CONTRACT.md section 4)."""
    return Path("generated") / name


def generate(spec: Any, out_dir: str | Path | None = None, *, force: bool = False, quiet: bool = False) -> Path:
    """Derive, verify and emit the controller of ``spec`` (a path or a Spec).

    Raises
    ------
    SpecError
        If the spec is invalid (nothing is written).
    VerificationError
        If a design assumption fails and ``force`` is false (nothing is written).
    """
    from .codegen import write_artifacts
    from .design import derive
    from .spec import Spec, load_spec
    from .verify import run_checks

    if not isinstance(spec, Spec):
        spec = load_spec(spec)
    design = derive(spec)
    checks = run_checks(design)
    failed = [c for c in checks if not c.passed and c.assumption]
    if failed and not force:
        lines = "; ".join(f"{c.name} {c.equation}: {c.detail}" for c in failed)
        raise VerificationError(
            f"{spec.name}: the design fails {len(failed)} assumption check(s), nothing written: {lines} "
            "(use --force to emit anyway; the manifest will say so)"
        )
    folder = Path(out_dir) if out_dir is not None else default_artifact_dir(spec.name)
    write_artifacts(design, folder, checks=[c.as_dict() for c in checks], forced=bool(failed))
    if failed:
        names = ", ".join(c.name for c in failed)
        warnings.warn(
            f"{spec.name} emitted although it fails {names} (--force); the manifest records it as forced",
            SmcgenWarning,
            stacklevel=2,
        )
    # a failed check that is not a design assumption (CONTRACT.md section 1) does not stop
    # generation (say, a barrier that cannot hold at this dt), but it is never silent
    others = [c.name for c in checks if not c.passed and not c.assumption]
    if others:
        warnings.warn(
            f"{spec.name}: check(s) {', '.join(others)} failed; `smcgen verify` says why (recorded in the manifest)",
            SmcgenWarning,
            stacklevel=2,
        )
    if not quiet:
        log.info("generated %s into %s", spec.name, folder)
    return folder


def ensure_artifacts(spec_path: str | Path, folder: str | Path | None = None, *, quiet: bool = False) -> Artifacts:
    """Load current artifacts for the spec at ``spec_path``, regenerating them if stale."""
    raw = read_toml(spec_path)
    h = spec_hash(raw)
    name = raw.get("name")
    if folder is None:
        if not isinstance(name, str):
            from .spec import parse_spec

            parse_spec(raw, source=str(spec_path))
        folder = default_artifact_dir(str(name))
    folder = Path(folder)
    reason = stale_reason(folder, h)
    if reason is not None:
        from .spec import parse_spec

        spec = parse_spec(raw, source=str(spec_path))
        if not quiet:
            log.info("regenerating %s (%s)", spec.name, reason)
        generate(spec, folder, quiet=quiet)
    return load_artifacts(folder, spec_hash=h)
