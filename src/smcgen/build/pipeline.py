"""The pipeline: spec -> design -> checks -> artifacts -> loaded runtime.

Each stage returns a new object.  :func:`ensure_artifacts` is what ``simulate``
uses: it regenerates only when the artifacts are missing or stale, and imports
the derivation (SymPy) only then.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from ..artifacts.manifest import generation_id, inspect_artifacts, key_order
from ..core._hashing import spec_hash
from ..core._toml import read_toml
from ..core.errors import SmcgenError, SmcgenWarning, VerificationError

if TYPE_CHECKING:  # the runtime (CasADi, NumPy) is imported where artifacts are loaded, not by a no-op generate
    from ..runtime.loader import Artifacts

__all__ = ["SOURCE_FILE", "default_artifact_dir", "ensure_artifacts", "generate", "generated_design",
           "recorded_source", "resolve_artifacts"]  # fmt: skip

#: the file in an artifact folder that says which spec file it was made from (issue 22: a folder belongs to
#: its spec); beside the artifacts, not one of them (the manifest and its digest do not change)
SOURCE_FILE = ".source.json"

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
    if isinstance(spec, (str, Path)) and not force:
        current = _current(spec, out_dir)
        if current is not None:  # nothing changed: check the hash, do not derive (no SymPy imported)
            if not quiet:
                log.info("%s is current for %s: nothing to do", current, spec)
            return current
    from ..model.spec import Spec, load_spec

    if not isinstance(spec, Spec):
        spec = load_spec(spec)  # a bad spec is refused before CasADi and the derivation are imported
    folder = Path(out_dir) if out_dir is not None else default_artifact_dir(spec.name)
    from ..artifacts.cache import cached_generation
    from ..artifacts.writer import write_rendered

    gen_id = generation_id(spec.hash, key_order(spec.raw))
    hit = None if force else cached_generation(gen_id)
    if hit is not None:  # this spec content generated before by this code: the same bytes, not derived again
        files, cached, warned = hit
        for message in warned:
            warnings.warn(message, SmcgenWarning, stacklevel=2)
        write_rendered(files, cached, folder)  # logged below as derived: the same files, the same words
    else:
        made = _derive(spec, force)
        write_rendered(made.produced, made.manifest, folder)
        _warn_and_store(spec.name, gen_id, made)
    if not quiet:
        log.info("generated %s into %s", spec.name, folder)
    return folder


@dataclass(frozen=True)
class _Derived:
    """What :func:`_derive` made of a spec: its checks, the warnings they gave, and the rendered artifacts."""

    checks: list[Any]
    caught: list[warnings.WarningMessage]  # every warning of the derivation (already given on)
    failed: list[Any]  # the failed checks that gate generation (emitted anyway: --force)
    produced: Any
    manifest: Any
    emitted: list[Any]  # the emitted C's failed code checks (emitted anyway: --force)


def _derive(spec: Any, force: bool) -> _Derived:
    """Derive the design, run its checks, render the artifacts and check the C; raises where a check that gates
    generation fails and ``force`` is false (nothing written).

    The C is rendered and compiled (into the compile cache) on a thread of its own as soon as the design is
    derived, while the checks run: the compiler works on another core, and the emitted C's checks find its
    library ready (:class:`_CompileAside`).
    """
    from ..core.progress import task
    from ..derivation.design import derive
    from ..emit.codegen import render_artifacts
    from ..verify import run_checks
    from ..verify.artifacts import code_checks, emitted_checks, gates_generation

    aside: _CompileAside | None = None
    with task(f"generating {spec.name}", 4) as step:  # on stderr, where asked (smcgen.core.progress)
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")  # every warning of the derivation seen here, then given on
                step("deriving")
                design = derive(spec)
                aside = _CompileAside(design)
                # the design's checks, then its generated functions against an independent evaluation (issue 10)
                step("design checks")
                checks = run_checks(design)
                _remember(spec, design, checks)
                step("the generated functions against an independent evaluation")
                checks += code_checks(design, roll_with=aside.library())
            for w in caught:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
            failed = [c for c in checks if not c.passed and gates_generation(c)]
            if failed and not force:
                lines = "; ".join(f"{c.name} {c.equation}: {c.detail}" for c in failed)
                raise VerificationError(
                    f"{spec.name}: the design fails {len(failed)} check(s) that gate generation (design "
                    f"assumptions, identities of the derivation, the generated code), nothing written: {lines} "
                    "(use --force to emit anyway; the manifest will say so)"
                )
            step("rendering, compiling and checking the C")
            produced, manifest = render_artifacts(design, checks=[c.as_dict() for c in checks], forced=bool(failed))
            # the C about to be written, compiled and checked like `verify --artifacts` (issue 26): not only the
            # functions in memory; its outcome gates the write but is not in the manifest (sealed with the C's hash)
            emitted = [c for c in emitted_checks(design, produced, manifest, compiled=aside.result) if not c.passed]
        finally:
            if aside is not None:
                aside.join()  # the compile's temporary files removed, whatever stopped this generation
        if emitted and not force:
            lines = "; ".join(f"{c.name}: {c.detail}" for c in emitted)
            raise VerificationError(
                f"{spec.name}: the emitted C fails {len(emitted)} code check(s), nothing written: {lines}"
            )
    return _Derived(checks, caught, failed, produced, manifest, emitted)


#: the designs this process derived in a generation and their design checks, by generation (spec content and
#: key order), the last few: :func:`generated_design` hands them on
_GENERATED: OrderedDict[str, tuple[Any, tuple[Any, ...]]] = OrderedDict()
_GENERATED_MAX = 4


def _generation_key(spec: Any) -> str:
    """The key of :data:`_GENERATED`: the generation of ``spec``'s content with its key order."""
    return generation_id(spec.hash, key_order(spec.raw))


