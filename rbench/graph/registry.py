"""Named datasets: the TOML registry, where each file is found, fetching, and loading.

A dataset *variant* is one exact file (sha256) with a unique name: the three different
INTEL files are ``INTEL-carlone``, ``INTEL-sesync`` and ``INTEL-vertigo``; sphere2500 as the
iSAM edge list (shipped in the gtsam wheel) is ``sphere2500`` and the SE-Sync g2o file is
``sphere2500-g2o``.  Synthetic variants name a generator and its parameters instead.

Where a file is looked for, in order: every directory in ``RBENCH_DATA_PATH`` (separated by
``os.pathsep``), the installed gtsam wheel's ``Data`` folder (for ``in_gtsam`` entries), and
the download cache (``RBENCH_CACHE``, default ``~/.cache/rbench``).  A file found anywhere
must have the registry's sha256, or it is an error (a look-alike file is never used silently).
``rbench datasets fetch NAME`` downloads ``url`` into ``<cache>/<sha256>/<file>``, verifies
it, and only then moves it into place; file names are validated when the registry is read,
so no entry can write outside the cache.
"""
from __future__ import annotations

import dataclasses
import difflib
import hashlib
import importlib.util
import os
import re
import tempfile
import tomllib
import urllib.request
from pathlib import Path
from typing import Any

from rbench.errors import ConfigError, DatasetError
from rbench.graph.model import PoseGraph

REGISTRY_ENV = "RBENCH_REGISTRY"
DATA_PATH_ENV = "RBENCH_DATA_PATH"
CACHE_ENV = "RBENCH_CACHE"
_DEFAULT_REGISTRY = Path(__file__).resolve().parents[2] / "datasets" / "registry.toml"
_SAFE_FILE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")
_SHA = re.compile(r"^[0-9a-f]{64}$")
_ENTRY_KEYS = {"file", "sha256", "dim", "poses", "edges", "loops", "format", "in_gtsam", "url",
               "origin", "notes", "read", "ground_truth", "generator", "params"}
_GT_KEYS = {"file", "kind", "sha256", "url", "in_gtsam"}


@dataclasses.dataclass(frozen=True)
class FileRef:
    """A file the registry knows by name and hash."""

    file: str
    sha256: str
    url: str | None = None
    in_gtsam: bool = False


@dataclasses.dataclass(frozen=True)
class GroundTruthRef(FileRef):
    kind: str = "pose-table"


@dataclasses.dataclass(frozen=True)
class DatasetEntry:
    """One registry entry (a dataset variant)."""

    name: str
    dim: int
    source: FileRef | None = None            # None for synthetic entries
    generator: str | None = None
    params: dict[str, Any] = dataclasses.field(default_factory=dict)
    poses: int | None = None
    edges: int | None = None
    loops: int | None = None
    format: str = ""
    origin: str = ""
    notes: str = ""
    read: dict[str, Any] = dataclasses.field(default_factory=dict)
    ground_truth: tuple[GroundTruthRef, ...] = ()

    @property
    def synthetic(self) -> bool:
        return self.generator is not None


# ------------------------------------------------------------------------------ registry
def registry_path() -> Path:
    return Path(os.environ.get(REGISTRY_ENV) or _DEFAULT_REGISTRY)


def load_registry(path: str | os.PathLike | None = None) -> dict[str, DatasetEntry]:
    """Read and validate the registry; unknown keys and unsafe file names are errors."""
    path = Path(path) if path is not None else registry_path()
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: dataset registry not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    out: dict[str, DatasetEntry] = {}
    for name, e in raw.get("datasets", {}).items():
        out[name] = _entry(path, name, e)
    return out


def _entry(path: Path, name: str, e: dict) -> DatasetEntry:
    where = f"{path}: datasets.{name}"
    unknown = set(e) - _ENTRY_KEYS
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
    if e.get("dim") not in (2, 3):
        raise ConfigError(f"{where}: dim must be 2 or 3")
    if ("file" in e) == ("generator" in e):
        raise ConfigError(f"{where}: give exactly one of file or generator")
    gts = []
    for g in e.get("ground_truth", []):
        if set(g) - _GT_KEYS:
            raise ConfigError(f"{where}.ground_truth: unknown key(s) "
                              f"{', '.join(sorted(set(g) - _GT_KEYS))}")
        gts.append(GroundTruthRef(**_file_fields(where + ".ground_truth", g), kind=g.get("kind", "")))
    src = FileRef(**_file_fields(where, e)) if "file" in e else None
    return DatasetEntry(
        name=name, dim=e["dim"], source=src, generator=e.get("generator"),
        params=dict(e.get("params", {})), poses=e.get("poses"), edges=e.get("edges"),
        loops=e.get("loops"), format=e.get("format", ""), origin=e.get("origin", ""),
        notes=e.get("notes", ""), read=dict(e.get("read", {})), ground_truth=tuple(gts))


