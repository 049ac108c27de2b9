"""Imported once by the runner's forkserver, so forked workers start with the simulator
stack loaded. Import only what holds no threads, GL contexts or open files at import."""

import flowvla_bench  # noqa: F401  (GL backend choice, env registration)
import flowvla_bench.envs.task_env  # noqa: F401  (robosuite, mujoco)
import flowvla_bench.harness.episode  # noqa: F401
