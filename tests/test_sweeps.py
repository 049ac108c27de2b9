"""Sweeps: the peak-reaching analysis, finished stages are skipped, and an ablation sweep
killed with SIGKILL resumes without recomputing or duplicating a cell."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_flowvla_train import synthetic  # noqa: F401  (the shared fixture)

from flowvla_bench.experiments.convergence import first_step_reaching, peak, reach_peak
from flowvla_bench.experiments.pages import PAPER_PAGES
from flowvla_bench.experiments.sweeps import (
    Budget,
    Cell,
    publish,
    train_stage,
    trained_step,
)
from flowvla_bench.harness import leaderboard
from flowvla_bench.harness.leaderboard import NOT_RUN
from flowvla_bench.harness.results import episode_key, read_records
from flowvla_bench.models.trainer import read_log

REPO = Path(__file__).resolve().parents[1]
SUITE = "libero_spatial"


def check(board):
    """The leaderboard check of ``flowvla-bench leaderboard check``: with the paper's pages."""
    return leaderboard.check(board, (PAPER_PAGES,))


# ------------------------------------------------------------------ analysis
def test_flowvla_reaching_the_baseline_peak_in_a_third_of_the_steps_gives_ratio_one_third():
    steps = [100, 200, 300, 400, 500, 600, 700, 800, 900]
    flowvla = [0.1, 0.4, 0.62, 0.7, 0.72, 0.75, 0.74, 0.76, 0.75]
    no_cot = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.55, 0.58, 0.6]
    r = reach_peak("FlowVLA", steps, flowvla, "no CoT", steps, no_cot)
    assert (r.target_peak, r.target_peak_step, r.step) == (0.6, 900, 300)
    assert r.ratio == pytest.approx(1 / 3)
    back = reach_peak("no CoT", steps, no_cot, "FlowVLA", steps, flowvla)
    assert back.target_peak_step == 800 and back.step is None and back.ratio is None, \
        "no-CoT never reaches FlowVLA's peak of 0.76"


def test_peak_takes_the_earliest_step_of_a_tie_and_curves_may_come_unsorted():
    assert peak([300, 100, 200], [0.5, 0.5, 0.2]) == (100, 0.5)
    assert first_step_reaching([300, 100, 200], [0.9, 0.1, 0.6], 0.6) == 200
    assert first_step_reaching([100, 200], [0.1, 0.2], 0.3) is None
    # a zero peak is reached at the first step (the report says so)
    assert reach_peak("a", [10, 20], [0.0, 0.0], "b", [10, 20], [0.0, 0.0]).step == 10


def test_malformed_curves_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="one value per step"):
        peak([1, 2], [0.1])
    with pytest.raises(ValueError, match="empty curve"):
        peak([], [])
    with pytest.raises(ValueError, match="repeated steps"):
        peak([1, 1], [0.1, 0.2])


# ------------------------------------------------------------------ resume bookkeeping
def budget(synthetic, **kw):  # noqa: F811
    data, vq, fast = synthetic
    return Budget(suite=SUITE, config="tiny", data=data, vq=vq, fast=fast, stage1_steps=2,
                  stage2_steps=2, save_every=1, trials=1, tasks=[0], max_steps=10, **kw)


def test_a_finished_stage_is_not_trained_again_and_other_settings_are_refused(
        synthetic, tmp_path):  # noqa: F811
    b, cell = budget(synthetic), Cell("no_cot", 0)
    out = tmp_path / "stage1"
    last = train_stage(b, cell, 1, out)
    assert trained_step(out) == 2
    before = (last / "model.safetensors").stat().st_mtime_ns, (out / "log.jsonl").read_text()
    train_stage(b, cell, 1, out)
    after = (last / "model.safetensors").stat().st_mtime_ns, (out / "log.jsonl").read_text()
    assert after == before, "a finished stage was trained again"
    with pytest.raises(ValueError, match="trained with other settings.*seed: 0 there, 1 now"):
        train_stage(b, Cell("no_cot", 1), 1, out)


