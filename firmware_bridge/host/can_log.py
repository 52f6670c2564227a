"""Log CAN frames with python-can's own writers, flushed often and rotated by size.

    log = CanLog("runs/x/can.log", max_bytes=32 << 20, clock="wall")   # writer chosen by suffix
    notifier = can.Notifier(bus, [log])                  # received frames
    log.on_message_received(sent_message)                # sent frames (is_rx=False)
    log.stop()

Formats: .log (candump -L, the default: `DEFAULT_LOG_NAME`), .asc (Vector ASCII), .blf (Vector
binary), .csv; every file reads back with `can.LogReader`, `python -m can.player` and
`python -m can.logconvert`, and decodes with `sgnav.dbc` (candump logs also with can-utils and
`cantools decode`).

Time: every frame carries its own timestamp (`msg.timestamp`, seconds). `clock` says what they count
and goes in a metadata file beside the log (`<stem>.meta.json`, written when the log opens): "wall"
(Unix time, as SocketCAN stamps frames) or "sim" (simulated seconds since the sim started, in
`edge-run --sim` and the sim suites).

Crash safety: frames are queued in memory, and a background thread writes and
flushes them to the OS every `flush_interval_s` (<= 0.1 s), one write(2) per
batch. A killed process (even SIGKILL) leaves every frame of every completed
flush on disk, readable. The default .log format needs no finalising: each line holds its
frame's absolute timestamp. BLF does: python-can writes its header, whose start time every
object's timestamp counts from, only at a clean close, so a killed .blf reads back with
timestamps from 0. Choose .blf only where the process always stops cleanly.
Rotation: when a file reaches `max_bytes` the writer is closed properly and
the next batch goes to `<stem>_001<suffix>`, `<stem>_002<suffix>`, ...
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import can

from firmware_bridge.errors import ConfigError, TransportError

# suffix -> (python-can writer, binary file?)
WRITERS: dict[str, tuple[type[can.io.generic.FileIOMessageWriter], bool]] = {
    ".asc": (can.ASCWriter, False),
    ".blf": (can.BLFWriter, True),
    ".log": (can.CanutilsLogWriter, False),
    ".csv": (can.CSVWriter, False),
}
SUFFIXES = tuple(WRITERS)
DEFAULT_LOG_NAME = "can.log"  # candump -L: absolute time on every line, nothing to finalise
CLOCKS = {
    "wall": "Unix time in seconds (the host's wall clock; SocketCAN stamps received frames on it)",
    "sim": "simulated seconds since the sim started (the clock that drives the run)",
}
MAX_FLUSH_INTERVAL_S = 0.1
# One flush is one write(2) of the whole batch as long as a batch fits this buffer, so a kill
# leaves either all of a batch on disk or none of it.
FILE_BUFFER_BYTES = 4 << 20


def open_writer(path: Path) -> can.io.generic.FileIOMessageWriter:
    """The python-can writer for `path`'s suffix, over a file with a large write buffer."""
    writer_cls, binary = WRITERS[path.suffix.lower()]
    if binary:
        file = open(path, "wb", buffering=FILE_BUFFER_BYTES)  # the writer closes it
    else:
        file = open(path, "w", encoding="utf-8", buffering=FILE_BUFFER_BYTES)
    return writer_cls(file)


def meta_path(path: str | Path) -> Path:
    """The metadata file that describes the log at `path` (its clock, format and writer)."""
    path = Path(path)
    return path.with_name(f"{path.stem}.meta.json")


