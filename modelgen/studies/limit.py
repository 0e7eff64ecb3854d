"""The physical limit's search (issue 23): per direction the farthest error with a verified
recovery (design.farthest: the error a decision of the NLP, maximised), found from several
starts and across neighbouring directions, and the evidence that the method's knobs do not bind it.

- a ray: every start solved, the radius the farthest verified (a converged solve is a local
  maximum): at a chain's first stage the straight line and the clamped LQR's rollout from
  r_start, then a sweep: each ray tries its neighbours' recoveries (all once, then those that
  reached farther, until no ray moves; a start solved on the ray before, the same guess bit for
  bit, is not solved again); at every later stage the ray's own recovery of the stage before and
  its neighbours' there (at least three starts), and the cold starts too if none of those came
  within the resolution of the stage before;
- symmetry: where the problem's mirror is proven (design.mirror: the model's symmetry
  shown symbolically, every constraint, the start and the target invariant), a direction whose
  mirror image is another direction of the study is not searched: its ray is the mirror of that
  one's, its recovery the mirrored recovery verified on its own adaptive replay;
- convergence: each knob is checked at its next setting (a check: each ray's continuation, the
  neighbours and then the cold starts only if it does not come within the resolution): the
  horizon at the next of T, 1.5 T, 2 T, 3 T, 4 T, then at that horizon the control interval and
  then the RK4 step halved (at most ``halvings`` times each), until a check moves no direction by
  more than the resolution; the setting that check confirms is kept, and where a check did move
  the radii its setting replaces the one before and is searched there before its own next
  setting is checked; the farthest-start problem's regulariser (its bias on each maximum) is checked halved
  once, by the same criterion; and last IPOPT's effort per start (iterations, restoration
  iterations) is doubled at the setting kept, by the same criterion (only the starts that failed
  are solved again: a converged one would repeat itself). Every stage is seeded by the one
  before. The radius is reported at the setting kept (searched from at least three starts), with
  the table of every stage, its role (search or check) and whether each criterion held. A study
  cut off after some stages goes on from them (``resume``).
"""
from __future__ import annotations

import hashlib
import pickle
import time
from dataclasses import dataclass, field, replace

import numpy as np

from modelgen.errors import InputError
from modelgen.design.mirror import mirrored, problem_mirror
from modelgen.design import farthest
from modelgen.design.farthest import FARTHEST_REGULARISER, SAME_R_DEG
from modelgen.design.recovery import IPOPT_EFFORT, REPEATED, SOLVED_BEFORE, Method, Recovery, RecoveryProblem

HORIZON_FACTORS = (1.0, 1.5, 2.0, 3.0, 4.0)
HALVINGS = 2   # at most this many halvings of the control interval, then of the step


@dataclass
class RayLimit:
    direction_deg: float
    radius_deg: float            # largest error (deg) with a verified recovery
    first_failure_deg: float     # the farthest search's local maximum: the radius itself (inf: r_max reached)
    resolution_deg: float        # the convergence criterion's (the radius itself is IPOPT's to its tolerance)
    solves: list = field(default_factory=list)  # per start: {"r_deg", "feasible", "attempts": [(start, status, iterations)]}
    recovery: Recovery | None = field(default=None, repr=False)  # the recovery at radius_deg
    mirror_of: float | None = None   # the direction this ray is the mirror image of (None: searched)
    solved_starts: frozenset = field(default=frozenset(), repr=False)  # start keys of every start solved
    failed: tuple = field(default=(), repr=False)   # the starts (kind, r_init, recovery) that failed


