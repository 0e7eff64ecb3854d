"""The controller design, made once (controller.design_controller): the LQR and its precise
refinement, the gains as emitted, the estimators, the gain schedule, the sampled loop and the
plausibility window."""