def _remember(spec: Any, design: Any, checks: list[Any]) -> None:
    key = _generation_key(spec)
    _GENERATED[key] = (design, tuple(checks))
    _GENERATED.move_to_end(key)
    while len(_GENERATED) > _GENERATED_MAX:
        _GENERATED.popitem(last=False)


def generated_design(spec: Any) -> tuple[Any, list[Any]] | None:
    """``(derive(spec), run_checks(design))`` as a generation of ``spec`` (a Spec) in this process computed them:
    the same content with the same key order, derived and checked by the same code, so the same objects; None
    where this process has not derived ``spec`` (its artifacts were current or came from the generation cache).

    ``smcgen paper`` generates its spec and then verifies and audits its design: with this, it derives and
    checks it once.  The design is immutable; the list is a new one.
    """
    hit = _GENERATED.get(_generation_key(spec))
    return None if hit is None else (hit[0], list(hit[1]))


class _CompileAside:
    """The design's C compiled through the compile cache on a thread while the checks run.

    The C does not depend on the checks (they go into the manifest only), so it is rendered once the design is
    derived (here, in the calling thread: CasADi is not used from two threads); the thread only waits for the
    compiler, a process of its own on another core.  :meth:`result` hands the library to
    :func:`smcgen.verify.artifacts.emitted_checks` where the C it is given is this C (its SHA-256), re-raising
    the compile's error there, where it is reported as before.
    """

    def __init__(self, design: Any) -> None:
        import hashlib
        import threading

        from ..emit.codegen import render_artifacts

        produced, manifest = render_artifacts(design)
        name = f"{design.spec.name}.c"
        self._sha = hashlib.sha256(produced[name]).hexdigest()
        self._outcome: tuple[Any, BaseException | None] = (None, None)
        self._ready = threading.Event()  # set once the artifacts' C is compiled (or failed to)
        self._thread = threading.Thread(
            target=self._compile, args=(name, produced[name], _grid_sources(manifest)), name="smcgen-compile",
            daemon=True,
        )  # fmt: skip
        self._thread.start()

    def _compile(self, name: str, text: bytes, grids: list[tuple[Path, str]]) -> None:
        import tempfile

        from ..artifacts.cache import compiled_library

        try:
            with tempfile.TemporaryDirectory(prefix="smcgen-early-") as tmp:
                c_file = Path(tmp) / name
                c_file.write_bytes(text)
                self._outcome = (compiled_library(c_file, self._sha), None)
            from ..engines.native import roller

            roller()  # the C loop the code checks roll the library's steps with (compiled once per machine)
        except Exception as exc:  # handed to emitted_checks, which reports a compiler's failure as it always has
            if self._outcome[0] is None:
                self._outcome = (None, exc)
            return
        finally:
            self._ready.set()
        for c_file, digest in grids:  # the disturbance grids the compiled library's checks evaluate w with
            try:
                compiled_library(c_file, digest)
            except Exception:  # where they are needed, the same compile reports its failure
                continue

    def result(self, c_sha256: str) -> tuple[Path, dict[str, Any]] | None:
        """The compiled library of the C with this hash, None where the early compile was of other C."""
        self._thread.join()
        if c_sha256 != self._sha:
            return None
        lib, exc = self._outcome
        if exc is not None:
            raise exc
        return cast(tuple[Path, dict[str, Any]], lib)

    def library(self) -> Path | None:
        """The compiled library of the design's C once it is built (None where it could not be): the code checks
        roll their trajectories with its steps in C."""
        self._ready.wait()
        lib, exc = self._outcome
        return None if exc is not None or lib is None else cast(Path, lib[0])

    def join(self) -> None:
        self._thread.join()


