"""Where a number came from: package version and git commit."""

from __future__ import annotations

import subprocess
from pathlib import Path

from flowvla_bench import __version__

REPO = Path(__file__).resolve().parents[1]


def git_sha() -> str:
    """Short commit of the source tree, with ``+dirty`` if it has uncommitted changes."""
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=REPO, capture_output=True, text=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def provenance() -> dict[str, str]:
    return {"version": __version__, "git_sha": git_sha()}