def _file_fields(where: str, e: dict) -> dict:
    f, sha = e.get("file"), e.get("sha256")
    if not isinstance(f, str) or not _SAFE_FILE.match(f) or ".." in f:
        raise ConfigError(f"{where}: file {f!r} must be a plain file name (no directories)")
    if not isinstance(sha, str) or not _SHA.match(sha):
        raise ConfigError(f"{where}: sha256 must be 64 lowercase hex digits")
    url = e.get("url")
    if url is not None and not re.match(r"^(https?|file)://", url):
        raise ConfigError(f"{where}: url must be http(s):// or file://")
    return {"file": f, "sha256": sha, "url": url, "in_gtsam": bool(e.get("in_gtsam", False))}


def get_entry(name: str, registry: dict[str, DatasetEntry] | None = None) -> DatasetEntry:
    """The entry called ``name``; an unknown name lists the closest ones."""
    reg = load_registry() if registry is None else registry
    if name in reg:
        return reg[name]
    folded = {k.lower(): k for k in reg}
    if name.lower() in folded:
        return reg[folded[name.lower()]]
    close = [k for k in reg if k.lower().startswith(name.lower())]
    close += [k for k in difflib.get_close_matches(name, list(reg), n=5) if k not in close]
    hint = f"; did you mean {', '.join(close)}?" if close else "; see `rbench datasets list`"
    raise DatasetError(f"unknown dataset {name!r}{hint}")


# ------------------------------------------------------------------------------ locations
def data_path_dirs() -> list[Path]:
    raw = os.environ.get(DATA_PATH_ENV, "")
    return [Path(p) for p in raw.split(os.pathsep) if p]


def gtsam_data_dir() -> Path | None:
    """The installed gtsam wheel's ``Data`` folder, found without importing gtsam."""
    try:
        spec = importlib.util.find_spec("gtsam")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    d = Path(list(spec.submodule_search_locations)[0]) / "Data"
    return d if d.is_dir() else None


def cache_dir() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "rbench")


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def candidates(ref: FileRef) -> list[tuple[str, Path]]:
    """Places ``ref`` may be, in search order, as ``(where, path)``."""
    out = [("data-path", d / ref.file) for d in data_path_dirs()]
    g = gtsam_data_dir()
    if ref.in_gtsam and g is not None:
        out.append(("gtsam", g / ref.file))
    out.append(("cache", cache_dir() / ref.sha256 / ref.file))
    return out


def locate(ref: FileRef) -> tuple[str, Path] | None:
    """``(where, path)`` of the first copy with the registry's sha256; None if no place has
    the file.  If copies exist but none has the right hash (a look-alike file of the same
    name, e.g. the HOG-Man w10000.graph beside the gtsam one), that is an error naming them."""
    wrong = []
    for where, p in candidates(ref):
        if p.is_file():
            got = sha256_file(p)
            if got == ref.sha256:
                return where, p
            wrong.append(f"{p} (sha256 {got[:12]}...)")
    if wrong:
        raise DatasetError(f"{ref.file}: found only copies with another sha256 than the "
                           f"registry's {ref.sha256[:12]}...: {', '.join(wrong)}; these are "
                           "different files")
    return None


def availability(entry: DatasetEntry) -> str:
    """``data-path`` / ``gtsam`` / ``cache`` / ``generated`` / ``fetchable`` / ``missing``."""
    if entry.synthetic:
        return "generated"
    try:
        found = locate(entry.source)
    except DatasetError:
        return "wrong-file"
    if found:
        return found[0]
    return "fetchable" if entry.source.url else "missing"


