"""Remote-agent overhead: ms per action chunk through ``flowvla-bench serve`` and
``--agent remote`` on loopback, against the same agent called in-process.

    python benchmarks/remote_overhead.py [--checkpoint runs/.../bc/last] [--chunks 50]
        [--image-size 128] [--record]

Cases: ``zero``, an rgb agent that answers zeros at once (what the protocol alone costs:
two frames and the proprio out, a 10-step chunk back), and, with ``--checkpoint``, that BC or
Diffusion Policy checkpoint (the baseline agent). The server is its own process
(``flowvla-bench serve``, as on a GPU machine); the client calls ``act`` on synthetic
observations of the env's shapes, so nothing is simulated. In-process and remote calls
alternate, so a drift of the shared host weighs on both. Per chunk (medians): in-process
wall ms, remote round trip, the server's own time (``server_timing.infer_ms``), the
overhead (remote minus in-process), and their ratio; no thresholds. ``--record`` also
writes ``benchmarks/results/remote_overhead.json``.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


class ZeroAgent:
    """Reads both cameras and answers a 10-step zero chunk: the protocol's cost alone."""

    observation = "rgb"
    cameras = ("agentview", "eye_in_hand")

    def __init__(self, checkpoint=None):
        self.chunk = np.zeros((10, 7))

    def reset(self, instruction, task_info):
        pass

    def act(self, obs):
        return self.chunk


def start_server(agent: str, checkpoint: str | None) -> tuple[subprocess.Popen, int]:
    cmd = [sys.executable, "-m", "flowvla_bench.cli", "serve", "--agent", agent, "--port", "0"]
    if checkpoint:
        cmd += ["--checkpoint", checkpoint]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), str(HERE.parent)]),
           "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    found = re.search(r"ws://[^:]+:(\d+)", line)
    if not found:
        proc.kill()
        raise SystemExit(f"the server did not start: {line!r}")
    return proc, int(found.group(1))


def sample(fn) -> float:
    start = time.perf_counter()
    fn()
    return 1000.0 * (time.perf_counter() - start)


def measure(name: str, local, spec_path: str, checkpoint: str | None, obs: dict,
            chunks: int) -> dict:
    from flowvla_bench.harness.agent import build_agent, load_spec
    from flowvla_bench.harness.remote_client import packb

    proc, port = start_server(spec_path, checkpoint)
    try:
        spec = load_spec("remote")
        spec.settings.update(port=port)
        remote = build_agent(spec)
        task_info = {"suite": "libero_spatial", "task_index": 0, "seed": 0, "trial": 0}
        local.reset(INSTRUCTION, task_info)
        remote.reset(INSTRUCTION, task_info)
        remote.act(obs)  # warm-up: the first request resets the served agent
        local.act(obs)
        payload = len(packb(remote.request(obs)))
        local_ms, remote_ms = [], []
        cpu = time.process_time()
        for _ in range(chunks):
            local_ms.append(sample(lambda: local.act(obs)))
            remote_ms.append(sample(lambda: remote.act(obs)))
        cpu_ms = 1000.0 * (time.process_time() - cpu) / chunks
        remote.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    med = {k: statistics.median(v) for k, v in
           {"in_process_ms": local_ms, "remote_ms": remote_ms,
            "server_ms": remote.server_ms[-chunks:]}.items()}
    row = {"case": name, **med, "overhead_ms": med["remote_ms"] - med["in_process_ms"],
           "ratio": med["remote_ms"] / med["in_process_ms"], "request_bytes": payload,
           "client_cpu_ms_both": cpu_ms, "chunks": chunks}
    print(f"{name:10s} in-process {med['in_process_ms']:8.3f} ms   remote {med['remote_ms']:7.3f}"
          f" ms (server {med['server_ms']:.3f})   overhead {row['overhead_ms']:6.3f} ms   "
          f"ratio {row['ratio']:7.1f}x   request {payload / 1024:.1f} KiB", flush=True)
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="a BC or Diffusion Policy checkpoint (<out>/last)")
    p.add_argument("--chunks", type=int, default=50, help="timed chunks per case")
    p.add_argument("--image-size", type=int, default=128, help="camera frame size (px)")
    p.add_argument("--record", action="store_true",
                   help="write benchmarks/results/remote_overhead.json")
    args = p.parse_args()
    import torch
    from _common import machine, write

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    size = args.image_size
    obs = {"agentview_rgb": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
           "eye_in_hand_rgb": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
           "proprio": rng.normal(size=8)}
    info = machine()
    print(f"loopback, {args.chunks} chunks per case, {size}x{size} frames, load "
          f"{info['load_avg_start'][0]:.1f}, git {info['git_sha']}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "zero.toml"
        spec.write_text('class = "remote_overhead:ZeroAgent"\n'
                        f'[env]\ncamera_size = {size}\n')
        rows.append(measure("zero", ZeroAgent(), str(spec), None, obs, args.chunks))
    if args.checkpoint:
        from flowvla_bench.models.baselines.policy import BaselinePolicy

        local = BaselinePolicy(checkpoint=Path(args.checkpoint))
        spec = "diffusion" if local.cfg.kind == "diffusion" else "bc"
        rows.append(measure(spec, local, spec, args.checkpoint, obs, args.chunks))
    if args.record:
        print(f"wrote {write('remote_overhead', {'machine': info, 'rows': rows})}")


if __name__ == "__main__":
    main()
