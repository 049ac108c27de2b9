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
    assert sum(n.startswith("flowvla_bench/tasks/libero_spatial/") and n.endswith(".bddl")
               for n in names) == 10
    assert sum(n.endswith(".init.npz") for n in names) == 10
    assert "flowvla_bench/sim/assets/wooden_cabinet.xml" in names
    assert "flowvla_bench/agents/__init__.py" in names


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