class CanLog(can.Listener):
    def __init__(
        self, path: str | Path, *, max_bytes: int = 0, flush_interval_s: float = 0.05, clock: str = "wall"
    ) -> None:
        path = Path(path)
        if path.suffix.lower() not in SUFFIXES:
            raise ConfigError(f"CAN log {path}: suffix must be one of {', '.join(SUFFIXES)}")
        if clock not in CLOCKS:
            raise ConfigError(f"CAN log clock must be one of {', '.join(CLOCKS)}, got {clock!r}")
        if not 0 < flush_interval_s <= MAX_FLUSH_INTERVAL_S:
            raise ConfigError(
                f"flush_interval_s must be in (0, {MAX_FLUSH_INTERVAL_S}], got {flush_interval_s}"
            )
        if max_bytes < 0:
            raise ConfigError(f"max_bytes must be >= 0 (0: never rotate), got {max_bytes}")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.clock = clock
        writer_cls = WRITERS[path.suffix.lower()][0]
        meta = {
            "log": path.name,
            "format": path.suffix.lower().lstrip("."),
            "writer": f"python-can {can.__version__} {writer_cls.__name__}",
            "clock": clock,
            "clock_meaning": CLOCKS[clock],
            "needs_clean_close": path.suffix.lower() == ".blf",
            "opened_unix_s": round(time.time(), 6),
            "dbc": "firmware_bridge/protocol/sgnav.dbc",
        }
        meta_path(path).write_text(json.dumps(meta, indent=2) + "\n")
        self._base = path
        self._max_bytes = max_bytes
        self._interval_s = flush_interval_s
        self._pending: list[can.Message] = []
        self._queue_lock = threading.Lock()
        self._io_lock = threading.Lock()
        self._paths = [path]
        self._writer: can.io.generic.FileIOMessageWriter | None = open_writer(path)
        self._queued = 0
        self._flushed = 0
        self._error: BaseException | None = None
        self._closed = False
        self._stop_event = threading.Event()
        self._thread = threading.Thread(target=self._flush_loop, name="can-log-flush", daemon=True)
        self._thread.start()

    # ---- public -------------------------------------------------------------------------------------
    @property
    def paths(self) -> list[Path]:
        """Every file written so far, oldest first."""
        return list(self._paths)

    @property
    def queued(self) -> int:
        """Frames handed to the log."""
        return self._queued

    @property
    def flushed(self) -> int:
        """Frames written and flushed to the OS (survive a kill of this process)."""
        return self._flushed

    @property
    def error(self) -> BaseException | None:
        return self._error

    def on_message_received(self, msg: can.Message) -> None:
        if self._closed:
            return
        with self._queue_lock:
            self._pending.append(msg)
            self._queued += 1

    log = on_message_received

    def flush(self) -> int:
        """Write and flush everything queued; returns the number of frames written."""
        with self._io_lock:
            if self._error is not None:
                raise TransportError(f"CAN log {self._paths[-1]} failed: {self._error}") from self._error
            with self._queue_lock:
                batch, self._pending = self._pending, []
            if not batch:
                return 0
            if self._writer is None:  # rotated: open the next file only when there is something to write
                nxt = self._base.with_name(f"{self._base.stem}_{len(self._paths):03d}{self._base.suffix}")
                self._paths.append(nxt)
                self._writer = open_writer(nxt)
            writer = self._writer
            for msg in batch:
                writer.on_message_received(msg)
            if isinstance(writer, can.BLFWriter):
                # python-can 4.6 has no public flush for BLF: emit the open container now
                while writer._buffer_size > 0:
                    writer._flush()
            writer.file.flush()
            self._flushed += len(batch)
            if self._max_bytes and writer.file.tell() >= self._max_bytes:
                writer.stop()
                self._writer = None
            return len(batch)

    def stop(self) -> None:
        """Flush, close the current file and stop the flush thread (idempotent)."""
        if self._closed:
            return
        self._stop_event.set()
        if self._thread is not threading.current_thread():
            self._thread.join()
        try:
            self.flush()
        finally:
            self._closed = True
            with self._io_lock:
                if self._writer is not None:
                    self._writer.stop()
                    self._writer = None

    close = stop

    def __enter__(self) -> CanLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- internals ----------------------------------------------------------------------------------
    def _flush_loop(self) -> None:
        while not self._stop_event.wait(self._interval_s):
            try:
                self.flush()
            except TransportError:
                return
            except (OSError, ValueError) as exc:  # disk full, closed file: keep the error for flush()/stop()
                self._error = exc
                return
