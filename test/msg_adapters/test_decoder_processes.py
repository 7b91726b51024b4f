"""Warm-up, disk cache, read-only installs and the numpy fallback, each in a real Python process.

These need fresh interpreters: numba's configuration, the compile cache and the
one-time log lines are per process.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from msg_adapters import backend

REPO = Path(__file__).resolve().parents[2]
LOG_FORMAT = "LOG %(levelname)s %(name)s: %(message)s"

#: child prelude: log to stderr in a recognisable format, and a helper that prints one JSON result line
PRELUDE = f"""
import json, logging, os, sys
logging.basicConfig(level=logging.INFO, format={LOG_FORMAT!r})
import numpy as np
import msg_adapters as ma
from msg_adapters import backend
from e2depth_ros.types import EventBatch

def window(n, t0):
    rng = np.random.default_rng(n)
    t = t0 + np.sort(rng.integers(0, 50_000, n)) * 1000
    return EventBatch(rng.integers(0, 346, n).astype(np.uint16), rng.integers(0, 260, n).astype(np.uint16),
                      t.astype(np.int64), (rng.integers(0, 2, n) * 2 - 1).astype(np.int8), 346, 260, "cam")

def messages():
    for enc in ("evt3", "libcaer_cmp", "libcaer", "mono"):
        batch = window(300, 2_000_000 if enc == "evt3" else 10**18)
        for big in (False, True):
            yield ma.EVENT_PACKET, ma.encode_event_packet(batch, enc, big_endian=big), batch
    batch = window(300, 10**18)
    yield ma.DVS_EVENT_ARRAY, ma.encode_event_array(batch), batch

def same(got, want):
    return all(np.array_equal(getattr(got, k), getattr(want, k)) for k in "xytp")

def stats(names):
    return {{n: [sum(backend.scan(n).dispatcher.stats.cache_hits.values()),
                sum(backend.scan(n).dispatcher.stats.cache_misses.values())]
            for n in names}}

def report(**fields):
    print("RESULT " + json.dumps(fields))
"""

#: every EventPacket and dvs message type and buffer kind decodes with no compile after construction
WARM = """
from numba.core import event
decoders = {ma.EVENT_PACKET: {}, ma.DVS_EVENT_ARRAY: ma.StreamDecoder(ma.DVS_EVENT_ARRAY)}
packet_decoder = ma.StreamDecoder(ma.EVENT_PACKET)
ok = True
with event.install_recorder("numba:compile") as compiles:
    for type_name, raw, batch in messages():
        decoder = packet_decoder if type_name == ma.EVENT_PACKET else decoders[type_name]
        for buf in (raw, np.frombuffer(raw, np.uint8), memoryview(raw), bytearray(raw)):
            ok &= same(decoder.decode(buf), batch)
            packet_decoder.reset()
