"""Per-session (per-vehicle) state shared by ``POST /ground``, ``/sessions`` and the Zenoh stream.

A session id is a vehicle id (``services.contract.VEHICLE_ID_PATTERN``). It keys the Grounder's
target-state cache (so z_t's cache age works across calls) and the description being grounded. A new
description for a session resets its cache: the old target's box says nothing about the new one.
Calls of one session are serialised; different sessions run concurrently. Sessions idle longer than
``ttl_s`` expire; beyond ``max_sessions`` the least recently used one is dropped.
"""

from __future__ import annotations

import re
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from grounding_service.pipeline import Grounder
from grounding_service.server.errors import RequestInputError
from services.contract import VEHICLE_ID_PATTERN, DescriptionMessage, GroundingResult

_SESSION_ID = re.compile(VEHICLE_ID_PATTERN)


def check_session_id(session: str, field_name: str = "session") -> str:
    """``session`` if it is a valid session/vehicle id, else a 422 naming it."""
    if not isinstance(session, str) or not _SESSION_ID.fullmatch(session):
        raise RequestInputError(
            f"{field_name} {str(session)[:80]!r} is invalid: use 1-64 letters, digits, '_', '-' (e.g. asv0)",
            field_name,
        )
    return session


def check_description(description: str, session: str | None = None) -> str:
    """The description if the wire contract accepts it (1-2000 characters, not blank), else a 422."""
    if not description or not description.strip():
        raise RequestInputError(
            "description is empty: say which target to find, e.g. 'the red buoy'", "description"
        )
    try:
        description.encode("utf-8")
    except UnicodeEncodeError as error:
        raise RequestInputError(
            f"description has invalid Unicode at character {error.start} (a lone surrogate): send UTF-8 text",
            "description",
        ) from None
    try:
        DescriptionMessage(vehicle=session or "check", description=description)
    except ValueError as error:
        reason = str(error).splitlines()[-1].strip() if str(error) else "invalid"
        raise RequestInputError(
            f"description ({len(description)} characters) is invalid: {reason}", "description"
        ) from None
    return description


@dataclass
class SessionInfo:
    """What the server remembers of one session."""

    session: str
    description: str | None
    frames: int
    idle_s: float
    expires_in_s: float


@dataclass
class _Record:
    description: str | None
    last_used: float
    frames: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)


class GroundingSessions:
    """Thread-safe session table in front of one :class:`Grounder`."""

    def __init__(
        self,
        grounder: Grounder,
        ttl_s: float,
        max_sessions: int,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.grounder = grounder
        self.ttl_s = float(ttl_s)
        self.max_sessions = int(max_sessions)
        self._clock = clock
        self._records: OrderedDict[str, _Record] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._records)

    def _record(self, session: str, create: bool = True) -> _Record | None:
        now = self._clock()
        evicted: list[str] = []
        with self._lock:
            record = self._records.get(session)
            if record is None:
                if not create:
                    return None
                record = self._records[session] = _Record(description=None, last_used=now)
                while len(self._records) > self.max_sessions:
                    evicted.append(self._records.popitem(last=False)[0])
            else:
                self._records.move_to_end(session)
                record.last_used = now
        for name in evicted:
            self.grounder.reset_session(name)
        return record

    def set_description(self, session: str, description: str) -> SessionInfo:
        """Set the description grounded for ``session``; a changed one resets the session's target cache."""
        check_session_id(session)
        check_description(description, session)
        record = self._record(session)
        assert record is not None
        with record.lock:
            if record.description != description:
                self.grounder.reset_session(session)
                record.description = description
        info = self.info(session)
        assert info is not None
        return info

    def ground(self, image: np.ndarray, description: str | None, session: str | None) -> GroundingResult:
        """Ground one frame; ``description=None`` uses the session's current description.

        Raises:
            RequestInputError: no description given and none set for the session.
            services.errors.InputError: the Grounder refused the image or the description.
        """
        if session is None:
            if description is None:
                raise RequestInputError(
                    "description is missing: send a 'description' (or a 'session' whose description is set)",
                    "description",
                )
            return self.grounder.ground(image, description, session=None)
        check_session_id(session)
        record = self._record(session)
        assert record is not None
        with record.lock:
            wanted = description if description is not None else record.description
            if wanted is None:
                raise RequestInputError(
                    f"description is missing: session {session!r} has none yet; send a 'description' or "
                    f"PUT /sessions/{session}/description",
                    "description",
                )
            if wanted != record.description:
                check_description(wanted, session)  # refuse before the cache is reset
                self.grounder.reset_session(session)
            # The description is committed only once grounded: a refused one leaves the old one in place.
            result = self.grounder.ground(image, wanted, session=session)
            record.description = wanted
            record.frames += 1
            record.last_used = self._clock()
        return result

    def current_description(self, session: str) -> str | None:
        """The description set for ``session``, or None (does not create the session)."""
        with self._lock:
            record = self._records.get(session)
            return None if record is None else record.description

    def info(self, session: str) -> SessionInfo | None:
        """What is remembered of ``session``, or None."""
        now = self._clock()
        with self._lock:
            record = self._records.get(session)
            if record is None:
                return None
            idle = max(0.0, now - record.last_used)
            return SessionInfo(session, record.description, record.frames, idle, max(0.0, self.ttl_s - idle))

    def drop(self, session: str) -> bool:
        """Forget ``session`` and its target cache; True if it existed."""
        with self._lock:
            existed = self._records.pop(session, None) is not None
        self.grounder.reset_session(session)
        return existed

    def expire(self, now: float | None = None) -> int:
        """Drop sessions idle longer than ``ttl_s``; returns how many."""
        now = self._clock() if now is None else now
        with self._lock:
            stale = [name for name, record in self._records.items() if now - record.last_used > self.ttl_s]
            for name in stale:
                del self._records[name]
        for name in stale:
            self.grounder.reset_session(name)
        self.grounder.expire_sessions()
        return len(stale)
