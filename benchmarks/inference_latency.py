"""FlowVLA agent latency: ms per action chunk and per generated token, tiny and mini.

    python benchmarks/inference_latency.py [--fast ckpt/fast-libero_spatial]
        [--vq ckpt/vq-mini] [--data data/libero_spatial] [--repeats 10]

Latency does not depend on the weights, so the backbones are random-init checkpoints of
each named size; the VQ and FAST tokenizers are the given ones (random-init VQ mini if
``--vq`` is missing). Every chunk is decoded to exactly ``N`` tokens (``<eoa>`` is masked),
``N`` the mean FAST length of the data's chunks (or ``--tokens``). One chunk = VQ-encode the
128x128 frame + prefill the context after the cached prefix + N decode steps + FAST
decode; per token = (t(N) - t(1)) / (N - 1). Both decoders run side by side: ``lean``
(the default, ``LeanLlama``) and ``hf`` (HF's modules over ``past_key_values``). Times are
medians, as wall time and as this process's CPU time (contention inflates it far less);
the parts (VQ encode, prefill) are timed alone. Each thread count runs in its own process.
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

from flowvla_bench.harness.agent import checkpoint_hash
from flowvla_bench.models.fast import FASTTokenizer
from flowvla_bench.models.flowvla.config import FlowVLAConfig
from flowvla_bench.models.flowvla.model import build_model, n_params, save_checkpoint
from flowvla_bench.models.flowvla.policy import FlowVLAPolicy
from flowvla_bench.models.flowvla.vocab import Vocabulary, fit_text_tokenizer
from flowvla_bench.models.vq import VQTokenizer, get_config
from flowvla_bench.provenance import provenance

INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


def mean_fast_tokens(fast: FASTTokenizer, data: Path) -> float:
    import h5py

    lengths = []
    for path in sorted(data.glob("*.hdf5")):
        with h5py.File(path) as f:
            for name in f["data"]:
                a = f[f"data/{name}/actions"][()]
                chunks = [a[s:s + fast.chunk] for s in range(0, len(a) - fast.chunk + 1, 10)]
                lengths += [len(t) for t in fast.encode(np.stack(chunks))]
    return float(np.mean(lengths))


def timed(fn, repeats: int) -> tuple[float, float]:
    """Median (wall, CPU) ms per call."""
    fn()  # warm-up
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return statistics.median(walls) * 1000, statistics.median(cpus) * 1000


def token_anatomy(lean, pos: int, repeats: int) -> dict:
    """What one lean decode step is made of: its count of top-level torch ops, and the CPU
    time of its matmuls alone (the same one-row products, nothing else), against the step."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        lean.forward([5], pos)
    ops = sum(1 for e in prof.events() if e.cpu_parent is None and e.name.startswith("aten::"))
    x = torch.zeros(1, lean.dim)
    weights = [w for layer in lean.layers for w in (layer[1], layer[2], layer[4])] + [lean.head]
    down = [layer[5] for layer in lean.layers]
    h = torch.zeros(1, lean.ff)

    def matmuls():
        for w in weights:
            x @ w
        for w in down:
            h @ w

    step = timed(lambda: lean.forward([5], pos), repeats * 10)
    mm = timed(matmuls, repeats * 10)
    return {"token_ops": ops, "token_cpu_ms": step[1], "token_matmul_cpu_ms": mm[1]}


def measure(ckpt: str, decoder: str, threads: int, n_tok: int, repeats: int) -> dict:
    """One agent in this (fresh) process: chunk, per-token and per-part times, peak RSS."""
    from _common import peak_rss_mb

    agent = FlowVLAPolicy(checkpoint=Path(ckpt), threads=threads, decoder=decoder)
    cfg, vq = agent.cfg, agent.vq
    frame = np.random.default_rng(0).integers(0, 255, (128, 128, 3), dtype=np.uint8)
    obs = {"agentview_rgb": frame, "eye_in_hand_rgb": frame, "proprio": np.zeros(8)}
    agent.processor = agent.first  # never <eoa>: exactly max_action_tokens tokens
    agent.reset(INSTRUCTION, {})
    for _ in range(cfg.history):  # a full history window, as mid-episode
        agent.max_action_tokens = n_tok
        agent.act(obs)
    past = agent.history[-(cfg.history - 1):] if cfg.history > 1 else []
    context = len(agent.prefix) + sum(map(len, past)) + vq.tokens_per_image + 3
    agent.max_action_tokens = n_tok
    chunk = timed(lambda: agent.act(obs), repeats)
    agent.max_action_tokens = 1
    one = timed(lambda: agent.act(obs), repeats)
    vq_ms = timed(lambda: agent._observation(obs), repeats)
    per_tok = [(c - o) / max(n_tok - 1, 1) for c, o in zip(chunk, one, strict=True)]
    anatomy = token_anatomy(agent.lean, context, repeats) if agent.lean is not None else {}
    return {**anatomy, "decoder": decoder, "threads": threads, "history": cfg.history,
            "context_tokens": context, "tokens": n_tok,
            "ms_per_chunk": chunk[0], "cpu_ms_per_chunk": chunk[1],
            "ms_per_token": per_tok[0], "cpu_ms_per_token": per_tok[1],
            "vq_encode_ms": vq_ms[0], "vq_encode_cpu_ms": vq_ms[1],
            "one_token_chunk_ms": one[0], "one_token_chunk_cpu_ms": one[1],
            "peak_rss_mb": peak_rss_mb()}


