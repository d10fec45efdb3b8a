"""The deploy files as a line PC runs them (docs/deploy.md): the container's command and
environment resolve the settings the way ``podman run`` would, its build context leaves
this checkout's state out, and the systemd unit gives numba a writable cache and Modbus
its port 502 — checked by reading the files, by ``systemd-analyze verify`` where the
machine has it, and by importing the pipeline from a read-only copy of the code tree.

No container runtime or systemd PID 1 runs here; docs/deploy.md says what that leaves
untested."""

from __future__ import annotations

import fnmatch
import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from station.cli import build_parser, serve_settings
from station.settings import REPO_ROOT

DEPLOY = REPO_ROOT / "deploy"
IMAGE_ROOT = "/opt/lfinspect"  # where the Containerfile puts the checkout


# ------------------------------------------------------------------ the container
def _containerfile() -> tuple[dict[str, str], list[str]]:
    """(ENV of the image, CMD as an argv) from deploy/Containerfile."""
    text = (DEPLOY / "Containerfile").read_text().replace("\\\n", " ")
    env: dict[str, str] = {}
    cmd: list[str] = []
    for line in text.splitlines():
        word, _, rest = line.strip().partition(" ")
        if word == "ENV":
            for pair in shlex.split(rest):
                key, _, value = pair.partition("=")
                env[key] = value
        elif word == "CMD":
            cmd = json.loads(rest)
    return env, cmd


def _container_settings(monkeypatch, run_env: dict[str, str]):
    """Settings as ``station serve`` resolves them inside the image, with ``-e`` ``run_env``
    (the image's paths under /opt/lfinspect mapped onto this checkout)."""
    image_env, cmd = _containerfile()
    assert cmd[:2] == ["station", "serve"], cmd
    for key in [k for k in os.environ if k.startswith("STATION_")]:
        monkeypatch.delenv(key)
    for key, value in {**image_env, **run_env}.items():
        monkeypatch.setenv(key, value.replace(IMAGE_ROOT, str(REPO_ROOT)))
    return serve_settings(build_parser().parse_args(cmd[1:]))


def test_container_default_is_the_simulator(monkeypatch):
    settings = _container_settings(monkeypatch, {})
    assert settings.mode == "simulator"
    assert (settings.host, settings.port) == ("0.0.0.0", 8000)
    assert str(settings.var_dir) == "/var/lib/lfinspect"


def test_container_station_config_from_run_env_wins(monkeypatch):
    # `podman run -e STATION_CONFIG=...`: the documented way to run hardware mode. A
    # `--config` in CMD would be written over STATION_CONFIG and run the simulator.
    settings = _container_settings(
        monkeypatch, {"STATION_CONFIG": f"{IMAGE_ROOT}/deploy/hardware.yaml"})
    assert settings.mode == "hardware"
    assert settings.plc.modbus.port == 502


def test_container_caches_outside_the_code_tree():
    env, _ = _containerfile()
    assert env["NUMBA_CACHE_DIR"].startswith(env["LFINSPECT_CACHE_DIR"] + "/")


def _ignored(patterns: list[str], path: str) -> bool:
    parts = path.split("/")
    prefixes = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    return any(fnmatch.fnmatch(p, pat) or fnmatch.fnmatch(p, pat.removeprefix("**/"))
               or fnmatch.fnmatch(parts[-1], pat.removeprefix("**/"))
               for pat in patterns for p in prefixes)


@pytest.mark.parametrize("name", [".containerignore", ".dockerignore"])
def test_build_context_leaves_out_local_state(name):
    lines = (REPO_ROOT / name).read_text().splitlines()
    patterns = [ln.strip() for ln in lines if ln.strip() and not ln.startswith("#")]
    for path in ("var", "var/station.db", "var/admin-token", ".venv/bin/python",
                 ".cache/test-renders/x.npz", "bench/out/cycle.json", ".git/HEAD",
                 "pipeline/__pycache__/gradient.cpython-311.pyc"):
        assert _ignored(patterns, path), f"{name} lets {path} into the image"
    for path in ("station/cli.py", "config/station.yaml", "deploy/hardware.yaml",
                 "pyproject.toml", "README.md"):
        assert not _ignored(patterns, path), f"{name} leaves {path} out of the image"


def test_ignore_files_agree():
    def body(n: str) -> list[str]:
        return [ln for ln in (REPO_ROOT / n).read_text().splitlines() if not ln.startswith("#")]

    assert body(".containerignore") == body(".dockerignore")


# ------------------------------------------------------------------ the systemd unit
UNIT = DEPLOY / "lfinspect-station.service"


def _unit() -> dict[str, list[str]]:
    keys: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, _, value = line.partition("=")
            keys.setdefault(key.strip(), []).append(value.strip())
    return keys


def _unit_env() -> dict[str, str]:
    return dict(v.partition("=")[::2] for v in _unit()["Environment"])


def test_unit_numba_cache_is_its_cache_directory():
    unit, env = _unit(), _unit_env()
    assert unit["ProtectSystem"] == ["strict"]
    cache = f"/var/cache/{unit['CacheDirectory'][0]}"
    assert env["NUMBA_CACHE_DIR"].startswith(cache + "/")
    assert env["MPLCONFIGDIR"].startswith(cache + "/")


