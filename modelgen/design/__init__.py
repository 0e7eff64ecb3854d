"""The controller design, made once (controller.design_controller): the LQR and its precise
refinement, the gains as emitted, the estimators, the gain schedule, the sampled loop and the
plausibility window, the contact polygon; the loop's certified set (certificate), time-varying
LQR (tvlqr) and the recovery problem (recovery, its replay and mirror): what a trajectory
library is made of, below codegen so that a build can emit one."""
