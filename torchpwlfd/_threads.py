"""One intra-op thread on the latency paths, whatever the caller's torch thread setting.

Why: at the sizes of a real-time call (3 via-points, a 1000-point grid, 7 joints) a few of the
operations still open a parallel region with two threads (measured on torch 2.13's wheel, MKL +
OpenMP, by the pool's wake-ups): MKL's batched gemm behind ``bmm`` / ``baddbmm`` (a batch of 2),
``exp`` (ATen splits vectorised math from 2048 elements, not its usual 32768, and MKL's vector
``exp`` threads itself even below that) and the Cholesky path of ``linalg.cholesky``, even for
one 3 x 3 matrix. The first and MKL's ``exp`` follow MKL's thread count, the others the OpenMP
one. A region with two threads must wait until its worker is scheduled; beside other processes
on a busy machine that is a time slice, milliseconds, against a tenth of a millisecond of
arithmetic.

What: the entry points of the latency paths (adaptation, :class:`~torchpwlfd.pathwise.Adapter`,
pose and joint adaptation, IK, the online tick) run under :func:`latency_scope`, which gives the
*calling thread* one intra-op thread for the call when its estimated work is small
(``max_elements``), and restores exactly the previous setting afterwards. Large batches keep the
caller's threads (two threads pay from a few times 1e5 elements).

How, and what it touches: with torch's OpenMP backend the scope sets the calling thread's
OpenMP ``nthreads`` ICV (``omp_set_num_threads`` is per thread in the OpenMP data environment)
and MKL's thread-local count (``mkl_set_num_threads_local``), nothing process-wide: other Python
threads keep their parallel work, and the caller's ``torch.get_num_threads()`` reads its old
value again on exit. Where those two entry points cannot be found (another parallel backend or
platform), the scope falls back to ``torch.set_num_threads(1)`` and back, which is also per thread
in effect for threads that already ran torch code, but sets torch's process default as well: a
thread that makes its *first* torch call while a latency call runs would start with one thread.
:func:`latency_single_thread` reports which mechanism is in use and switches the scope off.
"""

from __future__ import annotations

import ctypes
import functools
import os
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator, TypeVar

import torch

__all__ = ["LatencyThreadSettings", "latency_single_thread", "latency_scope", "latency_path", "elements"]

F = TypeVar("F", bound=Callable[..., Any])

THREAD_LOCAL = "thread-local OpenMP ICV + MKL local threads"
PROCESS_DEFAULT = "torch.set_num_threads (also sets torch's process default while it runs)"


@dataclass(frozen=True)
class LatencyThreadSettings:
    """The settings of the latency scope.

    Attributes:
        enabled: whether the latency paths run with one intra-op thread.
        max_elements: the estimated work (elements of the largest tensor a call makes) below which
            a call runs with one thread; larger calls keep the caller's threads.
        mechanism: how the scope sets one thread (``THREAD_LOCAL`` or ``PROCESS_DEFAULT``), or
            ``None`` before the first latency call.
    """

    enabled: bool
    max_elements: int
    mechanism: str | None


class _ThreadLocalCounts:
    """The calling thread's OpenMP and MKL thread counts, set through torch's own runtimes."""

    def __init__(self, omp_set: Any, mkl_local: Any):
        self.omp_set, self.mkl_local = omp_set, mkl_local

    def enter(self) -> Any:
        self.omp_set(1)
        return None if self.mkl_local is None else self.mkl_local(1)

    def exit(self, before: int, token: Any) -> None:
        if self.mkl_local is not None:
            self.mkl_local(token)  # the previous thread-local count (0: none, MKL's global applies)
        self.omp_set(before)


class _ProcessDefault:
    """``torch.set_num_threads`` and back: per thread in effect, plus torch's process default."""

    @staticmethod
    def enter() -> Any:
        torch.set_num_threads(1)
        return None

    @staticmethod
    def exit(before: int, token: Any) -> None:
        torch.set_num_threads(before)


def _thread_local_counts() -> _ThreadLocalCounts | None:
    """The thread-local setters of the OpenMP runtime and MKL that torch links, or None."""
    if not (torch.backends.openmp.is_available() and os.name == "posix"):
        return None
    library = os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so")
    try:
        handle = ctypes.CDLL(library)  # dlsym on it searches its dependencies: torch's own libgomp
        omp_set = handle.omp_set_num_threads
        # MKL's C entry point (mkl_service.h maps mkl_set_num_threads_local to it); the lower-case
        # symbol is the Fortran binding, which takes a pointer
        mkl_local = handle.MKL_Set_Num_Threads_Local if torch.backends.mkl.is_available() else None
    except (OSError, AttributeError):
        return None
    # no argtypes: a Python int passes as a C int by default, and argtypes would double the
    # cost of each call (about 1 us: four calls per latency call)
    omp_set.restype = None
    if mkl_local is not None:
        mkl_local.restype = ctypes.c_int
    counts = _ThreadLocalCounts(omp_set, mkl_local)
    # torch.get_num_threads() must read what the setter wrote (it is omp_get_max_threads() with
    # the OpenMP backend); a build with another parallel backend would not, so check once
    before = torch.get_num_threads()
    token = counts.enter()
    seen = torch.get_num_threads()
    counts.exit(before, token)
    return counts if seen == 1 and torch.get_num_threads() == before else None


