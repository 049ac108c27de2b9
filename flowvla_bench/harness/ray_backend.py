"""``--backend ray``: episodes sharded over Ray actors, same records and resume semantics.

Each actor holds one ``EpisodeWorker`` (agent + env) and runs one episode at a time; the
driver alone writes records as results arrive, exactly as the process-pool backend. An
actor that dies is replaced and its episode retried once, then recorded as failed.
``ray.init`` connects to ``--ray-address`` (a cluster) or starts a local Ray.
Install with ``pip install 'flowvla-bench[ray]'``.
"""

from __future__ import annotations

import logging
import os

from flowvla_bench.harness.episode import EpisodeJob
from flowvla_bench.harness.runner import (
    MAX_ATTEMPTS,
    EpisodeWorker,
    RecordSink,
    RunConfig,
    WorkerFatal,
)

logger = logging.getLogger(__name__)


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise ValueError("--backend ray needs Ray: pip install 'flowvla-bench[ray]' "
                         "(or pip install ray)") from exc
    return ray


def run_jobs_ray(cfg: RunConfig, jobs: list[EpisodeJob], sink: RecordSink) -> None:
    ray = _import_ray()
    from ray.exceptions import RayActorError, RayTaskError

    if not ray.is_initialized():
        ray.init(address=cfg.ray_address, include_dashboard=False, log_to_driver=False,
                 num_cpus=None if cfg.ray_address else max(cfg.workers, 1),
                 runtime_env={"env_vars": {"PYTHONPATH": os.environ.get("PYTHONPATH", "")}})
    actor_cls = ray.remote(num_cpus=1, max_restarts=0)(EpisodeWorker)
    n = max(1, min(cfg.workers, len(jobs)))
    threads = 1
    actors = [actor_cls.remote(cfg.spec, threads) for _ in range(n)]
    queue = [(j, 0) for j in reversed(jobs)]  # pop() from the end keeps the job order
    in_flight: dict = {}  # ObjectRef -> (actor index, job, attempt)

    def submit(i: int) -> None:
        job, attempt = queue.pop()
        in_flight[actors[i].run.remote(job)] = (i, job, attempt)

    try:
        for i in range(n):
            if queue:
                submit(i)
        while in_flight:
            (ref,), _ = ray.wait(list(in_flight), num_returns=1)
            i, job, attempt = in_flight.pop(ref)
            try:
                outcome = ray.get(ref)
            except RayTaskError as exc:  # WorkerFatal, or the agent failed to build
                raise WorkerFatal(str(exc.cause if exc.cause is not None else exc)) from exc
            except RayActorError as exc:  # the actor's process died
                if getattr(exc, "actor_init_failed", False):
                    raise WorkerFatal(f"the agent could not be built on a Ray actor: {exc}") \
                        from exc
                logger.warning("ray actor died in %s: %s", job, exc)
                ray.kill(actors[i], no_restart=True)
                actors[i] = actor_cls.remote(cfg.spec, threads)
                if attempt + 1 < MAX_ATTEMPTS:
                    queue.append((job, attempt + 1))
                else:
                    sink.died(job, "n/a, a Ray actor")
            else:
                sink.finish(job, outcome)
            if queue:
                submit(i)
    finally:
        for actor in actors:
            ray.kill(actor, no_restart=True)
