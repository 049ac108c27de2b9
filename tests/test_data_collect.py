"""Collection: re-rendering from states is bit-exact; SIGKILL and resume; the LIBERO layout."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from flowvla_bench.data.collect import (
    CollectConfig,
    _close_worker,
    parts_dir,
    record_episode,
    render_from_states,
    task_file,
)
from flowvla_bench.data.layout import IMAGE_OBS, demo_names, open_dataset, read_demo

SUITE = "libero_spatial"


def test_rerendering_saved_states_reproduces_live_images_bit_for_bit(tmp_path):
    config = CollectConfig(suite=SUITE, out=str(tmp_path), tasks=(0,), camera_size=64,
                           live_render=True)
    try:
        result = record_episode(config, task=0, index=1)
        assert result["kept"], result.get("reason")
        demo = result["demo"]
        from flowvla_bench.data.collect import _WORKER

        states = demo["states"]
        again = render_from_states(_WORKER["env"], _WORKER["renderer"], states)
    finally:
        _close_worker()
    assert np.array_equal(demo["obs"]["keyframe_index"], np.arange(len(states)))
    for key in IMAGE_OBS:
        live = demo["obs"][key]
        assert live.shape == again[key].shape == (len(states), 64, 64, 3)
        diff = np.flatnonzero(np.any(live != again[key], axis=(1, 2, 3)))
        assert diff.size == 0, f"{key}: frames {diff[:5]} differ when re-rendered from states"
    assert len(np.unique(demo["obs"]["agentview_rgb"][::20], axis=0)) > 1, "the robot moves"


def _collect_cmd(out: Path, demos: int) -> list[str]:
    return [sys.executable, "-m", "flowvla_bench.cli", "collect", "--suite", SUITE, "--tasks",
            "0", "--demos-per-task", str(demos), "--workers", "1", "--out", str(out),
            "--camera-size", "64"]


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory):
    """Kill a real collection's driver with SIGKILL after its first demo, check its worker
    exits too, then rerun it."""
    out = tmp_path_factory.mktemp("collect")
    config = CollectConfig(suite=SUITE, demos_per_task=3, out=str(out), tasks=(0,),
                           camera_size=64)
    parts = parts_dir(config, 0)
    proc = subprocess.Popen(_collect_cmd(out, 3), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline and not list(parts.glob("demo_*.hdf5")):
        assert proc.poll() is None, "collection ended before it could be killed"
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)  # the driver alone: its worker must not outlive it
    proc.wait()
    deadline = time.time() + 30
    while time.time() < deadline and _live_in_group(proc.pid):
        time.sleep(0.2)
    orphans = _live_in_group(proc.pid)
    if orphans:
        os.killpg(proc.pid, signal.SIGKILL)
    assert not orphans, f"collect workers {orphans} outlived their killed driver by 30 s"
    finished = {p.name: _actions(p) for p in parts.glob("demo_*.hdf5")}
    assert finished, "no demo finished within the deadline"
    assert not task_file(config, 0).exists(), "killed before the merge"
    rerun = subprocess.run(_collect_cmd(out, 3), capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    return config, finished, rerun.stdout


def _live_in_group(pgid: int) -> list[int]:
    """Processes of process group ``pgid`` that are not zombies (from /proc)."""
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # exited while we looked
        if int(fields[2]) == pgid and fields[0] != "Z":
            live.append(int(stat.parent.name))
    return live


def _actions(part: Path) -> np.ndarray:
    with h5py.File(part, "r") as f:
        return f["data/demo_0/actions"][()]


def test_sigkill_then_rerun_keeps_finished_demos_without_duplicates(killed_and_resumed):
    config, finished, stdout = killed_and_resumed
    assert "kept 3/3" in stdout
    with open_dataset(task_file(config, 0)) as f:
        names = demo_names(f)
        index = [int(f[f"data/{n}"].attrs["init_state_index"]) for n in names]
        assert names == ["demo_0", "demo_1", "demo_2"] and index == [0, 1, 2]
        for part, actions in finished.items():
            j = int(part[5:9])
            assert np.array_equal(f[f"data/demo_{index.index(j)}/actions"][()], actions), (
                f"{part} finished before the kill but was not kept as it was")
    left = list(parts_dir(config, 0).glob("demo_*")) + list(parts_dir(config, 0).glob("*.tmp"))
    assert not left, f"parts and temporary files should be gone after the merge: {left}"


def test_merged_file_has_the_libero_layout_and_keyframes(killed_and_resumed):
    config, _, _ = killed_and_resumed
    with open_dataset(task_file(config, 0)) as f:
        attrs = f["data"].attrs
        for key in ("env_args", "bddl_file_content", "language_instruction", "problem_info",
                    "flowvla_bench_version", "git_sha", "num_demos", "total"):
            assert key in attrs, f"missing data attribute {key}"
        assert attrs["language_instruction"].startswith("pick up the black bowl")
        demo = read_demo(f, "demo_0")
    n = len(demo["actions"])
    assert demo["actions"].shape == (n, 7) and demo["states"].shape[0] == n
    assert demo["dones"][-1] == 1 and demo["rewards"][-1] == 1 and demo["dones"][:-1].sum() == 0
    assert np.array_equal(demo["obs"]["keyframe_index"], np.arange(0, n, 10))
    assert demo["obs"]["agentview_rgb"].shape == (len(range(0, n, 10)), 64, 64, 3)
    assert demo["obs"]["joint_states"].shape == (n, 7)


def test_rerun_with_other_settings_is_refused(killed_and_resumed):
    config, _, _ = killed_and_resumed
    cmd = _collect_cmd(Path(config.out), 3) + ["--keyframe-every", "5"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode != 0 and "keyframe_every" in run.stderr and "--out" in run.stderr


def test_noise_injected_demo_records_the_expert_action_and_what_ran(tmp_path):
    """DART: the arm runs expert + noise on dx, dy, dz; the demo keeps the expert's action,
    the perturbed trajectory's states, and the executed actions; the noise is seeded."""
    config = CollectConfig(suite=SUITE, out=str(tmp_path), tasks=(0,), camera_size=64,
                           action_noise=0.1)
    try:
        first = record_episode(config, task=0, index=50)
        again = record_episode(config, task=0, index=50)
        clean = record_episode(CollectConfig(suite=SUITE, out=str(tmp_path), tasks=(0,),
                                             camera_size=64), task=0, index=50)
    finally:
        _close_worker()
    assert first["kept"] and clean["kept"], (first.get("reason"), clean.get("reason"))
    demo = first["demo"]
    executed, labels = demo["executed_actions"], demo["actions"]
    assert executed.shape == labels.shape
    assert np.abs(executed[:, :3] - labels[:, :3]).mean() > 0.02, "translation is perturbed"
    assert np.array_equal(executed[:, 3:], labels[:, 3:]), "rotation and gripper are not"
    assert demo["attrs"]["action_noise"] == 0.1
    assert np.array_equal(again["demo"]["states"], demo["states"]), "the noise is seeded"
    assert "executed_actions" not in clean["demo"]
    n = min(len(demo["states"]), len(clean["demo"]["states"]))
    assert not np.array_equal(demo["states"][:n], clean["demo"]["states"][:n])


def test_action_noise_out_of_range_is_refused_with_the_valid_range():
    with pytest.raises(ValueError, match=r"--action-noise must be in \[0, 1\]"):
        CollectConfig(suite=SUITE, action_noise=1.5)


def test_unknown_expert_version_is_refused_with_the_valid_versions():
    with pytest.raises(ValueError, match="expert version 9.*valid: 1, 2, 3, 4"):
        CollectConfig(suite=SUITE, expert_version=9)
