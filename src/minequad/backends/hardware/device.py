"""What every device driver's reading thread shares: start it, wait for its first message (or the error
that ended it), stop it. A driver subclasses :class:`DeviceThread`, sets ``name`` and ``first`` and
writes ``_loop``; an exception out of ``_loop`` is kept in ``error``, which ``wait_ready`` and the
backend's ``advance`` report as one line naming the device and its address."""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod

from minequad.errors import UserError


class DeviceThread(ABC):
    name = "device"
    first = "message"  # what wait_ready waits for, in its message
    address = ""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._ready = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._guarded, name=self.name, daemon=True)

    @abstractmethod
    def _loop(self) -> None:
        """Read the device until ``_stop``; call ``_ready.set()`` once the first message went out."""

    def _guarded(self) -> None:
        try:
            self._loop()
        except BaseException as e:  # noqa: BLE001 - reported by wait_ready / the backend's advance()
            if not self._stop.is_set():
                self.error = e
        finally:
            self._ready.set()

    def start(self) -> None:
        self._thread.start()

    def wait_ready(self, timeout_s: float) -> None:
        if not self._ready.wait(timeout_s):
            raise UserError(f"{self.name} {self.address}: no {self.first} within {timeout_s:g} s")
        if self.error is not None:
            raise UserError(f"{self.name} {self.address}: {self.error}")

    def _join(self, timeout_s: float) -> None:
        """Stop the thread and wait for it (at most ``timeout_s``)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout_s)
