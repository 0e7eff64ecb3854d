"""`modelgen build` of the default config, cold process, wall time: min and median of 5 runs
interleaved with the baseline (target <= 1.5 s median).

Baseline in the same run: a cold `python -c "import sympy, scipy.linalg, numpy"`,
the import cost no sympy-based build can avoid. Prints both and their ratio.
"""
import subprocess
import sys
import tempfile
import time


def wall(cmd):
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t


if __name__ == "__main__":
    import statistics
    builds, bases = [], []
    with tempfile.TemporaryDirectory() as out:
        for _ in range(5):  # interleaved with the baseline
            builds.append(wall([sys.executable, "-m", "modelgen.cli", "build", "--out", out]))
            bases.append(wall([sys.executable, "-c", "import sympy, scipy.linalg, numpy"]))
    b, i = statistics.median(builds), statistics.median(bases)
    print(f"cold imports (sympy, scipy.linalg, numpy): min {min(bases):.3f} s, median {i:.3f} s")
    print(f"cold modelgen build (default minitaur):    min {min(builds):.3f} s, median {b:.3f} s "
          f"(target <= 1.5 s median: {b / 1.5:.2f} of it)")
    print(f"ratio build / imports (medians): {b / i:.2f}")
