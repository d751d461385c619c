"""Where a :class:`~torchpwlfd.viz.rerun.Recording` goes: its own ``rerun.RecordingStream`` (never
the global default stream), buffered in memory, written to a ``.rrd`` file, streamed to a spawned
viewer or served over gRPC, and the lazy import of rerun itself."""

from __future__ import annotations

import logging
import uuid
from pathlib import Path
from typing import Any, Callable

__all__ = ["load_rerun", "Sink"]

logger = logging.getLogger(__name__)


def load_rerun():
    """Import rerun lazily and check that its API is the one this package is written against."""
    try:
        import rerun as rr
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError(
            "torchpwlfd.viz.rerun needs rerun-sdk; install it with pip install 'torchpwlfd[viz]'"
        ) from error
    if not (hasattr(rr, "TimeColumn") and hasattr(rr, "Scalars") and hasattr(rr.RecordingStream, "set_time")):
        raise ImportError(
            f"torchpwlfd.viz.rerun needs rerun-sdk >= 0.23 (found {getattr(rr, '__version__', '?')}); "
            "pip install 'rerun-sdk>=0.23,<0.42'"
        )
    return rr


class Sink:
    """One recording stream and the one place it writes to (file, viewer, server, or file and both).

    Args:
        application_id: Rerun application id.
        recording_id: Rerun recording id; ``None`` a fresh random one.
        blueprint: builds the current blueprint; sent with the data whenever a sink opens.
    """

    def __init__(self, application_id: str, recording_id: str | None, blueprint: Callable[[], Any]):
        rr = load_rerun()
        self.application_id = application_id
        self.stream = rr.RecordingStream(
            application_id, recording_id=recording_id if recording_id is not None else uuid.uuid4()
        )
        self._blueprint = blueprint
        self.path: Path | None = None
        self.server_uri: str | None = None
        self._spawned = False

    def open(self, path: str | Path | None, *, spawn: bool, serve: bool) -> None:
        """The sinks asked for at construction: a file from the start, a viewer, a server."""
        rr = load_rerun()
        self.path = Path(path) if path is not None else None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path is not None and (spawn or serve):
            sinks = [rr.FileSink(str(self.path))]
            if spawn:
                rr.spawn(connect=False, recording=self.stream)
                sinks.append(rr.GrpcSink())
            if serve:
                sinks.append(rr.GrpcServerSink())
            self.stream.set_sinks(*sinks)
        elif self.path is not None:
            self.stream.save(str(self.path))
        elif spawn:
            self.spawn()
        elif serve:
            self.serve()

    def save(self, path: str | Path | None = None) -> Path:
        """See :meth:`torchpwlfd.viz.rerun.Recording.save`."""
        if path is None:
            if self.path is None:
                raise ValueError("path must be given (no path was given at construction)")
            path = self.path
        path = Path(path)
        if self.path is None and self.server_uri is None and not self._spawned:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.stream.save(str(path), default_blueprint=self._blueprint())
            self.path = path
        elif self.path is not None and path.resolve() == self.path.resolve():
            self.stream.send_blueprint(self._blueprint())
        else:
            raise ValueError(
                f"path {str(path)!r}: this recording already streams to "
                f"{str(self.path) if self.path is not None else 'a viewer'}; pass path= to Recording() "
                "to save and watch at the same time"
            )
        self.stream.flush()
        logger.info("rerun recording %s saved to %s", self.application_id, path)
        return path

    def spawn(self) -> None:
        """Start a Rerun viewer and stream to it (buffered data included)."""
        self.stream.spawn(default_blueprint=self._blueprint())
        self._spawned = True

    def serve(self) -> str:
        """Serve over gRPC (buffered data included); returns the URI to connect to."""
        self.server_uri = self.stream.serve_grpc(default_blueprint=self._blueprint())
        return self.server_uri

    def flush(self) -> None:
        """Block until everything logged has reached the file / viewer."""
        self.stream.flush()

    def close(self) -> None:
        """Flush and close the file / connections (writes the ``.rrd`` footer)."""
        self.stream.flush()
        self.stream.disconnect()
