"""``rbench thresholds`` prints code that works when pasted (docs/thresholds.md).

For every kernel at several thresholds (its default, ``--k``, ``--prob 0.9 --dof 3`` and
``--prob 0.99 --dof 6``) the printed ``call`` strings are run, not compared with a copy:

* GTSAM and g2o: ``imports`` + ``call`` are exec'd against the installed gtsam / g2opy and
  the object's weight, observed where the library applies it (the probes of
  ``test_mapping_gtsam`` / ``test_mapping_g2o``), equals the canonical kernel's ``w(x)`` to
  1e-12; the numbers in the call equal the mapping's arguments exactly (shortest round-trip
  floats, so no rounding passes).
* Ceres: the JSON is parsed strictly, equals what the Ceres adapter sends for the same
  MethodSpec, its loss goes through the real helper (``rbench_ceres --eval-loss``) and the
  whole spec through a helper solve; the C++ of Ceres' own losses is compiled against
  libceres and evaluated.
* GNC: GTSAM's statements build a ``GncLMOptimizer`` whose threshold is c̄²/2; g2o's
  MethodSpec and Ceres' spec carry c̄.

The text output shows the same code lines as ``--json``; errors name the CLI flags and exit
1; ``--json`` is strict JSON; ``--origin`` filters rows and ``origin`` agrees with every
adapter's ``supports()``.
"""
import ast
import json
import math
import os
import re
import shutil
import subprocess
import textwrap

import gtsam
import numpy as np
import pytest
from click.testing import CliRunner

from adapters.ceres_backend.adapter import CeresAdapter, helper_spec
from rbench.solve.driver import prepare
from rbench.graph import registry
from rbench.solve.interface import SolveOptions, discover
from rbench.cli import main
from rbench.graph.io import writer
from rbench.robust.kernels import KERNELS, make_kernel
from rbench.robust.mapping import LIBRARIES, map_gnc, map_kernel
from rbench.robust.methods import MethodSpec
from kernel_cases import EXTRA, THRESHOLDS, X
from test_ceres_backend import _eval_loss, _run_helper, helper  # noqa: F401  (fixture)
from test_mapping_g2o import g2o_weights
from test_mapping_gtsam import gtsam_weights

XS = X[::4]                                    # 501 points of [0, 20]


def _flags(name: str) -> list[list[str]]:
    """CLI threshold flags of the cases for ``name``: default, --k, --prob/--dof 3 and 6."""
    if not KERNELS[name].has_threshold:
        return [[]]
    cases = [["--k", repr(THRESHOLDS[name])], ["--prob", "0.9", "--dof", "3"],
             ["--prob", "0.99", "--dof", "6"]]
    if name == "tls":
        cases.insert(0, ["--dof", "3"])        # the chi2 0.99 default needs the dimension
    elif name != "tolerant":                   # tolerant has no default
        cases.insert(0, [])
    return cases


def _extra_flags(name: str) -> list[str]:
    return [t for p, v in EXTRA.get(name, {}).items() for t in (f"--{p}", repr(v))]


CASES = [(n, f) for n in KERNELS for f in _flags(n)]


def _cases(*names: str) -> list:
    """The CASES of ``names`` (default: all) as pytest params with readable ids."""
    return [pytest.param(n, f, id=" ".join([n, *f])) for n, f in CASES
            if not names or n in names]


def canonical(name: str, flags: list[str]):
    """The kernel those flags mean, built without the CLI."""
    opt = dict(zip(flags[::2], flags[1::2]))
    return make_kernel(name, float(opt["--k"]) if "--k" in opt else None,
                       probability=float(opt["--prob"]) if "--prob" in opt else None,
                       dof=int(opt["--dof"]) if "--dof" in opt else None,
                       **EXTRA.get(name, {}))


def invoke(*args):
    return CliRunner().invoke(main, ["thresholds", *args], catch_exceptions=False)


def _no_constant(c):
    raise ValueError(f"not strict JSON: {c}")


def strict(text: str):
    return json.loads(text, parse_constant=_no_constant)


def printed(name: str, flags: list[str], *more: str) -> dict:
    r = invoke(name, *flags, *_extra_flags(name), *more, "--json")
    assert r.exit_code == 0, r.output
    return strict(r.output)


