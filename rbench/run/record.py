"""The one typed run record: what :func:`rbench.api.run` returns, what ``rbench run --json``
prints, what crosscheck rows and the benchmarks carry, and -- field for field -- the columns
of the result store.

Rules the fields follow:

* units are in the names (``_s``, ``_m``, ``_deg``); counts are plain ints;
* a metric that is undefined is ``None`` (JSON ``null``), never 0 or 1: ATE without a
  reference, precision/recall without labels or with 0/0;
* the outlier level in both of the literature's conventions: the count ``outliers``
  (Vertigo, the switchable-constraints papers) and the ratio ``outlier_ratio`` = outliers /
  loop closures of the solved graph (riSAM, IPC; derived from the two counts, so never
  out of step with them), both null without labels (:func:`outlier_text` words them);
* the spec's canonical JSON (sorted keys, shortest round-trip floats) and its sha256
  (``spec_hash``) are the run's identity;
* the environment (library versions, rbench commit, host, CPU) travels with every record,
  since a number without them cannot be compared with another.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import socket
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

from rbench import __version__

RECORD_VERSION = 4
"""Bumped when a field changes meaning or name, or a field is added (the store migrates on
it): 2 renamed the start's fields (:data:`RENAMED`), 3 added ``outlier_ratio``, 4 the
objective diagnostic (``objective_answer``, ``objective_reference``)."""

#: the fields each record version renamed, ``{version: {old name: new name}}``: one name
#: per concept (``init`` as in ``--init`` and a sweep's ``init`` axis).  Records of older
#: versions are read with their old names (:func:`upgrade`), the store renames its columns
#: (``rbench.store.migrate_to_6``), and the old attribute names still read, for one release.
RENAMED: dict[int, dict[str, str]] = {
    2: {"initial_guess": "init", "initial_ate_trans_m": "init_ate_trans_m",
        "initial_ate_rot_deg": "init_ate_rot_deg"},
}
#: every old field name and its current one
OLD_NAMES = {old: new for renames in RENAMED.values() for old, new in renames.items()}

# statuses a record can have besides a solve's own (rbench.solve.interface.Status)
SKIPPED = "skipped"


def canonical_json(obj: Any) -> str:
    """Sorted keys, no spaces, ``repr`` floats; NaN/inf are refused (not JSON)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def spec_hash(spec_dict: dict[str, Any]) -> str:
    return hashlib.sha256(canonical_json(spec_dict).encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class ReferenceQuality:
    """How far the reference trajectory can be trusted.

    ``kind``: ``ground-truth`` (the dataset's), ``clean-l2-optimum`` (L2 optimum of the
    outlier-free graph), ``user-file`` (``--reference FILE``), ``l2-optimum-of-input`` (L2
    optimum of the graph as given, outliers included: only what the user asked for) or
    ``none``.  For optima: the reference solve's ``status`` and ``iterations`` and GTSAM's
    LM on the same problem (``gtsam_cost_rel`` = (GTSAM - rbench) / rbench cost,
    ``gtsam_max_pose_diff``: largest pose-coordinate difference, m or rad).  ``ok`` is
    False when the solve did not converge or disagrees with GTSAM beyond the tolerances of
    :mod:`rbench.run.reference`; None when there is no reference."""

    kind: str = "none"
    source: str | None = None
    ok: bool | None = None
    status: str | None = None
    iterations: int | None = None
    gtsam_cost_rel: float | None = None
    gtsam_max_pose_diff: float | None = None
    note: str = ""


#: the record fields that are wall-clock measurements (they differ between repeats of the
#: same run; everything else is a function of the spec and the library versions)
TIMING_FIELDS = ("solver_time_s", "total_time_s", "prefilter_time_s", "init_time_s",
                 "started_at_utc")


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """One finished (or failed) run.  See the module doc for the rules; docs/running.md "Run
    record" lists every field."""

    # identity
    spec: dict[str, Any]
    spec_hash: str
    # the instance
    dataset: str                     # as the user named it (registry name, file, synthetic:)
    graph_name: str
    source_dataset: str | None       # registry entry of the clean graph, when known
    graph_hash: str                  # content hash of the solved (corrupted) graph
    clean_graph_hash: str | None     # of the outlier-free graph, when known
    dim: int
    poses: int
    edges: int
    loop_closures: int               # loop-closure edges in the solved graph (outliers incl.)
    outliers: int | None             # labelled outliers; None without labels
    # R = outliers / loop_closures (None without labels or loop closures): set from the two
    # counts on every construction (:func:`outlier_ratio`), never given
    outlier_ratio: float | None = dataclasses.field(default=None, init=False)
    labels: str                      # injected | file-markers | sidecar | user-file | dataset | none
    init: str                        # rbench.init.strategies.InitSpec label: file, odometry, ...
    # what ran
    method: str
    adapter: str
    status: str
    message: str = ""
    iterations: int | None = None
    solver_time_s: float | None = None
    total_time_s: float | None = None   # instance, solve, reference and metrics
    cost: float | None = None
    prefilter_time_s: float | None = None   # a pcm+ method's PCM (in total, not solver)
    prefilter_rejected: int | None = None   # loop closures PCM dropped; None: no pre-filter
    # the start (rbench.init.strategies): the same poses for every adapter of the run
    init_time_s: float | None = None        # the initial guess's own time (in total)
    init_ate_trans_m: float | None = None   # the initial guess against the reference
    init_ate_rot_deg: float | None = None
    init_true_loops_over_gate: float | None = None  # r^T Omega r > chi2(0.99, dof) there
    init_outliers_over_gate: float | None = None    # None: no labels (or no outliers)
    # reference and accuracy
    reference: str = "none"
    reference_source: str | None = None
    reference_ok: bool | None = None
    reference_status: str | None = None
    reference_iterations: int | None = None
    reference_gtsam_cost_rel: float | None = None
    reference_gtsam_max_pose_diff: float | None = None
    ate_trans_m: float | None = None
    ate_rot_deg: float | None = None
    ate_trans_max_m: float | None = None
    rpe_trans_m: float | None = None
    rpe_rot_deg: float | None = None
    # the method's own objective (rbench.run.spec.objective; kernel methods: IRLS, GNC) at
    # its answer and at the clean optimum X*: lower at X* -> the solver stopped at a worse
    # minimum of its objective; lower at a wrong answer -> the objective prefers it.
    # None: a method without such an objective, or no clean optimum
    objective_answer: float | None = None
    objective_reference: float | None = None
    # outlier detection (outliers = positive class, loop closures only)
    precision: float | None = None
    recall: float | None = None
    f1: float | None = None
    tp: int | None = None
    fp: int | None = None
    fn: int | None = None
    tn: int | None = None
    # environment
    rbench_version: str = __version__
    rbench_commit: str | None = None
    versions: dict[str, str] = dataclasses.field(default_factory=dict)
    host: str = ""
    cpu_model: str = ""
    machine: str = ""
    blas_threads: int | None = None   # BLAS / OpenMP threads the run was limited to
    started_at_utc: str = ""
    warnings: tuple[str, ...] = ()
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)
    record_version: int = RECORD_VERSION

    def __post_init__(self):
        object.__setattr__(self, "outlier_ratio",
                           outlier_ratio(self.outliers, self.loop_closures))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (non-finite floats become None)."""
        d = dataclasses.asdict(self)
        d["warnings"] = list(self.warnings)
        return _finite(d)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RunRecord":
        """The record of :meth:`to_dict`'s dict, or of an older record version's
        (:func:`upgrade`: a stored run or a ``record.json`` written before a rename).
        ``outlier_ratio`` is derived from the counts, whatever the dict says."""
        names = {f.name for f in dataclasses.fields(cls)}
        d = upgrade(d)
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown run-record fields: {', '.join(sorted(unknown))}")
        d["warnings"] = tuple(d.get("warnings", ()))
        d.pop("outlier_ratio", None)
        return cls(**d)

    def __getattr__(self, name: str):
        """A renamed field by its old name (:data:`OLD_NAMES`), for one release: code
        written against the old names (``rec.initial_guess``) keeps reading."""
        if name in OLD_NAMES:
            return getattr(self, OLD_NAMES[name])
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def replace(self, **changes) -> "RunRecord":
        return dataclasses.replace(self, **changes)

    @property
    def ok(self) -> bool:
        """The solve finished (converged or at its iteration cap)."""
        return self.status in OK_STATUSES


OK_STATUSES = ("converged", "max-iterations")
"""The statuses of a run that succeeded (:attr:`RunRecord.ok`)."""


def outlier_ratio(outliers: int | None, loop_closures: int | None) -> float | None:
    """R = outliers / loop closures of the solved graph (the ratio an
    :class:`~rbench.graph.outliers.OutlierSpec` asks for); None when the outliers are
    unknown (no labels) or there are no loop closures."""
    if outliers is None or not loop_closures:
        return None
    return outliers / loop_closures


def ratio_text(ratio: float | None, none: str = "-") -> str:
    """An outlier ratio R as the tables and the CLI print it (3 significant digits)."""
    return none if ratio is None else f"{ratio:.3g}"


def outlier_text(outliers: int | None, ratio: float | None, none: str = "-") -> str:
    """A graph's outlier level in both conventions, ``R 0.301 (n = 43)``, so that a number
    lines up with papers that state ratios (riSAM, IPC) and with those that state counts
    (Vertigo, switchable constraints); ``unlabelled`` when the outliers are unknown."""
    if outliers is None:
        return "unlabelled"
    return f"R {ratio_text(ratio, none)} (n = {outliers})"


#: relative objective difference below which the answer and X* count as equally good
OBJECTIVE_RTOL = 1e-6


#: how ``rbench run`` and reports word :func:`objective_verdict`
OBJECTIVE_VERDICTS = {
    "worse-minimum": "the solver stopped at a worse minimum of its objective",
    "prefers-answer": "its objective prefers this answer to X* (where the answer is wrong, "
                      "the objective is, not the solver)",
    "equal": "the answer is as good as X* under its objective"}


def objective_verdict(rec) -> str | None:
    """What the objective diagnostic says about a record: ``"worse-minimum"`` (the
    method's objective is lower at the clean optimum X* than at its answer: the solver
    stopped at a worse minimum), ``"prefers-answer"`` (lower at the answer than at X*:
    where the answer is wrong, the objective itself prefers it), ``"equal"`` (within
    :data:`OBJECTIVE_RTOL`), or None without both values."""
    a, r = rec.objective_answer, rec.objective_reference
    if a is None or r is None:
        return None
    tol = OBJECTIVE_RTOL * max(abs(a), abs(r), 1e-12)
    return "worse-minimum" if r < a - tol else "prefers-answer" if a < r - tol else "equal"


def upgrade(d: dict[str, Any]) -> dict[str, Any]:
    """A copy of the record dict ``d`` in the current layout: the fields renamed since its
    ``record_version`` (default 1) under their new names (:data:`RENAMED`), and the version
    set to :data:`RECORD_VERSION`; before version 3, ``outlier_ratio`` computed from the
    counts; before version 4, the objective diagnostic null.  Run keys and spec hashes do
    not change."""
    d = dict(d)
    version = d.get("record_version", 1)
    for v in sorted(k for k in RENAMED if k > version):
        for old, new in RENAMED[v].items():
            if old in d:
                if new in d:
                    raise ValueError(f"run record has both {old!r} and its new name {new!r}")
                d[new] = d.pop(old)
    if version < 3:
        d["outlier_ratio"] = outlier_ratio(d.get("outliers"), d.get("loop_closures"))
    if version < 4:                       # not evaluated before version 4
        for name in ("objective_answer", "objective_reference"):
            d.setdefault(name, None)
    if version < RECORD_VERSION:
        d["record_version"] = RECORD_VERSION
    return d


# libraries whose version can change an adapter's numbers (others' do not)
ADAPTER_LIBRARIES = {
    "numpy": ("numpy", "scipy", "scikit-sparse", "numpy.linear_solvers"),
    "gtsam": ("gtsam",),
    "g2o": ("g2opy", "g2o.linear_solver"),
    "ceres": ("ceres", "ceres.helper_sha256"),
}


def run_key(spec_hash_: str, graph_hash: str, adapter: str, versions: dict[str, str]) -> str:
    """A run's identity in the result store: the hash of everything that determines its
    numbers -- the spec (method, options, outlier spec and seed, reference, labels), the
    solved graph's content, rbench's version and the versions of the libraries the adapter
    uses (numpy and scipy always: the metrics use them).  rbench's git commit is recorded
    but not part of the key, so a sweep re-run after an unrelated commit skips what is
    done."""
    libs = ("numpy", "scipy") + ADAPTER_LIBRARIES.get(adapter, tuple(
        k for k in versions if k.startswith(adapter + ".")))
    used = {k: versions[k] for k in sorted(set(libs)) if k in versions}
    return spec_hash(
        {"spec": spec_hash_, "graph": graph_hash, "rbench": __version__, "libraries": used})


def record_key(rec: "RunRecord") -> str:
    """:func:`run_key` of a finished record."""
    return run_key(rec.spec_hash, rec.graph_hash, rec.adapter, rec.versions)


def field_names() -> list[str]:
    """The record's fields in order: the store's columns."""
    return [f.name for f in dataclasses.fields(RunRecord)]


def _finite(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


# ------------------------------------------------------------------------------ environment
_ENVIRONMENT: dict[str, Any] | None = None


def environment() -> dict[str, Any]:
    """Versions of every library a run can involve, rbench's git commit, host and CPU.
    Computed once per process (a sweep hands its own to every run's process:
    :func:`use_environment`)."""
    global _ENVIRONMENT
    if _ENVIRONMENT is None:
        _ENVIRONMENT = _compute_environment()
    return _ENVIRONMENT


def use_environment(env: dict[str, Any]) -> None:
    """Take ``env`` (another process's :func:`environment`) as this process's."""
    global _ENVIRONMENT
    _ENVIRONMENT = env


def _compute_environment() -> dict[str, Any]:
    versions: dict[str, str] = {}
    for dist in ("numpy", "scipy", "gtsam", "g2opy", "scikit-sparse"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    versions.update(_backend_versions())
    return {"rbench_version": __version__, "rbench_commit": git_commit(),
            "versions": versions, "host": socket.gethostname(), "cpu_model": cpu_model(),
            "machine": platform.machine()}


def _backend_versions() -> dict[str, str]:
    """What each available adapter reports (Ceres and its helper, linear solvers...),
    prefixed by the adapter's name where it is not a library name already."""
    from rbench.solve.interface import discover

    out: dict[str, str] = {}
    for name, la in discover().items():
        if la.obj is None:
            continue
        try:
            av = la.obj.available()
        except Exception:  # a broken plugin must not stop a run's record
            continue
        if not av.ok:
            continue
        for k, v in av.versions.items():
            out[k if k in ("ceres", "gtsam", "g2opy", "numpy", "scipy") else f"{name}.{k}"] = str(v)
    return out


def git_commit() -> str | None:
    """rbench's source commit (``+dirty`` with local changes), or None outside a checkout."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return rev + ("+dirty" if dirty else "")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip() + f" ({os.cpu_count()} cpus)"
    except OSError:
        pass
    return (platform.processor() or platform.machine()) + f" ({os.cpu_count()} cpus)"
