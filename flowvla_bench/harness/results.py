"""Episode records: one JSON object per finished episode, appended to a JSONL file.

A record holds what the episode did (success, grasp, steps, wall time, failure reason)
and where it came from (agent, checkpoint hash, command, package version, git sha).
Writes are append + flush + fsync, one line per episode, from a single writer process, so
a SIGKILL can leave at most one half-written last line; opening the file for appending
cuts that line off, and the resumed run executes that episode again.
"""

from __future__ import annotations

import json
import logging
import os
import shlex
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

logger = logging.getLogger(__name__)

# The fields every episode record carries (DESIGN.md "Results", plus failure_reason).
EPISODE_FIELDS = (
    "agent", "checkpoint", "checkpoint_hash", "settings_hash", "train_seed", "suite", "task",
    "task_index", "variant", "trial", "init_state", "seed", "max_steps", "success", "grasp",
    "steps", "wall_s", "failure_reason", "version", "git_sha", "command", "init_states",
)
# Fields that must be present and non-empty for a record to count as having provenance.
PROVENANCE_FIELDS = ("agent", "version", "git_sha", "command")
# Two records with the same key are the same episode: a resumed run skips it. A record made
# before settings_hash was recorded is taken to have the settings of the run resuming it;
# one without init_states (Suite.init_states_digest) ran on states that may be gone: it reruns.
EPISODE_KEY = ("agent", "checkpoint_hash", "settings_hash", "train_seed", "suite", "task_index",
               "variant", "trial", "seed", "max_steps", "init_states")


def episode_key(record: dict[str, Any]) -> tuple:
    return tuple(record.get(k) for k in EPISODE_KEY)


@dataclass
class LoadedRecords:
    records: list[dict[str, Any]]
    partial_tail: bool  # the file ended in a half-written line (ignored)


def read_records(path: str | Path) -> LoadedRecords:
    """All complete records of one JSONL file.

    Only the last line may be incomplete (a writer killed mid-line); it is skipped. A bad
    line anywhere else is corruption and raises, naming the file and line.
    """
    path = Path(path)
    records: list[dict[str, Any]] = []
    partial = False
    with open(path, "rb") as f:
        data = f.read()
    lines = data.split(b"\n")
    for number, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        is_last = number == len(lines)  # no newline after it: possibly cut short
        try:
            record = json.loads(raw)
        except json.JSONDecodeError as exc:
            if is_last:
                partial = True
                continue
            raise ValueError(f"{path}:{number}: not a JSON record ({exc})") from exc
        if is_last:
            partial = True  # parsed, but without its newline it may have lost digits
            continue
        if not isinstance(record, dict):
            raise ValueError(f"{path}:{number}: a record must be a JSON object")
        records.append(record)
    return LoadedRecords(records, partial)


def load_records(paths: Iterable[str | Path]) -> list[dict[str, Any]]:
    """Records of several files, with ``source`` set to each record's file name."""
    out: list[dict[str, Any]] = []
    for p in paths:
        loaded = read_records(p)
        if loaded.partial_tail:
            logger.warning("%s: ignoring a half-written last line", p)
        for r in loaded.records:
            r.setdefault("source", Path(p).name)
        out.extend(loaded.records)
    return out


class RecordWriter:
    """Appends records to a JSONL file, one flushed and fsynced line per record."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._repair_tail()
        self._file: IO[str] = open(self.path, "a", encoding="utf-8")  # noqa: SIM115

    def _repair_tail(self) -> None:
        """Cut a half-written last line (no trailing newline) left by a killed writer."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            return
        with open(self.path, "rb+") as f:
            data = f.read()
            if data.endswith(b"\n"):
                return
            keep = data.rfind(b"\n") + 1
            logger.warning("%s: dropping a half-written last line (%d bytes)",
                           self.path, len(data) - keep)
            f.truncate(keep)

    def write(self, record: dict[str, Any]) -> None:
        self._file.write(json.dumps(record, sort_keys=True) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def missing_provenance(record: dict[str, Any]) -> list[str]:
    """The provenance fields a record lacks (empty, None or 'unknown')."""
    missing = [f for f in PROVENANCE_FIELDS if record.get(f) in (None, "", "unknown")]
    if "checkpoint_hash" not in record:
        missing.append("checkpoint_hash")
    return missing


def record_protocol(record: dict[str, Any]) -> str | None:
    """The evaluation protocol of a record's run (``run --protocol``): its ``protocol`` field,
    or for a record written before that field existed, the flag in its command."""
    if record.get("protocol"):
        return str(record["protocol"])
    words = shlex.split(str(record.get("command") or ""))
    for i, word in enumerate(words):
        if word == "--protocol" and i + 1 < len(words):
            return words[i + 1]
        if word.startswith("--protocol="):
            return word.partition("=")[2]
    return None
