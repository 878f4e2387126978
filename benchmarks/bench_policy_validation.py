"""Validation success of trained policies: the figures that chose the training settings.

Runs deterministic episodes of each task on validation seeds (``sim_service.seeds.VALIDATION``, offset
by ``VALIDATION_OFFSET`` from the quick evaluation's, never evaluation's), with the environment sensing
as the checkpoints' run records say (``control_client.policies.observation_settings``), and prints each
checkpoint's success rate per task and its outcome counts; ``--json`` also writes one line per
checkpoint, with every episode's record (episode seed, outcome, steps, the object hit or wrongly
reached, the steps whose z_t held a box, and the other candidates whose stand-off region the straight
line from the start to the target crosses). The outcome is the simulator's (decided by the ground truth).

    .venv/bin/python benchmarks/bench_policy_validation.py --method oracle --checkpoint-dir DIR \
        [--seeds 0,1,2] [--episodes 60] [--protocol randomised] [--json out.jsonl]
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from sim_service.reward import OUTCOMES

#: Episode seeds: ``VALIDATION.start + VALIDATION_OFFSET + 1000 * task + i``, apart from the quick
#: evaluation's (``VALIDATION.start + 1000 * task + i``).
VALIDATION_OFFSET = 300_000

console = Console()


def validate(method: str, checkpoint_dir: Path, seed: int, episodes: int, protocol: str) -> dict:
    """Outcome counts per task of one checkpoint over ``episodes`` validation episodes a task."""
    import torch

    from control_client.policies import load_policy, observation_settings
    from sim_service import seeds
    from training.ppo.quick_eval import quick_evaluate

    torch.set_num_threads(1)
    sensing = observation_settings(checkpoint_dir)
    episodes_out: list[dict] = []
    report = quick_evaluate(
        load_policy(method, seed, checkpoint_dir=checkpoint_dir),
        method,
        episodes,
        seed_base=seeds.VALIDATION.start + VALIDATION_OFFSET,
        protocol=protocol,
        episode_records=episodes_out,
        **sensing,
    )
    return {
        "method": method,
        "checkpoint_dir": str(checkpoint_dir),
        "seed": seed,
        "protocol": protocol,
        "sensing": sensing,
        "episodes_per_task": episodes,
        "outcomes": {str(task): report[f"task{task}"]["outcomes"] for task in (1, 2, 3)},
        "episodes": episodes_out,
    }


def route_table(rows: list[dict]) -> Table:
    """Outcomes split by whether the straight line to the target crosses another candidate's stand-off
    region (pooled over seeds and tasks): wrong-target endings there need a detour the policy infers."""
    pooled: dict[str, Counter[str]] = {"clear": Counter(), "crosses another candidate's region": Counter()}
    for row in rows:
        for record in row["episodes"]:
            key = "crosses another candidate's region" if record["direct_route_blocked_by"] else "clear"
            pooled[key]["episodes"] += 1
            pooled[key][record["outcome"]] += 1
    table = Table(title="Outcomes by the straight line from the start to the target (all seeds and tasks)")
    for column in ("straight line", "episodes", "SR", *OUTCOMES[1:]):
        table.add_column(column)
    for key, counts in pooled.items():
        n = counts["episodes"]
        table.add_row(
            key,
            str(n),
            f"{100 * counts['success'] / n:.1f} %" if n else "-",
            *(str(counts[name]) for name in OUTCOMES[1:]),
        )
    return table


def failure_table(rows: list[dict]) -> Table:
    """The objects that ended the failed episodes (collisions and wrong targets), pooled over seeds,
    with timeouts split by whether z_t ever held a box."""
    ends: Counter[tuple[str, str]] = Counter()
    for row in rows:
        for record in row["episodes"]:
            if record["outcome"] in ("collision", "wrong_target"):
                ends[(record["collision_id"] or record["wrong_target_id"], record["outcome"])] += 1
            elif record["outcome"] == "timeout":
                seen = "a box in z_t at some step" if record["z_t_steps_with_box"] else "z_t never held a box"
                ends[(seen, "timeout")] += 1
    table = Table(title="What ended the failed episodes (all seeds and tasks)")
    for column in ("object or case", "outcome", "episodes"):
        table.add_column(column)
    for (what, outcome), count in ends.most_common():
        table.add_row(what, outcome, str(count))
    return table


def main(
    method: Annotated[str, typer.Option(help="sgnav | oracle | no_target | vision_only")] = "oracle",
    checkpoint_dir: Annotated[Path, typer.Option(help="Folder of {method}_seed{seed}.zip and .json")] = Path(
        "control_client/checkpoints/randomised"
    ),
    seeds: Annotated[str, typer.Option(help="Comma-separated policy seeds")] = "0,1,2",
    episodes: Annotated[int, typer.Option(min=1, help="Episodes a task and seed")] = 60,
    protocol: Annotated[str, typer.Option(help="Scene protocol: paper or randomised")] = "randomised",
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write one JSON line a seed")] = None,
) -> None:
    from control_client.methods import check_method

    check_method(method)
    if not checkpoint_dir.is_dir():
        raise typer.BadParameter(f"{checkpoint_dir} is not a folder", param_hint="--checkpoint-dir")
    rows = [validate(method, checkpoint_dir, int(s), episodes, protocol) for s in seeds.split(",")]
    table = Table(title=f"{method} on {episodes} validation episodes a task ({protocol})")
    for column in ("seed", "sensing", "SR T1", "SR T2", "SR T3", "mean SR", *OUTCOMES[1:]):
        table.add_column(column)
    for row in rows:
        rates = [row["outcomes"][str(t)].get("success", 0) / episodes for t in (1, 2, 3)]
        pooled = sum((Counter(row["outcomes"][str(t)]) for t in (1, 2, 3)), Counter())
        table.add_row(
            str(row["seed"]),
            json.dumps(row["sensing"]) if row["sensing"] else "defaults",
            *(f"{100 * r:.1f} %" for r in rates),
            f"{100 * sum(rates) / 3:.1f} %",
            *(str(pooled.get(name, 0)) for name in OUTCOMES[1:]),
        )
    console.print(table)
    console.print(failure_table(rows))
    console.print(route_table(rows))
    if json_out is not None:
        json_out.write_text("".join(json.dumps(row, sort_keys=True) + "\n" for row in rows), encoding="utf-8")


if __name__ == "__main__":
    typer.run(main)
