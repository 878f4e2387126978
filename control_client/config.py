"""Configuration of the runtime control client (``sgnav control run``)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from control_client.methods import GROUNDING_FRAME_SIZE
from services import contract as c
from services.bus import BusConfig
from services.target_state import DEFAULT_CACHE_MAX_AGE_STEPS, DEFAULT_REFRESH_INTERVAL_STEPS


class ControlConfig(BaseModel):
    """Configuration of ``sgnav control run``."""

    model_config = ConfigDict(extra="forbid")

    description: str = Field(min_length=1, max_length=2000, description="The operator's target description")
    vehicle: c.VehicleId = c.DEFAULT_VEHICLE
    grounding: str = Field("inproc", description="'inproc' or the grounding server's URL")
    grounding_timeout_s: float = Field(2.0, gt=0, description="Per-request timeout (s)")
    grounding_token: str | None = None
    rate_hz: float = Field(
        10.0, gt=0, le=200, description="Control rate (Hz); lockstep answers at most this many states/s"
    )
    refresh_every: int = Field(
        DEFAULT_REFRESH_INTERVAL_STEPS, ge=1, description="Control steps between grounding requests"
    )
    max_age_steps: int = Field(
        DEFAULT_CACHE_MAX_AGE_STEPS, ge=1, description="Cache age (control steps) after which z_t is null"
    )
    safe_stop_after_s: float = Field(
        3.0, gt=0, description="Time without a valid target before a safe stop (s)"
    )
    ground_size: tuple[int, int] | None = Field(
        GROUNDING_FRAME_SIZE, description="Frames are resized to this (W, H) before grounding, as in training"
    )
    method: Literal["sgnav", "no_target", "vision_only"] = "sgnav"
    seed: int = Field(0, ge=0, description="Policy seed (which checkpoint)")
    checkpoint_dir: Path | None = None
    policy_protocol: Literal["paper", "randomised"] = Field(
        "paper", description="Without checkpoint_dir: the shipped set trained on this scene protocol"
    )
    lockstep: bool = False
    frame_timeout_s: float = Field(2.0, gt=0, description="Lockstep: wait for a refresh step's frame (s)")
    state_timeout_s: float = Field(1.0, gt=0, description="Real time: state older than this is stale (s)")
    max_steps: int | None = Field(None, ge=1, description="Stop after this many commands (tests, benchmarks)")
    bus: BusConfig = Field(default_factory=BusConfig)
    record: Path | None = Field(
        None, description="Also write the run (frames, states, commands, grounding, events) to this MCAP file"
    )

    @field_validator("grounding")
    @classmethod
    def _grounding(cls, value: str) -> str:
        if not (value == "inproc" or value.startswith(("http://", "https://"))):
            raise ValueError("use 'inproc' or a URL such as http://127.0.0.1:8000")
        return value

    @field_validator("method", mode="before")
    @classmethod
    def _method(cls, value: object) -> object:
        if value == "oracle":
            raise ValueError(
                "method 'oracle' needs simulator ground truth, which the control client never has: "
                "use sgnav, no_target or vision_only"
            )
        return value
