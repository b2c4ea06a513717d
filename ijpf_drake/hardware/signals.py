"""Ctrl-C and SIGTERM on the hardware path: they stop a run; nothing cuts a shutdown short.

Recommended use (what :func:`ijpf_drake.run.run` does on hardware)::

    from ijpf_drake.hardware.signals import RunInterrupted, StopOnSignals

    with StopOnSignals() as stop:
        ...                                  # build the Diagram (signals are noted)
        stop.armed = True
        try:
            simulator.AdvanceTo(t_final)     # SIGINT or SIGTERM raises RunInterrupted here
        except RunInterrupted:
            ...
        finally:
            stop.armed = False
            driver.close()                   # torque off; signals are only noted now

- :class:`StopOnSignals` (main thread only; elsewhere it does nothing):
  while ``armed``, the first SIGINT or SIGTERM raises :class:`RunInterrupted`
  (a ``KeyboardInterrupt`` that names the signal) in the main thread, which
  unwinds the simulator; every other one, and any while not armed, is noted
  in ``received`` with a warning and otherwise ignored, so that the run can
  switch the motors off and write its files.
- :class:`DeferSignals` (used by
  :meth:`~ijpf_drake.hardware.dynamixel_bus.DynamixelBus.shutdown`): SIGINT and
  SIGTERM that arrive inside the block are held and delivered to the
  previous handlers when it ends (a default SIGTERM then ends the process,
  as it would have), so a second Ctrl-C cannot interrupt a torque-off.
"""

from __future__ import annotations

import logging
import os
import signal
import threading

_logger = logging.getLogger(__name__)

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _InMainThread() -> bool:
    return threading.current_thread() is threading.main_thread()


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by a signal; ``signal_name`` is ``"SIGINT"`` or ``"SIGTERM"``."""

    def __init__(self, signal_name: str):
        super().__init__(signal_name)
        self.signal_name = signal_name


class StopOnSignals:
    """SIGINT and SIGTERM stop a run (see the module docstring).

    Attributes:
        armed: whether the next signal raises :class:`RunInterrupted`.
        received: the names of the signals received, in order.
    """

    def __init__(self):
        self.armed = False
        self.received: list[str] = []
        self._previous: dict[int, object] = {}

    @property
    def signal_name(self) -> str | None:
        """The first signal received, or ``None``."""
        return self.received[0] if self.received else None

    def __enter__(self) -> StopOnSignals:
        if _InMainThread():
            for number in _STOP_SIGNALS:
                self._previous[number] = signal.signal(number, self._Handle)
        return self

    def __exit__(self, *exc_info) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)
        self._previous.clear()

    def _Handle(self, number, frame) -> None:
        name = signal.Signals(number).name
        first = not self.received
        self.received.append(name)
        if self.armed and first:
            self.armed = False
            raise RunInterrupted(name)
        _logger.warning("%s received: the run is stopping (torque off, files written)", name)


class DeferSignals:
    """Hold SIGINT and SIGTERM for the duration of the block (main thread only)."""

    def __init__(self):
        self._held: list[int] = []
        self._previous: dict[int, object] = {}

    def __enter__(self) -> DeferSignals:
        if _InMainThread():
            for number in _STOP_SIGNALS:
                self._previous[number] = signal.signal(number, self._Hold)
        return self

    def __exit__(self, *exc_info) -> None:
        previous, self._previous = self._previous, {}
        for number, handler in previous.items():
            signal.signal(number, handler)
        for number in self._held:
            handler = previous.get(number)
            if callable(handler):
                handler(number, None)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), number)

    def _Hold(self, number, frame) -> None:
        self._held.append(number)
        _logger.warning(
            "%s received while switching the motors off: it waits until they are off",
            signal.Signals(number).name,
        )
