"""One design per build: everything a header bakes in, made once by `design_controller` and
handed down to codegen (the header, its self-test, the step's Python reference), the
simulator and the studies, none of which designs again.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from modelgen.config import Safety, step_outputs
from modelgen.design.contact import ContactLimits, contact_limits
from modelgen.design.estimator import KalmanDesign, header_filter
from modelgen.design.gains import header_gains, linear_design
from modelgen.design.library_table import LibraryTable, SeedWait, read_table, seed_wait, select_ranks
from modelgen.design.loop import EstimatorDynamics, LoopCheck, check_loop, estimator_dynamics
from modelgen.design.lqr import Design
from modelgen.design.schedule import GainSchedule, design_schedule
from modelgen.design.window import gate_noise, window_bounds
from modelgen.errors import UnstableLoopError


@dataclass(frozen=True)
class ControllerDesign:
    """What the header of ``config`` for ``model`` holds, and the checks made on it."""
    model: object
    config: object
    lqr: Design | None              # the LQR at the equilibrium (None: a plant header, no controller)
    x_eq: np.ndarray
    u_eq: np.ndarray
    gains: np.ndarray               # as the header uses them: rounded, capped if [lqr] apply_cap
    safety: Safety                  # the config's fault contract, or the contract-free default
    estimator: EstimatorDynamics    # the step's estimator with its constants
    kalman: KalmanDesign | None = None     # [estimator] kind = "kalman": the filter, rounded as emitted
    schedule: GainSchedule | None = None   # [schedule]: the gain table, checked at and between its values
    window: tuple | None = None     # (lo, hi) per measured input: the plausibility window, or None
    loop: LoopCheck | None = None   # the sampled closed loop the header runs (None: not checked)
    contact: ContactLimits | None = None   # [contact]: the step keeps the toe's contact (design.contact)
    gate_noise: np.ndarray | None = None   # per measured input, the rate gate's noise allowance (design.window)
    library: LibraryTable | None = None    # [library]: the trajectory library the step tracks (design.library_table)
    library_seed: SeedWait | None = None   # with a Kalman filter: no entry selected this long after a seed

    @property
    def loop_text(self) -> str:
        """The header comment's line on the loop it runs."""
        if self.loop is None:
            return "not checked (a simulator's plant header)"
        return loop_text(self.loop.estimator, round(self.loop.spectral_radius, 9), self.loop.stable)


def loop_text(estimator: str, spectral_radius: float, stable: bool) -> str:
    return (f"sampled closed loop with the {estimator} estimator and these gains: spectral radius "
            f"{spectral_radius:.6f}, " + ("stable" if stable else "UNSTABLE ([lqr] allow_unstable)"))


def default_safety(model, config) -> Safety:
    """The config's [safety], or no gate, no hold, a zero safe output and no slew limit."""
    return config.safety or Safety(None, 0, np.zeros(len(step_outputs(model))), None)


def design_controller(model, config) -> ControllerDesign:
    """The design of a build: LQR at the equilibrium, the header's gains, its estimator (the
    Kalman filter of kind "kalman"), the gain schedule, the plausibility window, and the check
    of the sampled loop the header runs, which refuses an unstable one (UnstableLoopError)
    unless [lqr] allow_unstable."""
    d, x_eq, u_eq = linear_design(model, config)
    gains = header_gains(model, config, d)
    kf = header_filter(model, config, d.Ad, d.Bd, gains) if config.estimator.kind == "kalman" else None
    schedule = design_schedule(model, config) if config.schedule is not None else None
    safety = default_safety(model, config)
    est = estimator_dynamics(model, config, gains, x_eq, u_eq, kf)
    loop = check_loop(est, d.Ad, d.Bd)
    if not loop.stable and not config.allow_unstable:
        raise UnstableLoopError(f"{config.source}: the sampled closed loop the header runs is unstable: spectral radius "
                                f"{loop.spectral_radius:.6f} with the {config.estimator.kind} estimator and the "
                                "header's gains (set [lqr] allow_unstable = true to build it anyway)")
    design = ControllerDesign(model, config, d, np.asarray(x_eq, float), np.asarray(u_eq, float), gains, safety, est,
                              kf, schedule, window_bounds(model, config, np.asarray(x_eq, float), safety), loop,
                              contact_limits(model, config, x_eq, u_eq), gate_noise(model, config, safety))
    if config.library is None:
        return design
    # the library is made once (`modelgen library`, slow) and read here, checked against this design
    table = read_table(config.library.path, design, config.library.settings)
    table = replace(table, ranks=select_ranks(table, config.library.select))
    return replace(design, library=table, library_seed=seed_wait(kf, table))


def plant_design(model, config, x_eq, u_eq) -> ControllerDesign:
    """A header without a controller (zero gains, no loop check): the simulator's plant, whose
    dynamics are what it needs; its equilibrium is the nominal one ("converged" is measured there)."""
    x_eq, u_eq = np.asarray(x_eq, float), np.asarray(u_eq, float)
    gains = np.zeros((len(model.inputs), len(model.states)))
    safety = default_safety(model, config)
    return ControllerDesign(model, config, None, x_eq, u_eq, gains, safety,
                            estimator_dynamics(model, config, gains, x_eq, u_eq),
                            window=window_bounds(model, config, x_eq, safety),
                            gate_noise=gate_noise(model, config, safety))
