"""The physical limit's search (issue 23): per direction the largest error with a verified
recovery (design.recovery), found from several starts and across neighbouring directions,
and the evidence that the method's knobs do not bind it.

- a ray: up in steps of 2 deg, then bisection to the resolution; at each error the starts of
  ``RecoveryProblem.solve`` (continuation from the last success, recoveries given, the straight
  line, the clamped LQR's rollout), so an error counts as not recoverable only after at least
  three starts failed;
- a sweep: a ray whose neighbour reached farther is tried again from the neighbour's recovery,
  until no ray moves; a start that failed on the ray before (the same guess, bit for bit) is not
  solved again (IPOPT would repeat its iterations and its answer);
- symmetry: where the problem's mirror is proven (design.mirror: the model's symmetry
  shown symbolically, every constraint, the start and the target invariant), a direction whose
  mirror image is another direction of the study is not searched: its ray is the mirror of that
  one's, its recovery the mirrored recovery verified on its own adaptive replay;
- convergence: the horizon grows (T, 1.5 T, 2 T, 3 T, 4 T) until no direction's radius moves by
  more than the resolution; at that horizon the control interval, then the RK4 step, is halved
  until it too moves no direction by more than the resolution (at most ``halvings`` times), and
  last IPOPT's effort per start (iterations, restoration iterations) is doubled, by the same
  criterion; every stage is seeded by the one before and the finer setting is kept. The radius is
  reported at the last setting, with the table of every stage and whether each criterion held.
  A study cut off after some stages goes on from them (``resume``).
"""
from __future__ import annotations

import hashlib
import pickle
import time
from dataclasses import dataclass, field, replace

import numpy as np

from modelgen.errors import InputError
from modelgen.design.mirror import mirrored, problem_mirror
from modelgen.design.recovery import IPOPT_EFFORT, Method, Recovery, RecoveryProblem

HORIZON_FACTORS = (1.0, 1.5, 2.0, 3.0, 4.0)
HALVINGS = 2   # at most this many halvings of the control interval, then of the step


@dataclass
class RayLimit:
    direction_deg: float
    radius_deg: float            # largest error (deg) with a verified recovery
    first_failure_deg: float     # smallest error above it where every start failed (inf: none up to r_max)
    resolution_deg: float
    solves: list = field(default_factory=list)  # [{"r_deg", "feasible", "attempts": [(start, status, iterations)]}]
    recovery: Recovery | None = field(default=None, repr=False)  # the recovery at radius_deg
    mirror_of: float | None = None   # the direction this ray is the mirror image of (None: searched)
    failed_starts: frozenset = field(default=frozenset(), repr=False)  # start_key of every start that failed


def ray_limit(problem: RecoveryProblem, direction_deg: float, r_start: float = 2.0, r_max: float = 45.0,
              resolution: float = 0.25, seed: RayLimit | None = None, neighbours=(), trusted: bool = False) -> RayLimit:
    """Largest error along one ray with a verified recovery. Without ``seed``: steps of r_start,
    then bisection. With it (the same ray under another method, or this one when
    ``trusted``): from its bracket, confirmed or moved in steps of the resolution that double,
    then bisection. ``neighbours``: recoveries tried as starts at every error (other rays')."""
    solves, best, lo, hi = [], None, 0.0, float("inf")
    extra = list(neighbours) + ([seed.recovery] if seed is not None and seed.recovery is not None and not trusted else [])
    # a ray searched again under the same method (trusted) does not solve a start that failed on it
    failed = set(seed.failed_starts) if seed is not None and trusted else set()

    def attempt(r):
        rec = problem.solve(problem.initial_state(r, direction_deg), best, extra, failed=failed)
        solves.append({"r_deg": round(r, 6), "feasible": rec.feasible, "attempts": rec.attempts})
        return rec

    if seed is None or (seed.radius_deg <= 0 and seed.recovery is None):
        # up in steps of r_start (continuation from near; doubling made far failures, each
        # several starts of hundreds of iterations), then bisection
        r = r_start
        while r <= r_max + 1e-9:
            rec = attempt(r)
            if not rec.feasible:
                hi = r
                break
            lo, best = r, rec
            r = min(r + r_start, r_max) if r < r_max else r_max + 1
    else:
        if trusted:
            lo, best = seed.radius_deg, seed.recovery
        else:
            rec = attempt(seed.radius_deg)
            if rec.feasible:
                lo, best = seed.radius_deg, rec
            else:
                hi = seed.radius_deg
        step = resolution
        if best is not None:  # upwards (unless at r_max): the seed's first failure first
            r = seed.first_failure_deg if np.isfinite(seed.first_failure_deg) else min(2 * lo, r_max)
            while lo < r_max - 1e-9 and r <= r_max + 1e-9:
                rec = attempt(r)
                if not rec.feasible:
                    hi = r
                    break
                lo, best, step = r, rec, 2 * step
                r = lo + step if lo < r_max else r_max + 1
        else:  # downwards
            r = hi - step
            while r > 0:
                rec = attempt(r)
                if rec.feasible:
                    lo, best = r, rec
                    break
                hi, step = r, 2 * step
                r = max(hi - step, 0.0) if hi - step > resolution / 2 else 0.0
    while hi - lo > resolution + 1e-9 and np.isfinite(hi):
        mid = (lo + hi) / 2
        rec = attempt(mid)
        if rec.feasible:
            lo, best = mid, rec
        else:
            hi = mid
    prior = seed.solves if seed is not None and trusted else []
    return RayLimit(direction_deg, lo, hi, resolution, prior + solves, best, failed_starts=frozenset(failed))


