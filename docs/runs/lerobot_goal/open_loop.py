"""Open loop on training demos: the LeRobot ACT agent (our wrapper: observation mapping,
lerobot's saved processors, select_action) fed each recorded step of a demo it was trained on,
its actions against the demo's. Checks the pipe apart from closed-loop drift."""
import json
import sys

import h5py
import numpy as np

from flowvla_bench.models.lerobot_policy import LeRobotPolicy

checkpoint, out = sys.argv[1], sys.argv[2]
files = sys.argv[3:]
agent = LeRobotPolicy(checkpoint, threads=2)
rows = []
for path in files:
    with h5py.File(path) as f:
        instruction = f["data"].attrs["language_instruction"]
        demo = f["data/demo_0"]
        obs, actions = demo["obs"], demo["actions"][:]
        agent.reset(instruction)
        pred = []
        for t in range(len(actions)):
            proprio = np.concatenate([obs[k][t] for k in ("ee_pos", "ee_ori", "gripper_states")])
            o = {"agentview_rgb": obs["agentview_rgb"][t], "proprio": proprio,
                 "eye_in_hand_rgb": obs["eye_in_hand_rgb"][t]}
            pred.append(np.asarray(agent.act(o))[0])
        pred = np.asarray(pred)
        err = np.abs(pred - actions).mean(0)
        mean_ref = np.abs(actions - actions.mean(0)).mean(0)  # a constant: the demo's mean
        corr = [float(np.corrcoef(pred[:, d], actions[:, d])[0, 1]) for d in range(7)]
        gripper = float((np.sign(pred[:, 6]) == np.sign(actions[:, 6])).mean())
        rows.append({"file": path.split("/")[-1], "steps": len(actions),
                     "mae": err.round(3).tolist(), "mae_of_demo_mean": mean_ref.round(3).tolist(),
                     "corr": np.round(corr, 2).tolist(), "gripper_sign_agree": gripper})
        print(json.dumps(rows[-1]))
open(out, "w").write("".join(json.dumps(r) + "\n" for r in rows))