def _literal_args(call: str) -> tuple:
    """The positional arguments of a ``module.Class(...)`` call, as literals."""
    node = ast.parse(call, mode="eval").body
    assert isinstance(node, ast.Call) and not node.keywords, call
    return tuple(ast.literal_eval(a) for a in node.args)


def _library_object(row: dict):
    """Exec the row's import line, then evaluate its call: the library's object."""
    ns: dict = {}
    exec(row["imports"], ns)
    return eval(row["call"], ns)


def _weight_points(kernel):
    """XS without the TLS jump (checked exactly in test_mapping_*)."""
    return XS[np.abs(XS - kernel.threshold) > 1e-9] if kernel.name == "tls" else XS


# ---------------------------------------------------------------------------- checkers
def check_gtsam(row: dict, kernel) -> None:
    assert row["imports"] == "import gtsam"
    assert row["call"].startswith("gtsam.noiseModel.mEstimator.")
    assert _literal_args(row["call"]) == map_kernel(kernel, "gtsam").args
    mest = _library_object(row)
    assert isinstance(mest, gtsam.noiseModel.mEstimator.Base)
    x = _weight_points(kernel)
    np.testing.assert_allclose(gtsam_weights(mest, x), kernel.weight(x), rtol=0, atol=1e-12)


def check_g2o(row: dict, kernel) -> None:
    assert row["imports"] == "import g2opy as g2o"
    obj = _library_object(row)
    if kernel.name == "l2":
        assert row["call"] == "None" and obj is None
    else:
        assert row["call"].startswith("g2o.RobustKernel")
        assert _literal_args(row["call"]) == map_kernel(kernel, "g2o").args
    x = _weight_points(kernel)
    np.testing.assert_allclose(g2o_weights(obj, x), kernel.weight(x), rtol=0, atol=1e-12)


def check_ceres(row: dict, kernel) -> None:
    """The JSON is what the Ceres adapter sends; the C++ names Ceres' class with the same
    arguments (both run in the helper / libceres below)."""
    spec = strict(row["call"])
    graph = _graph()
    sent, _ = helper_spec(prepare(CeresAdapter(), graph, _method(kernel), SolveOptions()))
    assert spec == {"loss": sent["loss"]}
    assert row["origin"] == ("native" if row["cpp"] else "rbench-written")
    if row["cpp"]:
        assert row["cpp"].startswith("new ceres::")
        cls, args = re.fullmatch(r"new ceres::(\w+Loss)\((.*)\)", row["cpp"]).groups()
        assert ast.literal_eval(f"({args},)" if args else "()") == tuple(spec["loss"]["args"])


