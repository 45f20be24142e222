"""Output paths and environment failures through the CLI (click's CliRunner, real files):
every file a command writes replaces only a regular file or a missing path, atomically;
devices, folders, symbolic links, paths under a file and unwritable folders are one line
naming the option and the path, exit 1; so are a store that cannot be created, a full
disk or an unwritable artifacts folder mid-sweep, an unreachable Dask scheduler and a
non-positive timeout."""
import os
import socket
import stat
import subprocess

import pytest
from click.testing import CliRunner

from rbench import api
from rbench.cli import main
from rbench.store import Store

DATASET = "synthetic:manhattan2d?n=40&seed=3"
TINY = f'''
name = "tiny"
datasets = ["{DATASET}"]
[outliers]
ratio = [0.0, 0.3]
[[methods]]
name = "cauchy"
'''


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_line_error(r, *needles):
    """Exit 1 and a single `rbench: error:` line containing every needle, no traceback."""
    assert r.exit_code == 1, r.output
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rbench: error: "), r.output
    assert all(str(n) in lines[0] for n in needles), r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    return lines[0]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A store with two runs."""
    path = tmp_path_factory.mktemp("store") / "r.sqlite"
    with Store(path) as s:
        for seed in (0, 1):
            rec = api.run(api.RunSpec(dataset=f"synthetic:manhattan2d?n=40&seed={seed}")).record
            s.put(rec, sweep="s")
    return path


@pytest.fixture
def device(tmp_path):
    """A character device: a /dev/null node of our own where we may make one (root), so a
    regression cannot replace the machine's; /dev/null otherwise (not replaceable without
    root)."""
    node = tmp_path / "null"
    try:
        os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except (PermissionError, OSError):
        return "/dev/null"
    return node


def still_device(path):
    return stat.S_ISCHR(os.lstat(path).st_mode)


@pytest.fixture
def unwritable_dir(tmp_path):
    """A folder nobody here can create files in: a read-only folder for a normal user;
    root ignores permissions, so for root the first of /sys, /proc where creating a file
    fails."""
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    for cand in (d, "/sys", "/proc"):
        probe = os.path.join(cand, ".rbench-probe")
        try:
            open(probe, "w").close()
        except OSError:
            return cand
        os.unlink(probe)
    pytest.skip("no unwritable folder on this machine")


def test_export_refuses_a_device_and_leaves_it(store, device):
    """The finding: `-o /dev/full` printed "exported 32 runs" and replaced the node."""
    one_line_error(cli("results", "export", "--store", store, "-o", device, "--format", "csv"),
                   f"-o {device}: is a character device")
    assert still_device(device)


def test_export_refuses_a_symlink_and_a_folder(store, tmp_path):
    target = tmp_path / "keep.txt"
    target.write_text("keep\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    one_line_error(cli("results", "export", "--store", store, "-o", link),
                   f"-o {link}: is a symbolic link")
    assert link.is_symlink() and target.read_text() == "keep\n"
    one_line_error(cli("results", "export", "--store", store, "-o", tmp_path, "--format", "csv"),
                   f"-o {tmp_path}: is a folder")


def test_export_under_a_file_and_into_an_unwritable_folder(store, tmp_path, unwritable_dir):
    (tmp_path / "afile").write_text("")
    one_line_error(cli("results", "export", "--store", store, "-o", tmp_path / "afile/x.csv"),
                   f"-o {tmp_path / 'afile/x.csv'}: {tmp_path / 'afile'} is not a folder")
    out = os.path.join(unwritable_dir, "x.csv")
    one_line_error(cli("results", "export", "--store", store, "-o", out), f"-o {out}: cannot write")
    assert not os.path.exists(out)


def test_export_replaces_a_regular_file_atomically_keeping_its_mode(store, tmp_path):
    out = tmp_path / "runs.csv"
    out.write_text("old\n")
    out.chmod(0o600)
    r = cli("results", "export", "--store", store, "-o", out)
    assert r.exit_code == 0, r.output
    assert out.read_text().startswith("key,") and stat.S_IMODE(out.stat().st_mode) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.csv"]     # no temporary left


def test_report_refuses_a_file_a_path_under_a_file_and_an_unwritable_folder(
        store, tmp_path, unwritable_dir):
    f = tmp_path / "afile"
    f.write_text("")
    one_line_error(cli("report", "--store", store, "--no-plots", "-o", f), f"-o {f}: is not a folder")
    one_line_error(cli("report", "--store", store, "--no-plots", "-o", f / "rep"),
                   f"-o {f / 'rep'}: {f} is not a folder")
    out = os.path.join(unwritable_dir, "rep")
    one_line_error(cli("report", "--store", store, "--no-plots", "--format", "md", "-o", out),
                   "cannot write", out)


def test_report_does_not_write_through_a_symlink(store, tmp_path):
    out = tmp_path / "rep"
    out.mkdir()
    target = tmp_path / "elsewhere.md"
    target.write_text("keep\n")
    (out / "report.md").symlink_to(target)
    one_line_error(cli("report", "--store", store, "--no-plots", "--format", "md", "-o", out),
                   f"{out / 'report.md'}: is a symbolic link")
    assert target.read_text() == "keep\n"


def test_convert_inject_and_run_refuse_devices_and_symlinks(tmp_path, device):
    one_line_error(cli("convert", DATASET, device, "--format", "g2o"),
                   f"TARGET {device}: is a character device")
    assert still_device(device)
    one_line_error(cli("inject", DATASET, "--outliers", "0.1", "-o", device),
                   f"-o {device}: is a character device")
    assert still_device(device)
    out = tmp_path / "run"
    out.mkdir()
    (out / "weights.csv").symlink_to(device)
    one_line_error(cli("run", "--dataset", DATASET, "-o", out),
                   f"-o {out / 'weights.csv'}: is a symbolic link")
    assert still_device(device)


def test_check_refuses_its_outputs_before_running(device, tmp_path):
    for flag in ("--markdown", "--junit"):
        one_line_error(cli("check", flag, device), f"{flag} {device}: is a character device")
    one_line_error(cli("check", "--update", "--baseline", tmp_path), f"--baseline {tmp_path}: is a folder")
    assert still_device(device)


def test_sweep_store_under_a_file(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    (tmp_path / "afile").write_text("")
    db = tmp_path / "afile" / "r.sqlite"
    one_line_error(cli("sweep", cfg, "--store", db), f"--store {db}: {tmp_path / 'afile'} is not a folder")


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_non_positive_timeouts_are_refused(value, tmp_path):
    """`sweep --timeout 0` used to run and store 32 "killed after 0 s" timeouts."""
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    db = tmp_path / "r.sqlite"
    one_line_error(cli("sweep", cfg, "--store", db, "--timeout", value),
                   "--timeout must be positive and finite (seconds)")
    assert not db.exists()
    one_line_error(cli("run", "--dataset", DATASET, "--timeout", value),
                   "--timeout must be positive and finite (seconds)")


def test_an_unreachable_scheduler_is_one_line_naming_it(tmp_path, monkeypatch):
    from rbench.sweep import cluster

    monkeypatch.setattr(cluster, "DASK_CONNECT_S", 1.0)
    with socket.socket() as s:             # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{s.getsockname()[1]}"
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    r = cli("sweep", cfg, "--store", tmp_path / "r.sqlite", "--scheduler", address)
    assert r.exit_code == 1, r.output
    last = r.output.strip().splitlines()[-1]
    assert last.startswith(f"rbench: error: Dask scheduler {address}: cannot connect within 1 s")
    assert "Traceback" not in r.output


def _no_partial_commit(db):
    """The store is whole: integrity, every row's files present, no staging folders."""
    with Store(db) as s:
        assert s.verify() == []
        n = len(s)
    art = db.parent / "artifacts"
    staged = [p for p in art.iterdir() if p.name.startswith(".")] if art.is_dir() else []
    assert staged == []
    return n