class _LatencyThreads:
    """Owner of the scope's settings and of its mechanism (resolved once, on first use)."""

    def __init__(self) -> None:
        self.enabled = True
        self.max_elements = 1 << 18
        self.mechanism: Any = None
        self._lock = threading.Lock()

    def resolve(self) -> Any:
        if self.mechanism is None:
            with self._lock:
                if self.mechanism is None:
                    self.mechanism = _thread_local_counts() or _ProcessDefault()
        return self.mechanism

    def settings(self) -> LatencyThreadSettings:
        name = None if self.mechanism is None else (
            THREAD_LOCAL if isinstance(self.mechanism, _ThreadLocalCounts) else PROCESS_DEFAULT)
        return LatencyThreadSettings(self.enabled, self.max_elements, name)


_STATE = _LatencyThreads()


def latency_single_thread(enabled: bool | None = None, *, max_elements: int | None = None) -> LatencyThreadSettings:
    """Switch the latency paths' single-thread scope on or off, or read it.

    By default the latency paths (adaptation, ``Adapter``, pose / joint adaptation, IK, the online
    tick) run with one intra-op thread on the calling thread while their estimated work is below
    ``max_elements``, whatever ``torch.set_num_threads`` says; see :mod:`torchpwlfd._threads`
    for why and what it touches.

    Args:
        enabled: ``False`` runs the latency paths with the caller's thread setting; ``None``
            leaves it as it is.
        max_elements: a positive int, the work (elements of the largest tensor a call makes)
            below which a call runs with one thread; ``None`` leaves it as it is.

    Returns:
        the settings in effect *before* this call (pass them back to restore).

    Raises:
        TypeError / ValueError: ``enabled`` not a bool or None, ``max_elements`` not a positive int.

    Example::

        before = tp.latency_single_thread(False)      # the caller's threads everywhere
        ...
        tp.latency_single_thread(before.enabled, max_elements=before.max_elements)
    """
    if enabled is not None and not isinstance(enabled, bool):
        raise TypeError(f"enabled must be a bool or None, got {enabled!r}")
    if max_elements is not None and (isinstance(max_elements, bool) or not isinstance(max_elements, int)
                                     or max_elements < 1):
        raise ValueError(f"max_elements must be a positive int or None, got {max_elements!r}")
    before = _STATE.settings()
    if enabled is not None:
        _STATE.enabled = enabled
    if max_elements is not None:
        _STATE.max_elements = max_elements
    return before


def _enter(work: int) -> tuple[Any, int, Any] | None:
    """One thread for the calling thread if the scope applies to ``work``: what :func:`_exit`
    needs to restore (mechanism, previous count, MKL's previous local count), or None."""
    if not _STATE.enabled or work >= _STATE.max_elements:
        return None
    before = torch.get_num_threads()  # also runs torch's lazy per-thread initialisation first
    if before == 1:
        return None
    mechanism = _STATE.mechanism or _STATE.resolve()
    return mechanism, before, mechanism.enter()


def _exit(entered: tuple[Any, int, Any] | None) -> None:
    if entered is not None:
        mechanism, before, token = entered
        mechanism.exit(before, token)


@contextmanager
def latency_scope(work: int = 0) -> Iterator[None]:
    """Run the block with one intra-op thread on the calling thread if the scope is enabled and
    ``work`` (estimated elements of the output) is below ``max_elements``; restore the previous
    count on exit. Nested scopes and callers already on one thread cost one read."""
    entered = _enter(work)
    try:
        yield
    finally:
        _exit(entered)


def elements(*parts: Any) -> int:
    """The product of sizes: ints, tensors (their number of elements), sequences (their length)
    and ``torch.Size`` (its product); ``None`` counts 1. A cheap work estimate, never a check."""
    total = 1
    for part in parts:
        if part is None:
            continue
        if isinstance(part, torch.Tensor):
            total *= part.numel()
        elif isinstance(part, torch.Size):
            total *= part.numel()
        elif isinstance(part, int):
            total *= max(part, 1)
        elif hasattr(part, "__len__"):
            total *= len(part)
    return total


def latency_path(work: Callable[..., int] | None = None) -> Callable[[F], F]:
    """Decorator: run the function under :func:`latency_scope`, with ``work(*args, **kwargs)``
    (the function's own arguments; a bad argument counts as no work and the function then
    raises its own error) as the estimate, or 0 (always one thread) without it."""

    def wrap(function: F) -> F:
        @functools.wraps(function)
        def run(*args: Any, **kwargs: Any) -> Any:
            estimate = 0
            if work is not None:
                try:
                    estimate = int(work(*args, **kwargs))
                except Exception:  # noqa: BLE001 - the estimate never replaces the function's own checks
                    estimate = 0
            entered = _enter(estimate)  # not latency_scope: a generator costs microseconds per call
            if entered is None:
                return function(*args, **kwargs)
            try:
                return function(*args, **kwargs)
            finally:
                _exit(entered)

        return run  # type: ignore[return-value]

    return wrap