_PROBLEMS: dict = {}  # per process: problems built by ray tasks, keyed by what defines them


def problem_for(model, cfg, problem_kw: dict) -> RecoveryProblem:
    key = hashlib.sha256(pickle.dumps((model, cfg, sorted(problem_kw.items())))).hexdigest()
    if key not in _PROBLEMS:
        _PROBLEMS[key] = RecoveryProblem(model, cfg, **problem_kw)
    return _PROBLEMS[key]


def _ray_task(model, cfg, problem_kw: dict, direction_deg: float, ray_kw: dict) -> RayLimit:
    return ray_limit(problem_for(model, cfg, problem_kw), direction_deg, **ray_kw)


def _run(model, cfg, problem_kw, jobs, executor, progress):
    """[(direction, ray_kw)] as tasks over ``executor`` (None: here), results in order."""
    if executor is None:
        out = []
        for a, kw in jobs:
            out.append(_ray_task(model, cfg, problem_kw, a, kw))
            if progress:
                progress(1)
        return out
    futures = [executor.submit(_ray_task, model, cfg, problem_kw, float(a), kw) for a, kw in jobs]
    out = []
    for f in futures:
        out.append(f.result())
        if progress:
            progress(1)
    return out


NEIGHBOUR_DEG = 30.0   # a recovery is a start for rays at most this far in direction (90 deg apart it never helped)


def _neighbours(rays, i):
    """The (at most two) rays nearest in direction to ray i, within NEIGHBOUR_DEG."""
    d = lambda r: abs((r.direction_deg - rays[i].direction_deg + 180.0) % 360.0 - 180.0)
    return [r for r in sorted((r for j, r in enumerate(rays) if j != i), key=d)[:2] if d(r) <= NEIGHBOUR_DEG]


def mirror_ray(problem: RecoveryProblem, ray: RayLimit, direction_deg: float) -> RayLimit | None:
    """``ray``'s mirror image along ``direction_deg`` (None if its mirrored recovery fails its
    replay, which a proven symmetry rules out but the replay decides)."""
    rec = mirrored(problem, ray.recovery) if ray.recovery is not None else None
    if rec is not None and not rec.feasible:
        return None
    return RayLimit(direction_deg, ray.radius_deg, ray.first_failure_deg, ray.resolution_deg,
                    [dict(sv) for sv in ray.solves], rec, ray.direction_deg)


def mirror_sources(problem: RecoveryProblem, directions_deg) -> dict:
    """{i: j}: direction i is the mirror image of the searched direction j (j < i)."""
    pm, _ = problem_mirror(problem)
    if pm is None:
        return {}
    at = {round(float(a), 6) % 360.0: i for i, a in enumerate(directions_deg)}
    out = {}
    for i, a in enumerate(directions_deg):
        j = at.get(round(pm.direction(a), 6) % 360.0)
        if j is not None and j < i and j not in out:
            out[i] = j
    return out


def ray_limits(model, cfg, directions_deg, executor=None, problem_kw: dict | None = None, progress=None,
               seeds=None, symmetric: bool = False, **ray_kw) -> list[RayLimit]:
    """ray_limit along every direction (seeded by ``seeds``, rays of another method), then the
    sweep: each ray a neighbour beat is tried from the neighbour's recovery, until none moves.
    ``symmetric``: directions that are mirror images of others are mirrored, not searched, where
    the problem's mirror is proven."""
    problem_kw = dict(problem_kw or {})
    dirs = [float(a) for a in directions_deg]
    seeds = list(seeds or [None] * len(dirs))
    source = mirror_sources(problem_for(model, cfg, problem_kw), dirs) if symmetric else {}
    rays: list = [None] * len(dirs)

    def search(idx, kws):
        for i, new in zip(idx, _run(model, cfg, problem_kw, [(dirs[i], kw) for i, kw in zip(idx, kws)], executor,
                                    progress)):
            rays[i] = new

    def mirror_all():
        direct = []
        for i, j in source.items():
            rays[i] = mirror_ray(problem_for(model, cfg, problem_kw), rays[j], dirs[i]) if rays[j] is not None else None
            if rays[i] is None:  # the replay disagrees: search it as any other
                direct.append(i)
        for i in direct:
            del source[i]
        if direct:
            search(direct, [{**ray_kw, "seed": seeds[i]} for i in direct])

    primary = [i for i in range(len(dirs)) if i not in source]
    search(primary, [{**ray_kw, "seed": seeds[i]} for i in primary])
    mirror_all()
    for _ in range(len(rays)):
        retry = []
        for i, ray in enumerate(rays):
            better = [nb.recovery for nb in _neighbours(rays, i)
                      if nb.recovery is not None and nb.radius_deg > ray.radius_deg + 1e-9]
            if i not in source and better and np.isfinite(ray.first_failure_deg):
                retry.append((i, {**ray_kw, "seed": ray, "neighbours": better, "trusted": True}))
        if not retry:
            break
        before = [rays[i].radius_deg for i, _ in retry]
        search([i for i, _ in retry], [kw for _, kw in retry])
        mirror_all()
        if not any(rays[i].radius_deg > r for (i, _), r in zip(retry, before)):
            break
    return rays


