"""SIGTERM and SIGHUP handled like Ctrl-C (SIGINT) by the command-line tools.

Python turns SIGINT into :class:`KeyboardInterrupt`, so the tools' Ctrl-C paths close their
outputs (a bag with its metadata, checkpoints written so far). SIGTERM and SIGHUP, by default,
kill the process on the spot -- and SIGTERM is what ``timeout``, ``systemd``, ``docker stop`` and
job schedulers send, SIGHUP what a closed terminal or a dropped ssh session sends. Inside
:func:`terminate_as_interrupt` both raise :class:`Terminated` in the main thread instead: a
KeyboardInterrupt subclass, so every existing ``except KeyboardInterrupt`` / ``finally`` cleanup
runs unchanged, and the tool can still tell which signal stopped it (:func:`exit_status`).

:func:`deferred` is for the short sections that must not be cut in half (closing a bag): any of
the three signals arriving inside it is raised when it ends.

The module has no ROS dependency; rtm3d_ros uses it too.
"""
from __future__ import annotations

import contextlib
import signal
import threading
from dataclasses import dataclass
from types import FrameType
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Union

__all__ = ["TERMINATION_SIGNALS", "Terminated", "TerminationState", "deferred", "exit_status", "interrupt_name",
           "interrupt_signum", "terminate_as_interrupt"]

#: The signals treated like SIGINT (SIGHUP does not exist on Windows).
TERMINATION_SIGNALS: tuple = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))

_Handler = Union[Callable[[int, Optional[FrameType]], Any], int, None]


class Terminated(KeyboardInterrupt):
    """SIGTERM/SIGHUP, raised in the main thread where Python would raise KeyboardInterrupt for SIGINT."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def interrupt_signum(exc: BaseException) -> int:
    """The signal behind a KeyboardInterrupt: :class:`Terminated`'s, else SIGINT's."""
    return exc.signum if isinstance(exc, Terminated) else int(signal.SIGINT)


def interrupt_name(exc: BaseException) -> str:
    """``SIGTERM`` / ``SIGHUP`` for :class:`Terminated`, ``SIGINT`` for a plain KeyboardInterrupt."""
    return signal.Signals(interrupt_signum(exc)).name


def exit_status(exc: BaseException) -> int:
    """128 + the signal number, the shell's convention: 130 SIGINT, 143 SIGTERM, 129 SIGHUP."""
    return 128 + interrupt_signum(exc)


@dataclass
class TerminationState:
    """What :func:`terminate_as_interrupt` saw: the first termination signal, if one came."""

    signum: Optional[int] = None

    @property
    def received(self) -> bool:
        return self.signum is not None


def _in_main_thread() -> bool:
    # signal.signal only works there; elsewhere (a tool run from a worker thread) leave signals alone.
    return threading.current_thread() is threading.main_thread()


_DEFERRING: List[List[int]] = []  # stack of pending-signal lists, one per active deferred() block


@contextlib.contextmanager
def terminate_as_interrupt(signals: Sequence[int] = TERMINATION_SIGNALS) -> Iterator[TerminationState]:
    """Inside the block, ``signals`` raise :class:`Terminated` like SIGINT raises KeyboardInterrupt.

    Only the first one raises: a repeated SIGTERM (some supervisors send several before SIGKILL)
    must not cut short the cleanup the first one started. A signal that is ignored (``nohup``) stays
    ignored. The previous handlers are restored on exit.
    """
    state = TerminationState()
    if not _in_main_thread():
        yield state
        return

    def handler(signum: int, frame: Optional[FrameType]) -> None:
        if _DEFERRING:
            _DEFERRING[-1].append(signum)
            return
        if state.received:
            return
        state.signum = signum
        raise Terminated(signum)

    previous: Dict[int, _Handler] = {}
    try:
        for signum in signals:
            # SIG_IGN: ignored on purpose (``nohup`` ignores SIGHUP so a job outlives its terminal).
            # None: a handler installed from C (rclpy's, say) that Python could not put back.
            # Either way the signal stays as it is.
            if signal.getsignal(signum) not in (signal.SIG_IGN, None):
                previous[signum] = signal.signal(signum, handler)
        yield state
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT (and, inside :func:`terminate_as_interrupt`, SIGTERM/SIGHUP) until the block ends.

    For work that is worse off interrupted than finished late, such as writing a bag's index and
    metadata. A signal that arrived meanwhile is raised right after the block, as it would have
    been raised inside it.
    """
    if not _in_main_thread() or signal.getsignal(signal.SIGINT) is None:  # None: SIGINT owned from C
        yield
        return
    pending: List[int] = []

    def hold_sigint(signum: int, frame: Optional[FrameType]) -> None:
        pending.append(signum)

    old_sigint = signal.signal(signal.SIGINT, hold_sigint)
    _DEFERRING.append(pending)
    try:
        yield
    finally:
        _DEFERRING.pop()
        signal.signal(signal.SIGINT, old_sigint)
    if pending:
        # Through the handler that would have run, so a termination still raises only once.
        first = pending[0]
        handler = old_sigint if first == signal.SIGINT else signal.getsignal(first)
        if callable(handler):
            handler(first, None)
        elif handler == signal.SIG_DFL and first == signal.SIGINT:
            raise KeyboardInterrupt
