"""Give the LiberoSpatial clean + DART FlowVLA records the fields the ablation page pairs on:
they predate the run command recording ``train_mode`` / ``train_step`` / ``train_config``,
so this adds them from each record's own checkpoint (its hash checked), as
``sweeps.evaluate`` does. The 5,000-step pair (full, no CoT) also gets ``sweep =
"ablations"``: only the ablation page counts it, as the full arm's seed 0 in libero.md is
now the 10,000-step run's. Run once from the repo root (a source already moved is skipped):

    python docs/runs/flowvla_fy/tag_ablation_arms.py
"""

import json
from pathlib import Path

from flowvla_bench.experiments.pages import ABLATION_SWEEP
from flowvla_bench.harness.agent import checkpoint_provenance
from flowvla_bench.provenance import checkpoint_hash

RESULTS = "leaderboards/results/"
MOVES = [  # (source, leaderboard file, an ablation arm only)
    ("docs/runs/flowvla_fy/flowvla-dart_libero_spatial_5000steps.jsonl",
     RESULTS + "ablation_flowvla-dart_libero_spatial.jsonl", True),
    (RESULTS + "flowvla-no-cot_libero_spatial.jsonl",
     RESULTS + "ablation_flowvla-no-cot_libero_spatial.jsonl", True),
    (RESULTS + "flowvla-dart_libero_spatial.jsonl", RESULTS + "flowvla-dart_libero_spatial.jsonl",
     False),
]

for source, target, arm_only in MOVES:
    if not Path(source).exists():
        continue
    records = [json.loads(line) for line in Path(source).read_text().splitlines()]
    extras = {}
    for path in sorted({r["checkpoint"] for r in records}):
        ckpt = Path(path)
        if not ckpt.exists():  # an older run (earlier states), deleted: left as it is
            continue
        assert checkpoint_hash(ckpt) == next(r["checkpoint_hash"] for r in records
                                             if r["checkpoint"] == path), ckpt
        meta = json.loads((ckpt / "meta.json").read_text())
        extra = {k: v for k, v in checkpoint_provenance(ckpt).items()
                 if k in ("train_mode", "train_step", "train_config")}
        extra |= {"vq_hash": meta["vq_hash"], "fast_hash": meta["fast_hash"],
                  "stage1_hash": meta.get("init_hash")}
        if arm_only:
            extra["sweep"] = ABLATION_SWEEP
        assert len(extra) == 6 + arm_only, extra
        extras[path] = extra
        print(f"{source} -> {target}: {path} {extra}")
    Path(target).write_text("".join(json.dumps({**r, **extras.get(r["checkpoint"], {})},
                                               sort_keys=True) + "\n" for r in records))
    if source != target:
        Path(source).unlink()
    print(f"{source} -> {target}: {len(records)} records, {extra}")
