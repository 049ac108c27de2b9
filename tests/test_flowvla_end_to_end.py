"""FlowVLA end to end on real simulator data, every step through the command line.

Collect a handful of expert demos, add the exact flow, fit the VQ and FAST tokenizers,
pre-train stage 1 (its flow and frame losses fall), fine-tune stage 2, imagine a rollout,
and act in the environment for one episode through ``flowvla-bench run``.
"""

import json
import os
import subprocess
import sys

import pytest

from flowvla_bench.harness.results import read_records
from flowvla_bench.models.trainer import read_log

SUITE, TASK = "libero_spatial", "3"


def cli(*argv: str, cwd) -> str:
    done = subprocess.run([sys.executable, "-m", "flowvla_bench.cli", *argv], cwd=cwd,
                          capture_output=True, text=True, env={"MUJOCO_GL": "egl", **os.environ})
    assert done.returncode == 0, f"{argv[0]} failed:\n{done.stderr[-3000:]}"
    return done.stdout


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    data = root / "data" / SUITE
    cli("collect", "--suite", SUITE, "--tasks", TASK, "--demos-per-task", "3",
        "--workers", "1", "--out", str(root / "data"), cwd=root)
    cli("flow", str(data), cwd=root)
    cli("train-vq", "--data", str(data), "--config", "tiny", "--out", str(root / "vq"),
        "--steps", "20", "--eval-every", "20", "--holdout-every", "3", "--threads", "1",
        cwd=root)
    cli("fit-fast", "--data", str(data), "--out", str(root / "fast"), "--vocab-size", "320",
        "--holdout-every", "3", cwd=root)
    common = ["--suite", SUITE, "--config", "tiny", "--data", str(data), "--vq",
              str(root / "vq"), "--fast", str(root / "fast"), "--threads", "1"]
    cli("train", "--stage", "1", *common, "--steps", "40", "--out", str(root / "s1"), cwd=root)
    cli("train", "--stage", "2", *common, "--steps", "20", "--init", str(root / "s1" / "last"),
        "--out", str(root / "s2"), cwd=root)
    return root


def test_stage1_on_simulator_data_lowers_the_flow_and_frame_losses(pipeline):
    rows = [r for r in read_log(pipeline / "s1") if r["kind"] == "train"]
    for key in ("loss_flow", "loss_frame"):
        first = sum(r[key] for r in rows[:5]) / 5
        last = sum(r[key] for r in rows[-5:]) / 5
        assert last < 0.9 * first, f"{key}: {first:.3f} -> {last:.3f}"


def test_the_world_model_imagines_and_the_policy_acts_in_the_env(pipeline):
    cli("imagine", "--ckpt", str(pipeline / "s1" / "last"), "--data",
        str(pipeline / "data" / SUITE), "--steps", "2", "--out", str(pipeline / "im.png"),
        cwd=pipeline)
    assert (pipeline / "im.png").stat().st_size > 0
    out = pipeline / "results"
    cli("run", "--agent", "flowvla", "--checkpoint", str(pipeline / "s2" / "last"),
        "--suite", SUITE, "--tasks", TASK, "--trials", "1", "--workers", "1",
        "--max-steps", "30", "--out", str(out), cwd=pipeline)
    records = [r for f in out.glob("*.jsonl") for r in read_records(f).records]
    assert len(records) == 1
    r = records[0]
    # the agent ran until the step limit (or succeeded): it did not raise or emit bad actions
    assert r["success"] or r["failure_reason"] == "step limit 30 reached", r["failure_reason"]
    assert r["agent"] == "flowvla" and r["steps"] <= 30 and r["checkpoint_hash"]
    meta = json.loads((pipeline / "s2" / "last" / "meta.json").read_text())
    step = json.loads((pipeline / "s2" / "last" / "config.json").read_text())["step"]
    assert (r["train_mode"], r["train_step"], r["train_config"]) == (
        "full", step, meta["config_name"]), "what the ablation page pairs arms on"
    assert meta["episodes"] == 3 and meta["init"].endswith("last")
