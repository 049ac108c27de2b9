"""Look at a demo: keyframes of both cameras and their flow maps side by side, with the
instruction on top, as a contact sheet (PNG) or a video (MP4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flowvla_bench.data.flowmap import FlowMapConfig, flow_to_rgb
from flowvla_bench.data.layout import (
    IMAGE_OBS,
    KEYFRAME_INDEX,
    DatasetError,
    dataset_attrs,
    demo_names,
    open_dataset,
    read,
)

SCALE = 2  # pixels are doubled so 128x128 frames are readable


def _text(canvas: np.ndarray, text: str, y: int, size: float = 0.45) -> None:
    import cv2

    cv2.putText(canvas, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, size, (255, 255, 255), 1,
                cv2.LINE_AA)


def demo_rows(path: str | Path, demo: int, display_sigma: float | None = None):
    """(instruction, column titles, rows): one row of tiles per keyframe."""
    with open_dataset(path) as f:
        names = demo_names(f)
        name = f"demo_{demo}"
        if name not in names:
            raise DatasetError(f"{path}: no demo {demo}; it has demo_0..demo_{len(names) - 1}")
        instruction = dataset_attrs(f).get("language_instruction", "")
        kf = read(f, f"data/{name}/obs/{KEYFRAME_INDEX}")
        images = {cam: read(f, f"data/{name}/obs/{key}") for key, cam in IMAGE_OBS.items()}
        has_flow = f"data/{name}/flow/pair_index" in f
        pairs = read(f, f"data/{name}/flow/pair_index") if has_flow else np.zeros((0, 2), int)
        flows = {}
        if has_flow:
            for cam in IMAGE_OBS.values():
                if display_sigma is None:
                    flows[cam] = read(f, f"data/{name}/flow_rgb/{cam}")
                else:
                    flow = read(f, f"data/{name}/flow/{cam}").astype(np.float32)
                    flows[cam] = flow_to_rgb(flow, FlowMapConfig(sigma=display_sigma))
    source = {int(a): i for i, (a, _) in enumerate(pairs)}
    titles = [*(c for c in IMAGE_OBS.values())]
    sig = "stored" if display_sigma is None else f"sigma={display_sigma}"
    titles += [f"flow {c} ({sig})" for c in flows]
    rows = []
    for i, step in enumerate(kf):
        if len(kf) > 40 and has_flow and int(step) not in source:
            continue  # all-frames datasets: show the flow keyframes only
        tiles = [images[c][i] for c in IMAGE_OBS.values()]
        for c in flows:
            j = source.get(int(step))
            tiles.append(flows[c][j] if j is not None else np.zeros_like(tiles[0]))
        rows.append((int(step), tiles))
    return instruction, titles, rows


def render_row(step: int, tiles: list[np.ndarray]) -> np.ndarray:
    big = [np.kron(t, np.ones((SCALE, SCALE, 1), dtype=np.uint8)) for t in tiles]
    row = np.concatenate([np.pad(t, ((0, 0), (0, 4), (0, 0))) for t in big], axis=1)
    _text(row, f"t={step}", 16)
    return row


def header(width: int, lines: list[str]) -> np.ndarray:
    bar = np.zeros((22 * len(lines) + 6, width, 3), dtype=np.uint8)
    for i, line in enumerate(lines):
        _text(bar, line, 18 + 22 * i)
    return bar


def show(path: str | Path, demo: int, out: str | Path, display_sigma: float | None = None,
         fps: int = 4) -> Path:
    import imageio.v2 as imageio

    out = Path(out)
    instruction, titles, rows = demo_rows(path, demo, display_sigma)
    if not rows:
        raise DatasetError(f"{path}: demo {demo} stores no images")
    frames = [render_row(step, tiles) for step, tiles in rows]
    width = frames[0].shape[1]
    top = header(width, [f"{Path(path).name}  demo {demo}", instruction,
                         " | ".join(titles)])
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".png":
        imageio.imwrite(out, np.concatenate([top, *frames], axis=0))
    elif out.suffix.lower() in (".mp4", ".gif"):
        imageio.mimwrite(out, [np.concatenate([top, fr], axis=0) for fr in frames], fps=fps)
    else:
        raise ValueError(f"--out must end in .png, .mp4 or .gif, got {out.name}")
    return out
