"""Progress and wall-clock budgets of long computations (a design, its compiled functions).

:func:`stage` wraps a step that may take long (the LMIs, the terminal set, a C compile): once it
has run :data:`SHOW_AFTER` seconds it shows one progress line on stderr (tqdm), refreshed every
second by a helper thread so that a step that reports nothing (a compile, an LMI solve) still
shows its elapsed time; steps that report (the terminal set's iterations) advance it.

:func:`budget` bounds the wall time of everything inside it: :func:`check` (called by every
stage, at every iteration that reports, and by the compiler runs through :func:`remaining`)
raises :class:`BudgetExceeded` once the budget is spent, naming the step; the CLI's
``design --timeout`` maps it to exit 4 with one line. A leaf: it imports nothing of ours.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time

__all__ = ["BudgetExceeded", "budget", "check", "remaining", "stage", "SHOW_AFTER"]

#: A step shows progress once it has run this long [s] (shorter ones stay silent).
SHOW_AFTER = 2.0

_state = threading.local()


class BudgetExceeded(RuntimeError):
    """The wall-clock budget of a computation ran out (the message names the step)."""


def _deadline() -> tuple[float, float] | None:
    return getattr(_state, "deadline", None)


@contextlib.contextmanager
def budget(seconds: float | None, option: str = "--timeout"):
    """Bound the wall time of the block to ``seconds`` (None: unbounded). ``option`` names the
    setting in the message. Nested budgets keep the earlier deadline."""
    if seconds is not None and not (isinstance(seconds, int | float) and seconds > 0):
        raise ValueError(f"{option}: a wall-clock budget [s] > 0, got {seconds!r}")
    previous = _deadline()
    if seconds is not None:
        end = time.monotonic() + float(seconds)
        if previous is None or end < previous[0]:
            _state.deadline = (end, float(seconds), option)
    try:
        yield
    finally:
        _state.deadline = previous


def remaining() -> float | None:
    """Seconds left in the current budget (None: unbounded; 0 once spent)."""
    d = _deadline()
    return None if d is None else max(0.0, d[0] - time.monotonic())


def check(step: str) -> None:
    """Raise :class:`BudgetExceeded` if the current budget is spent (``step`` says where)."""
    d = _deadline()
    if d is not None and time.monotonic() > d[0]:
        raise BudgetExceeded(
            f"{d[2]}: the design stopped after its budget of {d[1]:g} s, in {step} (raise "
            f"{d[2]}, or make the problem smaller: outer.Np, outer.rpi_max_iter)"
        )


class _Stage:
    """What a running stage exposes: :meth:`advance` for steps that report."""

    def __init__(self, what: str, total: int | None):
        self.what, self.total, self.bar = what, total, None
        self.start = time.monotonic()
        self.done = 0
        self._lock = threading.Lock()

    def _show(self) -> None:
        from tqdm import tqdm

        with self._lock:
            if self.bar is None:
                self.bar = tqdm(
                    total=self.total,
                    initial=self.done,
                    desc=self.what,
                    unit="it" if self.total else "",
                    file=sys.stderr,
                    leave=False,
                    dynamic_ncols=True,
                )
            else:
                self.bar.refresh()

    def advance(self, n: int = 1) -> None:
        """``n`` more units of work done; also a point where the budget is checked."""
        check(self.what)
        with self._lock:
            self.done += n
            if self.bar is not None:
                self.bar.update(n)

    def close(self) -> None:
        with self._lock:
            if self.bar is not None:
                self.bar.close()
                self.bar = None


def _terminal() -> bool:
    """Progress lines go to a terminal only (a log file or a pipe gets none, as tqdm's
    ``disable=None``)."""
    try:
        return sys.stderr is not None and sys.stderr.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False


@contextlib.contextmanager
def stage(what: str, total: int | None = None, show: bool = True):
    """A step that may take long: one progress line on stderr (a terminal) once it
    has run :data:`SHOW_AFTER` s (``show=False``: never), refreshed every second; the budget is checked
    when it starts and ends and at every :meth:`_Stage.advance`."""
    check(what)
    st = _Stage(what, total)
    stop = threading.Event()

    def refresh():
        if stop.wait(SHOW_AFTER):
            return
        while not stop.is_set():
            st._show()
            stop.wait(1.0)

    thread = threading.Thread(target=refresh, name=f"progress: {what}", daemon=True)
    if show and _terminal():
        thread.start()
    try:
        yield st
    finally:
        stop.set()
        if thread.is_alive():
            thread.join()
        st.close()
    check(what)


def subprocess_timeout() -> float | None:
    """A timeout for a child process run inside the budget (None: unbounded)."""
    left = remaining()
    return None if left is None else max(left, 1e-3)
