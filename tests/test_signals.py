"""services.signals: SIGINT/SIGTERM set a stop event without ever blocking in the signal handler."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from services.signals import stop_on_signals


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_sets_the_stop_event(signum: int) -> None:
    stop = threading.Event()
    with stop_on_signals(stop):
        os.kill(os.getpid(), signum)
        assert stop.wait(5.0), "the signal did not set the stop event"


def test_a_signal_that_arrives_while_the_event_lock_is_held_does_not_deadlock() -> None:
    # The main thread inside Event.wait holds the event's lock at moments; a handler that called
    # Event.set there would wait for that lock forever. Hold it on purpose while the signal arrives.
    stop = threading.Event()
    with stop_on_signals(stop):
        with stop._cond:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the handler runs in this thread, at a bytecode boundary in here
        assert stop.wait(5.0)


def test_the_previous_handlers_come_back_after_the_block() -> None:
    def mine(signum, frame) -> None:  # noqa: ARG001
        pass

    previous = signal.signal(signal.SIGTERM, mine)
    # Whatever SIGINT did before (Python's handler, or SIG_IGN under nohup or a background shell job).
    interrupt_before = signal.getsignal(signal.SIGINT)
    try:
        with stop_on_signals(threading.Event()):
            assert signal.getsignal(signal.SIGTERM) is not mine
            assert signal.getsignal(signal.SIGINT) is not interrupt_before
        assert signal.getsignal(signal.SIGTERM) is mine
        assert signal.getsignal(signal.SIGINT) is interrupt_before
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_outside_the_main_thread_it_installs_nothing() -> None:
    before = signal.getsignal(signal.SIGTERM)
    seen: list[object] = []

    def worker() -> None:
        with stop_on_signals(threading.Event()) as stop:
            seen.append(signal.getsignal(signal.SIGTERM))
            seen.append(stop.is_set())

    thread = threading.Thread(target=worker)
    thread.start()
    thread.join(5.0)
    assert seen == [before, False]
