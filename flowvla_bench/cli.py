"""The ``flowvla-bench`` command line."""

from __future__ import annotations

import importlib
import logging
import os
import sys
from collections.abc import Callable

from flowvla_bench.commands.options import ArgumentParser

# Each family adds its subcommands with ``add_commands(subparsers)``, in this order.
COMMAND_MODULES: tuple[str, ...] = tuple(
    f"flowvla_bench.commands.{name}"
    for name in ("harness", "data", "metaworld", "tokenizers", "flowvla", "baselines"))


def cmd_init_states(args) -> None:
    from tqdm import tqdm

    from flowvla_bench.envs.suites import get_suite
    from flowvla_bench.sim.bddl import load_bddl
    from flowvla_bench.sim.episode_grid import generate_grid_states
    from flowvla_bench.sim.init_states import generate_init_states, save_init_states
    from flowvla_bench.sim.scene import BDDLScene

    suite = get_suite(args.suite)
    n = suite.init_states_per_task
    for t in tqdm(suite.task_list(args.tasks), desc=f"init states {suite.name}"):
        scene = BDDLScene(load_bddl(suite.task_files[t]))
        try:
            if suite.episode_grid:  # fixed grid: nothing is sampled or rejected
                states, rejected = generate_grid_states(scene, expected=n), 0
            else:
                states, rejected = generate_init_states(scene, n, args.seed + t)
            save_init_states(suite.init_states_file(t), states, scene, args.seed + t)
        finally:
            scene.close()
        tqdm.write(f"T{t:02d} {suite.task_names[t]}: {len(states)} states, {rejected} rejected")


def exit_on_bad_input(run: Callable[[], None]) -> None:
    """Runs a command (this CLI's, or a script's ``main``): bad input, which raises
    ``ValueError`` naming what is wrong, ends in one ``error:`` line and exit status 2
    instead of a traceback; a path that cannot be written or read (read-only, a full disk,
    a folder where a file belongs: ``OSError``) in one such line and exit status 1. Nothing
    already written is touched."""
    try:
        run()
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(1) from exc


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(prog="flowvla-bench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("init-states", help="generate the fixed initial states of a suite")
    p.add_argument("--suite", required=True)
    p.add_argument("--tasks", help="comma-separated task indices (default: all)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_init_states)

    for module in COMMAND_MODULES:
        importlib.import_module(module).add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=os.environ.get("FLOWVLA_LOG", "WARNING"))
    parser = build_parser()

    def run() -> None:  # a config's own checks run as the flags are parsed
        args = parser.parse_args(argv)
        args.func(args)

    exit_on_bad_input(run)


if __name__ == "__main__":
    main()
