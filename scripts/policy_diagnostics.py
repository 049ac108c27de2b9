"""Open-loop diagnostics of trained policies on held-out demos, beside their closed-loop success.

Two measurements, each printed as a table and written to ``--json``:

1. **Action error** (any agent spec): the agent acts on every keyframe observation of every
   held-out demo, in order (its own history, as in an episode), and the first ``k`` steps of
   its chunk are compared with the expert's next ``k`` actions: mean absolute error of the
   translation, rotation and gripper dimensions, over all demos and per task.
   ``--first-keyframes 1`` compares the first chunk alone, where every task starts from the
   same home pose and only the scene and the instruction tell the tasks apart.
2. **Instruction sensitivity** (FlowVLA checkpoints): the teacher-forced stage-2 action
   cross-entropy with the demo's own instruction, with another task's (task ``i + 3``) and
   with none. A policy that reads the instruction loses much more from the wrong one.

    python scripts/policy_diagnostics.py --data data/heldout/libero_spatial \\
        --agent flowvla=runs/.../stage2-2500/last --agent bc=runs/baselines/.../last
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import h5py
import numpy as np
import torch
from tqdm import tqdm

from flowvla_bench.data.layout import demo_files, demo_names, read
from flowvla_bench.harness.agent import build_agent, checkpoint_hash, load_spec
from flowvla_bench.harness.tables import markdown_table
from flowvla_bench.models.flowvla import dataset as D
from flowvla_bench.models.flowvla.model import load_checkpoint, load_tokenizer, sequence_loss
from flowvla_bench.models.proprio import PROPRIO_KEYS
from flowvla_bench.provenance import provenance


def action_error(agent, files: list[Path], chunk: int, first: int | None = None) -> dict:
    """Mean |a - a_expert| per action dimension, over all keyframes (the first ``first`` of
    each demo, if given) and per task."""
    per_task = {}
    for path in tqdm(files, desc="action error", leave=False):
        with h5py.File(path, "r") as f:
            instruction = str(f["data"].attrs["language_instruction"])
            errors = []
            for name in demo_names(f):
                base = f"data/{name}"
                actions, kf = read(f, f"{base}/actions"), read(f, f"{base}/obs/keyframe_index")
                proprio = np.concatenate([read(f, f"{base}/obs/{k}") for k in PROPRIO_KEYS], 1)
                rows = None if first is None else slice(0, first)  # frames of kf[:first]
                views = {k: read(f, f"{base}/obs/{k}", rows) for k in ("agentview_rgb",
                                                                       "eye_in_hand_rgb")}
                agent.reset(instruction, {"seed": 0, "task_index": 0})
                for t, start in enumerate(kf[:first]):
                    if start + chunk > len(actions):
                        break
                    obs = {k: v[t] for k, v in views.items()} | {"proprio": proprio[start]}
                    predicted = np.asarray(agent.act(obs))[:chunk]
                    n = len(predicted)
                    errors.append(np.abs(predicted - actions[start:start + n]).mean(0))
        per_task[path.name.removesuffix("_demo.hdf5")] = np.mean(errors, 0)
    overall = np.mean(list(per_task.values()), 0)

    def parts(e: np.ndarray) -> dict[str, float]:
        return {"translation": float(e[:3].mean()), "rotation": float(e[3:6].mean()),
                "gripper": float(e[6])}
    return {**parts(overall), "per_task": {k: parts(v) for k, v in per_task.items()}}


@torch.no_grad()
def instruction_sensitivity(checkpoint: Path, files: list[Path], limit: int = 200) -> dict:
    """Teacher-forced action CE per task with the right, another task's and no instruction."""
    model, cfg, vocab, data = load_checkpoint(checkpoint)
    meta = data["meta"]
    model.eval()
    vq, fast = load_tokenizer(checkpoint, meta, "vq"), load_tokenizer(checkpoint, meta, "fast")
    key = checkpoint_hash(Path(meta["vq"])) + checkpoint_hash(Path(meta["fast"]))
    prange = (np.asarray(meta["proprio_q01"]), np.asarray(meta["proprio_q99"]))
    tasks = [D.load_episodes([f], vq, fast, cfg.camera, cfg.wrist, tokenizer_key=key)
             for f in files]
    out = {}
    for i, episodes in enumerate(tqdm(tasks, desc="instruction CE", leave=False)):
        own = episodes[0].instruction
        other = tasks[(i + 3) % len(tasks)][0].instruction
        row = {}
        for label, text in (("own", own), ("other", other), ("none", "")):
            probe = [D.Episode(text, e.frames, e.flows, e.wrist, e.proprio, e.actions)
                     for e in episodes]
            samples = D.build_samples(probe, vocab, cfg, 2, prange)[:limit]
            total = count = 0.0
            for j in range(0, len(samples), 16):
                batch = D.collate(samples[j:j + 16], vocab.pad)
                logits = model(input_ids=batch["ids"],
                               attention_mask=batch["attention_mask"]).logits
                _, per_kind = sequence_loss(logits, batch["ids"], batch["weights"],
                                            batch["kinds"])
                total, count = total + per_kind["action"][0], count + per_kind["action"][1]
            row[label] = total / count
        out[files[i].name.removesuffix("_demo.hdf5")] = row
    mean = {k: float(np.mean([r[k] for r in out.values()])) for k in ("own", "other", "none")}
    return {**mean, "per_task": out}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="held-out HDF5 folder (with flow)")
    p.add_argument("--agent", action="append", required=True, metavar="NAME=CHECKPOINT",
                   help="an agent spec and its checkpoint (repeatable)")
    p.add_argument("--chunk", type=int, default=10, help="steps compared per keyframe")
    p.add_argument("--first-keyframes", type=int, default=None, metavar="N",
                   help="compare only each demo's first N keyframes (default: all)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)
    if args.first_keyframes is not None and args.first_keyframes < 1:
        p.error(f"--first-keyframes must be >= 1 (or left out for all), got {args.first_keyframes}")
    torch.set_num_threads(args.threads)
    files = demo_files(args.data)
    results = []
    for item in args.agent:
        if "=" not in item:
            p.error(f"--agent {item!r}: expected NAME=CHECKPOINT, e.g. flowvla=runs/x/last")
        name, checkpoint = item.split("=", 1)
        spec = load_spec(name, checkpoint=checkpoint)
        row = {"agent": name, "checkpoint": checkpoint, "checkpoint_hash": spec.checkpoint_hash(),
               "action_error": action_error(build_agent(spec), files, args.chunk,
                                            args.first_keyframes)}
        if spec.cls.endswith(":FlowVLAPolicy"):
            row["instruction_ce"] = instruction_sensitivity(Path(checkpoint), files)
        results.append(row)
    print(markdown_table(
        ["agent", "translation L1", "rotation L1", "gripper L1", "action CE own / other / none"],
        [[r["agent"], *(f"{r['action_error'][k]:.3f}" for k in ("translation", "rotation",
                                                                 "gripper")),
          " / ".join(f"{r['instruction_ce'][k]:.3f}" for k in ("own", "other", "none"))
          if "instruction_ce" in r else "—"] for r in results]))
    for r in results:
        print(f"\n{r['agent']} per task\n" + markdown_table(
            ["task", "translation L1", "rotation L1", "gripper L1"],
            [[task, *(f"{e[k]:.3f}" for k in ("translation", "rotation", "gripper"))]
             for task, e in r["action_error"]["per_task"].items()]))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
        Path(args.json).write_text(json.dumps({"command": command, "data": args.data,
                                               "chunk": args.chunk,
                                               "first_keyframes": args.first_keyframes,
                                               "results": results, **provenance()}, indent=2))


if __name__ == "__main__":
    main()
