"""The result store: one SQLite row per run, keyed by what makes runs comparable.

* One table ``runs``: ``key`` (PRIMARY KEY, :func:`rbench.run.record.record_key` by default),
  one column per :class:`~rbench.run.record.RunRecord` field (built from
  ``dataclasses.fields``: ints and bools INTEGER, floats REAL, strings TEXT, dicts and
  tuples canonical JSON TEXT), ``record_json`` (the full record, what is read back),
  ``artifact_names`` (JSON list of the run's files), ``stored_at_utc`` and
  ``artifact_folder``.  ``sweep_runs`` (sweep, key) holds sweep membership: one run can
  belong to several sweeps.
* WAL journal, a busy timeout and ``BEGIN IMMEDIATE`` per write: many processes can write
  at once without "database is locked"; each :meth:`Store.put` commits its row in one
  transaction, so a killed sweep leaves only whole rows and resumes by skipping
  :meth:`Store.has` keys.
* **Record and files are one unit.**  Artifacts (trajectory, weights, iteration log) go to
  a fresh folder per put, ``<store dir>/artifacts/<key>.<id>/`` (runs stored before schema
  4 keep ``artifacts/<key>/``), registered in ``loose_folders`` with its writer before
  anything is written; the row names its folder, so the row's commit switches record and
  files at once.  Killed at any step, a put leaves the old row with its old files or the
  new row with its new files; the folder no row names is in ``loose_folders`` (its writer
  dead, or replaced) and :meth:`Store.collect_garbage` (run by every writable open)
  deletes it.  Only folders listed there are ever deleted.
* **Read-only opens** (``readonly=True``: ``rbench results``, ``rbench report``) use
  SQLite's ``mode=ro``: they never create, migrate or write the file (SQLite may add its
  ``-wal``/``-shm`` files next to a WAL store), read stores of older schema versions as
  they are, and refuse a file that is not a result store (:class:`StoreError`).
* **Claims.**  A sweep claims a run (:meth:`Store.claim`, table ``claims``) before it
  starts it; another sweep skips a run claimed by a live process and takes over the
  claims of dead ones (a process on this host that is gone: pid and start time; one on
  another host after :data:`FOREIGN_TTL_S`).  :meth:`Store.put` releases the putter's
  claim on the key in the row's transaction.
* The schema is versioned by ``PRAGMA user_version``; :data:`MIGRATIONS` lists
  ``migrate_to_N`` in order.  A new record field needs only a new step
  (``_add_record_columns``), not a second column list; a renamed one a step like
  :func:`migrate_to_6` (columns and ``record_json``; keys stay); a derived one a step like
  :func:`migrate_to_7` (``record_json`` upgraded, the column filled from it),
  :func:`migrate_to_8` (the objective diagnostic's columns, null for earlier runs).
"""
from __future__ import annotations

import dataclasses
import functools
import datetime
import json
import os
import shutil
import socket
import sqlite3
import types
import typing
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable

from rbench.errors import FormatError, RbenchError
from rbench.run.record import OLD_NAMES, RENAMED, RunRecord, canonical_json, record_key, upgrade

DEFAULT_PATH = Path("results/rbench.sqlite")
TIMEOUT_S = 30.0
"""How long a writer waits for another's transaction before giving up (busy timeout)."""
FILTERS = ("sweep", "dataset", "method", "adapter", "status")
EXTRA_COLUMNS = ("key", "record_json", "artifact_names", "stored_at_utc")
FOREIGN_TTL_S = 24 * 3600.0
"""How long a claim or a loose folder of a process on another host counts as live (its
liveness cannot be checked from here; a store lives on one host, SQLite's WAL needs it)."""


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
def utc_now() -> str:
    """Now in UTC, ISO 8601 to the microsecond: the store's timestamps."""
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


def _extract(name: str, kind: str) -> str:
    """SQL for a record field's column value taken from ``record_json``."""
    extract = f"json_extract(record_json, '$.{name}')"
    return f"json({extract})" if kind == "json" else extract  # keep JSON text as text


