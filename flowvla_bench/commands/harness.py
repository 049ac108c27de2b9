"""CLI commands of the harness: ``run`` (and ``expert``, its scripted-agent form), ``serve``,
``table``, ``compare``, ``agents`` and ``leaderboard``."""

from __future__ import annotations

import argparse
import glob
import os
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from flowvla_bench.envs.protocols import protocols_variants
from flowvla_bench.harness.runner import RunConfig


def _variants(args) -> list[str | None]:
    """``--variant`` as given, or a protocol's variants (``envs/protocols.py``); None is the
    default scene."""
    if args.variant and args.config.protocol:
        raise ValueError("give --variant or --protocol, not both")
    if args.variant:
        return list(args.variant)
    if args.config.protocol:
        return protocols_variants([args.config.protocol])
    return [None]


def command_line() -> str:
    return "flowvla-bench " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def cmd_run(args) -> None:
    from flowvla_bench.envs.suites import folder_suite, get_suite
    from flowvla_bench.harness.agent import load_spec

    suite = get_suite(args.config.suite)
    if suite.files and "@" not in args.config.suite:  # a BDDL folder: make only the states
        # the trials use (state i is the same whatever the count)
        cfg = args.config
        suite = folder_suite(Path(suite.files[0]).parent,
                             max(1, (cfg.trials - 1) * cfg.trial_stride + 1))
    spec = load_spec(args.agent, checkpoint=args.checkpoint, train_seed=args.train_seed)
    evaluate(replace(args.config, spec=with_settings(spec, args.set), suite=suite.name,
                     tasks=suite.task_list(args.tasks), variants=_variants(args)))


def cmd_expert(args) -> None:
    """``expert``: ``run --agent scripted``, over every fixed initial state by default."""
    from flowvla_bench.envs.suites import get_suite
    from flowvla_bench.harness.agent import load_spec

    suite = get_suite(args.suite)
    trials = suite.init_states_per_task if args.trials is None else args.trials
    evaluate(RunConfig(spec=load_spec("scripted"), suite=suite.name,
                       tasks=suite.task_list(args.tasks), trials=trials, workers=args.workers,
                       out=Path(args.out)))


def evaluate(cfg: RunConfig) -> None:
    """Checks the counts of ``cfg``, runs it, and prints its success tables."""
    from flowvla_bench.envs.suites import get_suite
    from flowvla_bench.harness.runner import run, trial_states
    from flowvla_bench.harness.tables import success_table, to_markdown

    trial_states(cfg.trials, cfg.trial_stride, get_suite(cfg.suite).init_states_per_task,
                 cfg.suite)
    if cfg.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {cfg.workers}")
    if cfg.max_steps is not None and cfg.max_steps < 1:
        raise ValueError(f"--max-steps must be >= 1, got {cfg.max_steps}")
    cfg = replace(cfg, command=cfg.command or command_line())
    records = run(cfg)
    print(f"\n{len(records)} episodes in {cfg.out_file}\n")
    for by in (["agent", "suite"], ["agent", "suite", "task"]):
        cells, _ = success_table(records, by=by)
        print(to_markdown(cells, by) + "\n")


