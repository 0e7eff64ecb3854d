"""The package's structure (issue 21): layers whose imports point down, no cycles, function-level
imports only for optional or heavy third-party packages, small modules, no private names shared
across modules, and one controller design per build."""
import ast
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modelgen import ROOT
from modelgen.build import build_outputs
from modelgen.config import builtin, load
from modelgen.design import lqr
from modelgen.symbolic import models

PACKAGE = ROOT / "modelgen"
MAX_LINES = 400

# Function-level imports allowed, each for its reason (everything else imports at the top).
DEFERRED = {
    "casadi": "its import costs ~0.3 s and most CLI commands never build a CasADi function",
    "scipy": "scipy.optimize, .stats and .integrate cost 0.1-0.3 s each to import; only the certificate, the "
             "design search's sampling and the recovery replay need them (scipy.linalg imports at the top)",
    "matplotlib": "figures only; ~0.5 s to import and a GUI backend to avoid until a study draws",
    "distributed": "optional (the dask extra): only `modelgen study --workers`",
    "dask": "optional (the dask extra)",
    "unicorn": "optional (the firmware extra): the Cortex-M4F emulator",
    "elftools": "optional (the firmware extra): reading the cross-built ELF",
    "numba": "optional (the bench extra)",
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def sources() -> dict:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(path: Path, modules: set):
    """(target module, line, function-level?, imported names) of every modelgen import in ``path``,
    and its third-party function-level imports as (package, line)."""
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    here = module_name(path)
    internal, deferred = [], []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{path}:{node.lineno}: relative import")
        if isinstance(node, ast.ImportFrom):
            targets = [(node.module, [a.name for a in node.names])]
        elif isinstance(node, ast.Import):
            targets = [(a.name, []) for a in node.names]
        else:
            continue
        nested = id(node) not in top
        for mod, names in targets:
            if mod == "modelgen" or mod.startswith("modelgen."):
                for name in names or [None]:
                    sub = f"{mod}.{name}" if name else mod
                    target = sub if sub in modules else mod
                    if target != here:
                        internal.append((target, node.lineno, nested, name))
            elif nested:
                deferred.append((mod.split(".")[0], node.lineno))
    return internal, deferred


def cycles(graph: dict) -> list:
    """The strongly connected components of more than one module (Tarjan), sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def import_graph(exclude_lazy_root: bool = True) -> dict:
    src = sources()
    graph = {}
    for mod, path in src.items():
        internal, _ = imports(path, set(src))
        graph[mod] = {t for t, _, nested, _ in internal
                      # the root package's PEP 562 __getattr__ imports modelgen.api on first use
                      if not (exclude_lazy_root and mod == "modelgen" and nested and t == "modelgen.api")}
    return graph


def test_the_cycle_finder_finds_a_cycle_through_three_modules():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(g) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles_counting_function_level_imports():
    assert cycles(import_graph()) == []


def test_function_level_imports_only_for_deferred_third_party_packages():
    src = sources()
    bad = []
    for mod, path in src.items():
        internal, deferred = imports(path, set(src))
        for target, line, nested, _ in internal:
            if nested and not (mod == "modelgen" and target == "modelgen.api"):
                bad.append(f"{path.relative_to(ROOT)}:{line}: function-level import of {target}")
        for pkg, line in deferred:
            if pkg not in DEFERRED:
                bad.append(f"{path.relative_to(ROOT)}:{line}: function-level import of {pkg} (no stated reason)")
    assert bad == []


def test_no_private_name_is_imported_across_modules():
    src = sources()
    bad = [f"{path.relative_to(ROOT)}:{line}: {target}.{name}"
           for mod, path in src.items() for target, line, _, name in imports(path, set(src))[0]
           if name and name.startswith("_") and not name.startswith("__")]
    assert bad == []


def test_no_module_over_400_lines():
    long = {str(p.relative_to(ROOT)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}


def test_the_layers_contract_holds_and_catches_an_upward_import(tmp_path):
    """import-linter's layers contract (pyproject [tool.importlinter]) on the package, and on a
    copy with one function-level upward import planted (design -> sim): broken."""
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    assert exe, "import-linter is a test dependency (pyproject [test])"
    ok = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout[-2000:]
    shutil.copytree(PACKAGE, tmp_path / "modelgen", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    lqr_py = tmp_path / "modelgen" / "design" / "lqr.py"
    lqr_py.write_text(lqr_py.read_text() + "\n\ndef planted():\n    from modelgen.sim import program\n    return program\n")
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"}
    bad = subprocess.run([exe, "--no-cache"], cwd=tmp_path, capture_output=True, text=True, env=env)
    assert bad.returncode != 0 and "modelgen.design.lqr -> modelgen.sim" in bad.stdout, bad.stdout[-2000:]


def counting_designs(monkeypatch):
    """Record every LQR solved (design.lqr.design) by its problem's bytes."""
    calls = []
    real = lqr.design

    def design(A, B, Q, R, dt):
        calls.append(b"".join(np.ascontiguousarray(m, float).tobytes() for m in (A, B, Q, R)) + repr(dt).encode())
        return real(A, B, Q, R, dt)

    monkeypatch.setattr(lqr, "design", design)
    return calls


@pytest.mark.parametrize("kind", ["differences", "gyro", "kalman"])
def test_a_build_designs_its_controller_once(monkeypatch, kind):
    """build_outputs solves the LQR once: the header, its self-test, the report and the loop check
    all take the one ControllerDesign."""
    model = models.get("minitaur")
    cfg = builtin("minitaur")
    if kind != "differences":
        extra = "process_noise = [1.0, 10.0, 10.0]" if kind == "kalman" else "pitch_filter_tau = 1.0"
        cfg = load(model, cfg.text + f'\n[estimator]\nkind = "{kind}"\n{extra}\n', "kind.toml")
    calls = counting_designs(monkeypatch)
    build_outputs(model, cfg)
    assert len(calls) == 1


def test_a_scheduled_build_solves_each_problem_once(monkeypatch):
    """With a gain schedule: the nominal design, one per grid value and one per check between
    them; none twice (no grid value is the nominal delta = 0.2)."""
    model = models.get("minitaur")
    text = (ROOT / "examples" / "minitaur.toml").read_text() + (
        '\n[schedule]\nparameter = "delta"\nvalues = [0.17, 0.23]\nchecks_between = 2\n')
    cfg = load(model, text, "schedule.toml")
    calls = counting_designs(monkeypatch)
    build_outputs(model, cfg)
    assert len(calls) == len(set(calls)) == 1 + 2 + 2


def test_a_simulation_program_designs_once(monkeypatch):
    """The simulator's program: one design (the controller's header, the certificate) and a
    plant header that solves none."""
    from modelgen.sim import program
    model = models.get("minitaur")
    cfg = builtin("minitaur")
    calls = counting_designs(monkeypatch)
    program(model, cfg)
    assert len(calls) == 1
