"""Shared by the benchmark scripts: machine info, contention, timing, peak RSS, JSON records.

Every script writes ``benchmarks/results/<name>.json``; ``benchmarks/results_md.py``
renders them all into ``benchmarks/RESULTS.md``. The machine is shared, so each record
carries the load average at its start and end, and timings are given both as wall time
and as the process's own CPU time (which contention inflates far less).
"""

from __future__ import annotations

import json
import os
import platform
import resource
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def machine() -> dict[str, Any]:
    import mujoco
    import numpy
    import torch

    from flowvla_bench.provenance import provenance

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "torch": torch.__version__, "mujoco": mujoco.__version__,
            "numpy": numpy.__version__, "mujoco_gl": os.environ.get("MUJOCO_GL"),
            "load_avg_start": list(os.getloadavg()), **provenance(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S")}


def peak_rss_mb(children: bool = False) -> float:
    """Peak resident set size of this process (or of its waited-for children), MiB."""
    who = resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF
    return resource.getrusage(who).ru_maxrss / 1024  # Linux reports KiB


def timed(fn: Callable[[], Any], n: int, warmup: int = 1) -> tuple[float, float]:
    """(wall, cpu) seconds per call over ``n`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    return (time.perf_counter() - wall) / n, (time.process_time() - cpu) / n


def write(name: str, record: dict[str, Any]) -> Path:
    record = {"benchmark": name, **record}
    record.setdefault("machine", {})["load_avg_end"] = list(os.getloadavg())
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def quiet_logs() -> None:
    import logging
    import warnings

    logging.getLogger("robosuite").setLevel(logging.ERROR)
    for name in ("robosuite_logs",):
        logging.getLogger(name).setLevel(logging.ERROR)
    warnings.filterwarnings("ignore")
