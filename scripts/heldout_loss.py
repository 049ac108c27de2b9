"""Teacher-forced held-out action cross-entropy of FlowVLA stage-2 checkpoints, per task.

Each checkpoint is read with the demos, tokenizers, ``--holdout-every`` and phases it was
trained with (its ``meta.json``), so the held-out demos are exactly the ones its training
never saw. The loss is the trainer's own ``validation_loss`` (up to 256 samples spread over
the task's held-out samples). Put beside the per-task success, it separates open-loop error
(high CE) from closed-loop failure (low CE, low success).

    python scripts/heldout_loss.py runs/a/stage2/last runs/b/stage2/last [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from flowvla_bench.harness.tables import markdown_table
from flowvla_bench.models.flowvla import dataset as D
from flowvla_bench.models.flowvla.model import load_checkpoint, load_tokenizer
from flowvla_bench.models.flowvla.train import validation_loss
from flowvla_bench.provenance import checkpoint_hash, provenance


def heldout_loss(checkpoint: Path) -> dict[str, float]:
    """Held-out action CE per task instruction, and ``"all"`` over every task's samples."""
    model, cfg, vocab, data = load_checkpoint(checkpoint)
    meta = data["meta"]
    every = int(meta["args"].get("holdout_every", "0"))
    if meta["stage"] != 2 or not every:
        raise SystemExit(f"{checkpoint}: a stage-2 checkpoint trained with --holdout-every "
                         "is needed (its held-out demos are the only unseen ones)")
    vq, fast = load_tokenizer(checkpoint, meta, "vq"), load_tokenizer(checkpoint, meta, "fast")
    key = checkpoint_hash(Path(meta["vq"])) + checkpoint_hash(Path(meta["fast"]))
    prange = (np.asarray(meta["proprio_q01"]), np.asarray(meta["proprio_q99"]))
    by_task = defaultdict(list)
    for f in map(Path, meta["data"]):
        for e in D.load_episodes([f], vq, fast, cfg.camera, cfg.wrist, tokenizer_key=key,
                                 holdout_every=every, split="val", phases=cfg.phases):
            by_task[e.instruction].append(e)
    out = {task: validation_loss(model, D.build_samples(eps, vocab, cfg, 2, prange), cfg,
                                 vocab, "cpu")["loss_action"] for task, eps in by_task.items()}
    every_task = [e for eps in by_task.values() for e in eps]
    out["all"] = validation_loss(model, D.build_samples(every_task, vocab, cfg, 2, prange),
                                 cfg, vocab, "cpu")["loss_action"]
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoints", nargs="+", type=Path, help="stage-2 checkpoint directories")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", help="write the results here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    results = {str(c): heldout_loss(c) for c in args.checkpoints}
    tasks = sorted({t for r in results.values() for t in r if t != "all"}) + ["all"]
    print(markdown_table(["task", *results],
                         [[t, *(f"{r[t]:.3f}" if t in r else "—" for r in results.values())]
                          for t in tasks]))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
        Path(args.json).write_text(json.dumps({"command": command, "results": results,
                                               **provenance()}, indent=2))


if __name__ == "__main__":
    main()
