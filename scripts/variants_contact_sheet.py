"""Contact sheet of every domain-shift variant level on one task's agentview.

    python scripts/variants_contact_sheet.py --suite libero_spatial --task 0 \
        --out docs/variants_contact_sheet.png
"""

from __future__ import annotations

import argparse

import numpy as np
from PIL import Image, ImageDraw

import flowvla_bench  # noqa: F401  (selects the GL backend)
from flowvla_bench.envs.task_env import TaskSuiteEnv
from flowvla_bench.envs.variants import FACTORS

LABEL_H = 18


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--suite", default="libero_spatial")
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--init-state", type=int, default=0)
    parser.add_argument("--size", type=int, default=192)
    parser.add_argument("--cols", type=int, default=5)
    parser.add_argument("--out", default="docs/variants_contact_sheet.png")
    args = parser.parse_args()

    variants = [""] + [f"{f}={lv}" for f, levels in FACTORS.items() for lv in levels]
    env = TaskSuiteEnv(suite=args.suite, task=args.task, camera_size=args.size)
    frames = []
    try:
        for v in variants:
            obs, info = env.reset(options={"init_state": args.init_state, "variant": v})
            frames.append((v or "base", obs["agentview_rgb"]))
    finally:
        env.close()
    rows = -(-len(frames) // args.cols)
    title_h, cell_h = 22, args.size + LABEL_H
    sheet = Image.new("RGB", (args.cols * args.size, title_h + rows * cell_h), "white")
    draw = ImageDraw.Draw(sheet)
    draw.text((4, 4), f"{args.suite} T{args.task:02d}, init state {args.init_state}: "
              f"{info['instruction']}", fill="black")
    for i, (label, image) in enumerate(frames):
        x, y = (i % args.cols) * args.size, title_h + (i // args.cols) * cell_h
        draw.text((x + 4, y + 3), label, fill="black")
        sheet.paste(Image.fromarray(np.asarray(image)), (x, y + LABEL_H))
    sheet.save(args.out)


if __name__ == "__main__":
    main()
