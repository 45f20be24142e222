"""Dataset registry: validation, lookup, sha256 checks, fetching into the cache."""
import hashlib
import http.server
import shutil
import threading
from pathlib import Path

import pytest

from rbench.graph import registry
from rbench.errors import ConfigError, DatasetError

TINY = ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\n"
        "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\n"
        "EDGE_SE2 0 2 2 0 0 1 0 0 1 0 1\n").encode()
TINY_SHA = hashlib.sha256(TINY).hexdigest()


def write_registry(path: Path, body: str) -> Path:
    path.write_text(body)
    return path


@pytest.fixture
def env(tmp_path, monkeypatch):
    """An isolated registry, data path and cache."""
    data, cache = tmp_path / "data", tmp_path / "cache"
    data.mkdir()
    monkeypatch.setenv(registry.DATA_PATH_ENV, str(data))
    monkeypatch.setenv(registry.CACHE_ENV, str(cache))
    return tmp_path, data, cache


def test_the_shipped_registry_is_valid_and_names_are_unique():
    reg = registry.load_registry()
    assert len(reg) >= 55
    files = [e.source.sha256 for e in reg.values() if e.source]
    assert len(files) == len(set(files)), "two names for one file"
    for name in ("INTEL-sesync", "INTEL-carlone", "INTEL-vertigo", "M3500", "M3500a",
                 "sphere2500", "sphere2500-g2o", "w10000", "w10000-hogman", "city10000"):
        assert name in reg


def test_unknown_names_suggest_variants():
    with pytest.raises(DatasetError, match="INTEL-sesync, INTEL-carlone, INTEL-vertigo"):
        registry.get_entry("INTEL")
    assert registry.get_entry("m3500").name == "M3500"          # case-insensitive


@pytest.mark.parametrize("bad", ["../evil.g2o", "a/b.g2o", ".hidden", "x\\y"])
def test_file_names_cannot_leave_the_cache(tmp_path, bad):
    p = write_registry(tmp_path / "r.toml", f'[datasets.x]\nfile = "{bad.replace(chr(92), chr(92) * 2)}"\n'
                       f'sha256 = "{TINY_SHA}"\ndim = 2\nurl = "file:///x"\n')
    with pytest.raises(ConfigError, match="plain file name"):
        registry.load_registry(p)


def test_registry_rejects_unknown_keys_and_bad_hashes(tmp_path):
    p = write_registry(tmp_path / "r.toml", f'[datasets.x]\nfile = "a.g2o"\nsha256 = "{TINY_SHA}"\n'
                       'dim = 2\ncolour = "red"\n')
    with pytest.raises(ConfigError, match="unknown key.*colour"):
        registry.load_registry(p)
    p = write_registry(tmp_path / "r.toml", '[datasets.x]\nfile = "a.g2o"\nsha256 = "abc"\ndim = 2\n')
    with pytest.raises(ConfigError, match="sha256"):
        registry.load_registry(p)


def test_wrong_file_is_refused_and_right_file_found(env, monkeypatch):
    tmp, data, cache = env
    reg = write_registry(tmp / "r.toml", f'[datasets.tiny]\nfile = "tiny.g2o"\nsha256 = "{TINY_SHA}"\n'
                         'dim = 2\nedges = 3\nloops = 1\n')
    monkeypatch.setenv(registry.REGISTRY_ENV, str(reg))
    e = registry.get_entry("tiny")
    assert registry.availability(e) == "missing"
    with pytest.raises(DatasetError, match="not found"):
        registry.load_entry(e)
    (data / "tiny.g2o").write_bytes(TINY + b"# changed\n")
    assert registry.availability(e) == "wrong-file"
    with pytest.raises(DatasetError, match="another sha256"):
        registry.load_entry(e)
    (data / "tiny.g2o").write_bytes(TINY)
    g = registry.load_dataset("tiny")
    assert (g.name, g.n_edges, g.n_loops, g.meta["sha256"]) == ("tiny", 3, 1, TINY_SHA)



