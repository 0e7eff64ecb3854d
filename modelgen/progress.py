"""A minimal progress bar on stderr for long sweeps (only when stderr is a terminal)."""
import sys
import time


class Progress:
    def __init__(self, stream=None, label="simulating"):
        self.stream = stream or sys.stderr
        self.count = 0
        self.label = label
        self.start = time.monotonic()
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0

    def __call__(self, n: int):
        self.count += n
        now = time.monotonic()
        if self.enabled and now - self._last > 0.1:
            self._last = now
            rate = self.count / max(now - self.start, 1e-9)
            self.stream.write(f"\r{self.label}: {self.count} trajectories ({rate:,.0f}/s)")
            self.stream.flush()

    def done(self):
        if self.enabled and self.count:
            self.stream.write(f"\r{self.label}: {self.count} trajectories in {time.monotonic() - self.start:.1f} s\n")
            self.stream.flush()
