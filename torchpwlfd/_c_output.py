"""C-level output of native extensions kept off the user's terminal: pybullet prints a build-time
banner from C while it initialises and ``b3Warning`` notes while loading URDFs, past Python's
``sys.stdout`` / ``sys.stderr``; only redirecting file descriptors 1 and 2 silences them."""

from __future__ import annotations

import logging
import os
import sys
from contextlib import contextmanager
from typing import Iterator

logger = logging.getLogger(__name__)

__all__ = ["_c_output_discarded", "_import_pybullet_quietly"]


def _import_pybullet_quietly() -> None:
    """Import pybullet with the ``pybullet build time: ...`` banner its C module prints discarded.

    The banner is written by C code while the extension initialises (``stderr`` in the 3.2 wheels;
    ``stdout`` in some builds), past Python's ``sys.stdout`` / ``sys.stderr``, so only redirecting
    file descriptors 1 and 2 to ``os.devnull`` for the duration of the import silences it
    (:func:`_c_output_discarded`). Once imported, every later ``import pybullet`` finds
    the module in ``sys.modules`` and prints nothing. Without pybullet this returns quietly and the
    simulation step raises the install hint of ``torchpwlfd.sim``.
    """
    if "pybullet" in sys.modules:
        return
    with _c_output_discarded():
        try:
            import pybullet  # noqa: F401  (cached in sys.modules for torchpwlfd.sim)
        except ImportError:
            logger.debug("pybullet is not installed; the simulation step will say so")


@contextmanager
def _c_output_discarded() -> Iterator[None]:
    """File descriptors 1 and 2 go to ``os.devnull`` inside the block (C-level prints of pybullet:
    its banner, ``b3Warning`` notes while loading a URDF); Python's streams are flushed first, so
    nothing written before the block is lost. An exception still propagates (it is not printed here)."""
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
    except OSError:  # no devnull (a sandbox): the output shows, nothing else changes
        devnull = None
    saved: list[tuple[int, int]] = []
    try:
        if devnull is not None:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                except OSError:  # this descriptor is closed: nothing to silence or restore
                    continue
                os.dup2(devnull, fd)
        try:
            yield
        finally:
            for stream in (sys.stdout, sys.stderr):
                if stream is not None:
                    stream.flush()
            _flush_c_stdio()  # output still in C's stdout buffer goes to devnull, not to the restored fd
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        if devnull is not None:
            os.close(devnull)


def _flush_c_stdio() -> None:
    """``fflush(NULL)`` of the C library (where there is one to load; elsewhere nothing to flush)."""
    import ctypes

    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # Windows has no CDLL(None): its CRT buffers per DLL
        logger.debug("C stdio not flushed: no C library handle on this platform")


