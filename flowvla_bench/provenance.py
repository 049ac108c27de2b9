"""Where a number came from: package version, git commit and checkpoint hashes."""

from __future__ import annotations

import functools
import hashlib
import subprocess
from pathlib import Path

from flowvla_bench import __version__

REPO = Path(__file__).resolve().parents[1]


@functools.cache
def git_sha() -> str:
    """Short commit of the source tree, with ``+dirty`` if it has uncommitted changes, read
    once per process: a long job (a collection, a training) records the code it started
    from, not commits made while it ran."""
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


def checkpoint_hash(path: Path) -> str:
    """sha256 (first 16 hex digits) of a checkpoint file, or of a folder's files in order."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()[:16]
