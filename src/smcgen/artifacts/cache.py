"""Compiling generated C into a content-addressed cache outside the repository.

The key hashes the C source, the compiler's identity (command, resolved path and
``--version``) and the flags.  A library is compiled into a temporary file and moved into
place with ``os.replace``; its SHA-256 is recorded beside it and checked before
every load, so a truncated or altered library is rebuilt, never loaded.  A
lock on the entry's folder makes concurrent builds of the same key end with one valid library.
The build record also names the C source it was compiled from; a library recorded for other C
(an entry moved or copied under another key) is rebuilt too, never loaded.

The cache also holds the *trust records* of docs/security.md: ``trusted/<manifest digest>.json``
says that this machine generated that artifact set from its spec, or regenerated it from the
spec and found it byte-identical (:func:`record_trust`, :func:`trust_record`).  Only trusted
artifacts are compiled or deserialized (:func:`smcgen.runtime.loader.load_artifacts`).

And it holds *generations* (:func:`cached_generation`, :func:`store_generation`): the files and
manifest that ``smcgen generate`` wrote for a spec content, keyed by that content and by the digest of
this smcgen's own source and of the versions of the libraries the design runs on
(:func:`code_digest`), so that generating the same spec again (into another folder, after the
folder was deleted, from another test) writes the same bytes without deriving them again.  Only a
generation whose every check passed and that warned of nothing is kept; ``--force`` always derives.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import math
import os
import shlex
import shutil
import signal
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core._hashing import atomic_write, file_sha256
from ..core.errors import CodegenError, CompilerNotFound, SmcgenIOError, SmcgenWarning

if TYPE_CHECKING:  # CasADi is imported where a library of functions is built, not by a no-op generate
    import casadi as ca

    from .manifest import Manifest

log = logging.getLogger(__name__)

__all__ = [
    "CODEGEN_OPTIONS",
    "COMPILE_FLAGS",
    "GENERATIONS_KEPT",
    "LIBRARY_VERSION",
    "cache_dir",
    "cached_generation",
    "code_digest",
    "compiled_library",
    "compiler_command",
    "compiler_identity",
    "folder_lock",
    "function_library",
    "generations_dir",
    "record_trust",
    "store_generation",
    "trust_record",
]

COMPILE_FLAGS = ("-O3", "-fPIC", "-shared")
#: bumped whenever the C that :func:`function_library` writes would change (the fused chunks, the native loops)
LIBRARY_VERSION = "1"
#: CasADi code generator options: static helpers (casadi_sq, ...) can be inlined in a -fPIC library
CODEGEN_OPTIONS = {"with_header": False, "static_aux": True}
#: generations kept in the cache (the most recently stored); one is some 100-300 kB
GENERATIONS_KEPT = 128
#: what a generation's key depends on besides smcgen's own source
_DESIGN_LIBRARIES = ("sympy", "casadi", "numpy", "scipy", "control", "mpmath")


def _checked_env_folder(var: str, env: str) -> Path:
    """The folder ``$var`` names, refused where a clone could ship its content (issue 27, cause 9).

    The cache holds the trust records (docs/security.md): a relative path (resolved against whatever
    folder a command runs in: a clone's ``.smcgen-cache/trusted/...``) or a folder inside a git working
    tree would let a repository bring its own records and get forged code compiled.
    """
    path = Path(env).expanduser()
    if not path.is_absolute():
        raise SmcgenIOError(f"${var}: expected an absolute path, found {env!r} (a relative cache could be a clone's)")
    for parent in (path, *path.parents):
        if (parent / ".git").exists():
            raise SmcgenIOError(
                f"${var}: {path} is inside the git working tree {parent}; the cache holds trust records that a "
                "repository must not ship: use a folder outside any checkout (docs/security.md)"
            )
    return path


@lru_cache(maxsize=16)
def _env_folder(var: str, env: str) -> Path:
    return _checked_env_folder(var, env)


def cache_dir() -> Path:
    """``$SMCGEN_CACHE`` (absolute, outside any git working tree), else ``$XDG_CACHE_HOME/smcgen``, else
    ``~/.cache/smcgen``."""
    env = os.environ.get("SMCGEN_CACHE")
    if env:
        return _env_folder("SMCGEN_CACHE", env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "smcgen"


def compiler_command() -> str:
    """The C compiler: ``$CC`` or ``cc`` (a command line: ``CC="gcc -O2"`` is gcc with -O2)."""
    return os.environ.get("CC", "cc")


def _argv(cmd: str) -> list[str]:
    """``$CC`` split as a shell would (``gcc -O2`` -> ``["gcc", "-O2"]``); ``[]`` if it cannot be."""
    try:
        return shlex.split(cmd)
    except ValueError:
        return []


#: seconds a compile may take ($SMCGEN_CC_TIMEOUT); a compiler that never finishes is an environment failure
CC_TIMEOUT = 300.0


def compile_timeout() -> float:
    env = os.environ.get("SMCGEN_CC_TIMEOUT")
    if not env:
        return CC_TIMEOUT
    try:
        value = float(env)
    except ValueError:
        value = math.nan
    if not (value > 0 and math.isfinite(value)):
        raise SmcgenIOError(f"$SMCGEN_CC_TIMEOUT: expected a positive number of seconds, found {env!r}")
    return value


@lru_cache(maxsize=8)
def _identity(cmd: str) -> str | None:
    argv = _argv(cmd)
    path = shutil.which(argv[0]) if argv else None
    if path is None:
        return None
    timeout = compile_timeout()
    try:  # in its own process group, killed with its children when it does not answer (issue 27, cause 5)
        out = _run([path, *argv[1:], "--version"], timeout)
    except subprocess.TimeoutExpired:
        raise SmcgenIOError(
            f"the C compiler {cmd!r} did not answer `--version` in {timeout:g} s; fix $CC or set $SMCGEN_CC_TIMEOUT"
        ) from None
    except OSError:
        return None
    first = (out.stdout or out.stderr).splitlines()
    return f"{cmd} ({os.path.realpath(path)}): {first[0] if first else 'unknown version'}"


def compiler_identity() -> str | None:
    """``'cc (/usr/bin/x86_64-linux-gnu-gcc-12): cc (Debian 12.2.0-14) 12.2.0'``, or ``None``
    if there is no compiler."""
    return _identity(compiler_command())


def _key(c_sha256: str, identity: str) -> str:
    h = hashlib.sha256()
    for part in (c_sha256, identity, " ".join(COMPILE_FLAGS)):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


def _recorded(meta: Path, c_sha256: str, identity: str) -> str | None:
    """The library hash of the build record, if the record is for this C source, compiler and flags."""
    try:
        record = json.loads(meta.read_text())
        if not isinstance(record, dict):
            return None
        same = (
            record.get("source_sha256") == c_sha256
            and record.get("compiler") == identity
            and record.get("flags") == list(COMPILE_FLAGS)
        )
        return str(record["sha256"]) if same else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike[str], *, shared: bool = False) -> Iterator[None]:
    """An advisory lock on ``folder`` itself (``flock`` on the directory: no lock file is left).

    Writers of an artifact folder hold it exclusively, readers shared, so that two
    processes generating the same plant at once end with one valid artifact set and a
    reader never sees a half-written one; a build of a cache entry holds its folder's
    lock, so concurrent builds of one key end with one valid library.
    """
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def compiled_library(c_file: Path, c_sha256: str, *, verbose: bool = False) -> tuple[Path, dict[str, Any]]:
    """Path of the shared library for ``c_file`` (compiled now if not cached) and its build record.

    A cached library whose SHA-256 differs from the one recorded in its
    ``build.json`` (truncated, altered, or the record edited), or whose record names
    another C source, compiler or flags (an entry swapped with another one), is reported
    on stderr and rebuilt; it is never loaded.

    Raises
    ------
    CodegenError
        If there is no C compiler, compilation fails (the message has its output) or
        the cache folder cannot be written.
    """
    identity = compiler_identity()
    if identity is None:
        raise CompilerNotFound(f"no C compiler found (looked for {compiler_command()!r}; set $CC or install gcc)")
    try:
        matches = file_sha256(c_file) == c_sha256
    except OSError:
        matches = False
    if not matches:  # never compile other C into the entry keyed by this hash
        raise CodegenError(f"{c_file} is missing or does not match its recorded hash; run `smcgen generate SPEC`")
    key = _key(c_sha256, identity)
    folder = cache_dir() / key
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SmcgenIOError(
            f"cannot create the cache folder {folder} ({exc.strerror or exc}); set $SMCGEN_CACHE"
        ) from None
    lib = folder / (c_file.stem + ".so")
    meta = folder / "build.json"
    with folder_lock(folder):
        recorded = _recorded(meta, c_sha256, identity)
        if lib.is_file() and recorded is not None and file_sha256(lib) == recorded:
            return lib, json.loads(meta.read_text())
        if meta.exists() and recorded is None and _recorded_source(meta) not in (None, c_sha256):
            warnings.warn(
                f"the cached library {lib} was built from other C source than {c_file.name} "
                f"(its {meta.name} names {_recorded_source(meta)}); rebuilding it",
                SmcgenWarning,
                stacklevel=2,
            )
        elif lib.exists() or meta.exists():
            warnings.warn(
                f"the cached library {lib} does not match the hash recorded in {meta.name}; rebuilding it",
                SmcgenWarning,
                stacklevel=2,
            )
        return lib, _build(c_file, c_sha256, identity, lib, verbose=verbose)


def _recorded_source(meta: Path) -> str | None:
    try:
        record = json.loads(meta.read_text())
        return str(record["source_sha256"]) if isinstance(record, dict) else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _build(c_file: Path, c_sha256: str, identity: str, lib: Path, *, verbose: bool) -> dict[str, Any]:
    """Compile into a temporary file, then move the library and its record (``build.json`` beside it) into place.

    The temporary file is named for this process and removed if the compile fails, times out
    ($SMCGEN_CC_TIMEOUT, exit 4) or is interrupted; one left by a process that was killed is
    removed by the next build in the folder (which holds the folder's lock) once it is an hour old.
    """
    meta = lib.parent / "build.json"
    _sweep_stale(lib.parent)
    timeout = compile_timeout()
    fd, tmp = tempfile.mkstemp(dir=lib.parent, prefix=f".build-{os.getpid()}-", suffix=".so")
    os.close(fd)
    argv = _argv(compiler_command())
    cmd = [shutil.which(argv[0]) or argv[0], *argv[1:], *COMPILE_FLAGS, str(c_file), "-o", tmp, "-lm"]
    try:
        try:
            res = _run(cmd, timeout)
        except subprocess.TimeoutExpired:
            raise SmcgenIOError(
                f"compiling {c_file.name} with {compiler_command()!r} did not finish in {timeout:g} s "
                f"(command: {' '.join(cmd)}); set $SMCGEN_CC_TIMEOUT to wait longer"
            ) from None
        except OSError as exc:
            raise SmcgenIOError(f"cannot run the C compiler {compiler_command()!r}: {exc.strerror or exc}") from None
        if res.stderr.strip():
            log.warning("%s", res.stderr.rstrip())  # the compiler's warnings stay visible
        if res.returncode != 0:  # the C is ours and compiles with gcc and clang: the compiler is the environment
            output = res.stderr.strip() or res.stdout.strip() or "no output"
            raise SmcgenIOError(
                f"compiling {c_file.name} with {compiler_command()!r} failed (exit {res.returncode}): {output}"
            )
        meta.unlink(missing_ok=True)  # never a new library beside an old record
        os.replace(tmp, lib)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    record = {
        "sha256": file_sha256(lib),
        "compiler": identity,
        "flags": list(COMPILE_FLAGS),
        "source_sha256": c_sha256,
        "command": " ".join([*cmd[:-3], "-o", lib.name, "-lm"]),
    }
    atomic_write(meta, json.dumps(record, indent=1, sort_keys=True))
    if verbose:
        log.info("compiled %s -> %s", c_file.name, lib)
    return record


# ------------------------------------------------------------------------ trust records (docs/security.md)


def _run(cmd: list[str], timeout: float) -> subprocess.CompletedProcess[str]:
    """``cmd`` in its own process group, killed with all its children (cc1, as, ld) on timeout."""
    with subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    ) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        except BaseException:
            with contextlib.suppress(OSError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def _sweep_stale(folder: Path, age: float = 3600.0) -> None:
    """Remove ``.build-*`` temporaries in ``folder`` older than ``age`` seconds (a killed build's)."""
    now = time.time()
    for old in folder.glob(".build-*"):
        with contextlib.suppress(OSError):
            if now - old.stat().st_mtime > age:
                old.unlink()


def _trust_path(manifest_sha256: str) -> Path:
    if not (len(manifest_sha256) == 64 and all(c in "0123456789abcdef" for c in manifest_sha256)):
        raise CodegenError(f"not a manifest digest: {manifest_sha256!r}")
    return cache_dir() / "trusted" / f"{manifest_sha256}.json"


def trust_record(manifest_sha256: str, files: dict[str, str] | None = None) -> dict[str, Any] | None:
    """The trust record of the artifact set whose manifest has digest ``manifest_sha256``, or ``None``.

    ``files`` (the manifest's file hashes), when given, must be the ones recorded.
    """
    try:
        record = json.loads(_trust_path(manifest_sha256).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("manifest_sha256") != manifest_sha256:
        return None
    if files is not None and record.get("files") != files:
        return None
    return record


def record_trust(manifest: Any, how: str) -> Path | None:
    """Record that this machine trusts the artifact set of ``manifest`` (a sealed manifest mapping).

    ``how``: ``"generated"`` (written by this machine's generator), ``"regenerated"`` (regenerated
    from its spec and found byte-identical) or ``"explicit"`` (:func:`smcgen.trust`).
    The record holds :func:`code_digest` (the package source and the versions it runs on, this
    machine's: the record is never committed), which ``generate``'s "nothing to do" compares.
    Returns the record's path, or ``None`` with a warning if the cache cannot be written (the
    artifacts are then verified again at their next load).
    """
    digest = str(manifest["manifest_sha256"])
    path = _trust_path(digest)
    record = {
        "manifest_sha256": digest,
        "name": manifest.get("name"),
        "spec_hash": manifest.get("spec_hash"),
        "files": dict(manifest.get("files") or {}),
        "how": how,
        # the smcgen that generated or regenerated them (issue 26): a no-op generate of another one is not
        "code": code_digest(),
    }
    try:
        atomic_write(path, json.dumps(record, indent=1, sort_keys=True) + "\n")
    except OSError as exc:
        warnings.warn(
            f"cannot record the artifacts of {record['name']} as trusted in {path.parent} ({exc}); "
            "they are verified again at their next load",
            SmcgenWarning,
            stacklevel=2,
        )
        return None
    return path


def function_library(parts: list[str], stem: str, build: Callable[[], list[ca.Function]], *, suffix: str = "") -> Path:
    """The compiled library of the CasADi functions ``build()`` gives, keyed by ``parts`` (cached):
    :func:`function_source`'s C through :func:`compiled_library`."""
    lib, _ = compiled_library(*function_source(parts, stem, build, suffix=suffix))
    return lib


def function_source(
    parts: list[str], stem: str, build: Callable[[], list[ca.Function]], *, suffix: str = ""
) -> tuple[Path, str]:
    """The C file of the CasADi functions ``build()`` gives, keyed by ``parts``, and its SHA-256 (cached).

    The engines' own libraries (the fused chunks, the native loops, the structures' steps): their C
    is written into ``$SMCGEN_CACHE/fused/<key>/`` by CasADi's code generator and compiled by
    :func:`compiled_library`.  ``suffix``: C code appended after the generated functions (a loop).
    The key also holds :func:`code_digest`: the Python that composes the functions (the coded
    step, the sample function, the composed structures) is part of what the C is, so a changed
    line of smcgen builds its libraries anew instead of loading those of the old code.
    """
    import casadi as ca

    key = hashlib.sha256(
        "\0".join(
            [LIBRARY_VERSION, code_digest(), ca.CasadiMeta.version(), json.dumps(CODEGEN_OPTIONS, sort_keys=True),
             *parts, suffix]
        ).encode()
    ).hexdigest()[:32]  # fmt: skip
    folder = cache_dir() / "fused" / key
    c_file = folder / f"{stem}.c"
    meta = folder / "source.json"
    digest = None
    try:
        recorded = json.loads(meta.read_text())["sha256"]
        if c_file.is_file() and file_sha256(c_file) == recorded:
            digest = recorded
    except (OSError, ValueError, KeyError, TypeError):
        pass
    if digest is None:
        cg = ca.CodeGenerator(c_file.name, CODEGEN_OPTIONS)
        for f in build():
            cg.add(f)
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write(c_file, cg.dump() + suffix)
        digest = file_sha256(c_file)
        atomic_write(meta, json.dumps({"sha256": digest, "parts": [p[:80] for p in parts]}))
    return c_file, digest


# --------------------------------------------------------------------------- generations


@lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 of this smcgen's package files and of the versions the derivation and code generation run on.

    Every file under the installed package (``*.py`` and the data beside it, ``__pycache__`` aside)
    by its relative path and bytes, then Python's version and those of :data:`_DESIGN_LIBRARIES` (by
    their installed metadata: nothing is imported).  A copy of the package with one line changed (the
    mutation suite's) has another digest, so it never meets the generations of this one.
    """
    import sys

    h = hashlib.sha256(_tree_digest(Path(__file__).resolve().parents[1]).encode())
    h.update(sys.version.encode())
    for dist, version in sorted(_installed_versions().items()):
        h.update(f"\0{dist}={version}".encode())
    return h.hexdigest()


def _tree_digest(pkg: Path) -> str:
    """SHA-256 of the files under ``pkg`` by relative path and content (``__pycache__``, ``*.pyc``, ``*.so`` aside)."""
    h = hashlib.sha256()
    for f in sorted(pkg.rglob("*")):
        if f.is_file() and "__pycache__" not in f.parts and f.suffix not in {".pyc", ".so"}:
            h.update(f.relative_to(pkg).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def _installed_versions() -> dict[str, str]:
    """``{name: version}`` of :data:`_DESIGN_LIBRARIES` as installed (the first ``*.dist-info`` on ``sys.path``).

    One listing of each ``sys.path`` folder: ``importlib.metadata`` takes some 100 ms for the six,
    which a generation found in the cache would spend on nothing else.
    """
    import sys

    found: dict[str, str] = {}
    for entry in sys.path:
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        for name in names:
            if name.endswith(".dist-info") and "-" in name:
                dist, version = name[: -len(".dist-info")].split("-", 1)
                dist = dist.lower().replace("_", "-")
                if dist in _DESIGN_LIBRARIES and dist not in found:
                    found[dist] = version
    return {d: found.get(d, "-") for d in _DESIGN_LIBRARIES}


def _generation_path(spec_hash: str) -> Path:
    # the manifest records the compiler command and flags: another $CC is another generation
    parts = ["generation", code_digest(), compiler_command(), *COMPILE_FLAGS, spec_hash]
    key = hashlib.sha256("\0".join(parts).encode()).hexdigest()[:32]
    return generations_dir() / key


def generations_dir() -> Path:
    """Where generations are kept: ``$SMCGEN_GENERATIONS`` if set, else ``$SMCGEN_CACHE/generations``.

    A folder of its own lets caches that are emptied or made per job (a test's, a CI step's) share the
    generations; it is trusted as the cache is (docs/security.md).
    """
    env = os.environ.get("SMCGEN_GENERATIONS")
    return _env_folder("SMCGEN_GENERATIONS", env) if env else cache_dir() / "generations"


def cached_generation(spec_hash: str) -> tuple[dict[str, bytes], Manifest, list[str]] | None:
    """The stored generation of a spec content: ``(files, manifest, warnings)``, or ``None``.

    ``spec_hash`` is :func:`smcgen.artifacts.manifest.generation_id` of the content (its hash and its key order).

    Every file is checked against the manifest's SHA-256 and the manifest against its own seal; an
    entry that fails either (truncated, edited, another key's) is ignored, as a missing one is.
    """
    from .manifest import Manifest

    entry = _read_generation(_generation_path(spec_hash))
    if entry is None or not _generation_intact(*entry, spec_hash):
        return None
    files, man, warned = entry
    return files, Manifest(man), warned


def _read_generation(folder: Path) -> tuple[dict[str, bytes], Any, Any] | None:
    """The files, the manifest and the warnings of a stored generation as read (``None``: unreadable)."""
    try:
        man = json.loads((folder / "manifest.json").read_text())
        warned = json.loads((folder / "warnings.json").read_text())
        files = {name: (folder / name).read_bytes() for name in man["files"]}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return files, man, warned


def _generation_intact(files: dict[str, bytes], man: Any, warned: Any, spec_hash: str) -> bool:
    """The manifest sealed and of this spec content, every file of its SHA-256, the warnings a list of strings."""
    from .manifest import Manifest, manifest_digest

    if not isinstance(man, dict) or man.get("manifest_sha256") != manifest_digest(man):
        return False
    try:
        if Manifest(man).generation_id != spec_hash:  # the spec content and its key order (manifest.generation_id)
            return False
    except (KeyError, TypeError, ValueError):
        return False
    if any(hashlib.sha256(data).hexdigest() != man["files"][name] for name, data in files.items()):
        return False
    return isinstance(warned, list) and all(isinstance(w, str) for w in warned)


def store_generation(spec_hash: str, files: dict[str, bytes], manifest_json: str, warned: list[str]) -> None:
    """Keep a generation for :func:`cached_generation` (a folder moved into place whole; the oldest dropped).

    A cache that cannot be written costs only the next derivation: nothing is raised.
    """
    folder = _generation_path(spec_hash)
    root = folder.parent
    try:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=root, prefix=".new-"))
        try:
            for name, data in files.items():
                (tmp / name).write_bytes(data)
            (tmp / "warnings.json").write_text(json.dumps(warned))
            (tmp / "manifest.json").write_text(manifest_json)
            os.replace(tmp, folder)  # a folder already there (a concurrent generation) keeps its own
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            return
        kept = sorted((p for p in root.iterdir() if not p.name.startswith(".")), key=lambda p: p.stat().st_mtime)
        for old in kept[:-GENERATIONS_KEPT]:
            shutil.rmtree(old, ignore_errors=True)
        _sweep_stale(root)
    except OSError:
        return