def _grid_sources(manifest: Any) -> list[tuple[Path, str]]:
    """The C files of the native disturbance grids of the manifest's scenarios (:func:`smcgen.engines.native.
    grid_source`), written into the compile cache here, in the calling thread (CasADi writes them)."""
    from ..engines.native import grid_source

    names = sorted({str(s["function"]) for s in manifest["scenarios"].values()})
    try:
        return [grid_source(manifest, w) for w in names]
    except Exception:  # an unwritable cache: the emitted checks meet it and report it
        return []


def _warn_and_store(name: str, gen_id: str, made: _Derived) -> None:
    """After the write: the warnings of what was emitted anyway, or the clean generation kept in the cache.

    The warnings point at :func:`generate`'s caller (``stacklevel=3``: this function, generate, its caller).
    """
    from ..artifacts.cache import store_generation
    from ..verify.artifacts import gates_generation

    checks, caught, failed, emitted = made.checks, made.caught, made.failed, made.emitted
    if emitted:
        warnings.warn(
            f"{name} emitted although its C fails {', '.join(c.name for c in emitted)} (--force)",
            SmcgenWarning,
            stacklevel=3,
        )
    elif all(c.passed for c in checks) and all(issubclass(w.category, SmcgenWarning) for w in caught):
        store_generation(gen_id, made.produced, made.manifest.to_json(), [str(w.message) for w in caught])
    if failed:
        names = ", ".join(c.name for c in failed)
        warnings.warn(
            f"{name} emitted although it fails {names} (--force); the manifest records it as forced",
            SmcgenWarning,
            stacklevel=3,
        )
    # a failed check that is not a design assumption (CONTRACT.md section 1) does not stop
    # generation (say, a barrier that cannot hold at this dt), but it is never silent
    others = [c.name for c in checks if not c.passed and not gates_generation(c)]
    if others:
        warnings.warn(
            f"{name}: check(s) {', '.join(others)} failed; `smcgen verify` says why (recorded in the manifest)",
            SmcgenWarning,
            stacklevel=3,
        )


