"""The runtime control client: camera and state from Zenoh, policy at control rate, commands out.

Grounding runs beside the loop, never in it: every ``refresh_every`` control steps the newest frame goes
to the grounding link (HTTP or in-process) if no request is in flight; whenever a result lands it
replaces the cached z_t, aged by the control steps since its frame was taken. Every step the cache ages
by one step (``services.target_state.age_state``): a slow, erroring or dead grounding server thus
ages z_t out to the null state while the policy keeps running. After ``safe_stop_after_s`` without a
valid target the client commands zero speed and says so; it resumes as soon as a target is grounded.

Two modes:

* real time (default): a fixed-rate loop (``rate_hz``) that answers the newest vehicle state;
* lockstep: exactly one command per simulator state (the simulator steps once per command), at most
  ``rate_hz`` commands a second; grounding on refresh steps is awaited, and time is the simulator's:
  episodes are deterministic.

With ``record`` the run is also written to an MCAP file (:mod:`control_client.recorder`).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from typing import Any

import numpy as np

from control_client.config import ControlConfig
from control_client.grounding_link import GroundingLink, make_link
from control_client.methods import VISION_IMAGE_SIZE
from control_client.target import GroundedTarget
from services import contract as c
from services.bus import open_session
from services.signals import stop_on_signals

log = logging.getLogger("sgnav.control")
#: Sleep between polls while waiting for the next simulator state in lockstep (s).
LOCKSTEP_POLL_S = 0.0005
#: Lockstep: re-send the last command after this long without a new state, and ask the simulator
#: to restart its episode after this long (s) -- its state may have gone out before we subscribed.
#: Before the first command the restart is asked for after ``LOCKSTEP_RESEND_S``.
LOCKSTEP_RESEND_S = 0.5
LOCKSTEP_RESET_S = 2.0
#: Pause between the final zero-speed command and closing the session, so it is delivered (s).
FINAL_LINGER_S = 0.1


class ControlClient:
    """See the module docstring. ``run()`` blocks until ``stop()``, a signal, or ``max_steps``.

    Args:
        config: The client's configuration.
        model: A PPO model to use instead of loading the checkpoint (tests, benchmarks).
        link: A grounding link to use instead of building one from ``config.grounding``.
    """

    def __init__(self, config: ControlConfig, model: Any = None, link: GroundingLink | None = None) -> None:
        from control_client.runner import PolicyRunner

        self.config = config
        if model is None:
            from control_client.policies import checkpoint_path, load_policy, observation_settings

            model = load_policy(
                config.method, config.seed, config.checkpoint_dir, protocol=config.policy_protocol
            )
            folder = checkpoint_path(
                config.method, config.seed, config.checkpoint_dir, config.policy_protocol
            ).parent
            if sensed := observation_settings(folder):
                # o_env comes from the vehicle: it must sense as the policy was trained to
                log.info(
                    "control %s: the policies in %s were trained observing through %s; run the "
                    "vehicle with the same (sgnav sim run --config: env)",
                    config.vehicle,
                    folder,
                    sensed,
                )
        self.runner = PolicyRunner(model)
        self.uses_grounding = config.method == "sgnav"
        self.link = (
            link
            if link is not None or not self.uses_grounding
            else make_link(config.grounding, config.grounding_timeout_s, config.grounding_token)
        )
        self.description = config.description
        self._stop = threading.Event()
        self._events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self._image: np.ndarray | None = None
        self._step = 0
        self._state: c.VehicleState | None = None
        self._state_t = 0.0
        self._answered_seq = -1
        self._frame: tuple[c.FrameHeader, np.ndarray] | None = None
        self._frame_raw: bytes | None = None
        self._last_valid: float | None = None
        self._episode_step: int | None = None
        self._safe_stopped = False
        self._state_stale = False
        self._publisher: Any = None
        self._session: Any = None
        self._last_command: c.Command | None = None
        self._recorder: Any = None
        self._grounded_now = False
        #: Counters and the actual control periods (s), for tests and the benchmark.
        self.stats: dict[str, Any] = {
            "commands": 0,
            "grounded": 0,
            "grounding_errors": 0,
            "safe_stops": 0,
            "resumed": 0,
            "busy_refreshes": 0,
            "episode_restarts": 0,
            "periods_s": [],
            "grounding_s": [],
            "act_s": [],
        }
        self.target = (
            None
            if self.link is None
            else GroundedTarget(
                self.link,
                config.vehicle,
                config.max_age_steps,
                config.ground_size,
                config.grounding_timeout_s,
                self.stats,
                on_result=self._on_grounding,
            )
        )

    # ------------------------------------------------------------------ public
    def stop(self) -> None:
        """Ask the loop to finish (thread-safe; SIGINT and SIGTERM in the main thread do the same)."""
        self._stop.set()

    def run(self) -> dict[str, Any]:
        """Connect, run the loop, then send a final zero-speed command and close everything."""
        import zenoh

        signals = contextlib.ExitStack()
        signals.enter_context(stop_on_signals(self._stop))
        bus = contextlib.ExitStack()
        try:
            if self.config.record is not None:
                from control_client.recorder import ControlRecorder

                self._recorder = ControlRecorder(self.config.record, self.config.vehicle).open()
                bus.callback(self._close_recorder)
            session = self._open_bus(bus)
            if session is None:
                return self.stats
            self._session = session
            try:
                self._declare(session, zenoh)
                log.info(
                    "control %s: %s policy seed %d, grounding %s, %s",
                    self.config.vehicle,
                    self.config.method,
                    self.config.seed,
                    self.config.grounding if self.uses_grounding else "none",
                    "lockstep" if self.config.lockstep else f"{self.config.rate_hz:g} Hz",
                )
                self._new_episode(None if self.config.lockstep else self._clock())
                if self.config.lockstep:
                    self._run_lockstep()
                else:
                    self._run_realtime()
            finally:
                self._publish(0.0, 0.0, "shutdown")
                # Closing right after a put can drop it: give the final command time to leave.
                time.sleep(FINAL_LINGER_S)
                log.info(
                    "control %s: stopped after %d commands; final zero-speed command sent",
                    self.config.vehicle,
                    self.stats["commands"],
                )
                bus.close()  # closes the session (and finishes the recording)
        finally:
            bus.close()  # already closed unless the session never opened
            if self.link is not None:
                self.link.close()
            signals.close()
        return self.stats

    # ------------------------------------------------------------------ bus
    def _close_recorder(self) -> None:
        recorder, self._recorder = self._recorder, None
        if recorder is not None:
            recorder.close()
            self.stats["recorded"] = recorder.counts

    def _now(self) -> float:
        """Sim (vehicle) time of the newest state, for what the recording logs between states."""
        return float(self._state.stamp_s) if self._state is not None else 0.0

    def _on_grounding(self, result: c.GroundingResult, frame_stamp_s: float | None) -> None:
        if self._recorder is not None:
            self._recorder.grounding(self._now(), result, frame_stamp_s)
            self._grounded_now = True

    def _open_bus(self, bus: contextlib.ExitStack) -> Any:
        """Open the Zenoh session on ``bus`` (``services.bus.open_session``), retrying every second until
        it opens or the client is stopped."""
        while not self._stop.is_set():
            try:
                return bus.enter_context(open_session(self.config.bus))
            except Exception as error:  # noqa: BLE001 - zenoh raises its own ZError
                log.warning(
                    "control %s: cannot open the Zenoh session (%s); retrying", self.config.vehicle, error
                )
                self._stop.wait(1.0)
        return None

    def _declare(self, session: Any, zenoh: Any) -> None:
        v = self.config.vehicle
        ring = zenoh.handlers.RingChannel
        self._camera = session.declare_subscriber(c.camera_key(v), ring(1))
        self._states = session.declare_subscriber(c.state_key(v), ring(1))
        put = self._events.put
        session.declare_subscriber(c.episode_key(v), lambda s: put(("episode", s.payload.to_bytes())))
        session.declare_subscriber(c.description_key(v), lambda s: put(("description", s.payload.to_bytes())))
        session.liveliness().declare_subscriber(
            c.sim_liveliness_key(v), lambda s: put(("sim_alive", s.kind == zenoh.SampleKind.PUT))
        )
        # Lockstep must not lose a command (the simulator waits for it); real time must never block.
        congestion = zenoh.CongestionControl.BLOCK if self.config.lockstep else zenoh.CongestionControl.DROP
        self._publisher = session.declare_publisher(c.command_key(v), congestion_control=congestion)
        self._token = session.liveliness().declare_token(c.control_liveliness_key(v))

    def _drain(self) -> None:
        """Take the newest state and frame (ring buffers of one) and handle queued events."""
        sample = self._states.try_recv()
        if sample is not None:
            try:
                self._state = c.decode_message(c.VehicleState, sample.payload.to_bytes())
                self._state_t = self._clock()
                if self._recorder is not None:
                    self._recorder.state(self._state)
            except c.ContractError as error:
                log.warning("control: dropped a bad state message: %s", error)
        sample = self._camera.try_recv()
        if sample is not None:
            self._take_frame(sample.payload.to_bytes())
        while True:
            try:
                kind, payload = self._events.get_nowait()
            except queue.Empty:
                break
            self._on_event(kind, payload)

    def _on_event(self, kind: str, payload: Any) -> None:
        if kind == "sim_alive":
            log.info(
                "control %s: simulator peer %s", self.config.vehicle, "up" if payload else "lost; waiting"
            )
            return
        try:
            if kind == "episode":
                event = c.decode_message(c.EpisodeEvent, payload)
                if self._recorder is not None:
                    self._recorder.event(self._now(), event)
                if event.event == "reset" and not self.config.lockstep:
                    log.info(
                        "control %s: new episode (task %s, seed %s)",
                        self.config.vehicle,
                        event.task,
                        event.seed,
                    )
                    self._new_episode(self._clock())
            elif kind == "description":
                self.description = c.decode_message(c.DescriptionMessage, payload).description
                log.info("control %s: new description %r", self.config.vehicle, self.description)
                self._new_episode(None if self.config.lockstep else self._clock())
        except c.ContractError as error:
            log.warning("control: dropped a bad %s message: %s", kind, error)

    def _take_frame(self, raw: bytes) -> None:
        """A new camera frame off the bus (decoded only when used)."""
        self._frame_raw, self._frame = raw, None
        if self._recorder is not None:
            self._recorder.frame(raw)

    def _frame_image(self) -> tuple[c.FrameHeader, np.ndarray] | None:
        """The newest frame, decoded on first use."""
        if self._frame is None and self._frame_raw is not None:
            try:
                self._frame = c.decode_frame(self._frame_raw)
            except c.ContractError as error:
                log.warning("control: dropped a bad frame: %s", error)
                self._frame_raw = None
        return self._frame

    # ------------------------------------------------------------------ loops
    def _run_realtime(self) -> None:
        period = 1.0 / self.config.rate_hz
        next_t = time.perf_counter()
        last_t: float | None = None
        while not self._stop.is_set():
            now = time.perf_counter()
            if last_t is not None:
                self.stats["periods_s"].append(now - last_t)
            last_t = now
            self._drain()
            self._realtime_step(self._clock())
            if self._done():
                return
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.perf_counter()  # overran: start the next period now rather than bursting

    def _realtime_step(self, now: float) -> None:
        if self.target is not None:
            self.target.age(1)
            self.target.poll(self._step)
            if self._step % self.config.refresh_every == 0:
                frame = self._frame_image()
                if frame is not None:
                    self.target.submit(frame[1], self.description, self._step, frame[0].stamp_s)
        if self.config.method == "vision_only" and self._step % self.config.refresh_every == 0:
            self._update_image()
        self._step += 1
        state = self._state
        stale = state is None or now - self._state_t > self.config.state_timeout_s
        if stale != self._state_stale:
            self._state_stale = stale
            if stale:
                log.warning(
                    "control %s: no vehicle state for %.1f s; holding commands",
                    self.config.vehicle,
                    self.config.state_timeout_s,
                )
            else:
                log.info("control %s: vehicle state back", self.config.vehicle)
        if not stale:
            self._check_episode(state, now)
            self._command(state, now)

    def _run_lockstep(self) -> None:
        progress = time.monotonic()
        resent = False
        # Lockstep still runs at the control rate: simulated time then tracks wall-clock time, so an
        # outage of the grounding server lasts as many control steps as it would on a real vehicle.
        period = 1.0 / self.config.rate_hz
        next_due = time.monotonic()
        while not self._stop.is_set():
            self._drain()
            state = self._state
            if state is None or state.seq == self._answered_seq or state.done:
                stalled = time.monotonic() - progress
                if stalled > LOCKSTEP_RESEND_S and not resent and self._last_command is not None:
                    # The command may have been lost (peer reconnecting): the simulator ignores duplicates.
                    self._publisher.put(c.encode_message(self._last_command))
                    resent = True
                if stalled > (LOCKSTEP_RESEND_S if self._last_command is None else LOCKSTEP_RESET_S):
                    # Its state was published before we could hear it (start-up, restarted simulator):
                    # ask it to restart the current episode (same seed: the same episode).
                    log.info(
                        "control %s: no simulator state for %.0f s; requesting an episode restart",
                        self.config.vehicle,
                        stalled,
                    )
                    self._session.get(c.reset_key(self.config.vehicle), payload=b"{}")
                    self.stats["episode_restarts"] += 1
                    progress, resent = time.monotonic(), False
                self._stop.wait(LOCKSTEP_POLL_S)
                continue
            progress, resent = time.monotonic(), False
            if progress < next_due:
                self._stop.wait(next_due - progress)
            next_due = max(next_due, progress) + period
            now = float(state.stamp_s)
            if not self._check_episode(state, now) and self.target is not None:
                self.target.age(1)
            if state.episode_step % self.config.refresh_every == 0:
                if self.target is not None:
                    self._ground_now(state)
                if self.config.method == "vision_only":
                    self._wait_frame(state)
                    self._update_image()
            self._answered_seq = state.seq
            self._command(state, now)
            if self._done():
                return

    def _check_episode(self, state: c.VehicleState, now: float) -> bool:
        """A state whose episode step went back (to 0) starts a new episode; True if it did."""
        previous, self._episode_step = self._episode_step, state.episode_step
        if previous is None or state.episode_step >= previous:
            return False
        self._new_episode(now, wait=self.config.lockstep)
        return True

    def _done(self) -> bool:
        return self.config.max_steps is not None and self.stats["commands"] >= self.config.max_steps

    # ------------------------------------------------------------------ grounding and z_t
    def _new_episode(self, now: float | None, wait: bool = False) -> None:
        """Clear the cache, the step counter and the grounder's session (``wait``: until it is cleared)."""
        self._step = 0
        self._last_valid = now
        self._image = None
        if self.target is not None:
            self.target.reset(wait)

    def _ground_now(self, state: c.VehicleState) -> None:
        """Lockstep refresh: ground this step's frame and wait for the answer."""
        frame = self._wait_frame(state)
        if frame is None:
            log.warning(
                "control %s: no frame for state %d within %.1f s",
                self.config.vehicle,
                state.seq,
                self.config.frame_timeout_s,
            )
            return
        self.target.ground_now(frame[1], self.description, frame[0].stamp_s)

    def _wait_frame(self, state: c.VehicleState) -> tuple[c.FrameHeader, np.ndarray] | None:
        """Lockstep: the frame of this state (the simulator publishes both with the same ``seq``)."""
        deadline = time.monotonic() + self.config.frame_timeout_s
        while not self._stop.is_set():
            frame = self._frame_image()
            if frame is not None and frame[0].seq >= state.seq:
                return frame
            if time.monotonic() > deadline:
                return None
            self._stop.wait(LOCKSTEP_POLL_S)
            sample = self._camera.try_recv()
            if sample is not None:
                self._take_frame(sample.payload.to_bytes())
        return None

    def _update_image(self) -> None:
        """Vision-Only: the newest frame at the policy's image size, channels first."""
        frame = self._frame_image()
        if frame is None:
            return
        import cv2

        small = cv2.resize(frame[1], VISION_IMAGE_SIZE, interpolation=cv2.INTER_AREA)
        self._image = np.ascontiguousarray(small.transpose(2, 0, 1))

    # ------------------------------------------------------------------ commands
    def _observation(self, state: c.VehicleState) -> np.ndarray | dict[str, np.ndarray]:
        o_env = np.asarray(state.o_env, dtype=np.float32)
        if o_env.shape[0] != self.runner.o_env_dim:
            raise c.ContractError(
                f"VehicleState.o_env has {o_env.shape[0]} values, the policy expects {self.runner.o_env_dim}"
            )
        if self.runner.is_dict:
            image = self._image
            if image is None:
                image = np.zeros((3, VISION_IMAGE_SIZE[1], VISION_IMAGE_SIZE[0]), dtype=np.uint8)
            return {"state": o_env, "image": image}
        z = self.target.z if self.target is not None else c.null_target_state()
        return np.concatenate([o_env, z]).astype(np.float32)

    def _command(self, state: c.VehicleState, now: float) -> None:
        if self.target is not None:
            if self._last_valid is None:
                self._last_valid = now
            if self.target.valid:
                self._last_valid = now
                if self._safe_stopped:
                    self._safe_stopped = False
                    self.stats["resumed"] += 1
                    log.info("control %s: target grounded again; resuming", self.config.vehicle)
            elif not self._safe_stopped and now - self._last_valid > self.config.safe_stop_after_s:
                self._safe_stopped = True
                self.stats["safe_stops"] += 1
                log.warning(
                    "control %s: SAFE STOP: no valid target for %.1f s; commanding zero speed",
                    self.config.vehicle,
                    self.config.safe_stop_after_s,
                )
        if self._safe_stopped:
            self._publish(0.0, 0.0, "safe_stop", state.seq)
            return
        try:
            observation = self._observation(state)
        except c.ContractError as error:
            log.error("control %s: %s", self.config.vehicle, error)
            self._publish(0.0, 0.0, "safe_stop", state.seq)
            return
        if self._recorder is not None and self.target is not None:
            if not self._grounded_now:  # a result just recorded carries its own z_t
                self._recorder.z_t(self._now(), self.target.z)
            self._grounded_now = False
        started = time.perf_counter()
        action = self.runner.act(observation)
        self.stats["act_s"].append(time.perf_counter() - started)
        self._publish(float(action[0]), float(action[1]), "policy", state.seq)

    def _publish(self, delta: float, v_cmd: float, source: str, seq: int | None = None) -> None:
        if self._publisher is None:
            return
        if seq is None:
            seq = self._state.seq if self._state is not None else 0
        command = c.Command(vehicle=self.config.vehicle, seq=seq, delta=delta, v_cmd=v_cmd, source=source)
        self._publisher.put(c.encode_message(command))
        self._last_command = command
        self.stats["commands"] += 1
        if self._recorder is not None:
            self._recorder.command(self._now(), command)

    # ------------------------------------------------------------------ misc
    @staticmethod
    def _clock() -> float:
        return time.monotonic()


def run_control(config: ControlConfig) -> dict[str, Any]:
    """``sgnav control run``: build the client and run it until stopped."""
    import torch

    torch.set_num_threads(1)
    return ControlClient(config).run()
