"""Wall-clock timing of pipeline stages, so every run can say where its time went."""

import contextlib
import threading
import time
from pathlib import Path


class StageTimer:
    """Accumulates seconds and call counts per named stage.

    Use ``with timer.stage("detect"): ...``; stages may repeat (the time adds
    up) and nest (each level is timed on its own).  Threads may share a
    timer (``measure`` times all its lanes in one, :mod:`fishnb.lanes`): a
    stage's seconds are then the sum over the threads that ran it.
    """

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._lock = threading.Lock()

    @contextlib.contextmanager
    def stage(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - start)

    def add(self, name: str, seconds: float, calls: int = 1) -> None:
        with self._lock:
            self.seconds[name] = self.seconds.get(name, 0.0) + seconds
            self.calls[name] = self.calls.get(name, 0) + calls

    def merge(self, other: "StageTimer") -> None:
        for name, seconds in other.seconds.items():
            self.add(name, seconds, other.calls[name])

    def as_dict(self) -> dict:
        return {name: {"seconds": round(s, 6), "calls": self.calls[name]} for name, s in self.seconds.items()}

    def report(self) -> str:
        """A small table, slowest stage first."""
        if not self.seconds:
            return "no stages timed"
        width = max(len(name) for name in self.seconds)
        rows = sorted(self.seconds.items(), key=lambda item: -item[1])
        return "\n".join(f"{name:<{width}}  {s:9.3f} s  ({self.calls[name]} calls)" for name, s in rows)

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`as_dict` as JSON (atomically)."""
        from fishnb.output import write_json

        write_json(path, self.as_dict())
