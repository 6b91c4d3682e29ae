"""PNG plots of a run in the layout of the paper's figures 7-13 (matplotlib, headless Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controlcore.evader import EvaderParams
from controlcore.trace import Trace

# the paper's thresholds (sec. VII.B), drawn on the index plots
OMEGA_LIM_DEG = EvaderParams.omega_lim_deg
DET_JD_LIM = EvaderParams.det_lim

__all__ = ["write_figures"]


def _shade_engaged(ax, t, engaged) -> None:
    if engaged.any():
        ax.fill_between(
            t,
            0,
            1,
            where=engaged,
            transform=ax.get_xaxis_transform(),
            color="tab:orange",
            alpha=0.12,
            linewidth=0,
            label="evader engaged",
        )


def write_figures(trace: Trace, out_dir: Path, title: str, limbs: list[int] | None = None) -> list[Path]:
    """Write fig07..fig13 PNGs to ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = trace.column("t_s")
    engaged = (trace.column("evader_active") > 0.5) | (np.abs(trace.columns("f_eva")).max(axis=1) > 1e-9)
    pair = limbs or [3, 4]
    q, q_demo = trace.columns("q"), trace.columns("q_demo")
    f_eva, f_adm = trace.columns("f_eva"), trace.columns("f_adm")
    y, y_ref = trace.columns("y"), trace.columns("y_ref")
    written: list[Path] = []

    def save(fig, name: str) -> None:
        fig.suptitle(f"{title}: {fig.get_axes()[0].get_title()}", fontsize=10)
        fig.get_axes()[0].set_title("")
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    fig, axes = plt.subplots(len(pair), 1, figsize=(8, 2.6 * len(pair)), sharex=True)
    for ax, limb in zip(np.atleast_1d(axes), pair, strict=True):
        ax.plot(t, q_demo[:, limb - 1], "k--", lw=1, label="original reference")
        ax.plot(t, q[:, limb - 1], "tab:blue", lw=1, label="actual")
        _shade_engaged(ax, t, engaged)
        ax.set_ylabel(f"q limb {limb} [m]")
        ax.legend(loc="best", fontsize=8)
    np.atleast_1d(axes)[0].set_title("reference and actual lengths (Fig. 7)")
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    save(fig, "fig07_limb_positions.png")

    fig, ax = plt.subplots(figsize=(8, 3))
    for limb in range(1, 5):
        ax.plot(t, f_eva[:, limb - 1], lw=1, label=f"limb {limb}")
    ax.set_ylabel("f_C,eva [N]")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8)
    ax.set_title("evader coupling forces (Fig. 8)")
    save(fig, "fig08_evader_forces.png")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    a1.plot(t, np.abs(trace.column("det_jd")), lw=1)
    a1.axhline(DET_JD_LIM, color="r", ls="--", lw=1, label="|J_D|_lim")
    a1.set_ylabel("|det J_D|")
    a1.legend(fontsize=8)
    a2.plot(t, trace.column("omega_min_deg"), lw=1)
    a2.axhline(OMEGA_LIM_DEG, color="r", ls="--", lw=1, label="Omega_lim")
    a2.set_ylabel("Omega_min [deg]")
    a2.set_xlabel("t [s]")
    a2.legend(fontsize=8)
    a1.set_title("singularity indices (Fig. 9)")
    save(fig, "fig09_indices.png")

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, y_ref[:, 3], "k--", lw=1, label="original reference")
    ax.plot(t, y[:, 3], "tab:blue", lw=1, label="actual (measured)")
    _shade_engaged(ax, t, engaged)
    ax.set_ylabel("psi [rad]")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8)
    ax.set_title("psi (Fig. 10)")
    save(fig, "fig10_psi.png")

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, trace.column("patient_psi"), lw=1)
    ax.set_ylabel("torque about psi [N·m]")
    ax.set_xlabel("t [s]")
    ax.set_title("patient torque measured by the F/T sensor (Fig. 11)")
    save(fig, "fig11_torque.png")

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, trace.column("omega_min_deg"), lw=1)
    ax.axhline(OMEGA_LIM_DEG, color="r", ls="--", lw=1, label="Omega_lim")
    _shade_engaged(ax, t, engaged)
    ax.set_ylabel("Omega_min [deg]")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8)
    ax.set_title("Omega_min (Fig. 12)")
    save(fig, "fig12_omega_min.png")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for limb in pair:
        a1.plot(t, f_adm[:, limb - 1], lw=1, label=f"limb {limb}")
        a2.plot(t, f_eva[:, limb - 1], lw=1, label=f"limb {limb}")
    a1.set_ylabel("f_C,adm")
    a2.set_ylabel("f_C,eva [N]")
    a2.set_xlabel("t [s]")
    a1.legend(fontsize=8)
    a1.set_title("admittance and evader coupling (Fig. 13)")
    save(fig, "fig13_couplings.png")
    return written
