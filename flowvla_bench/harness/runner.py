"""``flowvla-bench run``: episodes over worker processes, resumable, one record each.

Each worker is a spawned process with its own agent, env and GL context; it runs one
episode at a time and sends the outcome back. The parent alone writes records, so a
record exists only for a finished episode. A worker that dies (segfault, ``os._exit``,
OOM kill) is restarted and its episode retried once; a second death is recorded as a
failed episode with the reason. If the forkserver that starts the workers dies, the run
stops and records nothing for the episodes in flight. Rerunning the same command skips
every episode that already has a record (same agent, checkpoint hash, settings hash,
training seed, suite, task, variant, trial, episode seed and step limit).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
from collections import deque
from dataclasses import asdict, dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from tqdm import tqdm

from flowvla_bench.envs.protocols import PROTOCOLS
from flowvla_bench.envs.suites import file_stem
from flowvla_bench.harness.agent import AgentSpec, IncompatibleAgent, checkpoint_provenance
from flowvla_bench.harness.episode import EpisodeJob, Outcome
from flowvla_bench.harness.results import (
    EPISODE_FIELDS,
    RecordWriter,
    episode_key,
    read_records,
)

logger = logging.getLogger(__name__)
MAX_ATTEMPTS = 2  # a dead worker's episode is retried once


@dataclass
class RunConfig:
    """One evaluation run (``flowvla-bench run``, which builds the agent's spec, the task list
    and the variants from --agent, --tasks and --variant)."""

    spec: AgentSpec = field(metadata={"cmd": False})
    # a suite's name, or a folder of .bddl task files (e.g. LIBERO's bddl_files/libero_goal),
    # whose fixed initial states (as many as the trials use) are generated on first use
    suite: str
    tasks: list[int] = field(metadata={"cmd": False})
    trials: int = 50  # trials per task; trial i uses fixed initial state i (max 50)
    variants: list[str | None] = field(default_factory=lambda: [None], metadata={"cmd": False})
    # the protocol that chose ``variants`` (recorded): visual_matching: the default scene;
    # variant_aggregation: every level of SimplerEnv's factors; robustness: the default scene
    # and every level of robot_init, layout, language and sensor_noise
    protocol: str | None = field(default=None, metadata={"choices": list(PROTOCOLS)})
    # trial i uses fixed initial state i * stride instead (and is numbered so), e.g. 8 trials
    # with stride 3 spread over a Simpler-style task's 24 grid episodes
    trial_stride: int = 1
    workers: int = 1  # worker processes (or Ray actors)
    video_every: int = 0  # save an MP4 of every K-th episode (0: none)
    # a folder (records go to <agent>_<suite>.jsonl) or a .jsonl file
    out: Path = Path("results")
    seed: int = 0  # episode seed = seed + trial
    max_steps: int | None = None  # override the suite's step limit (tests only; recorded)
    command: str = ""  # the command line each record keeps (default: this one; sweeps set theirs)
    # process: a local process pool; ray: Ray actors (local Ray unless --ray-address)
    backend: str = field(default="process", metadata={"choices": ("process", "ray")})
    # a Ray cluster to connect to (e.g. 'auto'; None: a local Ray, or the one already initialised)
    ray_address: str | None = None
    # more fields for every record (e.g. a sweep's data hash and training step); they never
    # override the standard ones
    extra: dict[str, Any] = field(default_factory=dict, metadata={"cmd": False})

    @property
    def out_file(self) -> Path:
        if self.out.suffix == ".jsonl":
            return self.out
        return self.out / f"{self.spec.name}_{file_stem(self.suite)}.jsonl"


def trial_states(trials: int, stride: int = 1, per_task: int | None = None,
                 suite: str = "the suite") -> list[int]:
    """The fixed initial states the trials use (each trial is numbered by its state): every
    ``stride``-th from 0, so fewer trials still spread over a grid suite's episodes.
    ``per_task`` (the suite's count of fixed states) is checked when given."""
    if stride < 1:
        raise ValueError(f"--trial-stride must be >= 1, got {stride}")
    if trials < 1 or (per_task is not None and (trials - 1) * stride >= per_task):
        most = "" if per_task is None else f" (with --trial-stride {stride}, at most " \
            f"{(per_task - 1) // stride + 1}: {suite} has {per_task} fixed initial states)"
        raise ValueError(f"--trials must be >= 1{most}, got {trials}")
    return list(range(0, trials * stride, stride))


def plan_jobs(cfg: RunConfig, max_steps: int) -> list[EpisodeJob]:
    """Every episode of the run, variant-major then task then trial (workers stay on a
    task, so they rarely rebuild their env); every ``video_every``-th gets a video."""
    jobs, index = [], 0
    video_dir = cfg.out_file.parent / "videos"
    for variant in cfg.variants:
        for task in cfg.tasks:
            for trial in trial_states(cfg.trials, cfg.trial_stride):
                video = None
                if cfg.video_every and index % cfg.video_every == 0:
                    tag = f"_{variant.replace('=', '-')}" if variant else ""
                    stem = f"{cfg.spec.name}_{file_stem(cfg.suite)}_T{task:02d}{tag}"
                    video = str(video_dir / f"{stem}_trial{trial:02d}.mp4")
                jobs.append(EpisodeJob(cfg.suite, task, trial, variant, cfg.seed + trial,
                                       max_steps, video))
                index += 1
    return jobs


def static_fields(cfg: RunConfig) -> dict[str, Any]:
    from flowvla_bench.envs.suites import get_suite
    from flowvla_bench.provenance import provenance

    suite = get_suite(cfg.suite)
    static = {"kind": "episode", "agent": cfg.spec.name,
              "init_states": suite.init_states_digest(cfg.tasks if suite.files else None),
              "checkpoint": str(cfg.spec.checkpoint) if cfg.spec.checkpoint else None,
              "checkpoint_hash": cfg.spec.checkpoint_hash(),
              "settings_hash": cfg.spec.settings_hash(), "train_seed": cfg.spec.train_seed,
              "env_kwargs": cfg.spec.env_kwargs(), "protocol": cfg.protocol,
              "command": cfg.command, **provenance()}
    clash = sorted(set(cfg.extra) & (set(static) | set(EPISODE_FIELDS)))
    if clash:
        raise ValueError(f"RunConfig.extra may not set the standard record fields {clash}")
    # what the checkpoint was trained on; a sweep's own fields (cfg.extra) take precedence
    return {**checkpoint_provenance(cfg.spec.checkpoint), **cfg.extra, **static}


def make_record(static: dict[str, Any], job: EpisodeJob, outcome: Outcome) -> dict[str, Any]:
    out = asdict(outcome)
    out.pop("env_broken")
    return {**static, "suite": job.suite, "task_index": job.task_index, "variant": job.variant,
            "trial": job.trial, "init_state": job.trial, "seed": job.seed,
            "max_steps": job.max_steps, **out}


# ------------------------------------------------------------------ worker process
class EpisodeWorker:
    """An agent and the env of the current task: what a worker process or a Ray actor
    holds. ``run`` never raises for an agent's fault; a ``WorkerFatal`` means the env
    cannot be made at all, or the agent cannot act in it (a configuration error)."""

    def __init__(self, spec: AgentSpec, threads: int):
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ.setdefault(var, str(threads))
        import flowvla_bench  # noqa: F401  (GL backend, env registration)
        from flowvla_bench.harness.agent import build_agent

        self.spec = spec
        self.agent = build_agent(spec)
        self.env, self.env_key = None, None

    def run(self, job: EpisodeJob) -> Outcome:
        from flowvla_bench.envs.suites import get_suite
        from flowvla_bench.harness.episode import make_env, run_episode

        suite = get_suite(job.suite)
        key = (job.suite, job.task_index, job.variant)
        if key != self.env_key:
            self.close()
            try:
                self.env = make_env(suite, job.task_index, job.variant, self.agent.observation,
                                    self.spec.env_kwargs(), job.max_steps,
                                    getattr(self.agent, "cameras", None))
            except Exception as exc:
                raise WorkerFatal(f"cannot make the env for {key}: "
                                  f"{type(exc).__name__}: {exc}") from exc
            self.env_key = key
        try:
            outcome = run_episode(self.env, self.agent, suite, job)
        except IncompatibleAgent as exc:
            raise WorkerFatal(f"agent {self.spec.name}: {exc}") from exc
        if outcome.env_broken:
            self.close()
        return outcome

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
        self.env, self.env_key = None, None


class WorkerFatal(ValueError):
    """A worker could not build its agent or env: a configuration error, not an episode's."""


def _worker_main(conn: Connection, spec: AgentSpec, threads: int) -> None:
    """Runs in a worker process: build the agent once, then one episode per message."""
    try:
        worker = EpisodeWorker(spec, threads)
    except Exception as exc:
        conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    try:
        while True:
            try:
                job = conn.recv()
            except EOFError:  # the parent is gone
                return
            if job is None:
                return
            try:
                outcome = worker.run(job)
            except WorkerFatal as exc:
                conn.send(("fatal", str(exc)))
                return
            try:
                conn.send(("done", outcome))
            except (BrokenPipeError, OSError):
                return
    finally:
        worker.close()


def _context() -> mp.context.BaseContext:
    """A forkserver that has imported the simulator stack once: workers (and restarts)
    fork from it in a fraction of a second, and inherit no GL context, threads or CUDA
    state from the parent (which may hold any of them)."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["flowvla_bench.harness.worker_preload"])
    return ctx


class Worker:
    def __init__(self, spec: AgentSpec, threads: int):
        ctx = _context()
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child, spec, threads),
                                   daemon=True)
        self.process.start()
        child.close()
        self.job: EpisodeJob | None = None
        self.attempt = 0
        self.ready = False

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.process.join(timeout=10)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()


class RecordSink:
    """Writes each finished episode's record and keeps the progress bar's success rate."""

    def __init__(self, cfg: RunConfig, writer: RecordWriter, static: dict[str, Any],
                 total: int, done_success: list[bool]):
        self.writer, self.static = writer, static
        self.records: list[dict[str, Any]] = []
        self.successes = list(done_success)
        self.bar = tqdm(total=total, desc=f"{cfg.spec.name} on {cfg.suite}", unit="ep")

    def finish(self, job: EpisodeJob, outcome: Outcome) -> None:
        record = make_record(self.static, job, outcome)
        self.writer.write(record)
        self.records.append(record)
        self.successes.append(bool(record["success"]))
        self.bar.set_postfix(success=f"{sum(self.successes) / len(self.successes):.1%}",
                             n=len(self.successes), refresh=False)
        self.bar.update(1)

    def died(self, job: EpisodeJob, code: Any) -> None:
        self.finish(job, Outcome(task=_task_name(job), failure_reason=(
            f"worker process died (exit code {code}) on all {MAX_ATTEMPTS} attempts")))

    def close(self) -> None:
        self.bar.close()


def run_jobs(cfg: RunConfig, jobs: list[EpisodeJob], sink: RecordSink) -> None:
    """Run ``jobs`` over ``cfg.workers`` processes (the default, process-pool backend)."""
    threads = max(1, (os.cpu_count() or 1) // max(1, cfg.workers))
    n_workers = max(1, min(cfg.workers, len(jobs)))
    queue: deque[tuple[EpisodeJob, int]] = deque((j, 0) for j in jobs)
    workers = [Worker(cfg.spec, threads) for _ in range(n_workers)]

    def dispatch(w: Worker) -> None:
        if w.ready and w.job is None and queue:
            w.job, w.attempt = queue.popleft()
            w.conn.send(w.job)

    try:
        while queue or any(w.job is not None for w in workers):
            for w in workers:
                dispatch(w)
            wait([w.conn for w in workers] + [w.process.sentinel for w in workers])
            for i, w in enumerate(workers):
                message, dead = None, False
                if w.conn.poll():
                    try:
                        message = w.conn.recv()
                    except (EOFError, OSError):
                        dead = True
                if message is None and not dead:
                    if w.process.is_alive() or w.conn.poll(1):
                        continue  # running, or its last message (or its EOF) is on its way
                    # reported dead, yet its pipe is open: the forkserver that reports on it
                    # died, and the worker runs on unwatched
                    raise ChildProcessError(
                        "the worker launcher (multiprocessing's forkserver) died; the episodes "
                        "in flight are not recorded: rerun the same command to run them")
                if message is None:  # the process died (or is exiting: its pipe is closed)
                    w.process.join(timeout=10)
                    if w.process.is_alive():
                        w.process.kill()
                        w.process.join()
                    code = w.process.exitcode
                    job, attempt = w.job, w.attempt
                    if job is None and not w.ready:
                        raise WorkerFatal(f"a worker died while starting (exit code {code})")
                    if job is not None:
                        if attempt + 1 < MAX_ATTEMPTS:
                            logger.warning("worker died (exit code %s) in %s; retrying",
                                           code, job)
                            queue.appendleft((job, attempt + 1))
                        else:
                            sink.died(job, code)
                    workers[i] = Worker(cfg.spec, threads)
                    continue
                kind, payload = message
                if kind == "fatal":
                    raise WorkerFatal(payload)
                if kind == "ready":
                    w.ready = True
                elif kind == "done":
                    job, w.job = w.job, None
                    sink.finish(job, payload)
    finally:
        for w in workers:
            w.stop()


def _task_name(job: EpisodeJob) -> str:
    from flowvla_bench.envs.suites import get_suite

    return get_suite(job.suite).task_names[job.task_index]


def run(cfg: RunConfig) -> list[dict[str, Any]]:
    """Run the missing episodes of ``cfg``; returns all of its records (old and new)."""
    from flowvla_bench.envs.suites import get_suite

    suite = get_suite(cfg.suite)
    max_steps = cfg.max_steps or suite.step_limit()
    jobs = plan_jobs(cfg, max_steps)
    if suite.files:  # loose BDDL files: make their states here, so every record names them
        from flowvla_bench.envs.task_env import make_init_states

        make_init_states(suite, cfg.tasks)
    static = static_fields(cfg)
    wanted = {episode_key({**static, **make_record(static, j, Outcome(task=""))}): j
              for j in jobs}
    old, done = [], set()
    if cfg.out_file.exists():
        for r in read_records(cfg.out_file).records:  # (no settings_hash: made before it was)
            key = episode_key({"settings_hash": static["settings_hash"], **r})
            if key in wanted:
                old.append(r)
                done.add(key)
    todo = [j for k, j in wanted.items() if k not in done]
    logger.info("%d episodes planned, %d already recorded, %d to run", len(jobs),
                len(done), len(todo))
    if not todo:
        return old
    with RecordWriter(cfg.out_file) as writer:
        sink = RecordSink(cfg, writer, static, len(todo), [bool(r["success"]) for r in old])
        try:
            if cfg.backend == "ray":
                from flowvla_bench.harness.ray_backend import run_jobs_ray

                run_jobs_ray(cfg, todo, sink)
            else:
                run_jobs(cfg, todo, sink)
        finally:
            sink.close()
    return old + sink.records
