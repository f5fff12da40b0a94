"""Reading recordings: ROS 1 bags, ROS 2 bag folders (sqlite3, MCAP) and plain .mcap files, with rosbags.

Several files are one recording (split bags): their messages are merged in time. Every failure of the
reader (not a bag, truncated, unknown storage, undecodable message) becomes one InputDataError naming
the file, so no rosbags exception reaches the user.
"""

from __future__ import annotations

import logging
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from ..progress import track

log = logging.getLogger(__name__)


def _reader_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    # struct/EOF/zlib/Unicode errors: what a truncated or corrupt file raises from inside the readers.
    return (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        SerdeError,
        TypesysError,
        struct.error,
        EOFError,
        zlib.error,
        UnicodeDecodeError,
        KeyError,
        IndexError,
    )


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a recording, from its receive (log) times."""

    topic: str
    msgtype: str
    """ROS type, e.g. ``sensor_msgs/msg/Image`` (ROS 1 types are named the same way)."""
    count: int
    first_s: float
    """First message, s since the recording's first message (NaN when the topic is empty)."""
    last_s: float
    """Last message, s since the recording's first message (NaN when the topic is empty)."""
    rate_hz: float
    """Mean message rate over the topic's own span (NaN with fewer than two messages)."""


@dataclass(frozen=True)
class Listing:
    """What ``list_topics`` found in a recording."""

    files: tuple[str, ...]
    start_ns: int
    """Receive time of the first message, ns since the UNIX epoch."""
    end_ns: int
    """Receive time of the last message, ns since the UNIX epoch."""
    messages: int
    topics: tuple[TopicSummary, ...]

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def summary(self) -> dict:
        return {
            "files": list(self.files),
            "start_ns": self.start_ns,
            "duration_s": round(self.duration_s, 6),
            "messages": self.messages,
            "topics": [
                {
                    "topic": t.topic,
                    "type": t.msgtype,
                    "count": t.count,
                    "rate_hz": float(f"{t.rate_hz:.6g}") if np.isfinite(t.rate_hz) else None,
                    "first_s": round(t.first_s, 6) if np.isfinite(t.first_s) else None,
                    "last_s": round(t.last_s, 6) if np.isfinite(t.last_s) else None,
                }
                for t in self.topics
            ],
        }


def _names(paths: Iterable[Path]) -> str:
    return ", ".join(str(p) for p in paths)