def test_an_unwritable_artifacts_folder_stops_the_sweep_in_one_line(tmp_path):
    """`artifacts` is a file: every put of a run's files fails (ENOTDIR, as root too)."""
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    db = tmp_path / "st" / "r.sqlite"
    db.parent.mkdir()
    (db.parent / "artifacts").write_text("")
    r = cli("sweep", cfg, "--store", db)
    assert r.exit_code == 1, r.output
    last = r.output.strip().splitlines()[-1]
    assert last.startswith(f"rbench: error: {db}: cannot store run ") and "Not a directory" in last
    assert "the sweep stopped" in last and "Traceback" not in r.output
    assert _no_partial_commit(db) == 0


@pytest.fixture
def small_disk(tmp_path):
    """A 512 KiB tmpfs (needs mount rights: root in a container; skipped otherwise)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_mid_sweep_stops_it_in_one_line_with_nothing_half_stored(tmp_path, small_disk):
    """The store fits, its first runs are stored; then the disk fills (the rest of it
    taken by a file) and the next run's put fails with ENOSPC or SQLite's "disk is full":
    one line naming the store, the runs before intact, nothing of the failed one kept."""
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    db = small_disk / "r.sqlite"
    assert cli("sweep", cfg, "--store", db).exit_code == 0
    before = _no_partial_commit(db)
    assert before == 2
    filler = small_disk / "filler"
    with open(filler, "wb", buffering=0) as fh:
        with pytest.raises(OSError):
            while True:
                fh.write(b"\0" * 4096)
    more = tmp_path / "more.toml"
    more.write_text(TINY.replace("[0.0, 0.3]", "[0.0, 0.3, 0.4]").replace("cauchy", "huber"))
    r = cli("sweep", more, "--store", db)
    assert r.exit_code == 1, r.output
    last = r.output.strip().splitlines()[-1]
    # opening the store and claiming a run write too, and may be what fails first
    assert last.startswith(tuple(f"rbench: error: {db}: cannot {what}" for what in (
        "store run ", "claim run ", "open the result store "))), last
    assert any(m in last for m in ("No space left on device", "disk is full",
                                   "disk I/O error")), last
    filler.unlink()
    assert _no_partial_commit(db) == before


def test_a_missing_dataset_names_rbench_data_path_and_fetch(tmp_path, monkeypatch):
    """The finding: a missing dataset suggested `datasets fetch` but never RBENCH_DATA_PATH."""
    monkeypatch.setenv("RBENCH_DATA_PATH", str(tmp_path / "data"))
    monkeypatch.setenv("RBENCH_CACHE", str(tmp_path / "cache"))
    from rbench.graph import instance
    instance._load_named.cache_clear()        # another test may have loaded M3500 already
    one_line_error(cli("run", "--dataset", "M3500", "--method", "l2"),
                   "dataset M3500: M3500.g2o not found", "`rbench datasets fetch M3500`",
                   "RBENCH_DATA_PATH")


def test_unwritable_outputs_are_refused_before_any_work(store, unwritable_dir):
    """`run -o DIR` with DIR in a folder nobody can write to used to solve first and fail
    when writing; now every output is tried (a file created and removed) before the work:
    one line naming the option and the path, exit 1, nothing left."""
    base = os.path.join(unwritable_dir, "rbench-x")
    cases = [(["run", "--dataset", DATASET, "--method", "l2", "-o", f"{base}/run"], "-o", "run"),
             (["inject", DATASET, "--count", "2", "-o", f"{base}/x.g2o"], "-o", "x.g2o"),
             (["convert", DATASET, f"{base}/x.graph"], "TARGET", "x.graph"),
             (["report", "--store", store, "--no-plots", "-o", f"{base}/rep"], "-o", "rep"),
             (["results", "export", "--store", store, "-o", f"{base}/x.csv"], "-o", "x.csv")]
    for args, flag, name in cases:
        one_line_error(cli(*args), f"{flag} {base}/{name}: cannot write:",
                       f"(creating a file in {unwritable_dir})")
    assert not os.path.exists(base)


def test_missing_folders_of_an_output_are_created(store, tmp_path):
    """A new path is a path: its folders are made (docs/cli.md "Output files")."""
    new = tmp_path / "new" / "deeper"
    for args in (["inject", DATASET, "--count", "2", "-o", new / "x.g2o"],
                 ["convert", DATASET, new / "x.graph"],
                 ["run", "--dataset", DATASET, "--method", "l2", "-o", new / "run"],
                 ["report", "--store", store, "--no-plots", "--format", "md", "-o", new / "rep"],
                 ["results", "export", "--store", store, "-o", new / "x.csv"]):
        r = cli(*args)
        assert r.exit_code == 0, r.output
    assert {p.name for p in new.iterdir()} == {"x.g2o", "x.g2o.json", "x.graph", "run", "rep",
                                               "x.csv"}
    assert (new / "run" / "record.json").is_file() and (new / "rep" / "report.md").is_file()


def fill_leaving(disk, free: int):
    """Fill the tmpfs ``disk`` but ``free`` bytes (a filler file, grown until ENOSPC and
    cut back)."""
    filler = disk / "filler"
    with open(filler, "wb", buffering=0) as fh:
        with pytest.raises(OSError):
            while True:
                fh.write(b"\0" * 4096)
    os.truncate(filler, filler.stat().st_size - free)


def test_a_disk_full_after_the_first_run_file_leaves_none_of_them(small_disk):
    """record.json fits, trajectory.g2o (280 kB) does not: one line naming -o and the file,
    and neither the written files nor the folder made for them stay."""
    fill_leaving(small_disk, 64 * 1024)
    out = small_disk / "run"
    r = cli("run", "--method", "l2", "-o", out)
    one_line_error(r, f"-o {out / 'trajectory.g2o'}: cannot write", "No space left on device")
    assert not out.exists()
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def test_inject_writes_its_graph_and_labels_or_neither(small_disk, tmp_path):
    """The graph fits, its labels sidecar does not: the graph is not left without them."""
    args = [DATASET.replace("n=40", "n=400"), "--outliers", "0.5"]
    assert cli("inject", *args, "-o", tmp_path / "x.g2o").exit_code == 0
    pages = -(-(tmp_path / "x.g2o").stat().st_size // 4096)
    fill_leaving(small_disk, (pages + 1) * 4096)          # the sidecar needs 2 pages
    out = small_disk / "sub" / "x.g2o"
    one_line_error(cli("inject", *args, "-o", out), f"-o {out}.json: cannot write",
                   "No space left on device")
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


@pytest.mark.parametrize("args, flag", [
    (["--max-iterations", "0"], "--max-iterations must be >= 1"),
    (["--method", "gnc-tls", "--gnc-inner-tol", "2"], "--gnc-inner-tol must be in (0, 1)"),
    (["--method", "huber", "--probability", "2"], "--probability must be in (0, 1)"),
    (["--method", "pcm+dcs", "--pcm-prob", "1.5"], "--pcm-prob must be"),
])
def test_run_errors_name_the_flag_not_the_field(args, flag):
    """A command-line user gave a flag: the one-line error names it (the API's message
    names the spec field, max_iterations)."""
    r = CliRunner().invoke(main, ["run", *args])
    assert r.exit_code == 1 and f"rbench: error: {flag}" in r.output, r.output
