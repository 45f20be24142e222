"""The result store: one SQLite row per run, keyed by what makes runs comparable.

* One table ``runs``: ``key`` (PRIMARY KEY, :func:`rbench.record.record_key` by default),
  one column per :class:`~rbench.record.RunRecord` field (built from
  ``dataclasses.fields``: ints and bools INTEGER, floats REAL, strings TEXT, dicts and
  tuples canonical JSON TEXT), ``record_json`` (the full record, what is read back),
  ``artifact_names`` (JSON list of the run's files) and ``stored_at_utc``.  ``sweep_runs``
  (sweep, key) holds sweep membership: one run can belong to several sweeps.
* WAL journal, a busy timeout and ``BEGIN IMMEDIATE`` per write: many processes can write
  at once without "database is locked"; each :meth:`Store.put` is one transaction, so a
  killed sweep leaves only whole rows and resumes by skipping :meth:`Store.has` keys.
* Artifacts (trajectory, weights, iteration log) go to ``<store dir>/artifacts/<key>/``,
  written into a temporary folder and renamed into place before the row is committed.
* The schema is versioned by ``PRAGMA user_version``; :data:`MIGRATIONS` lists
  ``migrate_to_N`` in order.  A new record field needs only a new step
  (``_add_record_columns``), not a second column list.
"""
from __future__ import annotations

import dataclasses
import functools
import datetime
import json
import os
import shutil
import sqlite3
import types
import typing
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable

from .errors import RbenchError
from .record import RunRecord, canonical_json, record_key

DEFAULT_PATH = Path("results/rbench.sqlite")
TIMEOUT_S = 30.0
"""How long a writer waits for another's transaction before giving up (busy timeout)."""
FILTERS = ("sweep", "dataset", "method", "adapter", "status")
EXTRA_COLUMNS = ("key", "record_json", "artifact_names", "stored_at_utc")


class StoreError(RbenchError):
    """A store that is missing, newer than this code, or a key that is unknown/ambiguous."""


# ------------------------------------------------------------------------------ columns
def _column_kind(hint) -> str:
    """``bool``, ``INTEGER``, ``REAL``, ``TEXT`` or ``json`` for a field's type hint."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        hint = args[0] if len(args) == 1 else Any
    base = typing.get_origin(hint) or hint
    if base is bool:
        return "bool"
    return {int: "INTEGER", float: "REAL", str: "TEXT"}.get(base, "json")


@functools.lru_cache(maxsize=1)
def record_columns() -> dict[str, str]:
    """``{field: kind}`` for every RunRecord field, in field order (kinds:
    :func:`_column_kind`)."""
    hints = typing.get_type_hints(RunRecord)
    return {f.name: _column_kind(hints[f.name]) for f in dataclasses.fields(RunRecord)}


def _sql_type(kind: str) -> str:
    return {"bool": "INTEGER", "json": "TEXT"}.get(kind, kind)


def _column_value(kind: str, value):
    if kind == "json":
        return canonical_json(value)
    return int(value) if kind == "bool" and value is not None else value


def _python_value(kind: str, value):
    if value is None:
        return None
    if kind == "bool":
        return bool(value)
    return json.loads(value) if kind == "json" else value


# ------------------------------------------------------------------------------ migrations
def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="microseconds")


def _table_columns(conn: sqlite3.Connection, table: str) -> list[str]:
    return [r[1] for r in conn.execute(f"PRAGMA table_info({table})")]


def migrate_to_1(conn: sqlite3.Connection) -> None:
    """The first schema: ``runs`` (record fields as columns), ``sweep_runs``, indexes."""
    cols = [f'"{n}" {_sql_type(k)}' for n, k in record_columns().items()]
    conn.execute(f"""CREATE TABLE runs (
        key TEXT PRIMARY KEY NOT NULL, {', '.join(cols)},
        record_json TEXT NOT NULL, artifact_names TEXT NOT NULL DEFAULT '[]',
        stored_at_utc TEXT NOT NULL) STRICT""")
    conn.execute("""CREATE TABLE sweep_runs (
        sweep TEXT NOT NULL, key TEXT NOT NULL, added_at_utc TEXT NOT NULL,
        PRIMARY KEY (sweep, key)) STRICT""")
    conn.execute("CREATE INDEX sweep_runs_key ON sweep_runs (key)")
    for c in FILTERS[1:]:
        conn.execute(f"CREATE INDEX runs_{c} ON runs ({c})")


def _add_record_columns(conn: sqlite3.Connection) -> None:
    """Add a column for every RunRecord field the table lacks, filled from
    ``record_json`` (the step a new record field needs: append it to MIGRATIONS)."""
    have = set(_table_columns(conn, "runs"))
    for name, kind in record_columns().items():
        if name in have:
            continue
        conn.execute(f'ALTER TABLE runs ADD COLUMN "{name}" {_sql_type(kind)}')
        extract = f"json_extract(record_json, '$.{name}')"
        if kind == "json":     # json_extract gives SQL values; keep JSON text
            extract = f"json(json_extract(record_json, '$.{name}'))"
        conn.execute(f'UPDATE runs SET "{name}" = {extract}')


def migrate_to_2(conn: sqlite3.Connection) -> None:
    """``prefilter_time_s`` and ``prefilter_rejected`` (PCM, ``pcm+`` methods)."""
    _add_record_columns(conn)


def migrate_to_3(conn: sqlite3.Connection) -> None:
    """The start's fields: ``init_time_s``, ``initial_ate_*``, ``init_*_over_gate``."""
    _add_record_columns(conn)


