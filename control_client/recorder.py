"""``sgnav control run --record FILE.mcap``: what the control client receives and sends, as an MCAP file.

The recording is :mod:`services.recording`'s (ROS 2 profile, the channels of ``sgnav demo --record``):
the camera frames the client takes from the bus (as ``CompressedImage``: a ``jpeg`` frame's own JPEG, an
``rgb8`` frame encoded), the vehicle states (``Odometry`` and the trajectory), every command it publishes
(``Twist``), the grounding results it gets back with their boxes (``Detection2DArray``, z_t and image
annotations), the z_t the policy acted on between results, and the episode events it hears. Log time is
sim (vehicle) time: a frame's own stamp, a state's stamp, and for a command, a grounding result or an
event the stamp of the newest state the client holds. The client has no ground truth, so there is no
scene map (``sgnav up --record`` draws one from the loop's scene).

The control loop only enqueues; one worker thread encodes and writes, so recording never slows the loop.
A write error stops the recording (logged once) but never the client. The file is finished when the
client stops, however it stops; a killed process leaves no file (``services.files.atomic_path``).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services import contract as c

log = logging.getLogger("sgnav.control")
#: Frames waiting for the worker beyond this are dropped (and counted): commands and states never are.
MAX_PENDING_FRAMES = 8
_STOP = object()


class ControlRecorder:
    """One control run's MCAP recording (see the module docstring); ``open()`` ... ``close()``.

    Args:
        path: The ``.mcap`` file to write.
        vehicle: The vehicle id (the topics' namespace).
    """

    def __init__(self, path: str | Path, vehicle: str) -> None:
        from services.recording import Recorder

        self.path = Path(path)
        self.recorder = Recorder(self.path, vehicle=vehicle)
        #: What was queued per kind, frames dropped because the writer fell behind, and write errors.
        self.stats: dict[str, int] = {"frames_dropped": 0, "errors": 0}
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._pending_frames = 0
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None
        self._failed: BaseException | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> ControlRecorder:
        """Create the file (a temporary name until ``close``) and start the writer thread."""
        self.recorder.open()
        self._worker = threading.Thread(target=self._work, name="control-recorder", daemon=True)
        self._worker.start()
        return self

    def close(self) -> Path | None:
        """Write what is queued, finish the file and move it into place (None if recording failed)."""
        if self._worker is None:
            return None
        self._queue.put(_STOP)
        self._worker.join()
        self._worker = None
        if self._failed is not None:
            self.recorder.abort()
            log.error("control: the recording %s failed (%s); no file written", self.path, self._failed)
            return None
        path = self.recorder.close()
        log.info("control: recorded %s (%s)", path, ", ".join(f"{k} {n}" for k, n in self.counts.items()))
        return path

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per channel (``services.recording.CHANNELS``)."""
        return dict(self.recorder.counts)

    # ------------------------------------------------------------------ the loop's side (enqueue only)
    def frame(self, payload: bytes) -> None:
        """A camera frame as it came off the bus (``services.contract`` frame codec)."""
        with self._lock:
            if self._pending_frames >= MAX_PENDING_FRAMES:
                self.stats["frames_dropped"] += 1
                return
            self._pending_frames += 1
        self._queue.put(("frame", payload))

    def state(self, state: c.VehicleState) -> None:
        self._queue.put(("state", state))

    def command(self, t: float, command: c.Command) -> None:
        self._queue.put(("command", t, command))

    def grounding(self, t: float, result: c.GroundingResult, frame_stamp_s: float | None) -> None:
        self._queue.put(("grounding", t, result, frame_stamp_s))

    def z_t(self, t: float, z_t: Sequence[float]) -> None:
        self._queue.put(("z_t", t, [float(v) for v in z_t]))

    def event(self, t: float, event: c.EpisodeEvent | dict) -> None:
        self._queue.put(("event", t, event))

    # ------------------------------------------------------------------ the worker
    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if item[0] == "frame":
                with self._lock:
                    self._pending_frames -= 1
            if self._failed is not None:
                continue
            try:
                self._write(item)
            except c.ContractError as error:  # a bad frame: skip it, keep recording
                self.stats["errors"] += 1
                log.warning("control: not recorded: %s", error)
            except Exception as error:  # noqa: BLE001 - disk full, closed file...: stop recording only
                self._failed = error
                log.error("control: recording to %s stopped: %s", self.path, error)

    def _write(self, item: tuple) -> None:
        kind, rec = item[0], self.recorder
        if kind == "frame":
            header, pixels = c.decode_frame_header(item[1])
            size = (header.width, header.height)
            if header.encoding == "jpeg":
                rec.write(rec.messages.compressed_frame(header.stamp_s, pixels, header.frame_id, size))
            else:
                rgb = np.frombuffer(pixels, np.uint8).reshape(header.height, header.width, 3)
                rec.write_frame(header.stamp_s, rgb, header.frame_id)
        elif kind == "state":
            rec.write_state(item[1].stamp_s, item[1])
        elif kind == "command":
            rec.write_command(item[1], item[2])
        elif kind == "grounding":
            rec.write_grounding(item[1], item[2], item[3])
        elif kind == "z_t":
            rec.write_z_t(item[1], item[2])
        elif kind == "event":
            rec.write_event(item[1], item[2])