@pytest.mark.parametrize("script", ["ablation_sweep", "joint_sweep", "convergence_sweep"])
def test_a_sweep_script_ends_bad_input_in_one_error_line_and_writes_nothing(script, tmp_path):
    missing = tmp_path / "no-such-vq"
    run = subprocess.run(
        [sys.executable, str(REPO / "scripts" / f"{script}.py"), "--suite", SUITE,
         "--data", str(tmp_path), "--vq", str(missing), "--out", str(tmp_path / "sweep")],
        capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines()[-1] == f"error: --vq {missing} does not exist"
    assert "Traceback" not in run.stderr
    assert not (tmp_path / "sweep").exists()


def test_a_sweep_given_an_unknown_suite_names_the_valid_ones(tmp_path):
    run = subprocess.run([sys.executable, str(REPO / "scripts" / "ablation_sweep.py"), "--suite",
                          "libero_nope", "--out", str(tmp_path / "sweep")],
                         capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines()[-1].startswith(
        "error: unknown suite 'libero_nope'; valid suites: libero_spatial,")
    assert not (tmp_path / "sweep").exists()


def test_proprio_cells_share_stage_1_and_train_a_stage_2_of_their_own(synthetic, tmp_path):  # noqa: F811
    from flowvla_bench.experiments.sweeps import train_cell
    from flowvla_bench.models.flowvla.model import load_checkpoint

    plain, proprio = budget(synthetic), budget(synthetic, proprio=True)
    cell = Cell("full", 0)
    stage2 = train_cell(plain, cell, tmp_path)
    stage2_proprio = train_cell(proprio, cell, tmp_path)
    assert stage2_proprio.name == stage2.name + "-proprio"
    base = cell.folder(tmp_path, plain)
    assert [p.name for p in sorted(base.glob("stage1-*"))] == ["stage1-2"], "one stage 1"
    assert json.loads((stage2_proprio / "spec.json").read_text())["proprio"] is True
    assert "proprio" not in json.loads((stage2 / "spec.json").read_text())
    assert load_checkpoint(stage2_proprio / "last")[1].proprio
    assert not load_checkpoint(stage2 / "last")[1].proprio
    assert "proprio" in proprio.statement() and "proprio" not in plain.statement()


def test_publishing_twice_copies_whole_files_and_builds_the_same_leaderboard(tmp_path):
    rec = {"agent": "flowvla", "suite": SUITE, "task_index": 0, "task": "t", "trial": 0,
           "success": True, "steps": 5, "max_steps": 10, "train_seed": 0, "variant": None,
           "checkpoint": "c", "checkpoint_hash": "h", "version": "0.1.0", "git_sha": "abc",
           "command": "python scripts/ablation_sweep.py", "kind": "episode",
           "sweep": "ablations", "train_mode": "full", "train_step": 3, "data_hash": "d"}
    results = tmp_path / "sweep"
    results.mkdir()
    (results / "ablation-sweep_flowvla_x.jsonl").write_text(json.dumps(rec) + "\n")
    board = tmp_path / "board"
    publish(results, board)
    first = (board / "ablations.md").read_text()
    publish(results, board)
    assert (board / "ablations.md").read_text() == first
    assert len(read_records(board / "results" / "ablation-sweep_flowvla_x.jsonl").records) == 1
    assert "100.0% [" in first and "python scripts/ablation_sweep.py" in first


# ------------------------------------------------------------------ the sweep, killed
def test_stage_2_can_train_on_other_demos_with_its_own_phases(synthetic, tmp_path):  # noqa: F811
    from flowvla_bench.data.layout import DatasetError
    from flowvla_bench.experiments.sweeps import train_cell

    data = synthetic[0]
    clean = tmp_path / "clean" / data.name  # a second folder of the same suite's demos
    shutil.copytree(data, clean)
    plain = budget(synthetic)
    mixed = budget(synthetic, stage2_data=[data, clean], holdout_every=2)
    cell = Cell("full", 0)
    stage2 = train_cell(mixed, cell, tmp_path / "sweep")
    stage1 = next(cell.folder(tmp_path / "sweep", mixed).glob("stage1-*"))
    specs = [json.loads((d / "spec.json").read_text()) for d in (stage1, stage2)]
    assert specs[0]["data_hash"] == plain.hashes[1]["data_hash"], "stage 1 on --data alone"
    assert specs[1]["data_hash"] != specs[0]["data_hash"] and "phases" not in specs[1]
    assert specs[0]["holdout_every"] == specs[1]["holdout_every"] == 2
    meta = json.loads((stage2 / "last" / "meta.json").read_text())
    assert len(meta["data"]) == 2 * len(list(data.glob("*.hdf5")))
    assert meta["val_episodes"] > 0, "every 2nd demo held out"
    assert f"stage 2 2 steps on {data} + {clean}," in mixed.statement()
    # --phases reaches stage 2's sampler (these demos store keyframes only, so it refuses)
    phased = budget(synthetic, stage2_data=[data, clean], phases=2)
    assert "(2 phases)" in phased.statement()
    with pytest.raises(DatasetError, match="phases=2 needs a frame at every step"):
        train_cell(phased, cell, tmp_path / "sweep2")


def test_stage_2_history_reaches_its_config_spec_and_folder(synthetic, tmp_path):  # noqa: F811
    from flowvla_bench.experiments.sweeps import train_cell

    longer = budget(synthetic, history=2)  # tiny's own history is 1
    stage2 = train_cell(longer, Cell("full", 0), tmp_path / "sweep")
    assert stage2.name.endswith("-h2") and ", history 2" in longer.statement()
    assert json.loads((stage2 / "spec.json").read_text())["history"] == 2
    assert json.loads((stage2 / "last" / "config.json").read_text())["flowvla"]["history"] == 2


def sweep_command(synthetic, out, *extra):  # noqa: F811
    data, vq, fast = synthetic
    return [sys.executable, str(REPO / "scripts" / "ablation_sweep.py"), "--suite", SUITE,
            "--config", "tiny", "--seeds", "0", "--stage1-steps", "3", "--stage2-steps", "3",
            "--save-every", "1", "--tasks", "0", "--trials", "1", "--max-steps", "10",
            "--threads", "1", "--data", str(data), "--vq", str(vq), "--fast", str(fast),
            "--out", str(out), *extra]


def run_sweep(cmd, timeout=600):
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO,
                          env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    assert proc.returncode == 0, f"the sweep failed:\n{proc.stdout}\n{proc.stderr[-4000:]}"
    return proc


def test_ablation_sweep_killed_mid_way_resumes_without_recomputing_or_duplicating(
        synthetic, tmp_path):  # noqa: F811
    out = tmp_path / "sweeps"
    results = out / "ablations" / SUITE / "results"
    first = results / f"ablation-sweep_flowvla_{SUITE}.jsonl"
    cmd = sweep_command(synthetic, out, "--modes", "full", "no_cot")
    proc = subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 400
    while not (first.is_file() and first.read_text().endswith("\n")):
        assert proc.poll() is None, "the sweep ended before it could be killed"
        assert time.time() < deadline, "the first cell took too long"
        time.sleep(0.2)
    time.sleep(1.0)  # into the second cell (training, or the start of its evaluation)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its eval workers
    proc.wait()
    second = results / f"ablation-sweep_flowvla-no-cot_{SUITE}.jsonl"
    assert not second.exists() or not read_records(second).records, "killed too late"
    # filed under the suite the demos hold: the synthetic ones say none, so their folder's name
    full = out / "train" / synthetic[0].name / "tiny" / "full" / "frac1" / "seed0"
    assert full.is_dir()
    stamps = {p: p.stat().st_mtime_ns for p in full.rglob("*") if p.is_file()}
    assert not (out / "ablations" / SUITE / "ablations.md").exists(), "killed before the end"

    done = run_sweep(cmd)
    assert {p: p.stat().st_mtime_ns for p in full.rglob("*") if p.is_file()} == stamps, \
        "the finished cell (full) was trained or written again"
    log = done.stderr
    assert "full/frac1/seed0 stage 1: finished (3 steps), skipped" in log
    assert "full/frac1/seed0 stage 2: finished (3 steps), skipped" in log
    assert not [line for line in log.splitlines() if "full/" in line and ": training " in line]
    assert log.count("1 already recorded, 0 to run") == 1, "full's episode is not rerun"
    records = [r for f in sorted(results.glob("*.jsonl")) for r in read_records(f).records]
    assert sorted(r["agent"] for r in records) == ["flowvla", "flowvla-no-cot"], \
        "one episode per cell"
    assert len({episode_key(r) for r in records}) == len(records)
    for r in records:  # provenance of every number
        assert r["command"].startswith("python ") and "ablation_sweep.py" in r["command"]
        assert r["checkpoint_hash"] and r["git_sha"] and r["data_hash"] and r["train_seed"] == 0
    for stage in ("stage1-3", "stage2-3"):  # the killed cell resumed: every step logged once
        steps = [r["step"] for r in read_log(full.parents[2] / "no_cot" / "frac1" / "seed0"
                                             / stage) if r["kind"] == "train"]
        assert steps == [1, 2, 3], f"no_cot {stage}: {steps}"
    table = (out / "ablations" / SUITE / "ablations.md").read_text()
    rows = {line.split(" | ")[0] for line in table.splitlines() if "% [" in line}
    assert rows == {"| full (`flowvla`)", "| no CoT (`flowvla-no-cot`)"}, table
    assert "| grouped | not run |" in table



@pytest.mark.slow
def test_ablation_sweep_of_all_four_modes_publishes_a_leaderboard_that_passes_check(
        synthetic, tmp_path):  # noqa: F811
    out, board = tmp_path / "sweeps", tmp_path / "leaderboards"
    cmd = sweep_command(synthetic, out, "--publish", str(board))
    run_sweep(cmd)
    table = (board / "ablations.md").read_text()
    assert table == (out / "ablations" / SUITE / "ablations.md").read_text()
    assert NOT_RUN not in table.split("## How")[0], "all four modes have a result"
    assert check(board) == [], "the published records carry provenance and the tables match"
    per_seed = (board / "ablations.csv").read_text()
    assert per_seed.count(",seed,0,") == 4 and "ci_low" in per_seed

    again = run_sweep(cmd)  # a finished sweep: nothing to do, the same tables
    assert ": training " not in again.stderr, "a finished sweep trained again"
    assert again.stderr.count("1 already recorded, 0 to run") == 4, "or evaluated again"
    assert (board / "ablations.md").read_text() == table and check(board) == []
    results = out / "ablations" / SUITE / "results"
    assert sum(len(read_records(f).records) for f in results.glob("*.jsonl")) == 4


def test_joint_sweep_trains_one_checkpoint_on_every_suite_and_gives_it_joint_rows(
        synthetic, tmp_path):  # noqa: F811
    data, vq, fast = synthetic
    suites = ("libero_spatial", "libero_object")
    for s in suites:  # the same demos, filed as two suites (the folder names the suite)
        shutil.copytree(data, tmp_path / "data" / s, ignore=shutil.ignore_patterns(".*"))
    out, board = tmp_path / "sweeps", tmp_path / "leaderboards"
    cmd = [sys.executable, str(REPO / "scripts" / "joint_sweep.py"), "--suites", *suites,
           "--config", "tiny", "--seeds", "0", "--modes", "full", "--stage1-steps", "2",
           "--stage2-steps", "2", "--save-every", "1", "--tasks", "0", "--trials", "1",
           "--max-steps", "10", "--threads", "1", "--vq", str(vq), "--fast", str(fast),
           "--data", *(str(tmp_path / "data" / s) for s in reversed(suites)),
           "--out", str(out), "--publish", str(board)]
    run_sweep(cmd)
    trained = [p.name for p in (out / "train").iterdir()]
    assert trained == ["libero_object+libero_spatial"], "one training run for both suites"
    records = {s: read_records(out / "joint" / "results" / f"joint_flowvla_{s}.jsonl").records
               for s in suites}
    for s, recs in records.items():
        assert len(recs) == 1 and recs[0]["suite"] == s and recs[0]["sweep"] == "joint"
        assert recs[0]["train_suites"] == ["libero_object", "libero_spatial"]
    assert len({r["checkpoint_hash"] for recs in records.values() for r in recs}) == 1
    table = (board / "libero.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| flowvla (joint) |"))
    assert row.count("% [") == 2 and "| not run |" in row, row  # Goal and Long not run
    assert "flowvla-no-cot" not in table and check(board) == []


def test_convergence_sweep_evaluates_every_step_checkpoint_and_writes_both_curves(
        synthetic, tmp_path):  # noqa: F811
    pytest.importorskip("matplotlib")
    data, vq, fast = synthetic
    out, board = tmp_path / "sweeps", tmp_path / "leaderboards"
    cmd = [sys.executable, str(REPO / "scripts" / "convergence_sweep.py"), "--suite", SUITE,
           "--config", "tiny", "--seeds", "0", "--fractions", "1.0", "0.5",
           "--stage1-steps", "2", "--stage2-steps", "4", "--eval-every", "2",
           "--tasks", "0", "--trials", "1", "--max-steps", "10", "--threads", "1",
           "--data", str(data), "--vq", str(vq), "--fast", str(fast), "--out", str(out),
           "--publish", str(board)]
    run_sweep(cmd)
    here = out / "convergence" / SUITE
    import pandas as pd

    table = pd.read_csv(here / "convergence.csv")
    seeds = table[table["seed"] != "mean"]
    assert sorted(set(zip(seeds["mode"], seeds["data_fraction"], seeds["step"],
                          strict=True))) == [(m, f, s) for m in ("full", "no_cot")
                                             for f in (0.5, 1.0) for s in (2, 4)]
    assert (seeds["n"] == 1).all() and seeds["grasp"].between(0, 1).all()
    assert (here / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (here / "convergence.md").read_text()
    assert "## Success" in text and "## Grasp" in text
    assert text.count(f"| FlowVLA ({SUITE}, 100% data) | no CoT ({SUITE}, 100% data) |") == 2
    records = [r for f in sorted((here / "results").glob("*.jsonl"))
               for r in read_records(f).records]
    assert sorted({(r["train_step"], r["data_fraction"]) for r in records}) == [
        (2, 0.5), (2, 1.0), (4, 0.5), (4, 1.0)]
    assert all(r["sweep"] == "convergence" and r["checkpoint_hash"] for r in records)

    # published: the leaderboard's convergence page is built from the same records, and no
    # other table counts these evaluations of intermediate checkpoints
    assert (board / "convergence.csv").read_text() == (here / "convergence.csv").read_text()
    assert "| FlowVLA |" in (board / "convergence.md").read_text()
    assert (board / "convergence.png").is_file() and check(board) == []
    for page in ("ablations.md", "libero.md"):
        assert "% [" not in (board / page).read_text().split("## How")[0], page
    (board / "convergence.csv").write_text("edited\n")
    assert any("convergence.csv is not what the records produce" in p for p in check(board))

    again = run_sweep(cmd)  # finished: nothing trained or evaluated again
    assert ": training " not in again.stderr
    assert again.stderr.count("1 already recorded, 0 to run") == 8
