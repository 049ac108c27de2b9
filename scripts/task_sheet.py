"""Render suites' tasks at fixed initial state 0 into one labelled contact sheet (PNG).

    python scripts/task_sheet.py --suite libero_spatial --out docs/libero_spatial_tasks.png
    python scripts/task_sheet.py --suite simpler_spoon_on_towel,simpler_carrot_on_plate,\
        simpler_stack_block,simpler_eggplant_in_basket --columns 2 --out docs/simpler_tasks.png
"""

from __future__ import annotations

import argparse
import textwrap

import numpy as np
from PIL import Image, ImageDraw

from flowvla_bench.envs.task_env import TaskSuiteEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="libero_spatial",
                        help="a suite, or several separated by commas")
    parser.add_argument("--size", type=int, default=192)
    parser.add_argument("--columns", type=int, default=5)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    suites = args.suite.split(",")
    tiles = []
    for suite in suites:
        env = TaskSuiteEnv(suite=suite, camera_size=args.size)
        try:
            for task in range(len(env.suite.task_files)):
                obs, info = env.reset(options={"task": task, "init_state": 0})
                tile = Image.new("RGB", (2 * args.size, args.size + 44), "white")
                tile.paste(Image.fromarray(np.concatenate(
                    [obs["agentview_rgb"], obs["eye_in_hand_rgb"]], axis=1)), (0, 44))
                label = env.suite.id_stem if len(suites) > 1 else f"T{task:02d}"
                text = f"{label}: " + info["instruction"]
                ImageDraw.Draw(tile).multiline_text((4, 2), "\n".join(textwrap.wrap(text, 62)),
                                                    fill="black")
                tiles.append(tile)
        finally:
            env.close()
    cols = args.columns
    rows = -(-len(tiles) // cols)
    w, h = tiles[0].size
    sheet = Image.new("RGB", (cols * w, rows * h), "white")
    for i, tile in enumerate(tiles):
        sheet.paste(tile, ((i % cols) * w, (i // cols) * h))
    sheet.save(args.out)


if __name__ == "__main__":
    main()