@pytest.mark.parametrize("name,flags", _cases(*(n for n in KERNELS if n != "barron")))
def test_printed_ceres_loss_is_canonical_in_the_helper(name, flags, helper):
    kernel = canonical(name, flags)
    spec = strict(printed(name, flags)["libraries"][2]["call"])
    x = _weight_points(kernel)
    rho = _eval_loss(helper, spec["loss"]["name"], spec["loss"]["args"], x * x)
    np.testing.assert_allclose(rho[1], kernel.weight(x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rho[0], kernel.rho(x * x)[0], rtol=1e-12, atol=1e-12)


def _method(kernel, strategy="irls") -> MethodSpec:
    """The MethodSpec of ``kernel`` (threshold resolved, so the same at any dimension)."""
    thr = kernel.threshold if kernel.info.has_threshold else None
    return MethodSpec(kernel.name, threshold=thr, params=kernel.params, strategy=strategy)


_GRAPH = {}


def _graph():
    if not _GRAPH:
        _GRAPH["g"] = registry.load_dataset("synthetic:manhattan2d?n=60&seed=3")
    return _GRAPH["g"]


# ------------------------------------------------------------------------------- tests
@pytest.mark.parametrize("name,flags", _cases())
def test_printed_calls_build_the_canonical_kernel(name, flags):
    kernel = canonical(name, flags)
    d = printed(name, flags)
    assert d["kernel"] == name and [r["library"] for r in d["libraries"]] == list(LIBRARIES)
    if kernel.info.has_threshold:
        assert d["threshold"] == kernel.threshold            # exact, not rounded
    check = {"gtsam": check_gtsam, "g2o": check_g2o, "ceres": check_ceres}
    for row in d["libraries"]:
        if row["origin"] == "unsupported":
            assert row["call"] is None and row["imports"] == "" and row["note"]
            continue
        check[row["library"]](row, kernel)


@pytest.mark.parametrize("name,flags", _cases("tls", "geman-mcclure"))
def test_printed_gnc_code_runs(name, flags):
    kernel = canonical(name, flags)
    c = kernel.threshold
    rows = {r["library"]: r for r in printed(name, flags)["gnc"]}
    assert {lib: r["origin"] for lib, r in rows.items()} == \
        {"gtsam": "native", "g2o": "rbench-written", "ceres": "rbench-written"}
    # GTSAM: the statements run against the user's graph and initial values
    graph = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Isotropic.Sigma(3, 1.0)
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), noise))
    graph.add(gtsam.BetweenFactorPose2(0, 1, gtsam.Pose2(1.0, 0.0, 0.0), noise))
    initial = gtsam.Values()
    initial.insert(0, gtsam.Pose2(0.1, 0.0, 0.0))
    initial.insert(1, gtsam.Pose2(0.9, 0.2, 0.0))
    ns = {"graph": graph, "initial": initial}
    exec(rows["gtsam"]["imports"] + "\n" + rows["gtsam"]["call"], ns)
    want = gtsam.GncLossType.TLS if name == "tls" else gtsam.GncLossType.GM
    assert ns["params"].lossType == want
    barc = np.asarray(ns["optimizer"].getInlierCostThresholds()).ravel()
    assert barc[0] == map_gnc(kernel, "gtsam").library_threshold == 0.5 * c * c
    assert ns["optimizer"].optimize().atPose2(1).x() == pytest.approx(1.0, abs=1e-6)
    # g2o and Ceres: the MethodSpec rbench's adapter runs (rbench.robust.gnc's loop), at exactly c̄
    for lib in ("g2o", "ceres"):
        ns = {}
        exec(rows[lib]["imports"], ns)
        method = eval(rows[lib]["call"], ns)
        assert method == _method(kernel, "gnc")
        assert discover()[lib].obj.supports(method) is True
        assert map_gnc(method.make_kernel(3), lib).threshold == c


def _helper_accepts(helper, tmp_path, spec: dict) -> None:
    """The printed spec, with the loop closures as the robust edges, solves in the helper."""
    g = _graph()
    p, out, _, _ = _run_helper(helper, tmp_path, writer.dumps(g),
                               {**spec, "robust": np.flatnonzero(g.loop_mask).tolist()})
    assert p.returncode == 0, p.stderr
    assert out["status"] in ("converged", "max-iterations")


@pytest.mark.parametrize("name", [n for n in KERNELS
                                  if map_kernel(canonical(n, _flags(n)[-1]), "ceres").supported])
def test_printed_ceres_spec_solves_in_the_helper(name, helper, tmp_path):
    d = printed(name, _flags(name)[-1])
    assert d["libraries"][2]["library"] == "ceres"
    _helper_accepts(helper, tmp_path, strict(d["libraries"][2]["call"]))


def test_printed_ceres_cpp_compiles_and_evaluates_canonically(tmp_path):
    """The C++ of every Ceres-native row of every case, in one program against libceres:
    rho, rho', rho'' at s = x² equal the canonical rows."""
    cxx = shutil.which("c++")
    if cxx is None or not os.path.isfile("/usr/include/ceres/loss_function.h"):
        if os.environ.get("RBENCH_REQUIRE_CERES") == "1":
            pytest.fail("RBENCH_REQUIRE_CERES=1 but no C++ compiler or Ceres headers")
        pytest.skip("no C++ compiler or Ceres headers")
    s = (XS[::10] ** 2).tolist()
    rows = []
    for name, flags in CASES:
        row = printed(name, flags)["libraries"][2]
        if row["cpp"]:
            rows.append((canonical(name, flags), row["cpp"]))
    assert {k.name for k, _ in rows} == {"l2", "huber", "pseudo-huber", "cauchy", "arctan",
                                        "tukey", "tolerant"}
    src = textwrap.dedent("""\
        #include <ceres/loss_function.h>
        #include <cstdio>
        #include <memory>
        int main() {
          const double s[] = {%s};
          ceres::LossFunction* losses[] = {%s};
          for (ceres::LossFunction* l : losses) {
            for (double v : s) {
              double r[3];
              l->Evaluate(v, r);
              std::printf("%%.17g %%.17g %%.17g\\n", r[0], r[1], r[2]);
            }
            delete l;
          }
        }
        """) % (", ".join(map(repr, s)), ", ".join(cpp for _, cpp in rows))
    (tmp_path / "losses.cc").write_text(src)
    exe = tmp_path / "losses"
    subprocess.run([cxx, "-std=c++17", "-I/usr/include/eigen3", str(tmp_path / "losses.cc"),
                    "-o", str(exe), "-lceres"], check=True, capture_output=True, timeout=300)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True, timeout=60)
    got = np.array([[float(t) for t in line.split()] for line in out.stdout.splitlines()])
    assert got.shape == (len(rows) * len(s), 3)
    for n, (kernel, cpp) in enumerate(rows):
        rho = got[n * len(s):(n + 1) * len(s)].T
        ref = kernel.rho(np.array(s))
        np.testing.assert_allclose(rho[1], ref[1], rtol=0, atol=1e-12, err_msg=cpp)
        np.testing.assert_allclose(rho[0], ref[0], rtol=1e-12, atol=1e-12, err_msg=cpp)