def _add_record_columns(conn: sqlite3.Connection) -> None:
    """Add a column for every RunRecord field the table lacks, filled from
    ``record_json`` (the step a new record field needs: append it to MIGRATIONS)."""
    have = set(_table_columns(conn, "runs"))
    for name, kind in record_columns().items():
        if name in have:
            continue
        conn.execute(f'ALTER TABLE runs ADD COLUMN "{name}" {_sql_type(kind)}')
        conn.execute(f'UPDATE runs SET "{name}" = {_extract(name, kind)}')


def migrate_to_2(conn: sqlite3.Connection) -> None:
    """``prefilter_time_s`` and ``prefilter_rejected`` (PCM, ``pcm+`` methods)."""
    _add_record_columns(conn)


def migrate_to_3(conn: sqlite3.Connection) -> None:
    """The start's fields: ``init_time_s``, ``initial_ate_*``, ``init_*_over_gate``."""
    _add_record_columns(conn)


OWNER_COLUMNS = "host TEXT, pid INTEGER, start TEXT, since_utc TEXT NOT NULL"
"""A writer's identity (:func:`_me`; all null: no owner) and when it took the row."""


def migrate_to_4(conn: sqlite3.Connection) -> None:
    """A fresh artifact folder per put, named by ``runs.artifact_folder`` (existing runs
    keep ``<key>``), ``loose_folders`` (folders no row names) and ``claims`` (runs a sweep
    is doing); what an older rbench killed mid-put left in ``.old-*``/``.tmp-*`` folders
    is put back or removed (:func:`_repair_v3_leftovers`).  Stop older rbench processes
    writing the store first: they cannot open it after this step."""
    if "artifact_folder" not in _table_columns(conn, "runs"):
        conn.execute("ALTER TABLE runs ADD COLUMN artifact_folder TEXT")
    conn.execute("UPDATE runs SET artifact_folder = key "
                 "WHERE artifact_folder IS NULL AND artifact_names != '[]'")
    conn.execute(f"CREATE TABLE IF NOT EXISTS loose_folders (folder TEXT PRIMARY KEY NOT NULL, "
                 f"{OWNER_COLUMNS}) STRICT")
    conn.execute(f"CREATE TABLE IF NOT EXISTS claims (key TEXT PRIMARY KEY NOT NULL, "
                 f"sweep TEXT NOT NULL, {OWNER_COLUMNS}) STRICT")
    _repair_v3_leftovers(conn)


def _repair_v3_leftovers(conn: sqlite3.Connection) -> None:
    """Schema 3 re-put ``artifacts/<key>`` by renaming it to ``.old-<key>-<hex>``, the new
    files into place, then committing: killed in between, the row's files sit in the
    ``.old`` folder.  Put them back where that is certain (the row's folder is missing, or
    only the ``.old`` folder's ``record.json`` is the row's); delete ``.old`` folders that
    are not the row's and ``.tmp-*`` staging folders; leave the rest to
    :meth:`Store.verify`."""
    root = Path(conn.execute("PRAGMA database_list").fetchone()[2]).parent / "artifacts"
    for old in sorted(root.glob(".old-*")) + sorted(root.glob(".tmp-*")):
        key = old.name[5:].rpartition("-")[0]
        row = conn.execute("SELECT record_json, artifact_names FROM runs WHERE key = ?",
                           (key,)).fetchone()
        if old.name.startswith(".tmp-") or row is None or row[1] == "[]":
            shutil.rmtree(old, ignore_errors=True)
            continue
        final = root / key
        mine = {d: _record_file(d) == json.loads(row[0]) for d in (final, old)}
        if not final.exists() or (mine[old] and not mine[final]):
            shutil.rmtree(final, ignore_errors=True)
            old.rename(final)
        elif mine[final]:
            shutil.rmtree(old, ignore_errors=True)