def main() -> None:
    from _common import machine, write

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--fast", default="ckpt/fast-libero_spatial")
    p.add_argument("--vq", default="ckpt/vq-mini")
    p.add_argument("--data", default="data/libero_spatial")
    p.add_argument("--tokens", type=int, help="tokens per chunk (default: data mean)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--configs", default="tiny,mini")
    p.add_argument("--threads", default="1")
    p.add_argument("--decoders", default="lean,hf")
    a = p.parse_args()
    info = machine()
    tmp = Path(tempfile.mkdtemp())
    fast_dir, vq_dir = Path(a.fast), Path(a.vq)
    if not vq_dir.exists():
        torch.manual_seed(0)
        vq_dir = tmp / "vq"
        VQTokenizer(get_config("mini")).save(vq_dir)
    fast, vq = FASTTokenizer.load(fast_dir), VQTokenizer.load(vq_dir)
    n_tok = a.tokens or round(mean_fast_tokens(fast, Path(a.data)))
    prov = provenance()
    print(f"FlowVLA inference latency (git {prov['git_sha']}, VQ {vq_dir}, FAST {fast_dir}, "
          f"{n_tok} tokens per chunk, median of {a.repeats}, load "
          f"{info['load_avg_start'][0]:.1f})\n")
    print("| config | params | decoder | history | context tokens | threads | ms / chunk "
          "(wall) | ms / chunk (CPU) | ms / token (CPU) | VQ encode (CPU) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    vocab = Vocabulary(fit_text_tokenizer([INSTRUCTION]), vq.codebook_size, fast.vocab_size)
    rows = []
    ctx = multiprocessing.get_context("spawn")
    for name in a.configs.split(","):
        cfg = FlowVLAConfig.named(name)
        model = build_model(cfg, vocab.size)
        ckpt = tmp / name
        save_checkpoint(ckpt, model, cfg, vocab, 2, 0, {
            "vq": str(vq_dir.resolve()), "fast": str(fast_dir.resolve()),
            "vq_hash": checkpoint_hash(vq_dir), "fast_hash": checkpoint_hash(fast_dir),
            "proprio_q01": [0.0] * 8, "proprio_q99": [1.0] * 8})
        for threads in (int(t) for t in a.threads.split(",")):
            for decoder in a.decoders.split(","):
                with ProcessPoolExecutor(1, mp_context=ctx) as pool:
                    r = pool.submit(measure, str(ckpt), decoder, threads, n_tok,
                                    a.repeats).result()
                r.update(config=name, params_m=n_params(model) / 1e6)
                rows.append(r)
                print(f"| {name} | {r['params_m']:.2f}M | {decoder} | {r['history']} | "
                      f"{r['context_tokens']} | {threads} | {r['ms_per_chunk']:.1f} | "
                      f"{r['cpu_ms_per_chunk']:.1f} | {r['cpu_ms_per_token']:.2f} | "
                      f"{r['vq_encode_cpu_ms']:.1f} |")
    lean_mini = [r for r in rows if r["config"] == "mini" and r["decoder"] == "lean"
                 and r["threads"] == 1]
    record = {"machine": info, "tokens_per_chunk": n_tok, "repeats": a.repeats,
              "vq": str(vq_dir), "fast": str(fast_dir), "rows": rows}
    if lean_mini:
        record["target"] = {"what": "mini, 1 core, ms per chunk <= 15",
                            "ms": lean_mini[0]["ms_per_chunk"],
                            "cpu_ms": lean_mini[0]["cpu_ms_per_chunk"], "goal": 15.0}
    print(f"\nwrote {write('inference_latency', record)}")


if __name__ == "__main__":
    main()
