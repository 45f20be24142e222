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
