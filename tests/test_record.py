"""The one typed run record: frozen, JSON round trip, canonical spec hash, environment,
null for undefined metrics."""
import dataclasses
import json

import pytest

from rbench import api
from rbench.run import record
from rbench.solve.interface import SolveOptions
from rbench.errors import ConfigError
from rbench.robust.methods import MethodSpec
from rbench.graph.outliers import OutlierSpec

SPEC = api.RunSpec(dataset="synthetic:manhattan2d?n=150&seed=2",
                   outliers=OutlierSpec(ratio=0.3, seed=5),
                   method=MethodSpec.parse("cauchy", threshold=2.0),
                   options=SolveOptions(max_iterations=50))
#: the spec as the NumPy engine runs it (api.resolved): what its record stores
RAN = api.resolved(SPEC)


@pytest.fixture(scope="module")
def rec():
    return api.run(SPEC).record


def test_record_is_frozen_and_typed(rec):
    assert isinstance(rec, record.RunRecord)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.status = "x"
    assert rec.status == "converged" and rec.ok
    assert rec.solver_time_s <= rec.total_time_s
    assert rec.labels == "injected" and rec.outliers == rec.tp + rec.fn
    assert rec.reference == "ground-truth" and rec.reference_ok is True
    assert rec.init == "file" and rec.method == "cauchy" and rec.adapter == "numpy"
    assert rec.started_at_utc.endswith("+00:00")


def test_json_round_trip_is_strict(rec):
    text = json.dumps(rec.to_dict())

    def refuse(c):
        raise ValueError(c)

    back = record.RunRecord.from_dict(json.loads(text, parse_constant=refuse))
    assert back == rec
    assert list(rec.to_dict()) == record.field_names()
    with pytest.raises(ValueError, match="unknown run-record fields: nope"):
        record.RunRecord.from_dict({**rec.to_dict(), "nope": 1})
    # non-finite numbers are not JSON: they become null
    assert rec.replace(cost=float("inf")).to_dict()["cost"] is None


def test_outlier_ratio_is_stored_beside_the_count_and_derived_from_it(rec):
    """Both outlier conventions: the count and R = outliers / loop closures of the solved
    graph (what the ratio spec asked for, to its rounding), in the JSON and back; derived
    on every construction, so a replace of the counts moves it and it cannot be set."""
    n, loops = rec.outliers, rec.loop_closures
    assert n > 0 and rec.outlier_ratio == n / loops and abs(rec.outlier_ratio - 0.3) < 0.01
    d = rec.to_dict()
    assert d["outlier_ratio"] == n / loops
    assert record.RunRecord.from_dict(json.loads(json.dumps(d))) == rec
    assert record.RunRecord.from_dict({**d, "outlier_ratio": 0.9}).outlier_ratio == n / loops
    assert rec.replace(outliers=None).outlier_ratio is None        # unlabelled: null, not 0
    assert rec.replace(outliers=0).outlier_ratio == 0.0
    assert rec.replace(outliers=0, loop_closures=0).outlier_ratio is None
    with pytest.raises(ValueError, match="outlier_ratio"):
        rec.replace(outlier_ratio=0.5)
    v2 = {k: v for k, v in d.items() if k != "outlier_ratio"} | {"record_version": 2}
    assert record.upgrade(v2)["outlier_ratio"] == n / loops
    assert record.RunRecord.from_dict(v2) == rec
    assert record.outlier_text(n, n / loops) == f"R {n / loops:.3g} (n = {n})"
    assert record.outlier_text(None, None) == "unlabelled"


def test_a_version_1_record_reads_under_the_new_names(rec):
    """Record version 2 renamed ``initial_guess`` -> ``init`` and ``initial_ate_*`` ->
    ``init_ate_*``: an older record (a stored run, a ``record.json``) reads with its old
    names, the old attribute names still read, and the spec hash and run key stay."""
    was = {new: old for old, new in record.OLD_NAMES.items()}
    old = {was.get(k, k): v for k, v in rec.to_dict().items()}
    old["record_version"] = 1
    assert {"initial_guess", "initial_ate_trans_m", "initial_ate_rot_deg"} <= set(old)
    back = record.RunRecord.from_dict(old)
    assert back == rec and back.record_version == record.RECORD_VERSION == 4
    assert record.record_key(back) == record.record_key(rec) and back.spec_hash == RAN.hash
    assert (rec.initial_guess, rec.initial_ate_trans_m) == (rec.init, rec.init_ate_trans_m)
    with pytest.raises(AttributeError, match="no attribute 'initial'"):
        rec.initial                                                   # noqa: B018
    with pytest.raises(ValueError, match="both 'initial_guess' and its new name 'init'"):
        record.RunRecord.from_dict({**old, "init": "file"})
    assert record.RunRecord.from_dict(rec.to_dict()) == rec        # current: unchanged