def test_unit_binds_port_502_as_its_user():
    unit = _unit()
    assert unit["User"] == ["lfinspect"]
    assert "CAP_NET_BIND_SERVICE" in unit["AmbientCapabilities"][0].split()
    assert unit["CapabilityBoundingSet"][0].split() == ["CAP_NET_BIND_SERVICE"]


def test_unit_settings_come_from_station_config():
    # no --config in ExecStart: STATION_CONFIG (Environment= or station.env) decides
    assert "--config" not in _unit()["ExecStart"][0]
    assert _unit_env()["STATION_CONFIG"] == "/etc/lfinspect/station.yaml"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
def test_unit_passes_systemd_analyze_verify(tmp_path):
    # ExecStart must name an executable that exists: point it at this venv's `station`.
    station = Path(sys.executable).parent / "station"
    if not station.exists():
        pytest.skip(f"no {station} console script")
    text = UNIT.read_text().replace("/opt/lfinspect/.venv/bin/station", str(station))
    unit = tmp_path / UNIT.name
    unit.write_text(text)
    out = subprocess.run(["systemd-analyze", "verify", "--man=no", str(unit)],
                         capture_output=True, text=True, timeout=60)
    # without a running systemd, verify still parses every directive; it names each one
    # it does not know or cannot accept
    noise = ("Failed to connect", "System has not been booted", "not running in a container",
             "mount point", "Cannot add dependency", "/etc/lfinspect", "WorkingDirectory",
             "Unknown user", "Unknown group", "dialout", "plugdev")
    bad = [ln for ln in out.stderr.splitlines() if ln.strip() and UNIT.name in ln
           and not any(n in ln for n in noise)]
    assert not bad and out.returncode == 0, out.stderr


@pytest.mark.skipif(shutil.which("make") is None, reason="no make here")
def test_make_install_prod_installs_no_test_extras():
    out = subprocess.run(["make", "-n", "-B", "install-prod"], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    pips = [ln for ln in out.stdout.splitlines() if "pip install" in ln and "-e" in ln]
    assert pips and all("[" not in ln for ln in pips), out.stdout


def _read_only_run(tree: Path, code: str, env: dict[str, str]):
    """Run ``python -c code`` with ``tree`` read-only, as ProtectSystem=strict leaves it: a
    read-only bind mount when this runs as root (root writes a mode-0555 tree anyway), the
    tree's cleared write bits otherwise."""
    argv = [sys.executable, "-c", code]
    if os.geteuid() == 0:
        t = shlex.quote(str(tree))
        argv = ["unshare", "--mount", "sh", "-c",
                f"mount --bind {t} {t} && mount -o remount,bind,ro {t} {t} && exec "
                + shlex.join(argv)]
    return subprocess.run(argv, cwd=tree, capture_output=True, text=True, timeout=240,
                          env=env)


def test_pipeline_imports_from_a_read_only_tree_with_the_units_cache(tmp_path):
    if os.geteuid() == 0 and (shutil.which("unshare") is None or subprocess.run(
            ["unshare", "--mount", "true"], capture_output=True, timeout=10).returncode):
        pytest.skip("root without a mount namespace: cannot make the tree read-only")
    tree = tmp_path / "opt-lfinspect"
    shutil.copytree(REPO_ROOT / "pipeline", tree / "pipeline",
                    ignore=shutil.ignore_patterns("__pycache__"))
    for p in [*tree.rglob("*"), tree]:
        p.chmod(p.stat().st_mode & ~0o222)
    cache_dir = tmp_path / "var-cache-lfinspect"  # CacheDirectory=: writable
    numba_dir = _unit_env()["NUMBA_CACHE_DIR"].replace("/var/cache/lfinspect", str(cache_dir))
    # HOME in the read-only tree too (ProtectHome=yes): numba's per-user cache is no way out
    base = {"PATH": "/usr/bin:/bin", "HOME": str(tree), "PYTHONPATH": str(tree)}
    code = ("import numpy as np, pipeline.gradient as g; "
            "print(g._finite_and_min(np.ones(8, np.float32)))")
    try:
        # the cause: with nowhere to write, numba's cache=True fails at import
        failed = _read_only_run(tree, code, base)
        assert failed.returncode != 0, failed.stdout
        assert "no locator available" in failed.stderr, failed.stderr
        ok = _read_only_run(tree, code, {**base, "NUMBA_CACHE_DIR": numba_dir})
        assert ok.returncode == 0, ok.stderr
        assert any(Path(numba_dir).rglob("*.nbi")), "numba wrote no cache index"
    finally:
        for p in [tree, *tree.rglob("*")]:
            p.chmod(p.stat().st_mode | 0o200)


def test_hardware_settings_ship_no_webhook(monkeypatch):
    # a live-looking example endpoint and secret would be used as they are
    settings = _container_settings(
        monkeypatch, {"STATION_CONFIG": f"{IMAGE_ROOT}/deploy/hardware.yaml"})
    assert settings.webhooks == ()
    text = (DEPLOY / "hardware.yaml").read_text()
    live = [ln for ln in text.splitlines() if "whsec_" in ln and not ln.lstrip().startswith("#")]
    assert not live, live
