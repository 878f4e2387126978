"""``sgnav demo``: one SGNav episode in the embedded simulator, from description to outcome.

Lite grounding backend, shipped SGNav checkpoint, no server. Writes ``trajectory.png`` (top-down),
``onboard.mp4`` (or ``.gif``: the grounded box, its phrase and z_t drawn on each frame) and
``episode.json`` (outcome, metrics, the scene as placed: protocol, start pose, object positions,
current and wind, and the per-step log); with ``record``, also an MCAP recording of
the episode (:mod:`services.recording`: camera, grounding, odometry, commands, z_t, events and the map).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from services.files import atomic_write_text

#: Resolution of the onboard video (the policy's grounding frames are rendered separately).
VIDEO_SIZE = (640, 480)
VIDEO_FPS = 10


class DemoConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    description: str | None = Field(default=None, max_length=2000)
    task: int = Field(default=1, ge=1, le=3)
    layout: Literal["A", "B", "C", "D"] = "A"
    #: Scene protocol: the paper's placements, or placements, start and weather drawn from the seed.
    protocol: Literal["paper", "randomised"] = "paper"
    seed: int = Field(default=0, ge=0)
    distractors: Literal["none", "colour", "shape", "semantic", "all"] = "none"
    out: Path = Path("sgnav-demo")
    policy_seed: int = Field(default=0, ge=0)
    video: Literal["mp4", "gif"] = "mp4"
    record: Path | None = Field(default=None, description="Also write the episode as this MCAP file")


def run_demo(config: DemoConfig) -> dict:
    """Run the episode, write the three outputs into ``config.out`` and return the episode record."""
    import contextlib

    import torch
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from control_client.policies import load_policy, observation_settings, shipped_checkpoint_dir
    from sgnav.visuals import draw_onboard_overlay, save_topdown_plot, write_video
    from sim_service.rollout import Step, deterministic, rollout
    from sim_service.world import TASK_DESCRIPTIONS
    from training.ppo.envs import make_env

    torch.set_num_threads(1)
    console = Console()
    description = config.description or TASK_DESCRIPTIONS[config.task]
    model = load_policy("sgnav", config.policy_seed, protocol=config.protocol)  # trained on these scenes
    env = make_env(
        "sgnav",
        config.seed,
        layout=config.layout,
        distractors=config.distractors,
        protocol=config.protocol,
        **observation_settings(shipped_checkpoint_dir(config.protocol)),  # sensing as trained
    )
    source = env.target_source
    frames: list[np.ndarray] = []
    steps: list[dict] = []
    max_steps = env.config.max_episode_steps
    recording = contextlib.ExitStack()
    recorder = recording.enter_context(_recorder(config.record, env)) if config.record else None
    with (
        recording,
        Progress(
            TextColumn("[bold]demo[/] {task.description}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} steps"),
            TimeElapsedColumn(),
            console=console,
        ) as progress,
    ):
        bar = progress.add_task(f"'{description}'", total=max_steps)

        def record_step(step: Step) -> None:
            """The onboard frame with the grounded box and z_t, and the step's log entry."""
            info = step.info
            frame, _truth = env.render_camera(*VIDEO_SIZE)
            frames.append(draw_onboard_overlay(frame, source.last_result, info["z_t"], info["step"]))
            steps.append(
                {
                    "step": int(info["step"]),
                    "sim_time_s": float(info["sim_time_s"]),
                    "pose": [float(v) for v in info["pose"]],
                    "action": [float(v) for v in np.asarray(step.action).ravel()],
                    "reward": step.reward,
                    "z_t": [float(v) for v in info["z_t"]],
                    "refreshed": bool(info["refreshed"]),
                    "grounded_box": (
                        source.last_result.target.box
                        if info["refreshed"] and source.last_result is not None and source.last_result.target
                        else None
                    ),
                }
            )
            progress.update(bar, completed=int(info["step"]))
            if recorder is not None:
                recorder.step(step, frame, source.last_result)

        summary = rollout(
            env,
            deterministic(model),
            seed=config.seed,
            options={
                "task": config.task,
                "description": description,
                "layout": config.layout,
                "distractors": config.distractors,
            },
            on_reset=recorder.reset if recorder is not None else None,
            on_step=record_step,
        )
        if recorder is not None:
            recorder.done(summary)
    env.close()

    info = summary.info
    outcome = summary.outcome
    record = {
        "outcome": outcome,
        "steps": summary.steps,
        "sim_time_s": float(info["sim_time_s"]),
        # Path efficiency as the evaluation defines it (sim_service.rollout.path_efficiency).
        "path_efficiency": summary.path_efficiency,
        "path_length_m": summary.path_length_m,
        "shortest_path_m": summary.shortest_path_m,
        "wrong_target_id": summary.wrong_target_id,
        "description": description,
        "task": config.task,
        "layout": config.layout,
        "distractors": config.distractors,
        "seed": config.seed,
        "policy": f"sgnav seed {config.policy_seed}",
        "target_id": info["target_id"],
        # The scene as placed (HarbourEnv.scene_record): the same as an evaluation record carries.
        **{k: info.get(k) for k in ("protocol", "start_pose", "placements", "current_mps", "wind_drift_mps")},
        "log": steps,
    }
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    save_topdown_plot(
        env.scene, [np.asarray(env.trajectory)], out / "trajectory.png", title=f"{description} - {outcome}"
    )
    video_path = write_video(frames, out / f"onboard.{config.video}", fps=VIDEO_FPS)
    atomic_write_text(out / "episode.json", json.dumps(record, indent=2))
    efficiency = record["path_efficiency"]
    console.print(
        f"outcome: [bold]{outcome}[/]  time {record['sim_time_s']:.1f} s  steps {record['steps']}  "
        f"path efficiency {efficiency:.3f}"
        if efficiency is not None
        else f"outcome: [bold]{outcome}[/]  time {record['sim_time_s']:.1f} s  steps {record['steps']}"
    )
    console.print(f"wrote {out / 'trajectory.png'}, {video_path}, {out / 'episode.json'}")
    if config.record:
        console.print(f"recorded {config.record} (open it in Foxglove)")
    return record


def _recorder(path: Path, env):
    """The demo's MCAP recorder (services.recording.EnvRecorder), a context manager."""
    from services.recording import EnvRecorder

    return EnvRecorder(path, env)
