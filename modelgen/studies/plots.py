"""Figures (matplotlib, Agg backend) and trajectory files for simulations and studies."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from modelgen.sim import OUTCOMES

COLORS = {"converged": "#2e8b57", "fell": "#c0392b", "lifted_off": "#e67e22", "not_converged": "#9e9e9e",
          "slipped": "#8e44ad", "holds": "#7fb3d5"}


def basins(basins: list, title: str, path: Path, mark_diagonal=True):
    plt = _pyplot()
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    n = len(basins)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows + 0.6), squeeze=False)
    cmap = ListedColormap([COLORS[o] for o in OUTCOMES])
    for ax, (label, b) in zip(axes.flat, basins):
        d = (b.gamma0[1] - b.gamma0[0]) / 2
        ax.imshow(b.outcome, origin="lower", cmap=cmap, vmin=-0.5, vmax=len(OUTCOMES) - 0.5,
                  extent=(b.gamma0[0] - d, b.gamma0[-1] + d, b.dphi0[0] - d, b.dphi0[-1] + d), interpolation="nearest")
        if mark_diagonal:
            e = np.linspace(0, b.gamma0[-1], 2)
            ax.plot(e, -e, "k--", lw=0.8)
        ax.set_title(f"{label}\nradius {b.radius():.1f} deg", fontsize=9)
        ax.set_xlabel("gamma0 (deg)", fontsize=8)
        ax.set_ylabel("phi0 - 90 (deg)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.legend(handles=[Patch(color=COLORS[o], label=o.replace("_", " ")) for o in OUTCOMES], loc="lower center",
               ncol=4, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def series(series: list[tuple[str, object]], title: str, path: Path, grf=False):
    plt = _pyplot()

    panels = ["l (m)", "gamma (deg)", "phi - 90 (deg)"] + (["GRF normal (N)", "GRF tangential (N)"] if grf else [])
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 1.8 * len(panels)), sharex=True)
    for label, tr in series:
        ys = [tr.x[:, 0], np.degrees(tr.x[:, 1]), np.degrees(tr.x[:, 2]) - 90]
        if grf:
            ys += [tr.grf[:, 1], tr.grf[:, 0]]
        for ax, y in zip(axes, ys):
            ax.plot(tr.t, y, lw=1, label=label)
        lo = tr.metrics["liftoff_time"]
        if grf and lo >= 0:
            axes[3].axvline(lo, color="k", ls=":", lw=0.8)
    if grf:
        axes[3].axhline(0, color="r", lw=0.6)
    for ax, name in zip(axes, panels):
        ax.set_ylabel(name, fontsize=8)
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel("t (s)")
    axes[0].legend(fontsize=6, ncol=2)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def radius(x, y, path, xlabel="l(0) error (cm)", extra=(), marks=(), label=None):
    """Basin radius against a swept quantity; ``extra``: more (label, y) curves; ``marks``:
    (label, x) vertical lines."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(x, y, "o-", label=label or ("worst direction" if extra else None))
    for label, ye in extra:
        ax.plot(x, ye, "s--", label=label)
    for label, xm in marks:
        ax.axvline(xm, color="0.5", ls="--", lw=0.8)
        ax.annotate(label, (xm, ax.get_ylim()[1]), fontsize=7, rotation=90, va="top", ha="right")
    ax.axhline(3, color="r", ls=":", lw=0.8, label="3 deg (IMU error)")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("basin radius (deg)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)



def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def write_trajectory(tr, model, stem: str):
    """STEM.png (coordinates, inputs, and the ground force where the model has one) and
    STEM.csv (the time series; grf columns only for a model with a COM)."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    names = [s.name for s in model.states]
    inputs = [u.name for u in model.inputs]
    grf = model.com is not None and model.total_mass is not None
    with open(f"{stem}.csv", "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["t"] + names + inputs + (["grf_x", "grf_y"] if grf else []))
        for k in range(len(tr.t)):
            w.writerow([f"{tr.t[k]:.6g}"] + [f"{v:.9g}" for v in tr.x[k]] + [f"{v:.9g}" for v in tr.u[k]]
                       + ([f"{v:.9g}" for v in tr.grf[k]] if grf else []))
    plt = _pyplot()
    n = len(model.coordinates)
    label = lambda name, unit: f"{name} ({unit})" if unit else name
    c_units = model.coordinate_units or ("",) * n
    u_units = model.input_units or ("",) * len(inputs)
    panels = n + 1 + grf
    fig, axes = plt.subplots(panels, 1, figsize=(7, 1.6 * panels), sharex=True)
    for i in range(n):
        axes[i].plot(tr.t, tr.x[:, i], lw=1, label="true")
        axes[i].plot(tr.t, tr.x_est[:, i], lw=0.6, ls="--", label="firmware estimate")
        axes[i].set_ylabel(label(names[i], c_units[i]), fontsize=8)
    axes[0].legend(fontsize=7)
    for j, u in enumerate(inputs):
        axes[n].plot(tr.t, tr.u[:, j], lw=1, label=label(u, u_units[j]))
    axes[n].legend(fontsize=7)
    axes[n].set_ylabel("inputs", fontsize=8)
    if grf:
        _grf_panel(axes[n + 1], tr)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"{model.name}: {tr.outcome}", fontsize=10)
    fig.tight_layout()
    fig.savefig(f"{stem}.png", dpi=110, metadata={"Software": None})
    plt.close(fig)
    return f"{stem}.png", f"{stem}.csv"


def _grf_panel(ax, tr):
    ax.plot(tr.t, tr.grf[:, 1], lw=1, label="normal")
    ax.plot(tr.t, tr.grf[:, 0], lw=1, label="tangential")
    ax.axhline(0, color="r", lw=0.6)
    ax.set_ylabel("GRF (N)", fontsize=8)
    ax.legend(fontsize=7)