def ray_limit(problem: RecoveryProblem, direction_deg: float, r_start: float = 2.0, r_max: float = 45.0,
              resolution: float = 0.25, seed: RayLimit | None = None, neighbours=(), trusted: bool = False,
              same_method: bool = False, cold: bool = False, regulariser: float = FARTHEST_REGULARISER,
              check: bool = False) -> RayLimit:
    """The farthest verified recovery along one ray (design.farthest.search), every start solved:
    the continuation from ``seed`` (the same ray under another method), the recoveries of
    ``neighbours`` (other rays' RayLimits) shifted here, and without a seed the straight line and
    the clamped LQR's rollout from r_start (with a seed too if ``cold``, or if no other start came
    within the resolution of the seed's radius). ``trusted``: the seed is this ray under this very
    problem (a sweep): only the neighbours are new starts, and one solved on it before is not
    solved again; ``same_method``: the seed is this ray under this method with less IPOPT effort:
    only its failed starts are solved again (a converged one would repeat its path, which does
    not depend on IPOPT's caps). ``regulariser``: the farthest-start problem's effort weight;
    ``check``: a knob's check, not a search: the continuation from the seed first, then the
    neighbours, then the cold starts, each only while none came within the resolution of the
    seed's radius."""
    again = seed is not None and (trusted or same_method)
    # a neighbour's recovery shifted to this ray at this ray's radius where known (at the
    # neighbour's, 45 deg along 135, one start along 157.5 took 192 s for nothing)
    own = seed.radius_deg if seed is not None and seed.recovery is not None else None
    nbs = [("neighbour", nb.radius_deg if own is None else own, nb.recovery) for nb in neighbours
           if nb.recovery is not None]
    cold_starts = [("straight", r_start, None), ("lqr", r_start, None)]
    warm = seed is not None and seed.recovery is not None
    if check:
        starts = [("continuation", seed.radius_deg, seed.recovery)] if warm else []
    elif same_method:
        starts = list(seed.failed)
    elif trusted:
        starts = nbs
    else:
        starts = ([("continuation", seed.radius_deg, seed.recovery)] if warm else []) + nbs + \
            (cold_starts if cold or not warm else [])
    skip = {k: SOLVED_BEFORE for k in seed.solved_starts} if trusted else None
    rec = farthest.search(problem, direction_deg, starts, r_max, skip=skip, regulariser=regulariser)
    near = lambda r: r.feasible and r.r_deg >= seed.radius_deg - resolution
    # no warm start came within the resolution of the seed's radius: the cold ones too (a check:
    # the neighbours first, the cold starts only if they too do not; at 157.5 deg the
    # conservative check's continuation failed warm and cold, from a recovery the step stage had
    # found from three starts)
    for more in ([nbs, cold_starts] if check else [cold_starts]) if warm and not again and not cold else []:
        if near(rec):
            break
        other = farthest.search(problem, direction_deg, more, r_max, regulariser=regulariser)
        attempts = rec.attempts + other.attempts
        if other.feasible and not (rec.feasible and rec.r_deg >= other.r_deg - SAME_R_DEG):
            rec = other
        rec.attempts, starts = attempts, starts + more
    solved = set(seed.solved_starts) if again else set()
    failed = list(seed.failed) if trusted else []
    for spec, a in zip(starts, rec.attempts):
        if a[1] in (REPEATED, SOLVED_BEFORE):
            continue
        solved.add(a[4])
        if not np.isfinite(a[3]):
            failed.append(spec)
    best = seed.recovery if again else None
    if rec.feasible and (best is None or rec.r_deg > best.r_deg + SAME_R_DEG):
        best = rec
    solves = [{"r_deg": float(a[3]) if np.isfinite(a[3]) else None, "feasible": bool(np.isfinite(a[3])),
               "attempts": [tuple(t) for t in a[5]]} for a in rec.attempts]
    kw = {"solved_starts": frozenset(solved), "failed": tuple(failed)}
    prior = seed.solves if again else []
    if best is None:
        return RayLimit(direction_deg, 0.0, 0.0, resolution, prior + solves, None, **kw)
    r = float(best.r_deg)
    return RayLimit(direction_deg, r, float("inf") if r >= r_max - 1e-6 else r, resolution, prior + solves, best, **kw)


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
    if rec is not None:
        rec.r_deg = ray.radius_deg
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
               seeds=None, symmetric: bool = False, same_method: bool = False, check: bool = False,
               **ray_kw) -> list[RayLimit]:
    """ray_limit along every direction, then at the first stage (no seeds, or ``cold`` in
    ray_kw) the sweep: each ray tries its neighbours' recoveries, at first all of them, then
    those of neighbours that reached farther, until no ray moves. ``seeds``: the rays of another
    method (each ray starts from its own and from its neighbours' recoveries there);
    ``same_method``: of this method with less IPOPT effort (only their failed starts are solved
    again, and no sweep: nothing else can change); ``check``: a knob's check (ray_limit), no sweep.
    ``symmetric``: directions that are mirror images of others are mirrored, not searched, where
    the problem's mirror is proven."""
    problem_kw = dict(problem_kw or {})
    dirs = [float(a) for a in directions_deg]
    seeded = seeds is not None
    seeds = list(seeds or [None] * len(dirs))
    source = mirror_sources(problem_for(model, cfg, problem_kw), dirs) if symmetric else {}
    rays: list = [None] * len(dirs)

    def search(idx, kws):
        for i, new in zip(idx, _run(model, cfg, problem_kw, [(dirs[i], kw) for i, kw in zip(idx, kws)], executor,
                                    progress)):
            rays[i] = new

    def first(i):
        nbs = _neighbours(seeds, i) if seeded and not same_method else []
        return {**ray_kw, "seed": seeds[i], "neighbours": nbs, "same_method": same_method, "check": check}

    def mirror_all():
        direct = []
        for i, j in source.items():
            rays[i] = mirror_ray(problem_for(model, cfg, problem_kw), rays[j], dirs[i]) if rays[j] is not None else None
            if rays[i] is None:  # the replay disagrees: search it as any other
                direct.append(i)
        for i in direct:
            del source[i]
        if direct:
            search(direct, [first(i) for i in direct])

    primary = [i for i in range(len(dirs)) if i not in source]
    search(primary, [first(i) for i in primary])
    mirror_all()
    # the sweep at a chain's first stage only: later stages start from the neighbours' recoveries
    # of the stage before (first); in the conservative study a sweep in every stage solved 40 %
    # more starts and moved no ray at all (in each stage the first three starts found the radius)
    for sweep in range(len(rays) if (not seeded or ray_kw.get("cold")) and not (same_method or check) else 0):
        retry = []
        for i, ray in enumerate(rays):
            # unseeded, every ray tries its neighbours once (a third start and more); then only farther ones
            nbs = [nb for nb in _neighbours(rays, i) if nb.recovery is not None and
                   ((sweep == 0 and not seeded) or nb.radius_deg > ray.radius_deg + SAME_R_DEG)]
            if i not in source and nbs and np.isfinite(ray.first_failure_deg):
                retry.append((i, {**ray_kw, "seed": ray, "neighbours": nbs, "trusted": True}))
        if not retry:
            break
        before = [rays[i].radius_deg for i, _ in retry]
        search([i for i, _ in retry], [kw for _, kw in retry])
        mirror_all()
        moved = any(rays[i].radius_deg > r + SAME_R_DEG for (i, _), r in zip(retry, before))
        if not moved and (sweep > 0 or seeded):
            break
    return rays