@dataclass
class Stage:
    knob: str                     # "horizon", "control interval", "step", "IPOPT effort"
    method: Method
    rays: list
    change_deg: float             # the largest change of a direction's radius from the stage it refines
    effort: dict = field(default_factory=lambda: dict(IPOPT_EFFORT))   # IPOPT's max_iter, max_resto_iter
    elapsed_s: float = float("nan")   # its wall time as run (nan: not measured)


@dataclass
class LimitResult:
    method: Method                # the setting the radii are reported at
    rays: list
    stages: list
    horizon_converged: bool
    converged: bool               # every knob's criterion held
    resolution_deg: float


def converged_limit(model, cfg, directions_deg, base: Method = Method(), executor=None, problem_kw=None,
                    progress=None, resolution: float = 0.25, horizon_factors=HORIZON_FACTORS, refine=True,
                    seeds=None, symmetric: bool = False, on_stage=None, halvings: int = HALVINGS, resume=(),
                    **ray_kw) -> LimitResult:
    """The limit per direction at the shortest horizon of ``horizon_factors`` x base.horizon
    beyond which no direction moves by more than the resolution, then (``refine``) the control
    interval and the RK4 step each halved until it no longer moves (at most ``halvings`` times
    each) and IPOPT's effort doubled. ``seeds``: rays (of a subset of this admissible set, whose
    recoveries are admissible here) the first stage starts from; ``symmetric``: mirror images of
    searched directions are mirrored (ray_limits); ``on_stage``: called with each Stage as it is
    done (a study of hours can show where it is); ``resume``: the Stages of an earlier call with
    the same arguments, taken in place of running them again (each must be the stage this call
    would run next: same knob, method and effort)."""
    problem_kw = dict(problem_kw or {})
    effort = {**IPOPT_EFFORT, **{k: v for k, v in problem_kw.get("ipopt", {}).items() if k in IPOPT_EFFORT}}
    resume = list(resume)
    stages: list = []

    def stage(knob, m, seeds, e, before):
        """The Stage of (knob, m, e), run (seeded by ``seeds``) or taken from ``resume``."""
        if resume:
            st = resume.pop(0)
            if (st.knob, st.method, dict(st.effort)) != (knob, m, e):
                raise InputError(f"the resumed stage {len(stages) + 1} is {st.knob} at {st.method.text()} "
                                 f"(effort {st.effort}), not the {knob} stage at {m.text()} (effort {e}) "
                                 "this study runs next")
        else:
            kw = {**problem_kw, "ipopt": {**problem_kw.get("ipopt", {}), **e}, "method": m}
            t0 = time.perf_counter()
            rays = ray_limits(model, cfg, directions_deg, executor, kw, progress, seeds, symmetric,
                              resolution=resolution, **ray_kw)
            ch = float("nan") if before is None else \
                max(abs(a.radius_deg - b.radius_deg) for a, b in zip(rays, before))
            st = Stage(knob, m, rays, ch, e, time.perf_counter() - t0)
        stages.append(st)
        if on_stage is not None:
            on_stage(st)
        return st

    held = lambda st: st.change_deg <= resolution + 1e-9
    method = replace(base, horizon=base.horizon * horizon_factors[0])
    rays = stage("horizon", method, seeds, effort, None).rays
    converged_h = False
    for f in horizon_factors[1:]:
        m2 = replace(base, horizon=base.horizon * f)
        st = stage("horizon", m2, rays, effort, rays)
        method, rays = m2, st.rays
        if held(st):
            converged_h = True
            break
    ok = converged_h
    if refine:
        for knob, halve in (("control interval", lambda m: replace(m, control_interval=m.control_interval / 2)),
                            ("step", lambda m: replace(m, step=m.step / 2))):
            for _ in range(max(halvings, 1)):
                m2 = halve(method)
                st = stage(knob, m2, rays, effort, rays)
                method, rays = m2, st.rays
                if held(st):
                    break
            ok &= held(st)
        doubled = {k: 2 * v for k, v in effort.items()}
        st = stage("IPOPT effort", method, rays, doubled, rays)
        ok &= held(st)
        rays = st.rays
    return LimitResult(method, rays, stages, converged_h, ok, resolution)