report(compiles=len(compiles.buffer), ok=bool(ok), stats=stats(["dvs", "evt3", "libcaer_cmp", "libcaer", "mono"]))
"""


def child_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", backend.NO_NUMBA_ENV)}
    env.update(HOME=str(tmp_path / "home"), XDG_CACHE_HOME=str(tmp_path / "xdg"), PYTHONUNBUFFERED="1", **extra)
    return env


def run_child(code: str, env: dict[str, str], argv_prefix: tuple[str, ...] = ()) -> tuple[dict, list[str]]:
    """Run ``PRELUDE + code`` in ``$HOME``'s parent (not the repository, whose msg_adapters ``-c`` would import
    first); returns its RESULT fields and its log lines (fails with the output otherwise)."""
    proc = subprocess.run(
        [*argv_prefix, sys.executable, "-c", PRELUDE + code],
        env=env,
        cwd=Path(env["HOME"]).parent,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    results = [line[len("RESULT ") :] for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and results, f"child failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    logs = [line for line in proc.stderr.splitlines() if line.startswith("LOG ") and "msg_adapters" in line]
    return json.loads(results[-1]), logs


@pytest.fixture(scope="module")
def numba_installed() -> None:
    if backend.kernels() is None:
        pytest.skip("numba is not installed")


@pytest.mark.slow
@pytest.mark.usefixtures("numba_installed")
def test_constructed_decoders_never_compile_and_reload_from_the_disk_cache(tmp_path):
    """After StreamDecoder construction no message compiles; a second process loads every scan from the cache."""
    env = child_env(tmp_path)
    first, logs = run_child(WARM, env)  # compiles or loads: the cache exists afterwards either way
    assert first["ok"] and first["compiles"] == 0
    assert logs == []  # writable package, numba present: nothing to say
    second, _ = run_child(WARM, env)
    assert second["ok"] and second["compiles"] == 0
    assert second["stats"] == {name: [2, 0] for name in second["stats"]}  # both signatures loaded, none compiled


def read_only_copy(tmp_path: Path) -> Path:
    """A copy of the msg_adapters sources (no cache) under ``tmp_path/site``, to be made read-only."""
    site = tmp_path / "site"
    shutil.copytree(
        REPO / "msg_adapters", site / "msg_adapters", ignore=shutil.ignore_patterns("__pycache__", "interfaces")
    )
    return site


def read_only_runner(site: Path) -> tuple[str, ...]:
    """Argument prefix that runs the child with ``site`` really read-only, or a skip.

    As root a mode bit does not stop writes, so root gets a private read-only
    bind mount (``unshare -m``); other users get ``chmod a-w``.
    """
    if os.geteuid() != 0:
        for path in [site, *site.rglob("*")]:
            path.chmod(0o555 if path.is_dir() else 0o444)
        return ()
    if shutil.which("unshare") is None:
        pytest.skip("running as root without unshare: cannot make the package truly read-only")
    mount = 'mount --bind "$0" "$0" && mount -o remount,ro,bind "$0" "$0" && exec "$@"'
    probe = subprocess.run(["unshare", "-m", "sh", "-c", mount, str(site), "true"], capture_output=True, check=False)
    if probe.returncode != 0:
        pytest.skip(f"running as root and no private read-only mount is allowed here: {probe.stderr.decode()[-200:]}")
    return ("unshare", "-m", "sh", "-c", mount, str(site))


READ_ONLY = """
pkg = os.path.dirname(ma.__file__)
try:
    open(os.path.join(pkg, "probe"), "w").close()
    os.remove(os.path.join(pkg, "probe"))
    blocked = False
except OSError:
    blocked = True
