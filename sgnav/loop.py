"""The full loop's configuration and the commands of its three processes.

``sgnav up`` starts these commands as processes on loopback; ``docker-compose.yml`` runs the same
commands in containers, connected through a Zenoh router. One function builds both, so they agree.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from control_client.config import ControlConfig
from services.config import load_file
from services.contract import DEFAULT_VEHICLE, VehicleId
from services.target_state import DEFAULT_REFRESH_INTERVAL_STEPS

#: The loop configuration shipped with the project (also mounted by docker-compose.yml).
DEFAULT_LOOP_CONFIG = Path(__file__).resolve().parent.parent / "services" / "deploy" / "loop.yaml"
ROLES: tuple[str, ...] = ("sim", "grounding", "control")


class LoopConfig(BaseModel):
    """One vehicle, one grounding server, one control client."""

    model_config = ConfigDict(extra="forbid")

    vehicle: VehicleId = DEFAULT_VEHICLE
    task: int = Field(default=1, ge=1, le=3)
    layout: Literal["A", "B", "C", "D"] = "A"
    distractors: Literal["none", "colour", "shape", "semantic", "all"] = "none"
    seed: int = Field(default=0, ge=0)
    description: str = Field(default="Go to the magenta target point.", min_length=1, max_length=2000)
    mode: Literal["lockstep", "realtime"] = "lockstep"
    rate_hz: float = Field(default=10.0, gt=0, le=100)
    backend: Literal["lite", "hf"] = "lite"
    method: Literal["sgnav"] = "sgnav"
    policy_seed: int = Field(default=0, ge=0)
    camera_width: int = Field(default=640, gt=0, le=4096)
    camera_height: int = Field(default=480, gt=0, le=4096)
    encoding: Literal["rgb8", "jpeg"] = "rgb8"
    refresh_every: int = Field(default=DEFAULT_REFRESH_INTERVAL_STEPS, ge=1)
    safe_stop_after_s: float = Field(default=ControlConfig.model_fields["safe_stop_after_s"].default, gt=0)
    grounding_port: int = Field(default=8000, ge=1, le=65535)
    zenoh_port: int = Field(default=7447, ge=1, le=65535)
    episodes: int = Field(default=1, ge=1)
    ros2: bool = Field(
        default=False,
        description="The simulator also speaks ROS 2 (sgnav sim run --ros2: CDR on the bridge keys)",
    )


def load_loop_config(path: str | Path | None = None) -> LoopConfig:
    """The loop configuration in ``path`` (default: the shipped ``services/deploy/loop.yaml``)."""
    return load_file(LoopConfig, path or DEFAULT_LOOP_CONFIG)


class Endpoints(BaseModel):
    """Where the processes find each other: loopback for ``sgnav up``, service names in compose."""

    sim_zenoh: list[str] = Field(description="--listen of the simulator peer (empty in compose)")
    connect_zenoh: str = Field(description="Zenoh endpoint the other processes connect to")
    grounding_host: str = Field(description="Address the grounding server binds")
    grounding_url: str = Field(description="URL the control client posts frames to")


def loopback_endpoints(config: LoopConfig) -> Endpoints:
    endpoint = f"tcp/127.0.0.1:{config.zenoh_port}"
    return Endpoints(
        sim_zenoh=[endpoint],
        connect_zenoh=endpoint,
        grounding_host="127.0.0.1",
        grounding_url=f"http://127.0.0.1:{config.grounding_port}",
    )


def compose_endpoints(config: LoopConfig) -> Endpoints:
    return Endpoints(
        sim_zenoh=[],
        connect_zenoh=f"tcp/zenoh-router:{config.zenoh_port}",
        grounding_host="0.0.0.0",  # inside the container; compose publishes it on 127.0.0.1 only
        grounding_url=f"http://grounding:{config.grounding_port}",
    )


def process_commands(config: LoopConfig, endpoints: Endpoints) -> dict[str, list[str]]:
    """The ``sgnav`` argv of each role of the loop."""
    sim_bus = (
        ["--listen", ",".join(endpoints.sim_zenoh)]
        if endpoints.sim_zenoh
        else ["--connect", endpoints.connect_zenoh]
    )
    return {
        "sim": [
            "sgnav",
            "sim",
            "run",
            "--vehicle",
            config.vehicle,
            "--task",
            str(config.task),
            "--layout",
            config.layout,
            "--distractors",
            config.distractors,
            "--seed",
            str(config.seed),
            "--mode",
            config.mode,
            "--rate-hz",
            f"{config.rate_hz:g}",
            "--camera-width",
            str(config.camera_width),
            "--camera-height",
            str(config.camera_height),
            "--encoding",
            config.encoding,
            "--episodes",
            str(config.episodes),
            *(["--ros2"] if config.ros2 else []),
            *sim_bus,
        ],
        "grounding": [
            "sgnav",
            "serve",
            "--host",
            endpoints.grounding_host,
            "--port",
            str(config.grounding_port),
            "--backend",
            config.backend,
            "--zenoh",
            "--connect",
            endpoints.connect_zenoh,
        ],
        "control": [
            "sgnav",
            "control",
            "run",
            "--description",
            config.description,
            "--vehicle",
            config.vehicle,
            "--grounding",
            endpoints.grounding_url,
            "--method",
            config.method,
            "--seed",
            str(config.policy_seed),
            "--rate-hz",
            f"{config.rate_hz:g}",
            "--refresh-every",
            str(config.refresh_every),
            "--safe-stop-after-s",
            f"{config.safe_stop_after_s:g}",
            *(["--lockstep"] if config.mode == "lockstep" else []),
            "--connect",
            endpoints.connect_zenoh,
        ],
    }
