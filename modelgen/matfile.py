"""The design as a MATLAB .mat file (`modelgen build --mat`): the matrices a MATLAB user checks a
design with (the paper's own tooling), written by scipy.io, byte-reproducible."""
from __future__ import annotations

import io

import numpy as np
import scipy.io

from modelgen.about import __version__
from modelgen.design.controller import ControllerDesign

HEADER_TEXT = 116  # bytes of a MAT 5 file's descriptive text, which scipy fills with the date


def mat_variables(design: ControllerDesign) -> dict:
    """name -> array: the linearisation, weights, gains (as the header holds them and as solved),
    the equilibrium and, with a Kalman filter, its matrices."""
    d, cfg = design.lqr, design.config
    out = {"A": d.A, "B": d.B, "Q": d.Q, "R": d.R, "dt": np.array([[cfg.dt]]),
           "K": d.K, "S": d.P, "K_discrete": d.K_discrete, "S_discrete": d.P_discrete,
           "Ad": d.Ad, "Bd": d.Bd, "K_header": design.gains,
           "x_eq": design.x_eq.reshape(-1, 1), "u_eq": design.u_eq.reshape(-1, 1),
           "eig_closed_loop": np.asarray(d.eig).reshape(-1, 1),
           "eig_closed_loop_discrete": np.asarray(d.eig_discrete).reshape(-1, 1)}
    if design.kalman is not None:
        kf = design.kalman
        out.update({"kf_Ad": kf.Ad, "kf_Bd": kf.Bd, "kf_C": kf.C, "kf_W": kf.W, "kf_V": kf.V, "kf_L": kf.L,
                    "kf_P_prior": kf.P_prior, "kf_P_post": kf.P_post})
    return {k: np.asarray(v) for k, v in out.items()}


def mat_bytes(design: ControllerDesign) -> bytes:
    """The .mat file (MAT 5, uncompressed); its descriptive text says what wrote it instead of
    when, so that the same design gives the same bytes."""
    buf = io.BytesIO()
    scipy.io.savemat(buf, mat_variables(design), format="5", do_compression=False, oned_as="column")
    data = bytearray(buf.getvalue())
    text = (f"MATLAB 5.0 MAT-file, written by modelgen {__version__} for {design.model.name} "
            f"({design.config.source})").encode("ascii", "replace")[:HEADER_TEXT]
    data[:HEADER_TEXT] = text.ljust(HEADER_TEXT, b" ")
    return bytes(data)