def with_settings(spec, pairs: list[str] | None):
    """``spec`` with ``--set KEY=VALUE`` applied to its ``[settings]``; a value is read as
    TOML (``8000`` an int, ``true`` a bool, ``2.5`` a float), else kept as text."""
    import dataclasses
    import tomllib

    settings = dict(spec.settings)
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE, e.g. --set port=8000")
        try:
            settings[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            settings[key.strip()] = value
    return dataclasses.replace(spec, settings=settings)


def cmd_serve(args) -> None:
    from flowvla_bench.harness.agent import load_spec
    from flowvla_bench.harness.remote_server import PolicyServer

    spec = with_settings(load_spec(args.agent, checkpoint=args.checkpoint), args.set)
    server = PolicyServer(spec, host=args.host, port=args.port, max_clients=args.max_clients,
                          image_size=args.image_size, orientation=args.orientation)
    client_host = "HOST" if args.host in ("0.0.0.0", "::", "") else args.host  # (every interface)
    print(f"serving {spec.name} ({server.kind} observations) on ws://{args.host}:{server.port}"
          f"; evaluate with: flowvla-bench run --agent remote --set host={client_host} "
          f"--set port={server.port} --suite ...  (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()


def cmd_table(args) -> None:
    from flowvla_bench.harness.results import episode_key, load_records
    from flowvla_bench.harness.tables import (
        display_frame,
        robustness_markdown,
        robustness_table,
        success_table,
        to_csv_frame,
        to_markdown,
    )

    paths = sorted({p for pattern in args.files for p in (glob.glob(pattern) or [pattern])})
    missing = [p for p in paths if not os.path.isfile(p)]
    if missing:
        raise ValueError(f"no such results file(s): {', '.join(missing)}")
    by = ["agent", "suite"] + [c.strip() for c in (args.by or "").split(",") if c.strip()]
    records = load_records(paths)
    keys = [episode_key(r) for r in records if r.get("kind", "episode") == "episode"]
    if len(set(keys)) < len(keys):
        print(f"warning: {len(keys) - len(set(keys))} episodes appear more than once in "
              "these files; each copy is counted", file=sys.stderr)
    cells, per_seed = success_table(records, by=by, min_episodes=args.min_episodes)
    robust = robustness_table(records)  # empty unless the robustness protocol's variants ran
    extra = "\n\n" + robustness_markdown(robust) if robust else ""
    if args.csv:
        to_csv_frame(cells, per_seed, by).to_csv(args.csv, index=False)
    if args.markdown:
        Path(args.markdown).write_text(to_markdown(cells, by, args.min_episodes) + extra + "\n")
    if args.format == "markdown":
        print(to_markdown(cells, by, args.min_episodes) + extra)
    elif args.format == "csv":  # stdout stays one CSV table
        print(to_csv_frame(cells, per_seed, by).to_csv(index=False), end="")
    else:
        print(display_frame(cells, by).to_string(index=False) + extra)


def cmd_agents(args) -> None:
    import tomllib

    from flowvla_bench.harness.agent import agents_dir, available_agents

    print(f"agents in {agents_dir()} (or pass --agent path/to/spec.toml):")
    for name in available_agents():
        data = tomllib.loads((agents_dir() / f"{name}.toml").read_text())
        print(f"  {name:14s} {data.get('description', data.get('class', ''))}")


def cmd_leaderboard(args) -> None:
    from flowvla_bench.experiments.pages import PAPER_PAGES
    from flowvla_bench.harness.leaderboard import build, check

    root = Path(args.root)
    if args.action == "build":
        for path in build(root, (PAPER_PAGES,)):
            print(f"wrote {path}")
    else:
        problems = check(root, (PAPER_PAGES,))
        if problems:
            print("leaderboard check failed:\n  " + "\n  ".join(problems), file=sys.stderr)
            raise SystemExit(1)
        print(f"leaderboard check passed ({root})")


def cmd_compare(args) -> None:
    from flowvla_bench.harness.results import load_records
    from flowvla_bench.harness.tables import paired_markdown, paired_table

    sides = []
    for pattern in (args.a, args.b):
        paths = sorted(glob.glob(pattern) or [pattern])
        missing = [p for p in paths if not os.path.isfile(p)]
        if missing:
            raise ValueError(f"no such results file(s): {', '.join(missing)}")
        sides.append(load_records(paths))
    by = ["suite"] + [c.strip() for c in (args.by or "").split(",") if c.strip()]
    names = (args.names or "A,B").split(",")
    if len(names) != 2:
        raise ValueError(f"--names takes two comma-separated names, got {args.names!r}")
    print(paired_markdown(paired_table(*sides, by=by), by, (names[0], names[1])))


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="evaluate an agent on a suite (parallel, resumable)")
    p.add_config(RunConfig, "config")
    p.add_argument("--agent", required=True, help="agent name (agents/<name>.toml) or a spec path")
    p.add_argument("--tasks", help="comma-separated task indices or names (default: all)")
    p.add_argument("--variant", action="append",
                   help="a domain-shift variant, e.g. lighting=darker (repeatable)")
    p.add_argument("--checkpoint", help="override the spec's checkpoint")
    p.add_argument("--train-seed", type=int, help="override the spec's training seed")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one of the spec's [settings], e.g. --set port=8000 (repeatable)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("expert", help="the scripted experts over a suite's fixed initial "
                       "states: run --agent scripted, every state by default")
    p.add_argument("--suite", required=True)
    p.add_argument("--tasks", help="comma-separated task indices or names (default: all)")
    p.add_argument("--trials", type=int,
                   help="init states per task (default and max: the suite's, 50 or 24)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--out", default="results",
                   help="a folder (records go to scripted_<suite>.jsonl) or a .jsonl file")
    p.set_defaults(func=cmd_expert)

    p = sub.add_parser("serve", help="serve an agent over openpi's websocket policy protocol "
                                     "(clients: --agent remote, openpi_client)")
    p.add_argument("--agent", required=True, help="agent name (agents/<name>.toml) or a spec path")
    p.add_argument("--checkpoint", help="override the spec's checkpoint")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one of the spec's [settings] (repeatable)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (0.0.0.0: every interface; the protocol has no "
                        "authentication, so only on a trusted network)")
    p.add_argument("--port", type=int, default=8000, help="0: any free port")
    p.add_argument("--max-clients", type=int, default=4,
                   help="connections served at once, each with an agent of its own")
    p.add_argument("--image-size", type=int,
                   help="resize received images to this (default: the spec's [env] "
                        "camera_size, else 128)")
    p.add_argument("--orientation", default="upright",
                   choices=("upright", "fliplr", "flipud", "rot180"),
                   help="how clients turn their frames (undone here); openpi's LIBERO "
                        "example sends fliplr")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("table", help="success tables (95%% Wilson CI) from result records; "
                       "with robustness records, each axis against the base (paired CI)")
    p.add_argument("files", nargs="+", help="JSONL result files (globs allowed)")
    p.add_argument("--by", help="extra grouping: any of task,variant,factor (comma-separated)")
    p.add_argument("--format", choices=("terminal", "markdown", "csv"), default="terminal")
    p.add_argument("--csv", help="also write the CSV (per-seed rows kept) here")
    p.add_argument("--markdown", help="also write the Markdown table here")
    p.add_argument("--min-episodes", type=int, default=20,
                   help="cells with fewer episodes per seed are marked")
    p.set_defaults(func=cmd_table)

    p = sub.add_parser("compare", help="B against A on the same initial states: paired "
                       "difference, bootstrap 95%% CI, sign test")
    p.add_argument("a", help="JSONL records of A (a glob allowed; quote it)")
    p.add_argument("b", help="JSONL records of B")
    p.add_argument("--by", help="extra grouping: task_index or task (comma-separated)")
    p.add_argument("--names", help="the two columns' names, e.g. execute10,execute5")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("agents", help="list the built-in agent specs")
    p.set_defaults(func=cmd_agents)

    p = sub.add_parser("leaderboard", help="regenerate or check leaderboards/ from its records")
    p.add_argument("action", choices=("build", "check"))
    p.add_argument("--root", default="leaderboards",
                   help="the leaderboard folder (records in <root>/results/*.jsonl)")
    p.set_defaults(func=cmd_leaderboard)
