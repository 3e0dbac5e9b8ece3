"""Stopping a run cleanly on a signal, and what the stop leaves behind.

While a run runs in the main thread, :class:`StopRequest` catches the signals of
:data:`SIGNALS`: Ctrl-C's SIGINT and SIGTERM (what a batch scheduler, ``kill`` or a
container stop sends). The first only asks the run to stop: the loop finishes its step
and, at the next clean point, raises :class:`KeyboardInterrupt`; the run then writes a
checkpoint and ``state/interrupted.h5`` (:func:`keep_interrupted_state`), seals its
outputs and says how to resume. A second signal raises at once, inside a step: the last
checkpoint is then what a resume continues from. :attr:`StopRequest.signal` says which
signal stopped the run, for the exit code (130 for SIGINT, 143 for SIGTERM, as a shell
reports them: :data:`EXIT_CODES`).

The run takes a signal over only from the handler a plain process has
(:data:`SIGNALS`: Python's ``default_int_handler`` for SIGINT, or the system default
``SIG_DFL`` — which a library such as gmsh may leave behind —, ``SIG_DFL`` for SIGTERM)
and puts that one back at the end. A signal someone else handles (a Dask worker, a
debugger) is left to them, and an ignored one (``SIG_IGN``: a process started in the
background of a non-interactive shell, under ``nohup`` or by some CI runners, inherits
SIGINT ignored) stays ignored: the run says so in its log (:attr:`StopRequest.left`). So
does a signal *blocked* in the process's signal mask, which a process inherits from the
thread that started it as it inherits an ignored one: its handler is installed, but the
signal waits, undelivered, until the mask lets it through (a test raising SIGINT then sees
no stop, "DID NOT RAISE").
"""

from __future__ import annotations

import shutil
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from dem.rundir import RunDirectory

__all__ = ["EXIT_CODES", "SIGNALS", "StopRequest", "keep_interrupted_state"]

#: The signals a run turns into a stop request, each with the handlers it takes over from
#: (a plain process's; any other is someone else's, and is left alone).
SIGNALS: dict[signal.Signals, tuple[object, ...]] = {
    signal.SIGINT: (signal.default_int_handler, signal.SIG_DFL),
    signal.SIGTERM: (signal.SIG_DFL,),
}
#: The exit code of a run each signal stopped: 128 + the signal's number, as a shell reports.
EXIT_CODES: dict[signal.Signals, int] = {number: 128 + int(number) for number in SIGNALS}

_MESSAGE = (
    "\ninterrupt: the run stops after this step and saves its state "
    "(the same signal again to stop at once)\n"
)


class StopRequest:
    """The stop a signal asked for.

    Attributes
    ----------
    requested : a signal arrived since :meth:`install`
    signal : the first signal that arrived, or None
    left : the signals :meth:`install` left alone, with what handles them ("ignored", or
        the handler's name), and those it handles but the mask blocks ("blocked"), for the
        run's log
    """

    def __init__(self) -> None:
        self.requested = False
        self.signal: signal.Signals | None = None
        self.left: dict[signal.Signals, str] = {}
        self._previous: dict[signal.Signals, object] = {}

    def install(self) -> None:
        """In the main thread, make the first of each of :data:`SIGNALS` a stop request."""
        self.left.clear()
        if threading.current_thread() is not threading.main_thread():
            return
        for number, plain in SIGNALS.items():
            current = signal.getsignal(number)
            if not any(current is handler for handler in plain):
                # Someone else handles it, or it is ignored: leave it.
                self.left[number] = (
                    "ignored"
                    if current is signal.SIG_IGN
                    else getattr(current, "__qualname__", repr(current))
                )
                continue
            self._previous[number] = current
            signal.signal(number, self._request)
            if number in _blocked():
                self.left[number] = "blocked"

    def uninstall(self) -> None:
        """Put back the handlers :meth:`install` replaced."""
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous.clear()

    def _request(self, number: int, frame) -> None:
        self.requested = True
        if self.signal is None:
            self.signal = signal.Signals(number)
        signal.signal(number, _at_once)  # a second one: at once
        name = signal.Signals(number).name
        sys.stderr.write(_MESSAGE.replace("interrupt:", f"interrupt ({name}):"))


def _blocked() -> set[int]:
    """The signals the calling thread's mask blocks (none where there is no mask)."""
    if not hasattr(signal, "pthread_sigmask"):
        return set()
    return set(signal.pthread_sigmask(signal.SIG_BLOCK, []))


def _at_once(number: int, frame) -> None:
    """A second signal: stop inside the step (the last checkpoint is kept)."""
    raise KeyboardInterrupt


def keep_interrupted_state(
    run_dir: RunDirectory,
    at_clean_point: bool,
    write_checkpoint: Callable[[], Path],
    warn: Callable[..., None],
    time: float,
    step: int,
    where: str,
) -> None:
    """After an interruption: at a clean point write a checkpoint, and copy the last
    checkpoint to ``state/interrupted.h5``; say where the run stopped and how to resume.

    Parameters
    ----------
    run_dir : the run's directory
    at_clean_point : whether the run stopped at a clean point (else inside a step)
    write_checkpoint : writes the checkpoint of the run now, returns its path
    warn : the run's logging function for warnings (message, *arguments)
    time, step : where the scene is [s], [-]
    where : the phase and its steps, for the message
    """
    resume = f"demfem run {run_dir.path / 'case.toml'} --resume {run_dir.path}"
    if at_clean_point:
        write_checkpoint()
        shutil.copyfile(run_dir.checkpoint_path, run_dir.interrupted_path)
        warn(
            "interrupted at t = %.6g s, step %d (%s); state written to %s; resume with %s",
            time, step, where, run_dir.interrupted_path, resume,
        )  # fmt: skip
    elif run_dir.checkpoint_path.is_file():
        shutil.copyfile(run_dir.checkpoint_path, run_dir.interrupted_path)
        warn(
            "interrupted inside a step at t = %.6g s, step %d; the state of the last checkpoint "
            "is kept (%s, copied to %s); resume with %s",
            time, step, run_dir.checkpoint_path, run_dir.interrupted_path, resume,
        )  # fmt: skip
    else:
        warn(
            "interrupted at t = %.6g s, step %d, before any checkpoint: nothing to resume",
            time,
            step,
        )
