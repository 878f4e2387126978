"""SIGINT/SIGTERM as a ``threading.Event``, for the services' long-running loops.

A Python signal handler runs in the main thread between two bytecodes, possibly while that thread is
inside ``Event.wait`` holding the event's internal lock; calling ``Event.set`` from the handler then
blocks on that lock forever (and so does every later signal's handler), which leaves SIGKILL as the
only way out. Here the handler only writes a byte to a pipe, a syscall that takes no Python lock, and
a watcher thread sets the event.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterable, Iterator

#: The signals a service stops on: Ctrl-C and what ``docker stop``, systemd and ``sgnav up`` send.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_on_signals(
    stop: threading.Event, signals: Iterable[int] = STOP_SIGNALS
) -> Iterator[threading.Event]:
    """While in the block, each of ``signals`` sets ``stop``; the previous handlers come back after.

    Signal handlers can only be installed from the main thread; elsewhere (a service run inside a test
    or an application's worker thread) this does nothing and the caller stops the loop itself.
    """
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    read_fd, write_fd = os.pipe()

    def on_signal(signum: int, frame: object) -> None:  # noqa: ARG001 - signal handler signature
        with contextlib.suppress(OSError):
            os.write(write_fd, bytes((signum & 0xFF,)))

    def watch() -> None:
        while True:
            try:
                data = os.read(read_fd, 64)
            except OSError:
                return
            if not data or 0 in data:  # end of file, or the block has ended
                return
            stop.set()

    watcher = threading.Thread(target=watch, name="stop-on-signals", daemon=True)
    watcher.start()
    previous = {sig: signal.signal(sig, on_signal) for sig in signals}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        os.write(write_fd, b"\0")
        watcher.join(timeout=1.0)
        os.close(write_fd)
        os.close(read_fd)
