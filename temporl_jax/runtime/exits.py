"""One error path for every command line: expected errors as one line and an exit status.

``run_command(main, argv, prog=...)`` is how each entry point runs
(``python -m temporl_jax pulse / optimum / control``, ``control.sim`` and
``python -m experiments.sweep / robust / baselines / drift / report /
bench``): the errors that bad input and the operating system give are
printed as one line naming the thing, never a traceback:

- a bad value or file (``ValueError`` and the project's errors built on it:
  ``SpectrumError``, ``FormatError``, ``ExportError``, ``CheckpointError``,
  ``LogError``; a truncated zip; ``MemoryError``): exit 2;
- the operating system's (``OSError``: a missing file or folder, a
  directory given as a file, no permission, a full or read-only disk),
  naming the path and what to do: exit 2;
- Ctrl-C: exit 130; SIGTERM: exit 143 (raised as ``Terminated``, a
  ``KeyboardInterrupt``, so that whatever stops on Ctrl-C stops the same
  way, e.g. the control loop logs a ``stop`` event); a command's own
  ``exit_status`` on the interrupt (the sweep's ``Stopped``) is kept.

``argparse`` errors and a command's own exit status pass through. Any other
exception is a bug, and keeps its traceback.
"""

from __future__ import annotations

import errno
import signal
import sys
import threading
import zipfile

__all__ = ["run_command", "Terminated", "describe"]

BAD_INPUT = 2


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is (``run_command`` installs the handler)."""

    reason = "terminated (SIGTERM)"
    exit_status = 143


def _on_sigterm(signum, frame):
    raise Terminated()


_STORAGE = {errno.ENOSPC: "free space", errno.EROFS: "make it writable", errno.EDQUOT: "free space (quota)"}


def describe(e: BaseException) -> str:
    """The one line an expected error becomes (without ``error: ``)."""
    if isinstance(e, OSError):
        what = e.strerror or type(e).__name__
        where = " -> ".join(str(f) for f in (e.filename, e.filename2) if f is not None)
        line = f"{what}: {where}" if where else (str(e) or what)
        if e.errno in _STORAGE:
            line += f"; {_STORAGE[e.errno]} and run the same command again"
        return line
    if isinstance(e, MemoryError):
        return f"out of memory ({e or 'MemoryError'}); ask for less (fewer shots, seeds, starts or episodes)"
    lines = str(e).strip().splitlines()
    text = lines[0] if lines else ""
    return f"{type(e).__name__}: {text}" if isinstance(e, (zipfile.BadZipFile, EOFError)) or not text else text


def run_command(main, argv=None, *, prog: str = "") -> int:
    """``main(argv)``'s exit status with the expected errors as one line on
    stderr (module docstring). ``None`` (or a non-integer such as the
    benchmark's figures) is 0."""
    previous = None
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    who = f"{prog}: " if prog else ""
    try:
        code = main(argv)
    except KeyboardInterrupt as e:
        reason = getattr(e, "reason", None) or "interrupted (Ctrl-C)"
        print(f"{who}stopped: {reason}", file=sys.stderr, flush=True)
        status = getattr(e, "exit_status", None)
        return status() if callable(status) else status if isinstance(status, int) else 130
    except (ValueError, OSError, MemoryError, zipfile.BadZipFile, EOFError) as e:
        print(f"{who}error: {describe(e)}", file=sys.stderr, flush=True)
        return BAD_INPUT
    finally:  # (a command that set its own handler meanwhile, e.g. the sweep's SIG_IGN, keeps it)
        if previous is not None and signal.getsignal(signal.SIGTERM) is _on_sigterm:
            signal.signal(signal.SIGTERM, previous)
    return code if isinstance(code, int) and not isinstance(code, bool) else 0
