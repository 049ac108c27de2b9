"""Closed loop, per episode: how high each movable object rose (which one the policy lifted),
how close the eef came to each, and where the gripper first closed.

    python docs/runs/flowvla_fy/which_object.py runs/fv-O-fymix10k/full/stage2/last \
        libero_object 1 0,1,2,3
"""

import sys

import numpy as np

from flowvla_bench.envs.suites import get_suite
from flowvla_bench.harness.agent import checkpoint_render
from flowvla_bench.harness.episode import EpisodeJob, make_env, run_episode
from flowvla_bench.models.flowvla.policy import FlowVLAPolicy

ckpt, suite_name, task = sys.argv[1], sys.argv[2], int(sys.argv[3])
trials = [int(t) for t in sys.argv[4].split(",")]
suite = get_suite(suite_name)


class Traced(FlowVLAPolicy):
    def reset(self, instruction, task_info):
        self.env = task_info["env"]
        scene = self.env.scene
        self.names = [n for n, e in scene.entities.items() if not e.info.fixture]
        self.z0 = {n: scene.body_pos(n)[2] for n in self.names}
        self.rise = dict.fromkeys(self.names, 0.0)
        self.closest = dict.fromkeys(self.names, 9.0)
        self.first_close, self.t = None, 0
        super().reset(instruction, task_info)

    def act(self, obs):
        scene = self.env.scene
        eef = scene.mj_data.site_xpos[scene.robots[0].eef_site_id["right"]]
        for n in self.names:
            self.rise[n] = max(self.rise[n], scene.body_pos(n)[2] - self.z0[n])
            self.closest[n] = min(self.closest[n], float(np.linalg.norm(eef - scene.body_pos(n))))
        chunk = super().act(obs)
        if self.first_close is None and (chunk[:, 6] > 0).any():
            nearest = min(self.names, key=lambda n: np.linalg.norm(eef - scene.body_pos(n)))
            self.first_close = (self.t, np.round(eef, 3).tolist(), nearest)
        self.t += len(chunk)
        return chunk


agent = Traced(checkpoint=ckpt)
env = make_env(suite, task, None, "rgb", checkpoint_render(ckpt), suite.step_limit())
for trial in trials:
    job = EpisodeJob(suite=suite_name, task_index=task, trial=trial, seed=trial, variant=None,
                     max_steps=suite.step_limit())
    out = run_episode(env, agent, suite, job)
    lifted = {n: round(r * 100, 1) for n, r in agent.rise.items() if r > 0.02}
    closest = sorted(agent.closest.items(), key=lambda x: x[1])[:3]
    print(trial, "success" if out.success else "fail", "grasp", out.grasp, "lifted cm:", lifted,
          "closest cm:", {n: round(d * 100, 1) for n, d in closest},
          "first close:", agent.first_close, flush=True)