def _current(spec_path: str | Path, out_dir: str | Path | None) -> Path | None:
    """The artifact folder if it holds current, unforced artifacts for the spec file, else ``None``.

    Current means what :func:`smcgen.artifacts.manifest.inspect_artifacts` checks (the manifest intact, the
    same spec content, generator and CasADi version, every file's hash) and trusted on this machine
    (docs/security.md: otherwise they are written anew, which records them) by this smcgen: the trust
    record's :func:`smcgen.artifacts.cache.code_digest` (the package source and the versions it runs on) is
    this process's, so a changed smcgen never serves the artifacts of the old one (issue 26; a folder
    trusted explicitly, :func:`smcgen.trust`, is the user's decision about those files and stays
    current). Forced artifacts are
    never "current" for a generation without ``force``: that one must run the checks and refuse.
    """
    try:
        raw = read_toml(spec_path)
    except Exception:  # the full path reports a bad spec with its own message
        return None
    name = raw.get("name") if isinstance(raw, dict) else None
    if not isinstance(name, str):
        return None
    folder = Path(out_dir) if out_dir is not None else default_artifact_dir(name)
    man, reason = inspect_artifacts(folder, spec_hash(raw))
    if reason is not None or man is None or man.get("forced"):
        return None
    from ..artifacts.cache import code_digest, trust_record

    record = trust_record(man.digest, dict(man["files"]))
    if record is None:  # not made (or verified) here: write them anew
        return None
    if record.get("how") != "explicit" and record.get("code") != code_digest():
        return None  # made or verified by another smcgen (issue 26): this one generates them (or finds them equal)
    return folder


def ensure_artifacts(spec_path: str | Path, folder: str | Path | None = None, *, quiet: bool = False) -> Artifacts:
    """Current artifacts for the spec at ``spec_path`` in ``folder``, regenerated *into* it if stale.

    What ``smcgen simulate`` does (CONTRACT.md section 4); ``folder`` defaults to
    ``generated/<name>``.  Use :func:`resolve_artifacts` to never write a given folder.
    """
    return resolve_artifacts(spec_path, folder, write=True, quiet=quiet)


def resolve_artifacts(
    spec_path: str | Path,
    folder: str | Path | None = None,
    *,
    write: bool = False,
    quiet: bool = False,
) -> Artifacts:
    """The one artifact lookup of every command (CONTRACT.md section 4).

    ``folder`` (default ``generated/<name>`` under the current folder) is used when it
    is current for the spec's content.  Otherwise, with ``write=True`` (``simulate``)
    the controller is regenerated into ``folder``; with ``write=False`` (sweeps,
    ``export``, ``paper``, ``tune``: they never modify the repository) ``folder`` is left
    alone and the artifacts are generated into the cache,
    ``$SMCGEN_CACHE/artifacts/<name>-<hash>``, through a temporary folder that replaces
    the entry atomically.  Either way the spec is parsed (SymPy) only when something must
    be generated.

    Raises
    ------
    SpecError
        If the spec is invalid (nothing is written).
    VerificationError
        If the design fails a design assumption (nothing is written).
    """
    from ..runtime.loader import stale_reason
    from .provenance import open_artifacts

    raw = read_toml(spec_path)
    h = spec_hash(raw)
    name = raw.get("name")
    if not isinstance(name, str):
        from ..model.spec import parse_spec

        parse_spec(raw, source=str(spec_path))  # raises the spec's own message for the name
        name = str(name)
    primary = Path(folder) if folder is not None else default_artifact_dir(name)
    reason = stale_reason(primary, h)
    if reason is None:
        return open_artifacts(primary, spec_hash=h)
    if write:
        _refuse_other_source(primary, spec_path, name, folder is None)
        target = primary
    else:
        from ..artifacts.cache import cache_dir

        target = cache_dir() / "artifacts" / f"{name}-{h[:16]}"
        if stale_reason(target, h) is None:
            return open_artifacts(target, spec_hash=h)
    from ..model.spec import parse_spec

    spec = parse_spec(raw, source=str(spec_path))
    if not quiet:
        where = "" if write else f" into {target}, {primary} left as it is"
        log.info("regenerating %s (%s)%s", spec.name, reason, where)
    if write:
        generate(spec, target, quiet=quiet)
        record_source(target, spec_path, h)
    else:
        _generate_atomically(spec, target, quiet=quiet)
    return open_artifacts(target, spec_hash=h)


