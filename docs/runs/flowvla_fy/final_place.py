"""FlowVLA closed loop on given (task, state) pairs of LiberoSpatial: where the bowl ends
relative to the plate (xy distance and height, cm) and the finger joints (mm).

    MUJOCO_GL=egl python docs/runs/flowvla_fy/final_place.py CHECKPOINT '[[0, 6], [3, 0]]'
"""

import json
import sys

import numpy as np

from flowvla_bench.envs.suites import get_suite
from flowvla_bench.harness.agent import checkpoint_render
from flowvla_bench.harness.episode import EpisodeJob, make_env, run_episode
from flowvla_bench.models.flowvla.policy import FlowVLAPolicy

ckpt, pairs = sys.argv[1], json.loads(sys.argv[2])
suite = get_suite("libero_spatial")
agent = FlowVLAPolicy(checkpoint=ckpt)
for task, state in pairs:
    env = make_env(suite, task, None, "rgb", checkpoint_render(ckpt), suite.step_limit())
    job = EpisodeJob(suite="libero_spatial", task_index=task, trial=state, seed=state,
                     variant=None, max_steps=suite.step_limit())
    out = run_episode(env, agent, suite, job)
    scene = env.unwrapped.scene
    bowl = scene.mj_data.body("akita_black_bowl_1_root").xpos
    plate = scene.mj_data.body("plate_1_root").xpos
    fingers = scene.mj_data.qpos[scene.robots[0]._ref_gripper_joint_pos_indexes["right"]]
    print(json.dumps({"task": task, "state": state, "success": out.success, "grasp": out.grasp,
                      "dxy_cm": round(100 * float(np.linalg.norm(bowl[:2] - plate[:2])), 1),
                      "dz_cm": round(100 * float(bowl[2] - plate[2]), 1),
                      "fingers_mm": [round(1000 * float(f), 1) for f in fingers]}), flush=True)
    env.close()
