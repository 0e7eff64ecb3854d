"""Progress of a long command on stderr. On a terminal: a tqdm bar over its steps (the studies)
with the total and an ETA, the trajectories simulated so far beside it. Elsewhere (a log, CI):
one line per finished step, nothing else."""
import sys
import time

from tqdm import tqdm


class Progress:
    def __init__(self, stream=None, label="simulating"):
        self.stream = stream or sys.stderr
        self.label = label
        self.count = 0
        self.done_steps, self.total = 0, None
        self.start = time.monotonic()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.bar = None
        self._last = 0.0

    def steps(self, total: int) -> None:
        """The command has ``total`` steps (studies)."""
        self.total = total
        if self.tty:
            self.bar = tqdm(total=total, desc=self.label, unit="study", file=self.stream, dynamic_ncols=True,
                            bar_format="{desc}: {n_fmt}/{total_fmt} {unit} |{bar}| [{elapsed}<{remaining}] {postfix}")

    def __call__(self, n: int) -> None:
        """``n`` more trajectories simulated."""
        self.count += n
        now = time.monotonic()
        if self.bar is not None and now - self._last > 0.2:
            self._last = now
            self.bar.set_postfix_str(f"{self.count:,} trajectories")

    def step(self, name: str) -> None:
        """Step ``name`` finished."""
        self.done_steps += 1
        if self.bar is not None:
            self.bar.set_description_str(f"{self.label} ({name} done)")
            self.bar.update(1)
        elif not self.tty:
            total = f"/{self.total}" if self.total else ""
            self.stream.write(f"{self.label}: {name} done ({self.done_steps}{total}, "
                              f"{time.monotonic() - self.start:.1f} s, {self.count:,} trajectories)\n")
            self.stream.flush()

    def done(self) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(f"{self.count:,} trajectories")
            self.bar.close()
