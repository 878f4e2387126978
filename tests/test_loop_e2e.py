"""End to end: three real processes (simulator, grounding server, controller) on Zenoh and HTTP.

The loop runs with the same configuration the containers use (services/deploy/loop.yaml), moved
to free loopback ports.
"""

from __future__ import annotations

import time

import pytest

from sgnav.loop import load_loop_config
from sgnav.up import LoopSupervisor, run_up
from tests.conftest import free_port

pytestmark = pytest.mark.slow

#: Wall-clock bound for one lockstep episode on this machine (it takes well under a minute).
EPISODE_TIMEOUT_S = 300.0


def loop_config():
    return load_loop_config().model_copy(update={"zenoh_port": free_port(), "grounding_port": free_port()})


def test_sgnav_up_reaches_the_target(tmp_path) -> None:
    config = loop_config()
    outcome, exits = run_up(config, tmp_path / "logs", timeout_s=EPISODE_TIMEOUT_S)
    logs = {p.name: p.read_text(errors="replace")[-2000:] for p in (tmp_path / "logs").glob("*.log")}
    assert outcome is not None, logs
    assert outcome.outcome == "success", (outcome, logs)
    # Every process stopped cleanly when asked.
    for role, codes in exits.items():
        assert codes and codes[-1] == 0, (role, codes, logs.get(f"{role}.log"))


def test_controller_recovers_when_the_grounding_server_is_killed_and_restarted(tmp_path) -> None:
    config = loop_config()
    supervisor = LoopSupervisor(config, tmp_path / "logs")
    try:
        supervisor.bring_up()
        assert supervisor.wait_step(30, timeout_s=120), "episode did not start"
        supervisor.kill("grounding")
        down_from = supervisor.last_state_step
        # The controller keeps running on the aged-out cache (then a safe stop) while grounding is down.
        assert supervisor.wait_step(down_from + 20, timeout_s=60), "controller stopped stepping the simulator"
        time.sleep(1.0)
        supervisor.start("grounding")
        supervisor.wait_grounding_ready()
        outcome = supervisor.wait_episode(timeout_s=EPISODE_TIMEOUT_S)
    finally:
        exits = supervisor.stop_all()
    control_log = (tmp_path / "logs" / "control.log").read_text(errors="replace")
    assert outcome is not None and outcome.outcome == "success", (outcome, control_log[-3000:])
    assert supervisor.processes["grounding"].starts == 2
    assert exits["control"] == 0, control_log[-3000:]


def test_supervisor_callbacks_only_enqueue_and_its_own_thread_decodes(tmp_path) -> None:
    """The bus callbacks of ``sgnav up`` hand raw payloads over; decoding (and dropping bad ones)
    happens where the supervisor reads them."""
    from services import contract as c
    from services.bus import BusConfig, open_session
    from tests.conftest import wait_until

    config = loop_config()
    supervisor = LoopSupervisor(config, tmp_path / "logs", roles=())
    endpoint = supervisor.endpoints.connect_zenoh
    with open_session(BusConfig(listen=[endpoint])) as sim:
        try:
            supervisor._bus()
            state = c.VehicleState(
                vehicle=config.vehicle,
                seq=12,
                stamp_s=1.2,
                east_m=0.0,
                north_m=0.0,
                heading_rad=0.0,
                surge_mps=0.0,
                sway_mps=0.0,
                yaw_rate_rps=0.0,
                o_env=[0.0],
                episode_step=12,
            )
            done = c.EpisodeEvent(vehicle=config.vehicle, event="done", step=12, outcome="success")

            def deliver(key: str, payload: bytes, arrived) -> None:
                """Publish until the supervisor's subscriber has it (subscriptions take a moment)."""

                def published() -> bool:
                    sim.put(key, payload)
                    return arrived()

                wait_until(published, 10, f"a message on {key}", poll_s=0.1)

            deliver(c.state_key(config.vehicle), c.encode_message(state), lambda: supervisor._state_payloads)
            assert supervisor._last_state_step == 0  # queued, not decoded in the callback
            assert supervisor.last_state_step == 12
            deliver(
                c.episode_key(config.vehicle), b"not json", lambda: not supervisor._episode_payloads.empty()
            )
            assert supervisor.episode_done is False  # a bad event is dropped, not fatal
            sim.put(c.episode_key(config.vehicle), c.encode_message(done))
            outcome = supervisor.wait_episode(timeout_s=10)
            assert outcome is not None and (outcome.outcome, outcome.steps) == ("success", 12)
        finally:
            supervisor.stop_all()
