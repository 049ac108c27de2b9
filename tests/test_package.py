"""A non-editable install, imported from another directory, still finds tasks and agents."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(out), str(ROOT)], check=True)
    return next(out.glob("flowvla_bench-*.whl"))


def test_wheel_ships_tasks_states_assets_and_agents(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    for suite in ("libero_spatial", "libero_object", "libero_goal", "libero_long"):
        tasks = [n for n in names if n.startswith(f"flowvla_bench/tasks/{suite}/")]
        assert sum(n.endswith(".bddl") for n in tasks) == 10, suite
        assert sum(n.endswith(".init.npz") for n in tasks) == 10, suite
    bddl = {n[:-5] for n in names if n.endswith(".bddl")}
    states = {n[:-9] for n in names if n.endswith(".init.npz")}
    assert bddl == states, "every shipped task has its fixed initial states"
    for asset in ("wooden_cabinet", "flat_stove", "wine_rack", "microwave"):
        assert f"flowvla_bench/sim/assets/{asset}.xml" in names
    assert "flowvla_bench/agents/__init__.py" in names
    assert "flowvla_bench/agents/scripted.toml" in names
    # every package of the source tree ships (a folder missing from pyproject's list would not)
    source = ROOT / "flowvla_bench"
    for init in source.rglob("__init__.py"):
        assert f"flowvla_bench/{init.relative_to(source).as_posix()}" in names, init


def test_installed_copy_finds_tasks_from_another_directory(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(target), str(wheel)], check=True)
    code = ("import flowvla_bench, gymnasium as gym\n"
            "from flowvla_bench.envs.suites import get_suite\n"
            "s = get_suite('libero_spatial')\n"
            f"assert str(s.task_files[0]).startswith({str(target)!r}), s.task_files[0]\n"
            "assert s.init_states_file(0).exists()\n"
            "assert 'FlowVLA/LiberoSpatial-v0' in gym.registry\n"
            "print(flowvla_bench.__file__)\n")
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().startswith(str(target))


def test_git_sha_is_read_once_per_process(monkeypatch):
    """A long job records the commit it started from, not one made while it ran."""
    import subprocess

    from flowvla_bench import provenance

    provenance.git_sha.cache_clear()
    first = provenance.git_sha()
    monkeypatch.setattr(subprocess, "run", lambda *a, **k: (_ for _ in ()).throw(OSError()))
    assert provenance.git_sha() == first, "a second read would have failed: it is cached"
    provenance.git_sha.cache_clear()
    assert provenance.git_sha() == "unknown"
    monkeypatch.undo()
    provenance.git_sha.cache_clear()