spent = ma.warmup([ma.DVS_EVENT_ARRAY])
decoder = ma.StreamDecoder(ma.DVS_EVENT_ARRAY)
ok = all(same(decoder.decode(raw), batch) for t, raw, batch in messages() if t == ma.DVS_EVENT_ARRAY)
report(file=ma.__file__, blocked=blocked, ok=ok, stats=stats(["dvs"]), cache=os.environ.get("NUMBA_CACHE_DIR"))
"""


@pytest.mark.slow
@pytest.mark.usefixtures("numba_installed")
def test_read_only_install_caches_in_the_user_directory(tmp_path):
    """A read-only package directory: one log line, the cache lands under XDG_CACHE_HOME, and it is reused."""
    site = read_only_copy(tmp_path)
    prefix = read_only_runner(site)
    env = child_env(tmp_path, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]))
    user_cache = tmp_path / "xdg" / "e2depth_ros" / "numba"
    try:
        first, logs = run_child(READ_ONLY, env, prefix)
        second, logs_again = run_child(READ_ONLY, env, prefix)
    finally:
        for path in [site, *site.rglob("*")]:
            path.chmod(0o755 if path.is_dir() else 0o644)
    assert first["file"] == str(site / "msg_adapters" / "__init__.py")  # the read-only copy was imported
    assert first["blocked"], "the package directory was writable: the test proves nothing"
    assert first["ok"] and second["ok"]
    assert first["cache"] == str(user_cache)
    assert len(logs) == 1 and f"is read-only; numba compile cache in {user_cache}" in logs[0]
    assert logs_again == logs
    assert list(user_cache.rglob("*.nbi")) and list(user_cache.rglob("*.nbc"))
    assert not (site / "msg_adapters" / "__pycache__").exists()
    assert first["stats"]["dvs"][1] == 2 and second["stats"]["dvs"] == [2, 0]  # compiled once, then loaded


FALLBACK = """
decoders = {t: ma.StreamDecoder(t) for t in (ma.EVENT_PACKET, ma.DVS_EVENT_ARRAY, ma.EVENT_PACKET)}
ok = all(same(ma.StreamDecoder(t).decode(raw), batch) for t, raw, batch in messages())
report(ok=ok, numba_loaded=sys.modules.get("numba") is not None, enabled=backend.enabled(), spent=ma.warmup())
"""


def test_no_numba_env_runs_the_numpy_decoders(tmp_path):
    """E2DEPTH_NO_NUMBA=1: numba is never imported, one info line, identical events."""
    result, logs = run_child(FALLBACK, child_env(tmp_path, **{backend.NO_NUMBA_ENV: "1"}))
    assert result == {"ok": True, "numba_loaded": False, "enabled": False, "spent": {}}
    assert logs == [f"LOG INFO msg_adapters: msg_adapters: {backend.NO_NUMBA_ENV} is set; using the numpy decoders"]


def test_missing_numba_falls_back_with_one_warning(tmp_path):
    """numba not importable (as on an apt install without python3-numba): one warning, then numpy decoders."""
    code = "sys.modules['numba'] = None  # import numba now raises ImportError\n" + FALLBACK
    result, logs = run_child(code, child_env(tmp_path))
    assert result == {"ok": True, "numba_loaded": False, "enabled": False, "spent": {}}
    assert len(logs) == 1 and logs[0].startswith("LOG WARNING msg_adapters: msg_adapters: numba is not available")


def package_copy(tmp_path: Path, with_cache: bool) -> Path:
    """A writable copy of msg_adapters under ``tmp_path/site``, with the repository's numba cache files if asked.

    The cache files are valid in the copy: numba keys them on the source text, not on its path.
    """
    site = tmp_path / "site"
    keep = ("interfaces", "*.pyc") if with_cache else ("interfaces", "__pycache__")
    shutil.copytree(REPO / "msg_adapters", site / "msg_adapters", ignore=shutil.ignore_patterns(*keep))
    return site


def run_module(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args], env=env, cwd=Path(env["HOME"]).parent, capture_output=True, text=True, timeout=600
    )


@pytest.mark.slow
@pytest.mark.usefixtures("numba_installed")
def test_precompile_fills_the_cache_removes_stale_files_and_checks_a_reload(tmp_path):
    """The setup step's module: every scan ready, older digests' files pruned, and --check passes afterwards."""
    site = package_copy(tmp_path, with_cache=True)  # usually loads; compiles if the repository's cache is cold
    pycache = site / "msg_adapters" / "__pycache__"
    pycache.mkdir(exist_ok=True)
    stale = [pycache / "kernels._scan_evt3_0123456789abcdef-1.py311.nbi", pycache / "kernels._finish-73.py311.1.nbc"]
    for path in stale:
        path.write_bytes(b"stale")
    env = child_env(tmp_path, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]))
    first = run_module(["-m", "msg_adapters.precompile"], env)
    assert first.returncode == 0, first.stdout + first.stderr
    assert f"cache {pycache}" in first.stdout and "2 stale cache files removed" in first.stdout
    assert not any(path.exists() for path in stale)
    check = run_module(["-m", "msg_adapters.precompile", "--check"], env)
    assert check.returncode == 0, check.stdout + check.stderr
    assert "(0 compiled: none;" in check.stdout and "0 stale cache files removed" in check.stdout
    digest = backend.kernels().SOURCE_DIGEST  # the copy's sources are the repository's
    names = sorted(p.name for p in pycache.glob("kernels.*.nb[ic]"))
    assert len(names) == 15 and all(f"_{digest}-" in name for name in names)  # 5 scans: an index, 2 overloads


DIGEST = "from msg_adapters import kernels, backend; print(kernels.SOURCE_DIGEST)"


@pytest.mark.usefixtures("numba_installed")
def test_the_cache_name_follows_every_source_the_scans_are_built_from(tmp_path):
    """numba keys its cache on kernels.py alone; the scans' names carry a digest of the format modules too."""
    site = package_copy(tmp_path, with_cache=False)
    env = child_env(tmp_path, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]))
    (tmp_path / "home").mkdir()
    digests = []
    for module in (None, "evt3.py", "backend.py", "mono.py"):
        if module is not None:
            with (site / "msg_adapters" / module).open("a") as f:
                f.write("\n# a changed constant would be here\n")
        out = run_module(["-c", DIGEST], env)
        assert out.returncode == 0, out.stderr
        digests.append(out.stdout.strip())
    assert digests[0] == backend.kernels().SOURCE_DIGEST
    assert len(set(digests)) == len(digests)
    assert backend.scan("evt3").dispatcher.py_func.__qualname__ == f"_scan_evt3_{digests[0]}"