def record_source(folder: str | Path, spec_path: str | Path, h: str) -> None:
    """Write :data:`SOURCE_FILE` into ``folder``: the spec file (relative to the folder) and its content hash.

    A failure to write it is not an error of the generation (the artifacts are complete): it is logged.
    """
    import json

    folder = Path(folder)
    try:
        rel = os.path.relpath(Path(spec_path).resolve(), folder.resolve())
    except ValueError:  # another drive (Windows)
        rel = str(Path(spec_path).resolve())
    text = json.dumps({"spec": rel, "spec_hash": h}) + "\n"
    try:
        if (folder / SOURCE_FILE).is_file() and (folder / SOURCE_FILE).read_text() == text:
            return  # a no-op generation writes nothing
        from ..core._hashing import atomic_write

        atomic_write(folder / SOURCE_FILE, text)  # concurrent generations: one whole file wins
    except (OSError, SmcgenError) as exc:
        log.warning("could not record the spec file of %s (%s)", folder, exc)


def recorded_source(folder: str | Path) -> Path | None:
    """The spec file an artifact folder records it was made from (:data:`SOURCE_FILE`), or None."""
    import json

    folder = Path(folder)
    try:
        rec = json.loads((folder / SOURCE_FILE).read_text())
        return (folder / str(rec["spec"])).resolve()
    except (OSError, ValueError, KeyError, TypeError):
        return None


def claim_folder(spec_path: str | Path, folder: str | Path | None) -> tuple[Path, str | None]:
    """The folder ``smcgen generate`` writes for ``spec_path`` (default ``generated/<name>``) and the spec's hash
    where the folder is not current (None: a no-op generation, which writes nothing), refused
    (:class:`SpecError`) where it holds the artifacts of another spec file with the same name."""
    raw = read_toml(spec_path)
    name = raw.get("name")
    if not isinstance(name, str):
        from ..model.spec import parse_spec

        parse_spec(raw, source=str(spec_path))
        name = str(name)
    target = Path(folder) if folder is not None else default_artifact_dir(name)
    h = spec_hash(raw)
    if inspect_artifacts(target, h)[1] is None:
        return target, None
    _refuse_other_source(target, spec_path, name, folder is None)  # not current: generating replaces them
    return target, h


def _refuse_other_source(folder: Path, spec_path: str | Path, name: str, default: bool) -> None:
    """A folder made from another spec file that still exists is never replaced by this one's artifacts.

    Two spec files with the same ``name`` (a tuned copy, a variant) would otherwise take turns in
    ``generated/<name>``, and a program loading that folder would get whichever ran last.
    """
    from ..core.errors import SpecError

    other = recorded_source(folder)
    mine = Path(spec_path).resolve()
    if other is None or other == mine or not other.is_file():
        return
    fix = f"give another folder with --artifacts DIR, or another name in {spec_path}"
    where = f"{folder} (the default folder of name {name!r})" if default else str(folder)
    raise SpecError(
        f"{spec_path}: {where} holds the artifacts made from {other}, another spec file with the same name; "
        f"nothing was replaced: {fix}"
    )


def _generate_atomically(spec: Any, folder: Path, *, quiet: bool) -> None:
    """Generate into a temporary sibling of ``folder``, then move it into place."""
    import shutil
    import tempfile

    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}-"))
    except OSError as exc:
        from ..core.errors import CodegenError

        raise CodegenError(f"cannot create the artifact folder {folder}: {exc}; set $SMCGEN_CACHE") from None
    try:
        generate(spec, tmp, quiet=True)
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    if not quiet:
        log.info("generated %s into %s", spec.name, folder)
