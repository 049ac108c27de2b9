"""CLI: ``flowvla-bench collect``, ``flowvla-bench flow`` and ``flowvla-bench show``."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path


def cmd_collect(args) -> None:
    from flowvla_bench.data.collect import collect
    from flowvla_bench.envs.suites import get_suite
    from flowvla_bench.provenance import provenance

    config = args.config
    if args.tasks is not None:
        config = replace(config, tasks=tuple(get_suite(config.suite).task_list(args.tasks)))
    summaries = collect(config)
    prov = provenance()
    print(f"\n{config.suite}: demos in {Path(config.out) / config.suite} "
          f"(flowvla-bench {prov['version']}, git {prov['git_sha']})")
    for s in summaries:
        rejected = ", ".join(f"{j} ({r})" for j, r in sorted(s["rejected"].items()))
        print(f"T{s['task']:02d} {s['name']}: kept {s['kept']}/{len(s['attempted'])}"
              + (f"; rejected init states: {rejected}" if rejected else ""))


def cmd_flow(args) -> None:
    from flowvla_bench.data.flowmap import FlowMapConfig
    from flowvla_bench.data.flows import FlowConfig, add_flow, compare
    from flowvla_bench.data.layout import demo_files

    files = demo_files(args.paths)
    if args.compare:
        methods = tuple(args.compare_methods.split(","))
        if args.raft_weights and "raft" not in methods:
            methods += ("raft",)
        rows = compare(files, methods, args.max_demos, args.raft_weights)
        print("\n| suite | camera | estimate | EPE visible px | EPE moving px "
              "| mean moving |f| px | pixels | moving pixels |")
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['suite']} | {r['camera']} | {r['method']} | {r['epe_visible']:.3f} | "
                  f"{r['epe_moving']:.3f} | {r['mean_moving_magnitude']:.2f} | {r['pixels']} | "
                  f"{r['moving_pixels']} |")
        if args.json:
            Path(args.json).write_text(json.dumps(rows, indent=1))
        return
    config = FlowConfig(method=args.method, keyframe_every=args.keyframe_every,
                        flowmap=FlowMapConfig(sigma=args.sigma, mapping=args.mapping),
                        raft_weights=args.raft_weights)
    stats = {}
    for path in files:
        stats[str(path)] = add_flow(path, config)
        s = stats[str(path)]
        print(f"{path.name}: {args.method} flow; |f| median {s.get('p50', 0):.2f} px, "
              f"p99 {s.get('p99', 0):.2f} px, moving pixels (>0.5 px) "
              f"{s.get('moving_fraction', 0):.1%} with median {s.get('moving_median', 0):.2f} "
              f"px; m_norm = 1 at {s.get('m_norm_scale_px', 0):.1f} px: the median moving "
              f"pixel is {s.get('levels_median_moving', 0):.0f} of 255 levels, "
              f"{s.get('saturated_fraction', 0):.2%} of pixels saturate")
    if args.json:
        Path(args.json).write_text(json.dumps(stats, indent=1))


def cmd_show(args) -> None:
    from flowvla_bench.data.show import show

    out = show(args.file, args.demo, args.out, args.display_sigma)
    print(f"wrote {out}")


def cmd_export_lerobot(args) -> None:
    from flowvla_bench.data.lerobot_export import ExportConfig, export_lerobot

    summary = export_lerobot(ExportConfig(paths=tuple(args.paths), out=args.out,
                                          repo_id=args.repo_id, max_demos=args.max_demos,
                                          flow=not args.no_flow, vcodec=args.vcodec))
    print(f"LeRobotDataset {summary['repo_id']} in {summary['root']}: {summary['episodes']} "
          f"episodes, {summary['frames']} frames, {summary['tasks']} tasks; features: "
          f"{', '.join(summary['features'])}")


def add_commands(sub) -> None:
    p = sub.add_parser("collect", help="collect expert demonstrations into LIBERO-layout HDF5")
    p.add_config("flowvla_bench.data.collect:CollectConfig", "config")
    p.add_argument("--tasks", help="comma-separated task indices or names (default: all)")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("flow", help="add optical flow and flow maps to datasets, or compare")
    p.add_argument("paths", nargs="+", help="dataset files or folders of *_demo.hdf5")
    p.add_argument("--method", default="exact", choices=("exact", "dis", "farneback", "raft"))
    p.add_argument("--keyframe-every", type=int, help="default: the dataset's own")
    p.add_argument("--sigma", type=float, default=0.15, help="VideoJAM scaling coefficient")
    p.add_argument("--mapping", default="value", choices=("value", "saturation"),
                   help="m_norm as value (S=1, static black) or saturation (V=1, static white)")
    p.add_argument("--raft-weights", help="torchvision RAFT weights file (never downloaded)")
    p.add_argument("--compare", action="store_true",
                   help="report end-point error of estimates against exact flow; writes nothing")
    p.add_argument("--compare-methods", default="dis,farneback")
    p.add_argument("--max-demos", type=int, help="with --compare: demos per file")
    p.add_argument("--json", help="also write the figures here")
    p.set_defaults(func=cmd_flow)

    p = sub.add_parser("show", help="contact sheet (.png) or video (.mp4) of one demo")
    p.add_argument("file")
    p.add_argument("--demo", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--display-sigma", type=float,
                   help="re-encode flow maps with this sigma for viewing (default: stored maps)")
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("export-lerobot",
                       help="write demos as a LeRobotDataset (v3); needs lerobot 0.4 "
                            "(docs/lerobot.md)")
    p.add_argument("paths", nargs="+", metavar="DATA_DIR",
                   help="dataset files or folders of *_demo.hdf5 (collected with --all-frames)")
    p.add_argument("--out", required=True, help="a new or empty folder")
    p.add_argument("--repo-id", help="the dataset's repo id (default: flowvla-bench/<out name>)")
    p.add_argument("--max-demos", type=int, help="the first N demos of each file (default: all)")
    p.add_argument("--no-flow", action="store_true",
                   help="leave out flow maps (LeRobot policies read every video as a camera)")
    p.add_argument("--vcodec", default="libsvtav1", choices=("libsvtav1", "h264", "hevc"))
    p.set_defaults(func=cmd_export_lerobot)


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: flowvla-bench collect|flow|show")
