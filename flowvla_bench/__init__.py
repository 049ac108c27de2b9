"""flowvla-bench: LIBERO-style task suites on robosuite, and the FlowVLA reference model.

Importing the package registers the ``FlowVLA/...`` Gymnasium ids; it does not import
robosuite or MuJoCo until an environment is made.
"""

from flowvla_bench.sim.gl_backend import select_gl_backend

select_gl_backend()  # before anything imports mujoco

from flowvla_bench.envs.registration import register_envs  # noqa: E402

__version__ = "0.1.0"

register_envs()
