"""The demo's step runner: numbered progress lines, timings, and failures turned into :class:`DemoError`."""

from __future__ import annotations

import logging
import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator

from torchpwlfd.apps.demo.config import DemoError

__all__ = ["ProgressCallback"]

# The demo's messages keep the logger name of the module that used to hold the whole demo, so
# logging configurations (and ``caplog``) that name ``torchpwlfd.demo`` keep seeing them.
logger = logging.getLogger("torchpwlfd.demo")

ProgressCallback = Callable[[str], None]


class _Steps:
    """Numbered steps: one progress line per step, timings, and failures turned into :class:`DemoError`.

    A step is reported once, when it ends (``[3/13] LASA: DTW-aligning 3 demonstrations: done in
    0.11 s``, or ``...: failed after 0.02 s``); its start is logged at DEBUG only. Each line goes
    to exactly one place: the progress display if there is one, else the ``torchpwlfd.demo``
    logger at INFO.
    """

    def __init__(self, total: int, progress: bool | ProgressCallback):
        self.total = total
        self.index = 0
        self.timings: dict[str, float] = {}
        if callable(progress):
            self._emit = progress
        elif progress:
            self._emit = _stderr_line
        else:
            self._emit = None

    def emit(self, message: str) -> None:
        if self._emit is None:
            logger.info(message)
        else:
            self._emit(message)

    @contextmanager
    def __call__(self, key: str, message: str) -> Iterator[None]:
        self.index += 1
        label = f"[{self.index}/{self.total}] {message}"
        logger.debug("%s: started", label)
        start = time.perf_counter()
        try:
            yield
        except Exception as error:
            self.emit(f"{label}: failed after {time.perf_counter() - start:.2f} s")
            if isinstance(error, DemoError):
                raise
            raise DemoError(f"demo step {label!r} failed: {type(error).__name__}: {error}") from error
        elapsed = time.perf_counter() - start
        self.timings[key] = elapsed
        self.emit(f"{label}: done in {elapsed:.2f} s")


def _stderr_line(message: str) -> None:
    sys.stderr.write(message + "\n")
    sys.stderr.flush()