class Recording:
    """An open recording (context manager); messages are deserialised with the recording's own definitions."""

    def __init__(self, paths: Iterable[str | os.PathLike]):
        self.paths = tuple(Path(p) for p in paths)
        if not self.paths:
            raise InputDataError("no recording given (a ROS 1 .bag, a ROS 2 bag folder or a .mcap file)")
        missing = [p for p in self.paths if not p.exists()]
        if missing:
            raise InputDataError(f"recording not found: {_names(missing)}")
        kinds = {p.suffix == ".bag" for p in self.paths}
        if len(kinds) > 1:
            raise InputDataError(
                f"{_names(self.paths)}: ROS 1 bags and ROS 2 recordings cannot be read as one recording"
            )
        self._reader = None

    def __enter__(self) -> Recording:
        from rosbags.highlevel import AnyReader

        errors = _reader_errors()
        try:
            reader = AnyReader(list(self.paths))
            reader.open()
        except (*errors, OSError) as err:
            raise InputDataError(
                f"{_names(self.paths)}: not a readable ROS bag or MCAP file, or truncated ({_why(err)})"
            ) from err
        self._reader = reader
        return self

    def __exit__(self, *exc) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:  # noqa: BLE001 - closing a reader that already failed must not hide that failure
                log.debug("closing %s failed", _names(self.paths), exc_info=True)
            self._reader = None

    @property
    def reader(self):
        if self._reader is None:
            raise RuntimeError("Recording is not open")
        return self._reader

    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time)

    @property
    def end_ns(self) -> int:
        return int(self.reader.end_time)

    @property
    def size_bytes(self) -> int:
        """Bytes on disk of every file of the recording (folders summed)."""
        total = 0
        for p in self.paths:
            total += (
                sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else p.stat().st_size
            )
        return total

    def topic_types(self) -> dict[str, str]:
        """Topic -> ROS type of every topic in the recording."""
        return {t: str(info.msgtype) for t, info in self.reader.topics.items()}

    def connections(self, topic: str, types: tuple[str, ...], what: str) -> list:
        """The connections of ``topic``; an InputDataError naming the topic when it is missing or of another type."""
        conns = [c for c in self.reader.connections if c.topic == topic]
        if not conns:
            have = ", ".join(sorted(self.topic_types())) or "none"
            raise InputDataError(f"{_names(self.paths)}: no topic {topic} ({what}); topics are: {have}")
        bad = sorted({c.msgtype for c in conns} - set(types))
        if bad:
            raise InputDataError(
                f"{_names(self.paths)}: topic {topic} ({what}) is {', '.join(bad)}, expected {' or '.join(types)}"
            )
        return conns

    def count(self, connections: list) -> int:
        return int(sum(c.msgcount for c in connections))

    def messages(
        self,
        connections: list,
        start_ns: int | None = None,
        stop_ns: int | None = None,
        description: str = "reading recording",
        deserialize: bool = True,
    ) -> Iterator[tuple[str, int, object]]:
        """(topic, receive time ns, message) in receive-time order; raw bytes when ``deserialize`` is False."""
        # rosbags checks a damaged chunk with assert and decodes damaged bytes into ValueErrors: inside
        # the reader (and only there) those mean a corrupt file, not a bug of ours.
        errors = (*_reader_errors(), AssertionError, ValueError)
        r = self.reader
        it = iter(
            track(
                r.messages(connections=connections, start=start_ns, stop=stop_ns),
                description,
                total=self.count(connections),
            )
        )
        n = 0
        while True:
            topic = None
            try:
                item = next(it, None)
                if item is None:
                    return
                con, t_ns, raw = item
                topic = con.topic
                msg = r.deserialize(raw, con.msgtype) if deserialize else raw
            except errors as err:
                where = f"message {n + 1}" + (f" (topic {topic})" if topic else "")
                raise InputDataError(
                    f"{_names(self.paths)}: cannot read the recording at {where} (corrupt or truncated? {_why(err)})"
                ) from err
            n += 1
            yield con.topic, int(t_ns), msg


def _why(err: BaseException) -> str:
    s = str(err).strip() or type(err).__name__
    return s if len(s) < 200 else s[:197] + "..."


def list_topics(paths: Iterable[str | os.PathLike]) -> Listing:
    """Topics of a recording with their types, counts, rates and time spans (receive times)."""
    with Recording(paths) as rec:
        conns = list(rec.reader.connections)
        times: dict[str, list[int]] = {}
        for topic, t_ns, _ in rec.messages(conns, description="listing topics", deserialize=False):
            times.setdefault(topic, []).append(t_ns)
        start, end = rec.start_ns, rec.end_ns
        types = rec.topic_types()
        topics = []
        for name in sorted(types):
            t = np.asarray(times.get(name, []), dtype=np.int64)
            span = (t[-1] - t[0]) / 1e9 if t.size > 1 else 0.0
            topics.append(
                TopicSummary(
                    topic=name,
                    msgtype=types[name],
                    count=int(t.size),
                    first_s=(t[0] - start) / 1e9 if t.size else float("nan"),
                    last_s=(t[-1] - start) / 1e9 if t.size else float("nan"),
                    rate_hz=(t.size - 1) / span if span > 0 else float("nan"),
                )
            )
        n = sum(tp.count for tp in topics)
        if n:
            start = min(start, min(int(times[k][0]) for k in times))
            end = max(int(times[k][-1]) for k in times)
        return Listing(tuple(str(p) for p in rec.paths), int(start), int(end), n, tuple(topics))