def test_a_missing_dataset_names_the_data_path_and_fetch(env, monkeypatch):
    """Both remedies, whichever applies: a download (fetch) or a local copy (the data path);
    an entry without a url says fetch cannot get it."""
    tmp, data, cache = env
    reg = write_registry(tmp / "r.toml", f'[datasets.tiny]\nfile = "tiny.g2o"\n'
                         f'sha256 = "{TINY_SHA}"\ndim = 2\nurl = "file:///nowhere/tiny.g2o"\n'
                         f'[datasets.local]\nfile = "local.g2o"\nsha256 = "{TINY_SHA}"\ndim = 2\n')
    monkeypatch.setenv(registry.REGISTRY_ENV, str(reg))
    with pytest.raises(DatasetError) as exc:
        registry.load_dataset("tiny")
    assert "`rbench datasets fetch tiny`" in str(exc.value)
    assert f"{registry.DATA_PATH_ENV} at a folder holding tiny.g2o" in str(exc.value)
    with pytest.raises(DatasetError) as exc:
        registry.load_dataset("local")
    assert f"put local.g2o in a folder listed in {registry.DATA_PATH_ENV}" in str(exc.value)
    assert "no download address for `rbench datasets fetch`" in str(exc.value)

class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture
def http_dir(tmp_path):
    """A real HTTP server on loopback serving a directory."""
    root = tmp_path / "www"
    root.mkdir()
    handler = lambda *a, **k: _Quiet(*a, directory=str(root), **k)  # noqa: E731
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield root, f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()


def test_fetch_downloads_verifies_and_caches(env, http_dir, monkeypatch):
    tmp, data, cache = env
    root, base = http_dir
    (root / "tiny.g2o").write_bytes(TINY)
    (root / "bad.g2o").write_bytes(TINY + b"\n")
    reg = write_registry(tmp / "r.toml",
                         f'[datasets.tiny]\nfile = "tiny.g2o"\nsha256 = "{TINY_SHA}"\ndim = 2\n'
                         f'url = "{base}/tiny.g2o"\n\n'
                         f'[datasets.bad]\nfile = "bad.g2o"\nsha256 = "{TINY_SHA}"\ndim = 2\n'
                         f'url = "{base}/bad.g2o"\n\n'
                         f'[datasets.gone]\nfile = "gone.g2o"\nsha256 = "{TINY_SHA}"\ndim = 2\n'
                         f'url = "{base}/gone.g2o"\n')
    monkeypatch.setenv(registry.REGISTRY_ENV, str(reg))
    e = registry.get_entry("tiny")
    assert registry.availability(e) == "fetchable"
    [path] = registry.fetch_entry(e)
    assert path == cache / TINY_SHA / "tiny.g2o" and path.read_bytes() == TINY
    assert registry.availability(e) == "cache"
    assert registry.load_dataset("tiny").n_edges == 3
    (root / "tiny.g2o").unlink()                       # cached: no download needed
    assert registry.fetch_entry(e) == [path]
    with pytest.raises(DatasetError, match="differs from the registry"):
        registry.fetch_entry(registry.get_entry("bad"))
    assert not (cache / TINY_SHA / "bad.g2o").exists()
    assert not list((cache / TINY_SHA).glob(".part-*"))
    with pytest.raises(DatasetError, match="download failed"):
        registry.fetch_entry(registry.get_entry("gone"))
    assert sorted(p.name for p in cache.rglob("*") if p.is_file()) == ["tiny.g2o"]


def test_file_urls_work_too(env, monkeypatch):
    tmp, data, cache = env
    src = tmp / "src.g2o"
    src.write_bytes(TINY)
    reg = write_registry(tmp / "r.toml", f'[datasets.tiny]\nfile = "tiny.g2o"\nsha256 = "{TINY_SHA}"\n'
                         f'dim = 2\nurl = "{src.as_uri()}"\n')
    monkeypatch.setenv(registry.REGISTRY_ENV, str(reg))
    [p] = registry.fetch_entry(registry.get_entry("tiny"))
    assert p.read_bytes() == TINY
    shutil.rmtree(cache)


def test_gtsam_wheel_datasets_need_no_data_path(monkeypatch):
    monkeypatch.setenv(registry.DATA_PATH_ENV, "")
    g = registry.load_dataset("sphere2500")
    assert (g.n_poses, g.n_edges, g.n_loops) == (2500, 4949, 2450)
    assert g.ground_truth is not None and "gtsam" in g.meta["source"].replace("\\", "/")
    assert registry.availability(registry.get_entry("w10000")) == "gtsam"


def test_synthetic_entries_and_specs():
    g = registry.load_dataset("manhattan2d-1k")
    assert g.n_poses == 1000 and g.ground_truth is not None
    h = registry.load_dataset("synthetic:manhattan2d?n=200&seed=2")
    assert h.n_poses == 200