@dataclass
class Stage:
    knob: str                     # "horizon", "control interval", "step", "regulariser", "IPOPT effort"
    method: Method
    rays: list
    change_deg: float             # the largest change of a direction's radius from the stage it refines
    effort: dict = field(default_factory=lambda: dict(IPOPT_EFFORT))   # IPOPT's max_iter, max_resto_iter
    elapsed_s: float = float("nan")   # its wall time as run (nan: not measured)
    regulariser: float = FARTHEST_REGULARISER   # the farthest-start problem's effort weight
    check: bool = False           # a knob's check (each ray's continuation first) or a search (every start)


@dataclass
class LimitResult:
    method: Method                # the setting the radii are reported at
    rays: list
    stages: list
    horizon_converged: bool
    converged: bool               # every knob's criterion held
    resolution_deg: float
    regulariser: float = FARTHEST_REGULARISER   # the farthest-start problem's effort weight the radii are at


def converged_limit(model, cfg, directions_deg, base: Method = Method(), executor=None, problem_kw=None,
                    progress=None, resolution: float = 0.25, horizon_factors=HORIZON_FACTORS, refine=True,
                    seeds=None, symmetric: bool = False, on_stage=None, halvings: int = HALVINGS, resume=(),
                    regulariser: float = FARTHEST_REGULARISER, **ray_kw) -> LimitResult:
    """The limit per direction at the shortest horizon of ``horizon_factors`` x base.horizon
    whose check at the next one moves no direction by more than the resolution, then
    (``refine``) the control interval and the RK4 step each checked halved until a halving no
    longer moves it (at most ``halvings`` times each); the setting kept is the one its check
    confirms, searched (every start) where it is not the first stage's; then the farthest-start
    ``regulariser`` checked halved (the radii are reported at ``regulariser``) and IPOPT's effort
    doubled. ``seeds``: rays (of a subset of this admissible set, whose
    recoveries are admissible here) the first stage starts from; ``symmetric``: mirror images of
    searched directions are mirrored (ray_limits); ``on_stage``: called with each Stage as it is
    done (a study of hours can show where it is); ``resume``: the Stages of an earlier call with
    the same arguments, taken in place of running them again (each must be the stage this call
    would run next: same knob, role, method, effort and regulariser)."""
    problem_kw = dict(problem_kw or {})
    effort = {**IPOPT_EFFORT, **{k: v for k, v in problem_kw.get("ipopt", {}).items() if k in IPOPT_EFFORT}}
    resume = list(resume)
    stages: list = []

    def stage(knob, m, seeds, e, before, same_method=False, cold=False, c=None, check=False):
        """The Stage of (knob, m, e, c: the regulariser, by default the one kept), run (seeded by
        ``seeds``; ``check``: their continuations only) or taken from ``resume``."""
        c = regulariser if c is None else c
        if resume:
            st = resume.pop(0)
            role = lambda chk: "check" if chk else "search"
            if (st.knob, st.method, dict(st.effort), st.regulariser, st.check) != (knob, m, e, c, check):
                raise InputError(f"the resumed stage {len(stages) + 1} is the {st.knob} {role(st.check)} at "
                                 f"{st.method.text()} (effort {st.effort}, regulariser {st.regulariser:g}), not the "
                                 f"{knob} {role(check)} at {m.text()} (effort {e}, regulariser {c:g}) this study "
                                 "runs next")
        else:
            kw = {**problem_kw, "ipopt": {**problem_kw.get("ipopt", {}), **e}, "method": m}
            t0 = time.perf_counter()
            rays = ray_limits(model, cfg, directions_deg, executor, kw, progress, seeds, symmetric, same_method,
                              resolution=resolution, regulariser=c, **({"cold": True} if cold else {}),
                              **({"check": True} if check else {}), **ray_kw)
            ch = float("nan") if before is None else \
                max(abs(a.radius_deg - b.radius_deg) for a, b in zip(rays, before))
            st = Stage(knob, m, rays, ch, e, time.perf_counter() - t0, c, check)
        stages.append(st)
        if on_stage is not None:
            on_stage(st)
        return st

    held = lambda st: st.change_deg <= resolution + 1e-9
    method = replace(base, horizon=base.horizon * horizon_factors[0])
    rays = stage("horizon", method, seeds, effort, None, cold=True).rays
    converged_h = False
    # each knob checked (each ray's continuation) at its next setting: the setting it does not
    # move is kept; one that moves the radii is replaced by the next, searched there (every
    # start) before its own next setting is checked. (Searched, the permissive study's interval
    # and step stages took 8,000 IPOPT iterations for changes of 0.22 and 0.0005 deg, 13 % of
    # them the continuations'; its 3 s horizon 3,900 for 0.009.)
    for f in horizon_factors[1:]:
        m2 = replace(base, horizon=base.horizon * f)
        st = stage("horizon", m2, rays, effort, rays, check=True)
        if held(st):
            converged_h = True
            break
        method = m2
        rays = stage("horizon", method, st.rays, effort, st.rays).rays
    ok = converged_h
    if refine:
        for knob, halve in (("control interval", lambda m: replace(m, control_interval=m.control_interval / 2)),
                            ("step", lambda m: replace(m, step=m.step / 2))):
            for _ in range(max(halvings, 1)):
                m2 = halve(method)
                st = stage(knob, m2, rays, effort, rays, check=True)
                if held(st):
                    break
                method = m2
                rays = stage(knob, method, st.rays, effort, st.rays).rays
            ok &= held(st)
        # the regulariser biases each maximum down (the effort's price): halved, each ray's
        # continuation (warm; the other starts if it fails: a check, its rays are not kept) must not move
        ok &= held(stage("regulariser", method, rays, effort, rays, c=regulariser / 2, check=True))
        doubled = {k: 2 * v for k, v in effort.items()}
        st = stage("IPOPT effort", method, rays, doubled, rays, same_method=True)
        ok &= held(st)
        rays = st.rays
    return LimitResult(method, rays, stages, converged_h, ok, resolution, regulariser)
