"""The artifact manifest: one typed reader and writer (CONTRACT.md section 4, docs/design.md).

``generated/<name>/manifest.json`` records what the C code was generated from and how to
call it.  The writer (:mod:`smcgen.emit.codegen`) builds the body, :meth:`Manifest.seal` adds its
own digest; every reader goes through :func:`inspect_artifacts`, which checks the digest,
the spec content, the generator and CasADi versions and the generated files' hashes, and
returns the parsed :class:`Manifest` with the reason it cannot be used (or ``None``), so the
file is read once.

A :class:`Manifest` is a read-only mapping of the JSON object (``man["functions"]``), with
typed accessors for what the runtime uses.  The standard library only (CasADi where a function is
deserialized), so that a no-op ``smcgen generate`` imports neither CasADi nor NumPy.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core._hashing import GENERATOR_VERSION, canonical_json
from ..core._safeio import MAX_ARTIFACT_FILE_BYTES, InputRefused, parse_json, read_bytes, sha256_bounded

if TYPE_CHECKING:
    import casadi as ca

__all__ = [
    "FORMAT",
    "MACHINE_KEYS",
    "MANIFEST",
    "Manifest",
    "ParameterEntry",
    "artifact_difference",
    "casadi_version",
    "content_digest",
    "generation_id",
    "inspect_artifacts",
    "key_order",
    "manifest_digest",
    "read_manifest",
    "restore_key_order",
]

MANIFEST = "manifest.json"
#: the manifest's layout version (bumped with GENERATOR_VERSION when keys change)
FORMAT = 2


def manifest_digest(body: Mapping[str, Any]) -> str:
    """SHA-256 of the manifest without its own ``manifest_sha256`` field."""
    return hashlib.sha256(
        canonical_json({k: v for k, v in body.items() if k != "manifest_sha256"}).encode()
    ).hexdigest()


#: the keys that may differ between two machines generating the same code from the same spec (the
#: compiler command, the versions: CasADi's is checked on its own) and the digest itself; every other
#: key is what the code is (docs/security.md)
MACHINE_KEYS = frozenset({"manifest_sha256", "compiler", "versions"})


def content_digest(body: Mapping[str, Any]) -> str:
    """SHA-256 of what the manifest says the code is: what two generations of one spec share.

    It covers every key but :data:`MACHINE_KEYS`: the generated files' hashes, the serialized
    CasADi functions, the parameter layout, the laws, the scenarios, the spec content and
    ``forced``; of the recorded check outcomes it takes the names of the failed design
    assumptions only (what the gate reads), not the wording of the checks.  Regenerating from the
    spec gives the same digest exactly when it gives the same code (docs/security.md).
    """
    core = {k: v for k, v in body.items() if k not in MACHINE_KEYS}
    core["checks"] = sorted(
        str(c.get("name")) for c in body.get("checks") or [] if c.get("assumption") and not c.get("passed", True)
    )
    return hashlib.sha256(canonical_json(core).encode()).hexdigest()


@dataclass(frozen=True)
class ParameterEntry:
    """One named entry of the parameter vector ``p`` (row-major; a symmetric matrix: its upper triangle)."""

    name: str
    shape: tuple[int, ...]
    symmetric: bool
    offset: int
    size: int
    value: tuple[float | None, ...]  # the spec's numbers (None: derived at run time, e.g. a default x1_ref)


class Manifest(Mapping[str, Any]):
    """A sealed manifest (its digest checked), as a read-only mapping with typed accessors."""

    def __init__(self, data: dict[str, Any]) -> None:
        self._data = data
        self._params = tuple(
            ParameterEntry(
                e["name"], tuple(e["shape"]), bool(e["symmetric"]), int(e["offset"]), int(e["size"]), tuple(e["value"])
            )
            for e in data.get("parameters", [])
        )

    # Mapping
    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"Manifest({self.name!r}, laws={self.law_names}, digest={self.digest[:12]})"

    # construction
    @classmethod
    def seal(cls, body: dict[str, Any]) -> Manifest:
        """The manifest of ``body`` with its digest added (the writer's side)."""
        data = {k: v for k, v in body.items() if k != "manifest_sha256"}
        data["manifest_sha256"] = manifest_digest(data)
        return cls(data)

    def to_json(self) -> str:
        return json.dumps(self._data, indent=1, sort_keys=True, allow_nan=False) + "\n"

    def as_dict(self) -> dict[str, Any]:
        """A deep copy of the JSON object."""
        out: dict[str, Any] = json.loads(json.dumps(self._data))
        return out

    # typed accessors
    @property
    def digest(self) -> str:
        return str(self._data["manifest_sha256"])

    @property
    def name(self) -> str:
        return str(self._data["name"])

    @property
    def n(self) -> int:
        return int(self._data["n"])

    @property
    def m(self) -> int:
        return int(self._data["m"])

    @property
    def states(self) -> list[str]:
        return list(self._data["states"])

    @property
    def law(self) -> str:
        """The spec's own law (``controller.law``)."""
        return str(self._data["law"])

    @property
    def law_names(self) -> list[str]:
        return list(self._data["laws"])

    @property
    def parameters(self) -> tuple[ParameterEntry, ...]:
        return self._params

    @property
    def n_params(self) -> int:
        return sum(e.size for e in self._params)

    @property
    def spec(self) -> dict[str, Any]:
        """The spec's TOML content the artifacts were generated from (a copy), its scenarios in the file's order.

        (The JSON file sorts its keys; ``spec_order`` restores the order of every table's keys, so that a
        regeneration from this content orders the parameters, and so the generated code, as the spec file
        does; manifests written before it had ``scenario_order`` only.)
        """
        out: dict[str, Any] = json.loads(json.dumps(self._data["spec"]))
        if "spec_order" in self._data:  # every table's keys in the file's order (the parameters' reach the C)
            restored: dict[str, Any] = restore_key_order(out, self._data["spec_order"])
            return restored
        scen = out.get("scenario")
        if isinstance(scen, dict):
            order = [k for k in self._data.get("scenario_order", []) if k in scen]
            out["scenario"] = {k: scen[k] for k in [*order, *(k for k in scen if k not in order)]}
        return out

    @property
    def generation_id(self) -> str:
        """:func:`generation_id` of the spec content the artifacts were generated from."""
        return generation_id(str(self._data["spec_hash"]), self._data.get("spec_order"))

    @property
    def default_scenario(self) -> str:
        """``nominal``, else the first scenario of the spec file (CONTRACT.md section 4)."""
        return str(self._data["default_scenario"])

    @property
    def scenario_names(self) -> list[str]:
        """The scenarios in the order of the spec file."""
        return list(self._data["scenario_order"])

    def function_text(self, name: str) -> str:
        """The serialized CasADi function ``name``."""
        return str(self._data["functions"][name])

    def deserialize(self, name: str) -> ca.Function:
        import casadi as ca

        return ca.Function.deserialize(self.function_text(name))


def read_manifest(folder: str | Path) -> Manifest | None:
    """The manifest in ``folder``, or ``None`` if it is missing, unreadable, altered or of the wrong shape."""
    man, _ = _read_manifest(Path(folder))
    return man


def _read_manifest(folder: Path) -> tuple[Manifest | None, str | None]:
    """``(manifest, None)``, or ``(None, why not)``: bounded, a link never followed (docs/security.md)."""
    path = folder / MANIFEST
    try:
        text = read_bytes(path, MAX_ARTIFACT_FILE_BYTES, follow_links=False)
    except InputRefused as exc:
        return None, str(exc)
    except OSError as exc:
        return None, f"{path} is unreadable ({exc.strerror or exc})"
    try:
        data = parse_json(text, "it")
    except InputRefused as exc:
        return None, f"{path} is unreadable or was altered ({exc})"
    if not isinstance(data, dict) or data.get("manifest_sha256") != manifest_digest(data):
        return None, f"{path} is unreadable or was altered"
    try:
        man = Manifest(data)
        _check_shape(man)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        return None, f"{path} is sealed but not of the shape smcgen writes ({type(exc).__name__}: {exc})"
    return man, None


def _check_shape(man: Manifest) -> None:
    """The keys every reader of a manifest relies on, of their types (a sealed forgery of another shape)."""
    for key, kind in (("name", str), ("n", int), ("m", int), ("files", dict), ("functions", dict), ("laws", dict),
                      ("scenarios", dict), ("spec", dict), ("scenario_order", list), ("states", list)):  # fmt: skip
        if not isinstance(man.get(key), kind) or isinstance(man.get(key), bool):
            raise TypeError(f"{key!r} is not a {kind.__name__}")
    for fname, digest in man["files"].items():
        if (
            not (isinstance(fname, str) and isinstance(digest, str))
            or fname != Path(fname).name
            or fname in ("", ".", "..")
        ):
            raise ValueError(f"files entry {fname!r} is not a plain file name with its hash")
    if not all(isinstance(v, str) for v in man["functions"].values()):
        raise TypeError("a serialized function is not a string")


def casadi_version() -> str:
    """The installed CasADi's version (``casadi.CasadiMeta.version()``), without importing CasADi if it can.

    Importing CasADi (and NumPy with it) is most of the time of a no-op ``smcgen generate``: where CasADi
    is not imported yet, the version is the one of its one ``casadi-<version>.dist-info`` beside the
    package (what ``pip`` installed); otherwise, or if that is not unique, CasADi's own.
    """
    import sys

    if "casadi" not in sys.modules:
        from importlib.machinery import PathFinder

        found = PathFinder.find_spec("casadi")
        if found is not None and found.origin:
            infos = list(Path(found.origin).parent.parent.glob("casadi-*.dist-info"))
            if len(infos) == 1:
                return infos[0].name[len("casadi-") : -len(".dist-info")]
    import casadi as ca

    return str(ca.CasadiMeta.version())


def inspect_artifacts(folder: str | Path, spec_hash: str | None) -> tuple[Manifest | None, str | None]:
    """``(manifest, reason)``: the parsed manifest of ``folder`` and why it cannot serve the spec.

    ``reason`` is ``None`` when the artifacts are current for the spec of content hash
    ``spec_hash`` (``None``: any spec): the manifest is present and intact, made from the
    same spec content, by this generator and CasADi version, and every generated file has
    its recorded hash.
    """
    folder = Path(folder)
    if not (folder / MANIFEST).exists() and not (folder / MANIFEST).is_symlink():
        return None, f"no artifacts in {folder}"
    man, why = _read_manifest(folder)
    if man is None:
        return None, why
    return man, _stale_reason(folder, man, spec_hash)


def _stale_reason(folder: Path, man: Manifest, spec_hash: str | None) -> str | None:
    """Why the intact manifest ``man`` of ``folder`` cannot serve the spec (:func:`inspect_artifacts`), or None."""
    if spec_hash is not None and man.get("spec_hash") != spec_hash:
        return "the spec changed since the artifacts were generated"
    if man.get("generator") != GENERATOR_VERSION:
        return f"generated by generator version {man.get('generator')}, this is {GENERATOR_VERSION}"
    versions = man.get("versions") or {}
    if not isinstance(versions, dict) or versions.get("casadi") != casadi_version():
        found = versions.get("casadi") if isinstance(versions, dict) else versions
        return f"generated with casadi {found}, this is {casadi_version()}"
    return _file_mismatch(folder, man)


def _file_mismatch(folder: Path, man: Manifest) -> str | None:
    """The first generated file of ``folder`` that is missing or not of its recorded hash, or None."""
    for fname, digest in man["files"].items():
        p = folder / fname
        try:
            if sha256_bounded(p) != digest:
                return f"{p} is missing or does not match its recorded hash"
        except InputRefused as exc:
            return str(exc)
        except OSError:
            return f"{p} is missing or does not match its recorded hash"
    return None


def _first_difference(a: bytes, b: bytes) -> str:
    k = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    line = a[:k].count(b"\n") + 1
    return f"byte {k} (line {line}; {len(a)} bytes on disk, {len(b)} regenerated)"


def artifact_difference(folder: Path, man: Manifest, produced: Mapping[str, bytes], fresh: Manifest) -> str | None:
    """What differs between the artifacts ``man`` in ``folder`` and a generation ``(produced, fresh)``.

    ``produced`` the files by name, ``fresh`` their manifest (a regeneration of the spec content
    ``man`` records, or this code's generation of it kept in the cache); ``None``: nothing differs
    (the files byte for byte, the manifest in every key but the compiler, the versions and the seal).
    """
    for fname in sorted(set(produced) | set(man["files"])):
        path = folder / fname
        if fname not in produced:
            return f"{path} is not a file the generator writes"
        try:
            disk = path.read_bytes()
        except OSError:
            return f"{path} is missing"
        if disk != produced[fname]:
            return f"{path} differs from the code its spec gives at {_first_difference(disk, produced[fname])}"
    if content_digest(fresh) != content_digest(man):
        keys = sorted(k for k in set(fresh) | set(man) if fresh.get(k) != man.get(k) and k not in ("manifest_sha256",))
        keys = [k for k in keys if k not in ("compiler", "versions", "checks")] or ["checks (the failed assumptions)"]
        detail = ", ".join(
            f"{k} ({', '.join(sorted(n for n in set(fresh[k]) | set(man[k]) if fresh[k].get(n) != man[k].get(n)))})"
            if k == "functions" and isinstance(man.get(k), dict)
            else k
            for k in keys
        )
        return f"{folder / MANIFEST} differs from the manifest its spec gives in {detail or 'its content'}"
    return None


def key_order(obj: Any) -> Any:
    """The order of the keys of every table in ``obj`` (parsed TOML), as JSON (``None``: nothing to order).

    A table gives ``{"keys": [...], "items": {key: order}}``, an array ``{"list": [order, ...]}``;
    what :func:`restore_key_order` puts back after a JSON round trip with sorted keys.
    """
    if isinstance(obj, dict):
        items = {k: o for k, v in obj.items() if (o := key_order(v)) is not None}
        return {"keys": list(obj), **({"items": items} if items else {})}
    if isinstance(obj, list):
        inner = [key_order(v) for v in obj]
        return {"list": inner} if any(o is not None for o in inner) else None
    return None


def restore_key_order(obj: Any, order: Any) -> Any:
    """``obj`` with its tables' keys in the order :func:`key_order` recorded (keys it does not name last)."""
    if not isinstance(order, dict):
        return obj
    if isinstance(obj, dict) and isinstance(order.get("keys"), list):
        names = [k for k in order["keys"] if isinstance(k, str) and k in obj]
        names += [k for k in obj if k not in names]
        got = order.get("items")
        items: dict[str, Any] = got if isinstance(got, dict) else {}
        return {k: restore_key_order(obj[k], items.get(k)) for k in names}
    if isinstance(obj, list) and isinstance(order.get("list"), list):
        inner = order["list"]
        return [restore_key_order(v, inner[i] if i < len(inner) else None) for i, v in enumerate(obj)]
    return obj


def generation_id(spec_hash: str, order: Any) -> str:
    """What a generation of a spec content is kept under: its hash and the order of its keys.

    The spec hash does not count the order of a table's keys, but the order of ``plant.parameters``
    reaches the generated code (the parameter vector's layout): two spec files that differ only in it
    are two generations, so ``generate`` writes what deriving that file gives, whatever the cache holds.
    """
    order_digest = hashlib.sha256(canonical_json(order).encode()).hexdigest()[:16]
    return f"{spec_hash}-{order_digest}"
