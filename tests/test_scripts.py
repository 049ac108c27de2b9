"""The measurement scripts under scripts/ that have no sweep of their own to test them."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _records(path: Path, ckpt: str, successes: list[int]) -> None:
    with path.open("a") as f:
        for i, s in enumerate(successes):
            f.write(json.dumps({"kind": "episode", "agent": "bc", "suite": "libero_spatial",
                                "checkpoint_hash": ckpt, "train_seed": 0, "task_index": 0,
                                "trial": i, "success": bool(s)}) + "\n")


def _data_scaling(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "data_scaling.py"), *args],
                          capture_output=True, text=True, timeout=120)


def test_data_scaling_gives_one_point_per_checkpoint_and_each_arms_mean(tmp_path):
    both = tmp_path / "fifty.jsonl"  # two trainings in one file
    _records(both, "aaaa", [1] * 6 + [0] * 4)
    _records(both, "bbbb", [1] * 4 + [0] * 6)
    _records(tmp_path / "hundred.jsonl", "cccc", [1] * 9 + [0])
    png = tmp_path / "curve.png"
    out = _data_scaling("--arm", "clean", "50", str(both), "--arm", "clean", "100",
                        str(tmp_path / "hundred*.jsonl"), "--png", str(png))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert any("aaaa" in ln and " 60.0 " in ln for ln in lines)
    assert any("bbbb" in ln and " 40.0 " in ln for ln in lines)
    assert any("cccc" in ln and " 90.0 " in ln for ln in lines)
    means = {ln.split()[-4]: ln.split()[-3] for ln in lines if ln.strip().startswith(
        ("clean", "50", "100")) and len(ln.split()) >= 4}
    assert means.get("50") == "50.0" and means.get("100") == "90.0", out.stdout
    assert png.stat().st_size > 0


def test_data_scaling_bad_input_names_what_is_wrong(tmp_path):
    out = _data_scaling("--arm", "clean", "fifty", str(tmp_path / "x.jsonl"))
    assert out.returncode == 2 and "DEMOS must be a positive integer, got 'fifty'" in out.stderr
    out = _data_scaling("--arm", "clean", "50", str(tmp_path / "none*.jsonl"))
    assert out.returncode == 2 and "no files match" in out.stderr


def test_libero_files_table_joins_the_experts_records_per_file(tmp_path):
    root = tmp_path / "bddl_files" / "libero_goal"
    root.mkdir(parents=True)
    built = tmp_path / "build.jsonl"  # every file already recorded: nothing is built here
    with built.open("w") as f:
        for name in ("a_task", "b_task"):
            (root / f"{name}.bddl").write_text("")
            f.write(json.dumps({"suite": "libero_goal", "file": f"{name}.bddl",
                                "built": True, "error": None}) + "\n")
    runs = tmp_path / "scripted_bddl-libero_goal@10.jsonl"
    runs.write_text("".join(json.dumps({
        "kind": "episode", "suite": f"bddl:{root}@10", "task": "a_task", "trial": i,
        "success": i < 2, "grasp": True}) + "\n" for i in range(3)))
    again = tmp_path / "copy.jsonl"  # the same episodes in a second file count once
    again.write_text(runs.read_text())
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "libero_files.py"), "--root",
                          str(root.parent), "--out", str(built), "--expert",
                          str(tmp_path / "scripted_*.jsonl"), str(again)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "| libero_goal | a_task | yes | 2/3 | 3/3 |" in out.stdout
    assert "| libero_goal | b_task | yes | not run | not run |" in out.stdout
    missing = subprocess.run([sys.executable, str(ROOT / "scripts" / "libero_files.py"),
                              "--root", str(root.parent), "--out", str(built), "--expert",
                              str(tmp_path / "nothing_*.jsonl")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2 and "no files match" in missing.stderr
