"""How a sweep on the command line stops: a signal, or a disk that is full.

A sweep runs for days, so it is stopped by Ctrl-C (SIGINT) or a scheduler's
SIGTERM, and its disk can fill up. Both used to end badly: a KeyboardInterrupt
raised wherever the main thread was could land inside orbax's wait for its
background save, so the process exited with that save's threads still
running ("terminate called without an active exception", exit 134), and
SIGTERM had no handler at all; a full disk printed some 340 lines of orbax's
thread tracebacks before the one message that matters.

``StopRequest`` (installed by ``python -m experiments.sweep`` only; a sweep
run from Python keeps Python's own SIGINT): the first SIGINT or SIGTERM asks
the sweep to stop at its next safe point, right after a chunk and its
checkpoint (``check``, called from the runner's per-chunk callback and
between groups); a second one stops at once; later ones are ignored while the
sweep cleans up (the runner's final save, the checkpoint manager's close, the
lock), and so are all once ``Stopped`` (a KeyboardInterrupt) is raised. It
reaches the command line, which waits for the threads still writing and
exits 128 + the signal number (130 for SIGINT, 143 for SIGTERM); run as the
process's command (``main()`` without arguments) it keeps ignoring signals
until the process has exited, a call from Python gets its handlers back.

``storage_problem`` recognises a full or read-only disk in an exception
(Python's OSError, or orbax's ValueError carrying TensorStore's message), and
``QuietStorageErrors`` keeps orbax's and asyncio's log records about it (and
the unraisable "Event loop is closed" errors of TensorStore's callbacks that
follow a failed save) off the terminal, so the sweep prints that error once,
in one line.
"""

from __future__ import annotations

import errno
import logging
import re
import signal
import sys
import threading
import time

__all__ = ["Stopped", "StopRequest", "STOP", "storage_problem", "QuietStorageErrors", "wait_for_threads"]


class Stopped(KeyboardInterrupt):
    """The sweep stopped because of signal ``signum`` (SIGINT or SIGTERM)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


class StopRequest:
    """SIGINT / SIGTERM handling of a sweep (see the module docstring)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum = None  # the first signal received, None: none yet
        self.received = 0
        self.stopping = False  # Stopped raised: the sweep is cleaning up, signals are ignored
        self._log = print
        self._previous = {}

    def install(self, log=print) -> bool:
        """Handle SIGINT and SIGTERM from now on; False (nothing installed)
        outside the main thread, where Python cannot."""
        self.signum, self.received, self.stopping, self._log = None, 0, False, log
        if threading.current_thread() is not threading.main_thread():
            return False
        for s in self.SIGNALS:
            previous = signal.signal(s, self._handle)
            self._previous.setdefault(s, previous)  # installed twice: the handler from before the first
        return True

    def uninstall(self):
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}
        self.signum, self.stopping = None, False

    def _handle(self, signum, frame):
        self.received += 1
        name = signal.Signals(signum).name
        if self.stopping:  # cleaning up (the runner's save, orbax's writers, the lock): not interrupted
            self._log(f"\n[sweep] {name}: already stopping, waiting for the checkpoint writers")
        elif self.signum is None:
            self.signum = signum
            self._log(f"\n[sweep] {name}: stopping after the current chunk and its checkpoint "
                      f"({'Ctrl-C' if signum == signal.SIGINT else 'SIGTERM'} again: stop at once)")
        else:
            self._log(f"\n[sweep] {name} again: stopping now")
            self.stopping = True
            raise Stopped(signum)

    def ignore(self):
        """Ignore SIGINT and SIGTERM from now on, also while the interpreter shuts
        down (it resets Python handlers to the default, which kills the process,
        but keeps an ignore)."""
        for s in self.SIGNALS:
            signal.signal(s, signal.SIG_IGN)
        self.stopping = True

    def check(self):
        """Raise ``Stopped`` if a signal asked the sweep to stop (a no-op otherwise)."""
        if self.signum is not None:
            self.stopping = True
            raise Stopped(self.signum)


STOP = StopRequest()  # the command line's; check() does nothing unless its handlers caught a signal


def wait_for_threads(timeout: float = 60.0) -> list[str]:
    """Join the live non-daemon threads (orbax's savers) for up to ``timeout``
    seconds in all; returns the names of those still running after it."""
    deadline = time.monotonic() + timeout
    for t in threading.enumerate():
        if t is not threading.main_thread() and not t.daemon and t.is_alive():
            t.join(max(0.0, deadline - time.monotonic()))
    return [t.name for t in threading.enumerate()
            if t is not threading.main_thread() and not t.daemon and t.is_alive()]


# The disk errors, as Python's errno and as TensorStore words them inside orbax's ValueErrors.
_STORAGE_ERRNO = {errno.ENOSPC: "No space left on device", errno.EDQUOT: "Disk quota exceeded",
                  errno.EROFS: "Read-only file system"}
_FILE = re.compile(r'(?:local file|Failed writing:?) "([^"]+)"')


def storage_problem(e: BaseException) -> str | None:
    """One line naming the file and the disk error where ``e`` is a full disk,
    an exceeded quota or a read-only file system (chained causes included); else None."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        what = _STORAGE_ERRNO.get(getattr(e, "errno", None))
        text = str(e)
        what = what or next((w for w in _STORAGE_ERRNO.values() if w in text), None)
        if what:
            path = getattr(e, "filename", None) or next(iter(_FILE.findall(text)), None)
            where = f" writing {path}" if path else ""
            return f"{what}{where}"
        e = e.__cause__ or e.__context__
    return None


class QuietStorageErrors(logging.Filter):
    """Drops log records that report a full or read-only disk (orbax's writer
    threads log one, with a traceback, per array and thread); every other
    record passes. ``dropped`` counts them."""

    LOGGERS = ("absl", "asyncio")

    def __init__(self):
        super().__init__()
        self.dropped = 0

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        if record.exc_info and record.exc_info[1] is not None:
            text += " " + str(record.exc_info[1])
        if any(w in text for w in _STORAGE_ERRNO.values()):
            self.dropped += 1
            return False
        return True

    @classmethod
    def install(cls) -> "QuietStorageErrors":
        """The filter on orbax's and asyncio's loggers, attached once per
        process, and ``sys.unraisablehook`` wrapped by ``_quiet_closed_loop``."""
        found = [f for f in logging.getLogger(cls.LOGGERS[0]).filters if isinstance(f, cls)]
        quiet = found[0] if found else cls()
        for name in cls.LOGGERS:
            logger = logging.getLogger(name)
            if quiet not in logger.filters:
                logger.addFilter(quiet)
        if not getattr(sys.unraisablehook, "quiet_closed_loop", False):
            sys.unraisablehook = _quiet_closed_loop(sys.unraisablehook)
        return quiet


def _quiet_closed_loop(hook):
    """``hook`` but for RuntimeError("Event loop is closed"): after a failed
    save, TensorStore's write callbacks still call into orbax's event loop,
    which has closed, each an unraisable exception with its traceback (some
    290 lines on a full disk, after the one message that matters)."""
    def quiet(unraisable):
        e = unraisable.exc_value
        if isinstance(e, RuntimeError) and str(e) == "Event loop is closed":
            return
        hook(unraisable)
    quiet.quiet_closed_loop = True
    return quiet