def _record_file(folder: Path):
    """The record a folder's ``record.json`` holds (None without one)."""
    try:
        return json.loads((folder / "record.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def migrate_to_5(conn: sqlite3.Connection) -> None:
    """``blas_threads``: the BLAS / OpenMP threads a run was limited to (before: in
    ``extra.blas_threads`` of sweep runs, null for others)."""
    _add_record_columns(conn)
    conn.execute("UPDATE runs SET blas_threads = json_extract(record_json, '$.extra.blas_threads')"
                 " WHERE blas_threads IS NULL")


def migrate_to_6(conn: sqlite3.Connection) -> None:
    """Record version 2's renames (``initial_guess`` -> ``init``, ``initial_ate_*`` ->
    ``init_ate_*``: :data:`rbench.run.record.RENAMED`): the columns renamed, each
    ``record_json`` rewritten by :func:`rbench.run.record.upgrade`.  Keys stay: they hash
    the spec, the graph and the versions, none of which a rename touches."""
    have = set(_table_columns(conn, "runs"))
    kinds = record_columns()
    for old, new in RENAMED[2].items():
        if old in have and new in have:     # an earlier step added the new name, empty
            conn.execute(f'ALTER TABLE runs DROP COLUMN "{old}"')
        elif old in have:
            conn.execute(f'ALTER TABLE runs RENAME COLUMN "{old}" TO "{new}"')
        elif new not in have:
            conn.execute(f'ALTER TABLE runs ADD COLUMN "{new}" {_sql_type(kinds[new])}')
    _upgrade_records(conn)
    for name in (*RENAMED[2].values(), "record_version"):
        conn.execute(f'UPDATE runs SET "{name}" = {_extract(name, kinds[name])}')


def migrate_to_7(conn: sqlite3.Connection) -> None:
    """Record version 3's ``outlier_ratio`` (R = outliers / loop closures, null without
    labels or loop closures): the column added, each ``record_json`` rewritten by
    :func:`rbench.run.record.upgrade` (which computes R from the counts), the column and
    ``record_version`` filled from it.  Keys stay: R is derived from stored counts."""
    _add_record_columns(conn)
    _upgrade_records(conn)
    kinds = record_columns()
    for name in ("outlier_ratio", "record_version"):
        conn.execute(f'UPDATE runs SET "{name}" = {_extract(name, kinds[name])}')


def migrate_to_8(conn: sqlite3.Connection) -> None:
    """Record version 4's objective diagnostic (``objective_answer``,
    ``objective_reference``; null for earlier runs, whose objective was not evaluated): the
    columns added, every ``record_json`` and ``record_version`` brought to the layout."""
    _add_record_columns(conn)
    _upgrade_records(conn)
    conn.execute(f'UPDATE runs SET "record_version" = '
                 f'{_extract("record_version", record_columns()["record_version"])}')


def _upgrade_records(conn: sqlite3.Connection) -> None:
    """Rewrite every ``record_json`` in the current record layout (:func:`upgrade`)."""
    rows = conn.execute("SELECT key, record_json FROM runs").fetchall()
    conn.executemany("UPDATE runs SET record_json = ? WHERE key = ?",
                     [(canonical_json(upgrade(json.loads(text))), key) for key, text in rows])


MIGRATIONS: list[Callable[[sqlite3.Connection], None]] = [migrate_to_1, migrate_to_2,
                                                          migrate_to_3, migrate_to_4,
                                                          migrate_to_5, migrate_to_6,
                                                          migrate_to_7, migrate_to_8]
"""``MIGRATIONS[i]`` takes a database from ``user_version`` i to i+1."""


def schema_version() -> int:
    return len(MIGRATIONS)


# ------------------------------------------------------------------------------ owners
_PROC = Path("/proc")


def _process_start(pid: int) -> str | None:
    """When process ``pid`` started, as ``<boot id>:<start time in clock ticks>`` (Linux
    ``/proc``; ``""`` without ``/proc``, where only the pid's existence is known); None
    when there is no such process (or only its zombie)."""
    if not (_PROC / "self" / "stat").is_file():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return ""
    try:
        fields = (_PROC / str(pid) / "stat").read_text().rpartition(")")[2].split()
        boot = (_PROC / "sys/kernel/random/boot_id").read_text().strip()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None if fields[0] == "Z" else f"{boot}:{fields[19]}"


def _host() -> str:
    """This host, with its pid namespace (a container's pids are not the host's)."""
    try:
        return f"{socket.gethostname()}/{os.readlink('/proc/self/ns/pid')}"
    except OSError:
        return socket.gethostname()


_ME: dict[int, tuple] = {}


def _me() -> tuple[str, int, str]:
    """This process as an owner of claims and loose folders: ``(host, pid, start)``."""
    pid = os.getpid()
    if pid not in _ME:
        _ME[pid] = (_host(), pid, _process_start(pid))
    return _ME[pid]


def _alive(host: str | None, pid: int | None, start: str | None, since_utc: str) -> bool:
    """Whether an owner may still be working: same process (pid and start) on this host;
    on another host, for :data:`FOREIGN_TTL_S` after ``since_utc``; never without one."""
    if pid is None:
        return False
    if host != _host():
        age = datetime.datetime.now(datetime.timezone.utc) - \
            datetime.datetime.fromisoformat(since_utc)
        return age.total_seconds() < FOREIGN_TTL_S
    return _process_start(pid) == start


def _step(name: str) -> None:
    """A named point of :meth:`Store.put` ("reserved", "writing", "written", "inserted",
    "committed", "discarded"): does nothing.  The test seam of the kill tests, which
    replace it with one that SIGKILLs the process at one of them."""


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


def _check_names(artifacts: dict) -> None:
    """Artifact names must be plain, visible file names."""
    for name in artifacts:
        if not name or name.startswith(".") or os.sep in name or "/" in name:
            raise StoreError(f"invalid artifact name {name!r}")


class Store:
    """A result store at ``path`` (see the module doc).  ``create=False``: a missing file
    is a :class:`StoreError` ("no result store at PATH").  ``readonly=True``: opened with
    SQLite's ``mode=ro`` (implies ``create=False``): nothing is created, migrated or
    written, and a file that is not a result store is a :class:`StoreError` naming it.
    One Store per process or thread; a Store carried into a forked child reopens its
    connection there."""

    def __init__(self, path=DEFAULT_PATH, create: bool = True, timeout_s: float = TIMEOUT_S,
                 readonly: bool = False):
        self.path = Path(path)
        self.timeout_s = timeout_s
        self.readonly = readonly
        if not self.path.is_file():
            if not create or readonly:
                raise StoreError(f"no result store at {self.path}")
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._conn_obj: sqlite3.Connection | None = None
        self._pid = -1
        try:
            if readonly:
                self._check_readable()
            else:
                self._migrate()
            self._columns = set(_table_columns(self._conn, "runs"))
            if not readonly:
                self.collect_garbage()
        except sqlite3.OperationalError as exc:     # a real store on a full or failing disk
            self.close()
            raise StoreError(f"{self.path}: cannot open the result store ({exc})") from exc
        except sqlite3.DatabaseError as exc:        # "file is not a database" and the like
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
            self._conn_obj, self._pid = self._connect(), os.getpid()
        return self._conn_obj

    def _connect(self) -> sqlite3.Connection:
        if self.readonly:
            conn = sqlite3.connect(self.path.absolute().as_uri() + "?mode=ro", uri=True,
                                   timeout=self.timeout_s, isolation_level=None)
            conn.execute("PRAGMA query_only = 1")
        else:
            conn = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None)
        conn.execute(f"PRAGMA busy_timeout = {int(self.timeout_s * 1000)}")
        if not self.readonly:
            if conn.execute("PRAGMA journal_mode = WAL").fetchone()[0].lower() != "wal":
                raise StoreError(f"{self.path}: cannot switch to WAL mode")
            conn.execute("PRAGMA synchronous = NORMAL")
        return conn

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
        if self.readonly:
            raise StoreError(f"{self.path}: opened read-only")
        return _Transaction(self._conn)

    def _migrate(self) -> None:
        conn = self._conn
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        self._check_version(version)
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

    def _check_version(self, version: int) -> None:
        if version > schema_version():
            raise StoreError(f"{self.path}: schema version {version} is newer than this "
                             f"rbench knows ({schema_version()}); upgrade rbench")

    def _check_readable(self) -> None:
        """What a read-only open checks instead of migrating: a result store of this or
        an older schema version (read as it is: :meth:`_column`)."""
        if self.path.stat().st_size == 0:
            raise StoreError(f"{self.path}: not a result store (empty file)")
        version = self.user_version
        self._check_version(version)
        if version == 0 or "key" not in _table_columns(self._conn, "runs"):
            raise StoreError(f"{self.path}: not a result store (no rbench schema)")

    @property
    def user_version(self) -> int:
        return self._conn.execute("PRAGMA user_version").fetchone()[0]

    def _column(self, name: str) -> str:
        """SQL for a ``runs`` column, computed where a read-only store of an older
        schema lacks it (record fields from ``record_json``; ``artifact_folder``: the key,
        the folder before schema 4)."""
        if name in self._columns:
            return f'"{name}"'
        if name == "artifact_folder":
            return "CASE artifact_names WHEN '[]' THEN NULL ELSE key END"
        old = next((o for o, n in OLD_NAMES.items() if n == name and o in self._columns), None)
        if old is not None:                 # a field renamed since (schema 6)
            return f'"{old}" AS "{name}"'
        if name in DERIVED:                 # a field added since, from older columns
            return f'{DERIVED[name]} AS "{name}"'
        return f'{_extract(name, record_columns()[name])} AS "{name}"'

    # writing ---------------------------------------------------------------------
    @property
    def _root(self) -> Path:
        return self.path.parent / "artifacts"

    def artifact_dir(self, key: str) -> Path:
        """The folder of the stored run ``key``'s files (``artifacts/<key>.<id>``;
        ``artifacts/<key>``, which does not exist, for a run stored without files or not
        stored)."""
        row = self._conn.execute(f"SELECT {self._column('artifact_folder')} FROM runs "
                                 "WHERE key = ?", (check_key(key),)).fetchone()
        return self._root / (row[0] if row and row[0] else key)

    def put(self, record: RunRecord, key: str | None = None, sweep: str | None = None,
            artifacts: dict[str, str | bytes] | None = None,
            stored_at_utc: str | None = None) -> str:
        """Store ``record`` under ``key`` (default :func:`record_key`), replacing a row with
        the same key (its sweep memberships stay); add it to ``sweep``; release this
        process's claim on the key.  ``artifacts`` (``{file name: text or bytes}``) go to
        a fresh folder the row names; the replaced row's folder is deleted after the
        commit.  Record and files change together whenever the process dies (module
        doc).  ``stored_at_utc`` (default now): an imported run keeps its time, so its
        store lists the runs in the same order.  Returns the key."""
        key = check_key(key or record_key(record))
        _check_names(artifacts or {})
        d = record.to_dict()
        row = {"key": key, **{n: _column_value(k, d[n]) for n, k in record_columns().items()},
               "record_json": canonical_json(d), "artifact_names": json.dumps(sorted(
                   artifacts or {})), "stored_at_utc": stored_at_utc or utc_now(),
               "artifact_folder": None}
        if artifacts:
            row["artifact_folder"] = self._reserve(key)
        try:
            if artifacts:
                self._write_files(self._root / row["artifact_folder"], artifacts)
            old = self._switch(row, sweep)
        except BaseException:
            if artifacts:
                self._discard(row["artifact_folder"])
            raise
        if old is not None:
            self._discard(old)
        return key

    def _reserve(self, key: str) -> str:
        """A new folder name for ``key``'s files, registered as this process's loose
        folder (committed before the folder exists: a kill leaves it listed)."""
        folder = f"{key}.{uuid.uuid4().hex[:16]}"
        with self._write() as conn:
            conn.execute("INSERT INTO loose_folders (folder, host, pid, start, since_utc) "
                         "VALUES (?, ?, ?, ?, ?)", (folder, *_me(), utc_now()))
        _step("reserved")
        return folder

    def _write_files(self, folder: Path, artifacts: dict[str, str | bytes]) -> None:
        """Write and fsync the files, the folder and its entry in ``artifacts/``."""
        folder.mkdir(parents=True)
        for name, content in artifacts.items():
            data = content.encode() if isinstance(content, str) else bytes(content)
            with open(folder / name, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            _step("writing")
        _fsync_dir(folder)
        _fsync_dir(folder.parent)
        _step("written")

    def _switch(self, row: dict, sweep: str | None) -> str | None:
        """Write the row in one transaction: its folder leaves ``loose_folders``, the
        replaced row's folder (returned) joins it without an owner, this process's claim
        on the key goes."""
        key, folder = row["key"], row["artifact_folder"]
        with self._write() as conn:
            old = conn.execute("SELECT artifact_folder FROM runs WHERE key = ?",
                               (key,)).fetchone()
            old = old[0] if old and old[0] != folder else None
            quoted = [f'"{c}"' for c in row]
            conn.execute(
                f"INSERT INTO runs ({', '.join(quoted)}) VALUES ({', '.join('?' * len(row))}) "
                "ON CONFLICT (key) DO UPDATE SET "
                + ", ".join(f"{c} = excluded.{c}" for c in quoted[1:]),
                list(row.values()))
            conn.execute("DELETE FROM loose_folders WHERE folder = ?", (folder,))
            if old is not None:
                conn.execute("INSERT OR IGNORE INTO loose_folders (folder, since_utc) "
                             "VALUES (?, ?)", (old, utc_now()))
            if sweep is not None:
                self._add_sweep(key, sweep)
            conn.execute("DELETE FROM claims WHERE key = ? AND host = ? AND pid = ? AND "
                         "start IS ?", (key, *_me()))
            _step("inserted")
        _step("committed")
        return old

    def _discard(self, folder: str) -> None:
        """Delete a loose folder (its row last: killed midway, it stays listed); not one
        a row names.  Database errors are left to the next :meth:`collect_garbage`."""
        try:
            if self._conn.execute("SELECT 1 FROM loose_folders WHERE folder = ?",
                                  (folder,)).fetchone():
                shutil.rmtree(self._root / folder, ignore_errors=True)
                _step("discarded")
                with self._write() as conn:
                    conn.execute("DELETE FROM loose_folders WHERE folder = ?", (folder,))
        except sqlite3.Error:
            pass

    def collect_garbage(self) -> int:
        """Delete the loose folders whose writer is dead or that a re-put replaced, and
        the claims of dead owners; returns the number of folders deleted (none before
        schema 4, whose step makes the tables)."""
        if not _table_columns(self._conn, "claims"):
            return 0
        rows = self._conn.execute("SELECT folder, host, pid, start, since_utc "
                                  "FROM loose_folders").fetchall()
        dead = [r[0] for r in rows if not _alive(*r[1:])]
        for folder in dead:
            self._discard(folder)
        claims = self._conn.execute("SELECT key, host, pid, start, since_utc FROM claims")
        gone = [c for c in claims.fetchall() if not _alive(*c[1:])]
        if gone:                 # the owner too: a claim taken over meanwhile stays
            with self._write() as conn:
                conn.executemany("DELETE FROM claims WHERE key = ? AND host IS ? AND pid IS ? "
                                 "AND start IS ? AND since_utc = ?", gone)
        return len(dead)

    def _add_sweep(self, key: str, sweep: str) -> None:
        self._conn.execute("INSERT OR IGNORE INTO sweep_runs (sweep, key, added_at_utc) "
                           "VALUES (?, ?, ?)", (sweep, key, utc_now()))

    def add_to_sweep(self, key: str, sweep: str) -> None:
        """Record that the stored run ``key`` belongs to ``sweep`` too (a sweep that skips
        a run another sweep already did)."""
        with self._write():
            if not self.has(key):
                raise StoreError(f"no run {key} in {self.path}")
            self._add_sweep(key, sweep)

    # claims ----------------------------------------------------------------------
    def claim(self, key: str, sweep: str, redo_before: str | None = None) -> str:
        """Claim the run ``key`` for this process (one transaction).  ``"stored"``: it is
        stored (with ``redo_before``, a :func:`utc_now` time: stored since then), so there
        is nothing to do; ``"held"``: a live other process claimed it; ``"claimed"``: it is
        this process's, taken over from a dead owner if need be, until :meth:`put` of the
        key or :meth:`release_claims`."""
        with self._write() as conn:
            row = conn.execute("SELECT stored_at_utc FROM runs WHERE key = ?",
                               (key,)).fetchone()
            if row is not None and (redo_before is None or row[0] >= redo_before):
                return "stored"
            held = conn.execute("SELECT host, pid, start, since_utc FROM claims WHERE "
                                "key = ?", (key,)).fetchone()
            if held is not None and tuple(held[:3]) != _me() and _alive(*held):
                return "held"
            conn.execute("INSERT OR REPLACE INTO claims (key, sweep, host, pid, start, "
                         "since_utc) VALUES (?, ?, ?, ?, ?, ?)", (key, sweep, *_me(), utc_now()))
            return "claimed"

    def release_claims(self) -> None:
        """Release every claim this process holds (a sweep's end, stopped or not)."""
        with self._write() as conn:
            conn.execute("DELETE FROM claims WHERE host = ? AND pid = ? AND start IS ?",
                         _me())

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
        rows = self._select(", ".join(self._column(n) for n in names),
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

    def latest_sweep(self) -> str | None:
        """The sweep a run was most recently added to; None when no run belongs to one."""
        row = self._conn.execute("SELECT sweep FROM sweep_runs ORDER BY added_at_utc DESC, "
                                 "rowid DESC LIMIT 1").fetchone()
        return None if row is None else row[0]

    def __len__(self) -> int:
        return self._conn.execute("SELECT count(*) FROM runs").fetchone()[0]

    def verify(self) -> list[str]:
        """Problems found: SQLite's integrity check, rows whose folder lacks one of their
        files or holds others, ``.old-*`` folders an older rbench left that could not be
        resolved (:func:`_repair_v3_leftovers`).  Empty when the store is consistent;
        loose folders are garbage, not problems."""
        problems = [r[0] for r in self._conn.execute("PRAGMA integrity_check")
                    if r[0] != "ok"]
        for key, names, folder in self._conn.execute(
                f"SELECT key, artifact_names, {self._column('artifact_folder')} FROM runs"):
            names = set(json.loads(names))
            path = self._root / (folder or key)
            have = {p.name for p in path.iterdir()} if names and path.is_dir() else set()
            if names - have:
                problems.append(f"run {key}: missing artifacts "
                                f"{', '.join(sorted(names - have))}")
            if have - names:
                problems.append(f"run {key}: {path} holds files not in its row: "
                                f"{', '.join(sorted(have - names))}")
        problems += [f"{old}: an older rbench was killed re-putting run "
                     f"{old.name[5:].rpartition('-')[0]}: which of this folder and its "
                     "artifacts folder holds the row's files is unknown"
                     for old in sorted(self._root.glob(".old-*"))]
        return problems


# ------------------------------------------------------------------------------ archives
ARCHIVE_FORMAT = "rbench-results"
ARCHIVE_VERSION = 1


def export_archive(store: Store, path: Path, artifacts_of: Iterable[str] = (),
                   **filters) -> int:
    """Write the matching runs to ``path`` as gzip-compressed JSON lines (a header line
    ``{format, format_version, runs}``, then per run ``{key, sweeps, stored_at_utc,
    record, artifacts}``; ``artifacts`` holds the files, as text, of the runs whose key
    or key prefix is in ``artifacts_of`` only, ``{}`` for the others): a compact copy of
    a store that :func:`import_archive` turns back into one.  Byte-for-byte the same for
    the same store (gzip without a time stamp).  Returns the number of runs."""
    import gzip

    wanted = {store.resolve(k) for k in artifacts_of}
    entries = store.entries(**filters)
    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0,
                                                filename="") as gz:
        head = {"format": ARCHIVE_FORMAT, "format_version": ARCHIVE_VERSION,
                "runs": len(entries)}
        gz.write((canonical_json(head) + "\n").encode())
        for e in entries:
            files = _artifact_texts(store, e) if e.key in wanted else {}
            line = {"key": e.key, "sweeps": list(e.sweeps), "stored_at_utc": e.stored_at_utc,
                    "record": e.record.to_dict(), "artifacts": files}
            gz.write((canonical_json(line) + "\n").encode())
    return len(entries)


def _artifact_texts(store: Store, entry: "Entry") -> dict[str, str]:
    """``{name: text}`` of a stored run's files; a missing or binary one is a StoreError."""
    folder = store.artifact_dir(entry.key)
    try:
        return {n: (folder / n).read_text(encoding="utf-8") for n in entry.artifact_names}
    except (OSError, UnicodeDecodeError) as exc:
        raise StoreError(f"run {entry.key[:12]}: cannot read its files in {folder} ({exc})"
                         ) from None


def check_archive(path: Path) -> None:
    """A FormatError unless ``path`` starts like an :func:`export_archive` file (its
    header line only: checked before a store is created for it)."""
    for _ in read_archive(path, header_only=True):
        pass


def read_archive(path: Path, header_only: bool = False) -> Iterable[tuple[int, dict]]:
    """``(line number, run)`` of each run of an :func:`export_archive` file (none with
    ``header_only``); a file that is not one, or a bad line, is a
    :class:`~rbench.errors.FormatError` naming the line."""
    import gzip
    import zlib

    try:
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            _check_header(path, _json_line(path, 1, fh.readline()))
            if header_only:
                return
            for number, text in enumerate(fh, 2):
                obj = _json_line(path, number, text)
                if not isinstance(obj, dict) or not {"key", "record"} <= set(obj):
                    raise FormatError(str(path), number, "a run line needs 'key' and 'record'")
                yield number, obj
    except (OSError, EOFError, zlib.error, UnicodeDecodeError) as exc:
        raise FormatError(str(path), None, f"cannot read the archive ({exc})") from None


def _json_line(path: Path, number: int, text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise FormatError(str(path), number, f"not a JSON line: {exc.msg}") from None


def _check_header(path: Path, head) -> None:
    if not isinstance(head, dict) or head.get("format") != ARCHIVE_FORMAT:
        raise FormatError(str(path), 1, f"not an rbench results archive (no "
                          f"{ARCHIVE_FORMAT!r} header line)")
    if head.get("format_version") != ARCHIVE_VERSION:
        raise FormatError(str(path), 1, f"format_version {head.get('format_version')!r}: "
                          f"this rbench reads {ARCHIVE_VERSION}")


def import_archive(store: Store, path: Path) -> tuple[int, int]:
    """Put every run of an :func:`export_archive` file into ``store`` with its key, its
    sweeps, its time stored and its files; runs the store has already are left as they
    are (so a sweep resumed on the imported store skips them).  Returns ``(added,
    already stored)``."""
    added = kept = 0
    for number, run in read_archive(path):
        try:
            key = check_key(run["key"])
            rec = RunRecord.from_dict(run["record"])
        except (RbenchError, TypeError, KeyError, ValueError) as exc:
            raise FormatError(str(path), number, f"not a run record ({exc})") from None
        if store.has(key):
            kept += 1
        else:
            store.put(rec, key=key, artifacts=run.get("artifacts") or None,
                      stored_at_utc=run.get("stored_at_utc"))
            added += 1
        for sweep in run.get("sweeps", []):
            store.add_to_sweep(key, sweep)
    return added, kept


DERIVED = {"outlier_ratio": "(CASE WHEN outliers IS NULL OR NOT loop_closures THEN NULL "
                            "ELSE CAST(outliers AS REAL) / loop_closures END)"}
"""Record fields computed from other columns where a read-only store predates them (as
:func:`rbench.run.record.outlier_ratio` computes them)."""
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
        try:
            if exc_type is None:
                self.conn.execute("COMMIT")
        finally:                        # an exception, or a COMMIT that failed
            if self.conn.in_transaction:
                self.conn.execute("ROLLBACK")


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
