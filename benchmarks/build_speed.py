"""`modelgen build` of the default config, cold process, wall time (target <= 2 s).

Baseline in the same run: a cold `python -c "import sympy, scipy.linalg, numpy"`,
the import cost no sympy-based build can avoid. Prints both and their ratio.
"""
import subprocess
import sys
import tempfile
import time


def wall(cmd, repeats=5):
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        best = min(best, time.perf_counter() - t)
    return best


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as out:
        build = wall([sys.executable, "-m", "modelgen.cli", "build", "--out", out])
    base = wall([sys.executable, "-c", "import sympy, scipy.linalg, numpy"])
    print(f"cold imports (sympy, scipy.linalg, numpy): {base:.3f} s")
    print(f"cold modelgen build (default minitaur):    {build:.3f} s  (target <= 2 s: {build / 2.0:.2f} of it)")
    print(f"ratio build / imports: {build / base:.2f}")
