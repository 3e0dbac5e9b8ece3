"""Stopping a run cleanly on a signal, and what the stop leaves behind.

While a run runs in the main thread, :class:`StopRequest` catches the signals of
:data:`SIGNALS` (Ctrl-C's SIGINT). The first only asks the run to stop: the loop finishes
its step and, at the next clean point, raises :class:`KeyboardInterrupt`; the run then
writes a checkpoint and ``state/interrupted.h5`` (:func:`keep_interrupted_state`), seals
its outputs and says how to resume. A second signal raises at once (the handler the run
found is put back), inside a step: the last checkpoint is then what a resume continues
from. A signal someone else already handles (a Dask worker, a debugger) is left to them.

Adding a signal (SIGTERM, what a batch scheduler sends) is one entry of :data:`SIGNALS`;
:attr:`StopRequest.signal` says which one stopped the run, for the exit code.
"""

from __future__ import annotations

import shutil
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from dem.rundir import RunDirectory

__all__ = ["SIGNALS", "StopRequest", "keep_interrupted_state"]

#: The signals a run turns into a stop request, each with the handler it expects to find
#: (it takes over only from that one, and puts it back for a second signal).
SIGNALS: dict[signal.Signals, object] = {signal.SIGINT: signal.default_int_handler}

_MESSAGE = (
    "\ninterrupt: the run stops after this step and saves its state "
    "(Ctrl-C again to stop at once)\n"
)


class StopRequest:
    """The stop a signal asked for.

    Attributes
    ----------
    requested : a signal arrived since :meth:`install`
    signal : the first signal that arrived, or None
    """

    def __init__(self) -> None:
        self.requested = False
        self.signal: signal.Signals | None = None
        self._previous: dict[signal.Signals, object] = {}

    def install(self) -> None:
        """In the main thread, make the first of each of :data:`SIGNALS` a stop request."""
        if threading.current_thread() is not threading.main_thread():
            return
        for number, default in SIGNALS.items():
            current = signal.getsignal(number)
            if current is not default:
                continue  # someone else handles it: leave it
            self._previous[number] = current
            signal.signal(number, self._request)

    def uninstall(self) -> None:
        """Put back the handlers :meth:`install` replaced."""
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous.clear()

    def _request(self, number: int, frame) -> None:
        self.requested = True
        if self.signal is None:
            self.signal = signal.Signals(number)
        signal.signal(number, SIGNALS[signal.Signals(number)])  # a second one: at once
        sys.stderr.write(_MESSAGE)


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
