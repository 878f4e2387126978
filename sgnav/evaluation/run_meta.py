"""A run's record beside its CSVs: ``run.json`` (config, commands, commits, wall time) and ``wall_time.json``.

The runner writes them as a run (or a resumption) finishes; the report reads ``run.json`` back to
write ``results.md``. Neither the runner nor the report is imported here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from services.files import atomic_write_text
from sgnav.evaluation.config import EvalConfig, RunResult, reductions


def commit_label() -> str:
    """The checkout's commit (12 hex), naming the top-level folders with uncommitted changes."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    changed = sorted({line[3:].split("/")[0] for line in dirty.stdout.splitlines() if line.strip()})
    if not changed:
        return out.stdout.strip()
    # Name where the changes are: a run's own --docs output left from an earlier command is not code.
    return f"{out.stdout.strip()} (with uncommitted changes in {', '.join(changed)})"


def run_invocations(meta: dict) -> list[dict]:
    """The ``commands`` of an earlier run.json as ``{"command", "commit", "new_episodes"}`` entries
    (older files list bare command strings; the last of them ran at the file's ``commit``)."""
    entries = meta.get("commands") or ([meta["command"]] if "command" in meta else [])
    out = []
    for index, entry in enumerate(entries):
        if isinstance(entry, str):
            last = index == len(entries) - 1
            entry = {"command": entry, "commit": meta.get("commit") if last else None, "new_episodes": None}
        out.append(entry)
    return out


#: Accumulated wall time of a run and its resumptions (seconds), and the invocations since its
#: run.json was last written.
WALL_TIME_FILE = "wall_time.json"


def _read_wall_time(config: EvalConfig) -> dict[str, Any]:
    path = config.out / WALL_TIME_FILE
    totals: dict[str, Any] = {"seconds": 0.0, "episode_seconds": 0.0, "episodes": 0.0, "invocations": []}
    if path.is_file():
        totals.update(json.loads(path.read_text(encoding="utf-8")))
    return totals


def start_invocation(config: EvalConfig, command: str | None, episodes_before: int) -> None:
    """Log this command and its commit before any episode runs, with the episodes already stored: a
    run killed outright (no ``finally``) still names the commit that made its episodes, and their
    number follows from the next invocation's ``episodes_before``."""
    totals = _read_wall_time(config)
    totals["invocations"].append(
        {
            "command": command or "sgnav eval",
            "commit": commit_label(),
            "episodes_before": episodes_before,
            "new_episodes": None,
        }
    )
    atomic_write_text(config.out / WALL_TIME_FILE, json.dumps(totals))


def add_wall_time(config: EvalConfig, seconds: float, episodes: int | None = None) -> dict[str, Any]:
    """Add ``seconds`` to the run's totals; with ``episodes`` (this invocation's new records, however
    it ended) they are its episode time, and its log entry gets the count. A fresh run starts from
    zero. Returns ``{"seconds", "episode_seconds", "episodes", "invocations"}``."""
    totals = _read_wall_time(config)
    totals["seconds"] += seconds
    if episodes:
        totals["episode_seconds"] += seconds
        totals["episodes"] += episodes
    if episodes is not None and totals["invocations"]:
        totals["invocations"][-1]["new_episodes"] = episodes
    atomic_write_text(config.out / WALL_TIME_FILE, json.dumps(totals))
    return totals


def logged_invocations(totals: dict[str, Any]) -> list[dict]:
    """The logged invocations as run.json ``commands`` entries; an entry killed before it could count
    its episodes gets them from the next one's ``episodes_before``."""
    logged = totals.get("invocations") or []
    out = []
    for index, entry in enumerate(logged):
        new = entry.get("new_episodes")
        if new is None and index + 1 < len(logged):
            new = logged[index + 1]["episodes_before"] - entry["episodes_before"]
        out.append({"command": entry["command"], "commit": entry["commit"], "new_episodes": new})
    return out


def write_meta(
    config: EvalConfig,
    result: RunResult,
    command: str | None,
    totals: dict[str, Any],
    episodes: int,
    full_protocol_episodes: int,
) -> None:
    """Write ``out/run.json``: the config, this command (after a resumed run's earlier ones), totals."""
    import datetime

    path = config.out / "run.json"
    command = command or "sgnav eval"
    commit = commit_label()
    # A resumed run keeps the commands (and commits) that made its earlier episodes: those of its
    # last run.json, then every invocation logged since (this one last).
    earlier = []
    if config.resume and path.is_file():
        earlier = run_invocations(json.loads(path.read_text(encoding="utf-8")))
    since = logged_invocations(totals)
    if not since:
        since = [{"command": command, "commit": commit, "new_episodes": result.new_episodes}]
    meta = {
        "config": config.model_dump(mode="json"),
        "experiments": sorted(result.rows),
        "command": command,
        "commands": [*earlier, *since],
        "commit": commit,
        "finished": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "wall_time_s": totals["seconds"],
        "episodes": episodes,
        "episodes_timed": int(totals["episodes"]),
        "episode_seconds": totals["episode_seconds"],
        "full_protocol_episodes": full_protocol_episodes,
        "reduced": reductions(config),
    }
    atomic_write_text(path, json.dumps(meta, indent=2))
    # run.json now names them: a later resumption logs only its own
    atomic_write_text(
        config.out / WALL_TIME_FILE, json.dumps({k: v for k, v in totals.items() if k != "invocations"})
    )


def read_meta(out: Path) -> dict[str, Any]:
    """``out/run.json`` ({} when the run has not finished yet)."""
    path = out / "run.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