MIGRATIONS: list[Callable[[sqlite3.Connection], None]] = [migrate_to_1, migrate_to_2,
                                                          migrate_to_3]
"""``MIGRATIONS[i]`` takes a database from ``user_version`` i to i+1."""


def schema_version() -> int:
    return len(MIGRATIONS)


# ------------------------------------------------------------------------------ store
def _as_list(v) -> list | None:
    if v is None:
        return None
    return [v] if isinstance(v, str) else list(v)


def check_key(key: str) -> str:
    """A key must be usable as a folder name (hex digests are)."""
    if not key or key.startswith(".") or "/" in key or "\\" in key or "\0" in key:
        raise StoreError(f"invalid run key {key!r}")
    return key


class Store:
    """A result store at ``path`` (see the module doc).  ``create=False``: a missing file
    is a :class:`StoreError` ("no result store at PATH").  One Store per process or
    thread; a Store carried into a forked child reopens its connection there."""

    def __init__(self, path=DEFAULT_PATH, create: bool = True, timeout_s: float = TIMEOUT_S):
        self.path = Path(path)
        self.timeout_s = timeout_s
        if not self.path.is_file():
            if not create:
                raise StoreError(f"no result store at {self.path}")
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._conn_obj: sqlite3.Connection | None = None
        self._pid = -1
        try:
            self._migrate()
        except sqlite3.DatabaseError as exc:
            self.close()
            raise StoreError(f"{self.path}: not a result store ({exc})") from exc
        except BaseException:
            self.close()
            raise

    # connection -------------------------------------------------------------------
    @property
    def _conn(self) -> sqlite3.Connection:
        if self._conn_obj is None or self._pid != os.getpid():
            if self._conn_obj is not None:    # forked: the parent's, never used nor closed
                _INHERITED.append(self._conn_obj)
            conn = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None)
            conn.execute(f"PRAGMA busy_timeout = {int(self.timeout_s * 1000)}")
            if conn.execute("PRAGMA journal_mode = WAL").fetchone()[0].lower() != "wal":
                raise StoreError(f"{self.path}: cannot switch to WAL mode")
            conn.execute("PRAGMA synchronous = NORMAL")
            self._conn_obj, self._pid = conn, os.getpid()
        return self._conn_obj

    def close(self) -> None:
        if self._conn_obj is not None:
            if self._pid == os.getpid():
                self._conn_obj.close()
            else:
                _INHERITED.append(self._conn_obj)
        self._conn_obj = None

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _write(self):
        """A write transaction (BEGIN IMMEDIATE: takes the write lock up front, so two
        writers never deadlock upgrading a read lock)."""
        return _Transaction(self._conn)

    def _migrate(self) -> None:
        conn = self._conn
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version > schema_version():
            raise StoreError(f"{self.path}: schema version {version} is newer than this "
                             f"rbench knows ({schema_version()}); upgrade rbench")
        while version < schema_version():
            with self._write():     # one step, its user_version bump, atomically
                version = conn.execute("PRAGMA user_version").fetchone()[0]
                if version >= schema_version():
                    break           # another process migrated meanwhile
                tables = conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
                if version == 0 and tables:
                    raise StoreError(f"{self.path}: not a result store (tables but no "
                                     "schema version)")
                MIGRATIONS[version](conn)
                conn.execute(f"PRAGMA user_version = {version + 1}")
        missing = [n for n in record_columns() if n not in _table_columns(conn, "runs")]
        if missing:
            raise StoreError(f"{self.path}: RunRecord fields {', '.join(missing)} have no "
                             f"column at schema version {version}: add a migration step")

    @property
    def user_version(self) -> int:
        return self._conn.execute("PRAGMA user_version").fetchone()[0]

    # writing ---------------------------------------------------------------------
    def artifact_dir(self, key: str) -> Path:
        """``<store dir>/artifacts/<key>`` (whether or not it exists)."""
        return self.path.parent / "artifacts" / check_key(key)

    def put(self, record: RunRecord, key: str | None = None, sweep: str | None = None,
            artifacts: dict[str, str | bytes] | None = None) -> str:
        """Store ``record`` under ``key`` (default :func:`record_key`) in one transaction,
        replacing a row with the same key (its sweep memberships stay); add it to
        ``sweep``.  ``artifacts`` (``{file name: text or bytes}``) replace the run's
        folder, renamed into place before the row commits; a re-put without artifacts
        removes the old folder.  Returns the key."""
        key = check_key(key or record_key(record))
        d = record.to_dict()
        cols = record_columns()
        names = sorted(artifacts or {})
        row = {"key": key, **{n: _column_value(k, d[n]) for n, k in cols.items()}}
        row.update(record_json=canonical_json(d),
                   artifact_names=json.dumps(names), stored_at_utc=_now())
        staged = self._stage(key, artifacts) if artifacts else None
        final, old, moved = self.artifact_dir(key), None, False
        try:
            with self._write() as conn:
                if final.exists():
                    old = final.with_name(f".old-{key}-{uuid.uuid4().hex}")
                    final.rename(old)
                if staged is not None:
                    staged.rename(final)
                    moved = True
                    _fsync_dir(final.parent)
                quoted = [f'"{c}"' for c in row]
                conn.execute(
                    f"INSERT INTO runs ({', '.join(quoted)}) VALUES ({', '.join('?' * len(row))}) "
                    "ON CONFLICT (key) DO UPDATE SET "
                    + ", ".join(f"{c} = excluded.{c}" for c in quoted[1:]),
                    list(row.values()))
                if sweep is not None:
                    self._add_sweep(key, sweep)
        except BaseException:
            if moved:                      # the row did not commit: put the old files back
                final.rename(staged)
            if old is not None:
                old.rename(final)
                old = None
            raise
        finally:
            for leftover in (staged, old):
                if leftover is not None and leftover.exists():
                    shutil.rmtree(leftover, ignore_errors=True)
        return key

    def _stage(self, key: str, artifacts: dict[str, str | bytes]) -> Path:
        """Write the files into a fresh hidden folder next to their final place."""
        tmp = self.path.parent / "artifacts" / f".tmp-{key}-{uuid.uuid4().hex}"
        tmp.mkdir(parents=True)
        try:
            for name, content in artifacts.items():
                if not name or name.startswith(".") or os.sep in name or "/" in name:
                    raise StoreError(f"invalid artifact name {name!r}")
                data = content.encode() if isinstance(content, str) else bytes(content)
                with open(tmp / name, "wb") as fh:
                    fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
            _fsync_dir(tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return tmp

    def _add_sweep(self, key: str, sweep: str) -> None:
        self._conn.execute("INSERT OR IGNORE INTO sweep_runs (sweep, key, added_at_utc) "
                           "VALUES (?, ?, ?)", (sweep, key, _now()))

    def add_to_sweep(self, key: str, sweep: str) -> None:
        """Record that the stored run ``key`` belongs to ``sweep`` too (a sweep that skips
        a run another sweep already did)."""
        with self._write():
            if not self.has(key):
                raise StoreError(f"no run {key} in {self.path}")
            self._add_sweep(key, sweep)

    # reading ---------------------------------------------------------------------
    def has(self, key: str) -> bool:
        return self._conn.execute("SELECT 1 FROM runs WHERE key = ?", (key,)).fetchone() \
            is not None

    def _where(self, filters: dict[str, Any]) -> tuple[str, list]:
        unknown = set(filters) - set(FILTERS)
        if unknown:
            raise TypeError(f"unknown filter(s): {', '.join(sorted(unknown))}")
        clauses, args = [], []
        for name in FILTERS:
            values = _as_list(filters.get(name))
            if values is None:
                continue
            marks = ", ".join("?" * len(values))
            clauses.append(f"key IN (SELECT key FROM sweep_runs WHERE sweep IN ({marks}))"
                           if name == "sweep" else f"{name} IN ({marks})")
            args += values
        return (" WHERE " + " AND ".join(clauses)) if clauses else "", args

    def _select(self, columns: str, filters: dict[str, Any]) -> list[tuple]:
        where, args = self._where(filters)
        return self._conn.execute(f"SELECT {columns} FROM runs{where} "
                                  f"ORDER BY stored_at_utc, key", args).fetchall()

    def keys(self, sweep=None, status=None, **filters) -> set[str]:
        """Keys of the stored runs matching the filters (:data:`FILTERS`; each a value
        or a list of values)."""
        return {k for (k,) in self._select("key", dict(filters, sweep=sweep, status=status))}

    def resolve(self, key_or_prefix: str) -> str:
        """The full key of a key or a unique key prefix (StoreError otherwise)."""
        if key_or_prefix and self.has(key_or_prefix):
            return key_or_prefix
        found = [k for (k,) in self._conn.execute(
            "SELECT key FROM runs WHERE substr(key, 1, ?) = ? ORDER BY key LIMIT 6",
            (len(key_or_prefix), key_or_prefix))] if key_or_prefix else []
        if not found:
            raise StoreError(f"no run {key_or_prefix!r} in {self.path}")
        if len(found) > 1:
            raise StoreError(f"ambiguous key prefix {key_or_prefix!r} in {self.path}: "
                             f"{', '.join(k[:16] for k in found[:5])}"
                             + (", ..." if len(found) > 5 else ""))
        return found[0]

    def get(self, key_or_prefix: str) -> RunRecord:
        """The record stored under a key or a unique key prefix."""
        return self.entry(key_or_prefix).record

    def entry(self, key_or_prefix: str) -> "Entry":
        key = self.resolve(key_or_prefix)
        return self._entries(self._conn.execute(
            f"SELECT {_ENTRY_COLUMNS} FROM runs WHERE key = ?", (key,)).fetchall())[0]

    def _entries(self, rows: Iterable[tuple]) -> list["Entry"]:
        out = []
        for key, rec, names, stored in rows:
            sweeps = [s for (s,) in self._conn.execute(
                "SELECT sweep FROM sweep_runs WHERE key = ? ORDER BY sweep", (key,))]
            out.append(Entry(key, RunRecord.from_dict(json.loads(rec)), tuple(json.loads(names)),
                             stored, tuple(sweeps)))
        return out

    def entries(self, **filters) -> list["Entry"]:
        """Key, record, artifact names, time stored and sweeps of each matching run."""
        return self._entries(self._select(_ENTRY_COLUMNS, filters))

    def records(self, *, sweep=None, dataset=None, method=None, adapter=None,
                status=None) -> list[RunRecord]:
        """The matching records, in the order they were stored."""
        return [RunRecord.from_dict(json.loads(r)) for (r,) in self._select(
            "record_json", dict(sweep=sweep, dataset=dataset, method=method,
                                adapter=adapter, status=status))]

    def dataframe(self, *, sweep=None, dataset=None, method=None, adapter=None,
                  status=None):
        """The matching runs as a pandas DataFrame: ``key``, one column per record field
        (nullable ``Int64``/``boolean`` for ints and bools, ``float64`` with NaN for
        floats, JSON text for dicts and tuples), ``artifact_names`` (JSON) and
        ``stored_at_utc``; no ``record_json``."""
        import pandas as pd

        cols = record_columns()
        names = ["key", *cols, "artifact_names", "stored_at_utc"]
        rows = self._select(", ".join(f'"{n}"' for n in names),
                            dict(sweep=sweep, dataset=dataset, method=method,
                                 adapter=adapter, status=status))
        data = {}
        for i, name in enumerate(names):
            kind = cols.get(name, "TEXT")
            values = [r[i] for r in rows]
            if kind == "bool":
                values = [None if v is None else bool(v) for v in values]
            data[name] = pd.Series(values, dtype=_DTYPES.get(kind, object))
        return pd.DataFrame(data)

    def sweeps(self) -> dict[str, int]:
        """``{sweep: number of runs}``."""
        return dict(self._conn.execute(
            "SELECT sweep, count(*) FROM sweep_runs GROUP BY sweep ORDER BY sweep"))

    def __len__(self) -> int:
        return self._conn.execute("SELECT count(*) FROM runs").fetchone()[0]

    def verify(self) -> list[str]:
        """Problems found: SQLite's integrity check, rows whose artifact files are
        missing.  Empty when the store is consistent."""
        problems = [r[0] for r in self._conn.execute("PRAGMA integrity_check")
                    if r[0] != "ok"]
        for key, names in self._conn.execute("SELECT key, artifact_names FROM runs"):
            missing = [n for n in json.loads(names)
                       if not (self.artifact_dir(key) / n).is_file()]
            if missing:
                problems.append(f"run {key}: missing artifacts {', '.join(missing)}")
        return problems


_INHERITED: list[sqlite3.Connection] = []
"""Connections a forked child inherited: closing them there could disturb the parent's."""
_ENTRY_COLUMNS = "key, record_json, artifact_names, stored_at_utc"
_DTYPES = {"INTEGER": "Int64", "bool": "boolean", "REAL": "float64"}


@dataclasses.dataclass(frozen=True)
class Entry:
    """One stored run as :meth:`Store.entries` gives it."""

    key: str
    record: RunRecord
    artifact_names: tuple[str, ...]
    stored_at_utc: str
    sweeps: tuple[str, ...]


class _Transaction:
    def __init__(self, conn: sqlite3.Connection):
        self.conn = conn

    def __enter__(self):
        self.conn.execute("BEGIN IMMEDIATE")
        return self.conn

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.conn.execute("COMMIT")
        elif self.conn.in_transaction:
            self.conn.execute("ROLLBACK")


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