def test_spec_identity(rec):
    # the record's spec is what ran: the options the back-end decides (step_tol, residual,
    # linear_solver, left unset) filled in with its own values
    assert rec.spec == RAN.to_dict() and rec.spec_hash == RAN.hash
    assert SPEC.options.step_tol is None and rec.spec["options"]["step_tol"] == 1e-9
    assert rec.spec["options"]["linear_solver"] == "auto" and rec.spec["options"]["residual"] == "log"
    assert api.resolved(RAN) == RAN                                  # idempotent
    again = api.RunSpec.from_dict(json.loads(json.dumps(SPEC.to_dict())))
    assert again == SPEC and again.hash == SPEC.hash
    other = dataclasses.replace(SPEC, method=MethodSpec.parse("cauchy", threshold=2.5))
    assert other.hash != SPEC.hash
    assert record.canonical_json({"b": 1, "a": 0.1}) == '{"a":0.1,"b":1}'
    with pytest.raises(ValueError):
        record.canonical_json({"x": float("nan")})
    with pytest.raises(ConfigError, match="unknown key"):
        api.RunSpec.from_dict({"dataset": "x", "colour": 1})


def test_environment_names_every_library(rec):
    v = rec.versions
    for lib in ("numpy", "scipy", "gtsam", "g2opy"):
        assert v.get(lib), (lib, v)
    assert rec.host and rec.cpu_model and rec.machine
    assert rec.rbench_commit is None or len(rec.rbench_commit.split("+")[0]) == 40


def test_same_record_from_api_and_cli(rec):
    """The CLI prints the API's record (timing and environment aside)."""
    from click.testing import CliRunner

    from rbench.cli import main

    out = CliRunner().invoke(main, ["run", "--dataset", SPEC.dataset, "--outliers", "0.3",
                                    "--seed", "5", "--method", "cauchy", "--threshold", "2",
                                    "--max-iterations", "50", "--json"])
    assert out.exit_code == 0, out.output
    cli = json.loads(out.stdout)
    volatile = {*record.TIMING_FIELDS, "extra"}
    for k, v in rec.to_dict().items():
        if k not in volatile:
            assert cli[k] == v, k


def test_failed_backend_is_a_record(monkeypatch):
    from adapters.numpy_irls import adapter as numpy_adapter

    def crash(self, *a, **k):
        raise RuntimeError("segfault-like")

    monkeypatch.setattr(numpy_adapter.NumpyAdapter, "problem", crash)
    r = api.run(SPEC).record
    assert r.status == "failed" and "segfault-like" in r.message and not r.ok
    assert r.ate_trans_m is None and r.iterations is None and r.total_time_s > 0


def test_run_key_covers_what_determines_the_numbers(rec):
    key = record.record_key(rec)
    v = dict(rec.versions)
    assert record.run_key(rec.spec_hash, rec.graph_hash, "numpy", v) == key
    assert record.run_key(rec.spec_hash, "other graph", "numpy", v) != key
    assert record.run_key("other spec", rec.graph_hash, "numpy", v) != key
    assert record.run_key(rec.spec_hash, rec.graph_hash, "numpy", {**v, "scipy": "0"}) != key
    # a library the adapter does not use does not change the key
    assert record.run_key(rec.spec_hash, rec.graph_hash, "numpy", {**v, "gtsam": "0"}) == key
    assert record.run_key(rec.spec_hash, rec.graph_hash, "gtsam", {**v, "gtsam": "0"}) != \
        record.run_key(rec.spec_hash, rec.graph_hash, "gtsam", v)