def test_wrong_call_strings_fail_the_checks():
    """Guard on the checkers: the old printing (10 digits, k² for g2o GM as GTSAM's, the
    bare module name) and a units mix-up do not pass."""
    k = make_kernel("geman-mcclure", probability=0.9, dof=3)
    d = printed("geman-mcclure", ["--prob", "0.9", "--dof", "3"])
    gt, g2, ce = d["libraries"]
    a = k.threshold
    wrong = [(check_gtsam, {**gt, "call": f"gtsam.noiseModel.mEstimator.GemanMcClure({a:.10g})"}),
             (check_gtsam, {**gt, "call": f"gtsam.noiseModel.mEstimator.GemanMcClure({a * a!r})"}),
             (check_g2o, {**g2, "call": f"g2o.RobustKernelGemanMcClure({a!r})"}),
             (check_g2o, {**g2, "imports": "import g2opy"}),
             (check_ceres, {**ce, "call": json.dumps({"loss": {"name": "geman_mcclure",
                                                               "args": [a * a]}})})]
    for check, row in wrong:
        with pytest.raises((AssertionError, NameError)):
            check(row, k)
    for check, row in ((check_gtsam, gt), (check_g2o, g2), (check_ceres, ce)):
        check(row, k)                                       # the printed ones pass


@pytest.mark.parametrize("name,flags", _cases("huber", "tls", "arctan"))
def test_text_shows_the_json_code_verbatim(name, flags):
    """Every code line of --json is a line of the text output (indented 4), and each
    GTSAM / g2o block, dedented, runs as pasted."""
    d = printed(name, flags)
    r = invoke(name, *flags, *_extra_flags(name))
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    body = {line[4:] for line in lines if line.startswith("    ")}
    for row in d["libraries"] + d["gnc"]:
        if row["origin"] == "unsupported":
            continue
        code = ([row["imports"]] if row["imports"] else []) + row["call"].splitlines()
        assert set(code) <= body, (row["library"], code)
        if row["cpp"]:
            assert row["cpp"] in body
    for n, line in enumerate(lines):        # the g2o and GTSAM kernel blocks, as pasted
        if line.split()[:1] in (["gtsam"], ["g2o"]) and "GNC" not in "".join(lines[:n]):
            block = []
            for nxt in lines[n + 1:]:
                if not nxt.startswith("    "):
                    break
                block.append(nxt)
            ns: dict = {}
            exec(textwrap.dedent("\n".join(block)), ns)


def test_json_is_strict_and_infinite_alpha_is_a_string():
    for alpha, want in (("-inf", "-inf"), ("inf", "inf"), ("-1.0", -1.0)):
        r = invoke("barron", "--alpha", alpha, "--json")
        assert r.exit_code == 0, r.output
        d = strict(r.output)
        assert d["params"] == {"alpha": want}
        assert all(row["origin"] == "unsupported" for row in d["libraries"])
    assert strict(invoke("l2", "--json").output)["threshold"] is None