# ------------------------------------------------------------------------------ fetching
def fetch(ref: FileRef, force: bool = False, timeout_s: float = 60.0) -> Path:
    """Download ``ref.url`` into the cache and verify its sha256; return the cached path."""
    target = cache_dir() / ref.sha256 / ref.file
    if target.is_file() and not force:
        if sha256_file(target) == ref.sha256:
            return target
    if not ref.url:
        raise DatasetError(f"{ref.file}: the registry has no download url for it")
    root = cache_dir().resolve()
    target_dir = (root / ref.sha256).resolve()
    if root not in target_dir.parents:  # defence in depth; names are validated at load
        raise DatasetError(f"{ref.file}: refusing to write outside the cache {root}")
    target_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target_dir, prefix=".part-")
    h = hashlib.sha256()
    try:
        with os.fdopen(fd, "wb") as out, urllib.request.urlopen(ref.url, timeout=timeout_s) as r:
            for chunk in iter(lambda: r.read(1 << 20), b""):
                h.update(chunk)
                out.write(chunk)
        if h.hexdigest() != ref.sha256:
            raise DatasetError(f"{ref.url}: downloaded sha256 {h.hexdigest()} differs from "
                               f"the registry's {ref.sha256}; not cached")
        os.replace(tmp, target_dir / ref.file)
    except OSError as exc:
        raise DatasetError(f"{ref.url}: download failed: {exc}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target_dir / ref.file


def fetch_entry(entry: DatasetEntry, force: bool = False) -> list[Path]:
    """Fetch a dataset's file and its ground-truth files (those with a url)."""
    if entry.synthetic:
        raise DatasetError(f"{entry.name} is generated, there is nothing to fetch")
    paths = [fetch(entry.source, force)]
    for g in entry.ground_truth:
        if g.url and (force or locate(g) is None):
            paths.append(fetch(g, force))
    return paths


# ------------------------------------------------------------------------------ loading
def resolve_path(entry: DatasetEntry) -> Path:
    found = locate(entry.source)
    if found is None:
        places = ", ".join(str(p.parent) for _, p in candidates(entry.source))
        how = (f"run `rbench datasets fetch {entry.name}` (downloads it into the cache) or "
               f"point {DATA_PATH_ENV} at a folder holding {entry.source.file}"
               if entry.source.url else
               f"put {entry.source.file} in a folder listed in {DATA_PATH_ENV} (it has no "
               "download address for `rbench datasets fetch`)")
        raise DatasetError(f"dataset {entry.name}: {entry.source.file} not found (looked in "
                           f"{places}); {how}")
    return found[1]


def load_entry(entry: DatasetEntry, **read_overrides) -> PoseGraph:
    """Load a registry entry (file or generator) with its ground truth attached."""
    from rbench.graph import io  # local: keeps `import rbench.graph.registry` light
    from rbench.graph.io.groundtruth import attach_ground_truth

    if entry.synthetic:
        from rbench.graph import generators

        g = generators.generate(entry.generator, **entry.params)
        return g.replace(name=entry.name, meta=dict(g.meta, dataset=entry.name))
    path = resolve_path(entry)
    opts = dict(entry.read)
    opts.update({k: v for k, v in read_overrides.items() if v is not None})
    g = io.load(path, **opts)
    for ref in entry.ground_truth:
        found = locate(ref)
        if found is not None:
            g = attach_ground_truth(g, found[1], ref.kind)
            break
    meta = dict(g.meta, dataset=entry.name, sha256=entry.source.sha256)
    return g.replace(name=entry.name, meta=meta)


def load_dataset(name_or_path: str, **read_overrides) -> PoseGraph:
    """A registry name, a ``synthetic:...`` spec, or a file path -> :class:`PoseGraph`."""
    from rbench.graph import io

    if name_or_path.startswith("synthetic:"):
        from rbench.graph import generators

        gen, params = generators.parse_synthetic_name(name_or_path)
        g = generators.generate(gen, **params)
        return g.replace(name=name_or_path)
    p = Path(name_or_path)
    if p.suffix or os.sep in name_or_path or p.exists():
        if not p.exists():
            raise DatasetError(f"{name_or_path}: no such file (and not a dataset name)")
        return io.load(p, **{k: v for k, v in read_overrides.items() if v is not None})
    return load_entry(get_entry(name_or_path), **read_overrides)
