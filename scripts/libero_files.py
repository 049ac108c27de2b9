"""Which of LIBERO's own suite BDDL files build, rest and step here (``FlowVLA/FromBDDL-v0``).

Each file is built with ``--states`` fixed initial states (generated, checked at rest and
cached as on first use), reset to each state and stepped ``--steps`` no-op steps (the
expert's success per file belongs to the harness's one episode loop, not here). One JSON
record per file goes to ``--out`` (resumable: files already recorded are skipped), and a
table per suite is printed. LIBERO's files: ``pip download --no-deps --no-binary :all:
libero==0.1.1`` and unpack it; its ``libero/libero/bddl_files`` is ``--root``.

    python scripts/libero_files.py --root /tmp/libero_dl/libero-0.1.1/libero/libero/bddl_files \
        --states 50 --out docs/runs/libero_files/build.jsonl

``--expert`` adds the scripted expert's success per file, read from the records of
``flowvla-bench run --agent scripted --suite <root>/<suite> --trials 10`` (the
``scripted_bddl-*.jsonl`` files), as a per-file Markdown table; a file with no records says
"not run".
"""

from __future__ import annotations

import argparse
import glob
import json
import time
from pathlib import Path

from tqdm import tqdm

from flowvla_bench.cli import exit_on_bad_input
from flowvla_bench.envs.suites import NOOP_ACTION, folder_and_states
from flowvla_bench.provenance import provenance

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")


def check_file(path: Path, states: int, steps: int) -> dict:
    """Build, reset and step one file."""
    import gymnasium as gym

    import flowvla_bench  # noqa: F401  (env registration)

    start = time.perf_counter()
    out = {"suite": path.parent.name, "file": path.name, "states": states, "built": False,
           "error": None}
    try:
        env = gym.make("FlowVLA/FromBDDL-v0", bddl_file=str(path), init_states=states,
                       obs_mode="proprio")
    except Exception as exc:  # the point is to record why a file does not build
        out["error"] = f"{type(exc).__name__}: {exc}"
        return out | {"wall_s": time.perf_counter() - start}
    try:
        for state in range(states):
            env.reset(options={"init_state": state})
            for _ in range(steps):
                env.step(NOOP_ACTION)
        out["built"] = True
    except Exception as exc:
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        env.close()
    return out | {"wall_s": time.perf_counter() - start}


def expert_by_file(patterns: list[str]) -> dict[tuple[str, str], list[dict]]:
    """Episode records of folder suites, by (suite folder, file stem); an episode recorded in
    two files (the same trial) counts once."""
    by_file: dict[tuple[str, str], dict[int, dict]] = {}
    for pattern in patterns:
        if not glob.glob(pattern):
            raise ValueError(f"--expert {pattern!r}: no files match (the scripted agent's run "
                             f"records, e.g. docs/runs/libero_files/scripted_bddl-*.jsonl)")
    for f in sorted({f for pattern in patterns for f in glob.glob(pattern)}):
        for r in map(json.loads, Path(f).read_text().splitlines()):
            if r.get("kind") == "episode" and r["suite"].startswith("bddl:"):
                folder = Path(folder_and_states(r["suite"])[0]).name
                by_file.setdefault((folder, r["task"]), {})[r["trial"]] = r
    return {key: list(trials.values()) for key, trials in by_file.items()}


def per_file_table(built: dict, expert: dict) -> str:
    """suite | file | builds | expert success | grasp, one row per file."""
    lines = ["| suite | file | builds | expert success | grasp |", "|---|---|---|---|---|"]
    for (suite, file), record in sorted(built.items(), key=lambda kv: (SUITES.index(kv[0][0]),
                                                                       kv[0][1])):
        episodes = expert.get((suite, Path(file).stem), [])
        ok = sum(r["success"] for r in episodes)
        grasp = sum(r["grasp"] for r in episodes)
        cells = [f"{ok}/{len(episodes)}", f"{grasp}/{len(episodes)}"] if episodes else [
            "not run", "not run"]
        lines.append(f"| {suite} | {Path(file).stem} | {'yes' if record['built'] else 'no'} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, help="LIBERO's bddl_files folder")
    p.add_argument("--out", required=True, help="JSONL records, one per file (resumable)")
    p.add_argument("--states", type=int, default=2, help="fixed initial states per file")
    p.add_argument("--steps", type=int, default=10, help="no-op steps after each reset")
    p.add_argument("--expert", nargs="*", default=[],
                   help="the scripted agent's run records on these folders (globs)")
    args = p.parse_args(argv)
    expert = expert_by_file(args.expert)  # bad patterns fail before any file is built
    root = Path(args.root)
    files = [f for s in SUITES for f in sorted((root / s).glob("*.bddl"))]
    if not files:
        raise ValueError(f"no BDDL files under {root}/{{{','.join(SUITES)}}}")
    out = Path(args.out)
    done = {}
    if out.exists():
        done = {(r["suite"], r["file"]): r for r in map(json.loads, out.read_text().splitlines())}
    out.parent.mkdir(parents=True, exist_ok=True)
    prov = provenance()
    with out.open("a") as sink:
        for f in tqdm([f for f in files if (f.parent.name, f.name) not in done], desc="files"):
            record = check_file(f, args.states, args.steps) | prov
            sink.write(json.dumps(record) + "\n")
            sink.flush()
            done[(record["suite"], record["file"])] = record
    print("| suite | build and step | failures |\n|---|---|---|")
    for suite in SUITES:
        rows = [r for (s, _), r in done.items() if s == suite]
        built = [r for r in rows if r["built"]]
        errors = "; ".join(f"{r['file']}: {r['error'][:120]}" for r in rows if not r["built"])
        print(f"| {suite} | {len(built)}/{len(rows)} | {errors or '-'} |")
    if args.expert:
        print("\n" + per_file_table(done, expert))


if __name__ == "__main__":
    exit_on_bad_input(main)