@pytest.mark.parametrize("name", list(KERNELS))
def test_origin_is_the_one_rule_for_supported(name):
    """origin != "unsupported" exactly where every adapter's supports() says True, and
    --origin keeps only that origin's rows."""
    flags = _flags(name)[-1]
    kernel = canonical(name, flags)
    rows = printed(name, flags)["libraries"]
    adapters = discover()              # supports() needs no helper binary, so no available()
    for row in rows:
        ok = adapters[row["library"]].obj.supports(_method(kernel))
        assert (ok is True) == (row["origin"] != "unsupported"), row
        if row["origin"] == "unsupported":
            assert row["note"] in ok
    for origin in ("native", "rbench-written"):
        d = printed(name, flags, "--origin", origin)
        assert d["origin"] == origin
        assert d["libraries"] == [r for r in rows if r["origin"] == origin]
        assert all(g["origin"] == origin for g in d["gnc"])
    assert printed(name, flags, "--origin", "all")["libraries"] == rows


def test_rbench_written_rows_are_the_ceres_helper_losses():
    written = {n for n in KERNELS for r in printed(n, _flags(n)[-1])["libraries"]
               if r["origin"] == "rbench-written"}
    assert written == {"geman-mcclure", "welsch", "fair", "dcs", "tls", "l2-deadzone"}
    text = invoke("welsch", "--origin", "native").output
    assert "ceres" not in text and "gtsam.noiseModel.mEstimator.Welsch(2.9846)" in text
    assert "no native rows for barron" in invoke("barron", "--alpha", "1",
                                                  "--origin", "native").output


@pytest.mark.parametrize("args,message", [
    (["tls", "--prob", "0.99"], "--dof is required with --prob"),
    (["huber", "--prob", "0.9"], "--dof is required with --prob"),
    (["huber", "--k", "1.5", "--prob", "0.9", "--dof", "3"], "give --k or --prob, not both"),
    (["huber", "--k", "-1"], "--k must be a finite positive number, got -1.0"),
    (["huber", "--k", "0"], "--k must be a finite positive number"),
    (["huber", "--k", "inf"], "--k must be a finite positive number"),
    (["huber", "--k", "nan"], "--k must be a finite positive number"),
    (["huber", "--prob", "1.5", "--dof", "3"], "--prob must be in (0, 1), got 1.5"),
    (["huber", "--prob", "0", "--dof", "3"], "--prob must be in (0, 1)"),
    (["huber", "--prob", "0.9", "--dof", "0"], "--dof must be a positive integer"),
    (["tls"], "give --dof (or --k, or --prob with --dof)"),
    (["tolerant", "--beta", "1"], "give --k, or --prob with --dof"),
    (["tolerant", "--k", "1"], "tolerant needs --beta"),
    (["tolerant", "--k", "1", "--beta", "-2"], "--beta must be a finite positive number"),
    (["barron"], "barron needs --alpha"),
    (["barron", "--alpha", "nan"], "--alpha must be a number"),
    (["huber", "--beta", "1"], "--beta is tolerant's parameter; huber has none"),
    (["huber", "--alpha", "1"], "--alpha is barron's parameter; huber has none"),
    (["l2", "--k", "1"], "l2 takes no threshold: drop --k"),
    (["l2", "--prob", "0.9", "--dof", "3"], "l2 takes no threshold: drop --prob"),
    (["hubr"], "unknown kernel 'hubr'. Did you mean 'huber'?"),
])
def test_errors_name_the_flags_and_exit_1(args, message):
    r = invoke(*args)
    assert r.exit_code == 1, r.output
    assert r.output == f"rbench: error: {r.output.split('error: ', 1)[1]}"
    assert r.output.startswith("rbench: error: ") and message in r.output
    assert len(r.output.strip().splitlines()) == 1


@pytest.mark.parametrize("args,flag", [(["huber", "--k", "abc"], "--k"),
                                       (["huber", "--origin", "helper"], "--origin"),
                                       (["tls", "--dof", "3.5"], "--dof")])
def test_malformed_values_are_click_usage_errors_naming_the_flag(args, flag):
    r = invoke(*args)
    assert r.exit_code == 2 and f"'{flag}'" in r.output


def test_default_thresholds_are_exact():
    """The tls default of dof 3 is GTSAM GNC's c̄ = √χ²⁻¹(0.99, 3), printed in full."""
    d = printed("tls", ["--dof", "3"])
    c = make_kernel("tls", dof=3).threshold
    assert d["threshold"] == c and math.isclose(c, 3.368214175, rel_tol=1e-9)
    assert d["libraries"][0]["call"] == f"gtsam.noiseModel.mEstimator.TruncatedLeastSquares({c!r})"
    assert d["gnc"][0]["call"].endswith(f"setInlierCostThresholds({0.5 * c * c!r})")
