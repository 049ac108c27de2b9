"""The runner: protocol, records, faulty agents, worker crashes, resume after SIGKILL, video."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flowvla_bench.harness.agent import load_spec
from flowvla_bench.harness.results import EPISODE_FIELDS, episode_key, read_records
from flowvla_bench.harness.runner import RunConfig, run

HERE = Path(__file__).resolve().parent
MODULE = Path(__file__).stem  # workers import the agents below from this module


class FaultyAgent:
    """Fails in a different way on each of trials 0-2; acts (zeros, chunks of 3) on trial 3."""

    observation = "proprio"
    MODES = {0: "raise", 1: "shape", 2: "nan"}

    def __init__(self, checkpoint=None):
        self.trial = 0

    def reset(self, instruction, task_info):
        self.trial = task_info["trial"]
        assert isinstance(instruction, str) and instruction

    def act(self, obs):
        assert obs.shape == (8,), "a proprio agent gets the proprio vector"
        mode = self.MODES.get(self.trial)
        if mode == "raise":
            raise RuntimeError("policy exploded")
        if mode == "shape":
            return np.zeros(7)
        if mode == "nan":
            return np.full((2, 7), np.nan)
        return np.zeros((3, 7))


class CrashAgent:
    """Kills its own worker process on trial 0 (logging each attempt to a file)."""

    observation = "none"

    def __init__(self, checkpoint=None, log=""):
        self.log, self.trial = log, 0

    def reset(self, instruction, task_info):
        self.trial = task_info["trial"]

    def act(self, obs):
        if self.trial == 0:
            with open(self.log, "a") as f:
                f.write("crash\n")
            os._exit(1)
        return np.zeros((1, 7))


class WristOnlyAgent:
    """An rgb agent that reads only the wrist camera: the env renders nothing else."""

    observation = "rgb"
    cameras = ("eye_in_hand",)

    def __init__(self, checkpoint=None):
        pass

    def reset(self, instruction, task_info):
        pass

    def act(self, obs):
        assert set(obs) == {"eye_in_hand_rgb", "proprio"}, sorted(obs)
        assert obs["eye_in_hand_rgb"].shape == (128, 128, 3)
        return np.zeros((5, 7))


class ForkserverKillerAgent:
    """Kills the forkserver its worker was forked from, once (then ``marker`` exists), and
    goes on with its episode."""

    observation = "none"

    def __init__(self, checkpoint=None, marker=""):
        self.marker = marker

    def reset(self, instruction, task_info):
        if not os.path.exists(self.marker):
            Path(self.marker).touch()
            launcher = os.getppid()
            assert b"forkserver" in Path(f"/proc/{launcher}/cmdline").read_bytes()
            os.kill(launcher, signal.SIGKILL)
            time.sleep(3)  # the parent notices while the episode goes on

    def act(self, obs):
        return np.zeros((1, 7))


def write_spec(path: Path, cls: str, **settings) -> Path:
    lines = [f'class = "{cls}"', "[settings]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in settings.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def config(agent: str, out: Path, **kw) -> RunConfig:
    kw = {"suite": "libero_spatial", "tasks": [0], "trials": 2, "max_steps": 15,
          "command": "pytest", **kw}
    return RunConfig(spec=load_spec(agent), out=out, **kw)


def test_random_agent_episodes_have_all_record_fields_and_a_video(tmp_path):
    records = run(config("random", tmp_path, trials=2, video_every=2, protocol="robustness"))
    assert len(records) == 2
    for r in records:
        assert r["protocol"] == "robustness", "a record says which protocol its run used"
        assert set(EPISODE_FIELDS) <= set(r), f"missing {set(EPISODE_FIELDS) - set(r)}"
        assert r["steps"] == 15 and r["success"] is False
        assert r["failure_reason"] == "step limit 15 reached"
        assert r["init_state"] == r["trial"] and r["agent"] == "random"
        assert r["git_sha"] and r["version"]
    assert [r["trial"] for r in records] == [0, 1]
    video = Path(records[0]["video"])
    assert video.exists() and video.stat().st_size > 1000, "trial 0 (every 2nd) has a video"
    assert records[1]["video"] is None
    import imageio.v2 as imageio

    with imageio.get_reader(str(video), format="FFMPEG") as reader:
        frames = [frame for frame in reader]  # list() would ask len(): inf for a stream
    assert frames[0].shape == (256, 256, 3)
    assert len(frames) == 1 + 15, "one frame after the no-op wait, then one per step"


def test_scripted_agent_solves_its_task_within_the_suite_limit(tmp_path):
    (record,) = run(config("scripted", tmp_path, trials=1, max_steps=None))
    assert record["max_steps"] == 220, "the step limit comes from the suite's env spec"
    assert record["success"] is True, record["failure_reason"]
    assert record["failure_reason"] is None and 0 < record["steps"] < 220


def test_a_faulty_agent_fails_its_episode_with_the_reason_and_the_run_goes_on(
        tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))
    spec = write_spec(tmp_path / "faulty.toml", f"{MODULE}:FaultyAgent")
    cfg = RunConfig(spec=load_spec(str(spec)), suite="libero_spatial", tasks=[0], trials=4,
                    max_steps=12, out=tmp_path, command="pytest")
    records = sorted(run(cfg), key=lambda r: r["trial"])
    reasons = ["agent act() raised RuntimeError: policy exploded",
               "agent returned an action chunk of shape (7,); expected (n, 7)",
               "agent returned NaN or inf"]
    for record, reason in zip(records, reasons, strict=False):
        assert record["success"] is False and record["failure_reason"].startswith(reason), record
    good = records[3]
    assert good["failure_reason"] == "step limit 12 reached", "the next episode still ran"
    assert good["steps"] == 12, "chunks of 3 are cut at the step limit"


def test_a_dead_worker_is_restarted_and_its_episode_retried_once_then_failed(
        tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))
    log = tmp_path / "crashes.log"
    spec = write_spec(tmp_path / "crash.toml", f"{MODULE}:CrashAgent", log=str(log))
    cfg = RunConfig(spec=load_spec(str(spec)), suite="libero_spatial", tasks=[0], trials=2,
                    max_steps=5, out=tmp_path, command="pytest")
    records = sorted(run(cfg), key=lambda r: r["trial"])
    assert log.read_text().count("crash") == 2, "the crashed episode is tried exactly twice"
    assert [r["trial"] for r in records] == [0, 1]
    assert records[0]["success"] is False
    assert "worker process died (exit code 1)" in records[0]["failure_reason"]
    assert records[1]["steps"] == 5, "a restarted worker runs the remaining episode"


def test_rerun_after_sigkill_runs_only_missing_episodes(tmp_path):
    out = tmp_path / "records.jsonl"
    cmd = [sys.executable, "-m", "flowvla_bench.cli", "run", "--agent", "random",
           "--suite", "libero_spatial", "--tasks", "0,1", "--trials", "3", "--max-steps", "10",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if out.exists() and out.read_bytes().count(b"\n") >= 2:
            break
        assert proc.poll() is None, "the run ended before it could be killed"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the parent and its workers, mid-run
    proc.wait()
    before = read_records(out).records
    assert 2 <= len(before) < 6, f"killed mid-run, {len(before)} records"
    with open(out, "a") as f:  # a writer killed mid-line leaves a half-written record
        f.write('{"agent": "random", "suite": "libero_spa')
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    loaded = read_records(out)
    assert not loaded.partial_tail, "the half-written line was cut off"
    keys = [episode_key(r) for r in loaded.records]
    assert len(keys) == 6, f"0 lost: expected 6 episodes, got {len(keys)}"
    assert len(set(keys)) == 6, "0 duplicated"
    assert loaded.records[:len(before)] == before, "old records are kept as they were"
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert len(read_records(out).records) == 6, "a complete run reruns nothing"


def test_unknown_agent_error_lists_the_available_agents():
    with pytest.raises(ValueError, match=r"unknown agent 'nope'; available agents: .*random"):
        load_spec("nope")


def test_a_trial_stride_spreads_the_trials_over_the_fixed_states_and_numbers_them_so():
    from flowvla_bench.harness.runner import plan_jobs, trial_states

    cfg = RunConfig(spec=load_spec("random"), suite="simpler_stack_block", tasks=[0], trials=8,
                    trial_stride=3, variants=[None, "lighting=darker"], out=Path("unused"))
    jobs = plan_jobs(cfg, max_steps=10)
    assert [j.trial for j in jobs] == [0, 3, 6, 9, 12, 15, 18, 21] * 2
    assert [j.seed for j in jobs[:3]] == [0, 3, 6], "the episode seed follows the state"
    assert trial_states(8, 3, per_task=24)[-1] == 21
    with pytest.raises(ValueError, match=r"at most 8: the suite has 24 fixed initial states"):
        trial_states(9, 3, per_task=24)
    with pytest.raises(ValueError, match="--trial-stride must be >= 1, got 0"):
        trial_states(2, 0)


def test_run_cli_refuses_more_strided_trials_than_the_suite_has_states(tmp_path, capsys):
    from flowvla_bench.cli import main

    with pytest.raises(SystemExit):
        main(["run", "--agent", "random", "--suite", "simpler_stack_block", "--trials", "9",
              "--trial-stride", "3", "--out", str(tmp_path)])
    assert ("--trials must be >= 1 (with --trial-stride 3, at most 8: simpler_stack_block has "
            "24 fixed initial states), got 9") in capsys.readouterr().err
    assert not list(tmp_path.iterdir()), "nothing written"


def test_an_rgb_agent_sees_only_the_cameras_it_reads(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))
    spec = write_spec(tmp_path / "wrist.toml", f"{MODULE}:WristOnlyAgent")
    records = run(config(str(spec), tmp_path / "out", trials=1, max_steps=12))
    assert records[0]["failure_reason"] == "step limit 12 reached", records[0]["failure_reason"]


def test_a_rerun_with_another_seed_or_other_settings_runs_its_own_episodes(
        tmp_path, monkeypatch):
    from flowvla_bench.harness import runner
    from flowvla_bench.harness.episode import Outcome

    ran = []

    def run_jobs(cfg, jobs, sink):  # records each planned episode without simulating it
        ran.append([(j.trial, j.seed) for j in jobs])
        for job in jobs:
            sink.finish(job, Outcome(task="t"))

    monkeypatch.setattr(runner, "run_jobs", run_jobs)
    out = tmp_path / "records.jsonl"
    run(config("random", out))
    assert len(run(config("random", out))) == 2 and len(ran) == 1, "the same run: nothing"
    seeded = run(config("random", out, seed=5))
    assert [r["seed"] for r in seeded] == [5, 6], "only this seed's records are reported"
    chunked = write_spec(tmp_path / "random.toml",
                         "flowvla_bench.harness.builtin_agents:RandomAgent", chunk=3)
    run(config(str(chunked), out))
    assert ran == [[(0, 0), (1, 1)], [(0, 5), (1, 6)], [(0, 0), (1, 1)]]
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    out.write_text("".join(json.dumps({k: v for k, v in r.items() if k != "settings_hash"})
                           + "\n" for r in lines[:2]))
    run(config("random", out))
    assert len(ran) == 3, "records from before settings_hash resume as the same settings"



def test_an_output_path_that_cannot_be_written_is_one_error_line(tmp_path, capsys):
    from flowvla_bench.cli import main

    run_args = ["run", "--agent", "random", "--suite", "libero_spatial", "--tasks", "0",
                "--trials", "1", "--max-steps", "2", "--out"]
    folder, file = tmp_path / "records.jsonl", tmp_path / "file.txt"
    folder.mkdir()
    file.write_text("kept\n")
    records = tmp_path / "records.json"
    records.write_text('{"agent": "a", "suite": "s", "task": "t", "success": true}\n')
    for args, why in ((run_args + [str(folder)], "[Errno 21] Is a directory"),
                      (run_args + [str(file / "out")], "[Errno 20] Not a directory"),
                      (["table", str(records), "--csv", str(folder)], "[Errno 21]")):
        with pytest.raises(SystemExit) as exit_:
            main(args)
        err = capsys.readouterr().err
        assert exit_.value.code == 1 and err.startswith(f"error: {why}"), err
        assert err.count("\n") == 1, f"one line, no traceback: {err}"
    assert not list(folder.iterdir()) and file.read_text() == "kept\n", "nothing touched"


def test_a_killed_forkserver_records_no_episode_and_a_rerun_runs_it(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))
    spec = write_spec(tmp_path / "killer.toml", f"{MODULE}:ForkserverKillerAgent",
                      marker=str(tmp_path / "killed"))
    out = tmp_path / "records.jsonl"
    with pytest.raises(ChildProcessError, match="forkserver.* died; the episodes in flight "
                                                "are not recorded: rerun the same command"):
        run(config(str(spec), out, trials=1, max_steps=3))
    assert not out.exists() or not read_records(out).records, "no record, failed or not"
    (record,) = run(config(str(spec), out, trials=1, max_steps=3))
    assert record["failure_reason"] == "step limit 3 reached", record
