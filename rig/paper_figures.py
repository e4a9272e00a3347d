"""Figures 2, 3, 4, 6 and 7 of the seed paper (Sec. 4) from the runs of `rig.paper`.

Matplotlib is imported only here, and only through `matplotlib.figure.Figure` with the
Agg canvas: no pyplot, so no global figure state and no display are needed, and the
module can run in a server or a worker thread.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.figures import agg_figure
from rig.kinematics import (
    platform_points,
    rotation_base_from_crosshead,
    rotation_base_from_platform,
)
from rig.model import RigModel
from rig.paper import ConeRun, DirectDynamicsRun

if TYPE_CHECKING:
    from matplotlib.figure import Figure

MM = 1e3  # the figures are in mm, the runs in m
DPI = 120
PLATFORM_RADIUS_M = 0.065  # the platform joints sit 65 mm off the z'' axis
CROSS_HALF_LENGTH_M = 0.05
ACTUATOR_COLOURS = ("tab:red", "tab:blue")


def write_figures(
    out_dir: Path, model: RigModel, sim1: DirectDynamicsRun, sim2: ConeRun
) -> list[Path]:
    """Write the five figures as PNG files in out_dir (created if missing); return their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = {
        "fig2_sim1_path_of_C.png": _fig2_sim1_path(model, sim1),
        "fig3_sim1_angles_and_strokes.png": _fig3_sim1_angles_strokes(model, sim1),
        "fig4_sim1_mz.png": _fig4_sim1_mz(sim1),
        "fig6_sim2_path_of_C.png": _fig6_sim2_path(model, sim2),
        "fig7_sim2_mz.png": _fig7_sim2_moment(sim2),
    }
    paths = []
    for name, fig in figures.items():
        path = out_dir / name
        fig.savefig(path, dpi=DPI)
        paths.append(path)
    return paths


def _new_figure(width_in: float = 8.0, height_in: float = 6.0) -> Figure:
    return agg_figure(width_in, height_in, layout="constrained")


def _path_of_c_mm(model: RigModel, alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """(n, 3) F coordinates of C along the run, mm."""
    return (
        np.array(
            [
                platform_points(model, float(a), float(b)).top_centre
                for a, b in zip(alpha, beta, strict=True)
            ]
        )
        * MM
    )


def _draw_pose(
    ax: Any,
    model: RigModel,
    alpha: float,
    beta: float,
    *,
    actuators: bool,
    faint: bool = False,
    label_suffix: str = "",
) -> list[np.ndarray]:
    """Draw the joint at (alpha, beta) on a 3D axes; return the drawn points (mm) for limits.

    A faint pose gets no legend entries so the legend describes the final pose only.
    """
    pts = platform_points(model, alpha, beta)
    a = 0.25 if faint else 1.0

    def lab(text: str) -> str | None:
        return None if faint else text + label_suffix

    drawn: list[np.ndarray] = []
    t_fs = rotation_base_from_platform(alpha, beta)
    ring = np.linspace(0.0, 2.0 * math.pi, 73)
    disc_s = np.stack(
        [
            PLATFORM_RADIUS_M * np.cos(ring),
            PLATFORM_RADIUS_M * np.sin(ring),
            np.full_like(ring, model.top_centre_m),
        ]
    )
    disc = (t_fs @ disc_s).T * MM
    ax.plot(*disc.T, color="dimgray", lw=1.5, alpha=a, label=lab("platform"))
    if not faint:
        # A translucent fill makes the platform read as a plate rather than a wire ring.
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        ax.add_collection3d(
            Poly3DCollection([disc], facecolor="lightgray", edgecolor="none", alpha=0.35)
        )
    drawn.append(disc)

    origin = np.zeros(3)
    axis_end = t_fs[:, 2] * max(model.top_centre_m, model.load_cm_m) * 1.15 * MM
    ax.plot(
        *np.stack([origin, axis_end]).T,
        color="black",
        lw=1.2,
        ls="--",
        alpha=a,
        label=lab("z'' axis"),
    )
    drawn.append(axis_end[None, :])

    # The crosshead's two shafts: y is fixed in the base frame, x' turns with beta.
    y_r = np.array([0.0, 1.0, 0.0])
    x_s = rotation_base_from_crosshead(beta)[:, 0]
    for vec, colour, text in (
        (y_r, "tab:olive", "cross axis y (R)"),
        (x_s, "tab:purple", "cross axis x' (S)"),
    ):
        seg = np.stack([-vec, vec]) * CROSS_HALF_LENGTH_M * MM
        ax.plot(*seg.T, color=colour, lw=2.5, alpha=a, label=lab(text))
        drawn.append(seg)

    top = pts.top_centre * MM
    ax.scatter(*top, color="tab:green", s=30, alpha=a, depthshade=False, label=lab("C"))
    base_joints = (pts.base_joint_1 * MM, pts.base_joint_2 * MM)
    platform_joints = (pts.platform_joint_1 * MM, pts.platform_joint_2 * MM)
    ax.scatter(
        *np.stack(base_joints).T,
        marker="s",
        color="black",
        s=28,
        alpha=a,
        depthshade=False,
        label=lab("base joints C21, C22"),
    )
    ax.scatter(
        *np.stack(platform_joints).T,
        marker="o",
        color="darkorange",
        s=28,
        alpha=a,
        depthshade=False,
        label=lab("platform joints C31, C32"),
    )
    drawn.extend([np.stack(base_joints), np.stack(platform_joints), top[None, :]])
    if actuators:
        for i, (c2, c3) in enumerate(zip(base_joints, platform_joints, strict=True)):
            ax.plot(
                *np.stack([c2, c3]).T,
                color=ACTUATOR_COLOURS[i],
                lw=5 if not faint else 3,
                alpha=0.9 * a,
                solid_capstyle="round",
                label=lab(f"actuator {i + 1}"),
            )
    if not faint:
        for name, p in zip(("C21", "C22"), base_joints, strict=True):
            ax.text(*(p + np.array([0.0, 0.0, -18.0])), name, fontsize=8, ha="center")
        for name, p in zip(("C31", "C32"), platform_joints, strict=True):
            ax.text(*(p + np.array([0.0, 0.0, 10.0])), name, fontsize=8, ha="center")
        ax.text(0.0, 0.0, -15.0, "O", fontsize=9, ha="center", va="top")
    return drawn


def _equal_3d(ax: Any, points: list[np.ndarray], margin: float = 0.08) -> None:
    """Give the 3D axes one scale on x, y and z so angles and lengths look true.

    The box follows the data's extents (not a cube) so a flat loop is not lost in empty
    space; each side is kept at least 45 % of the longest so the box never gets squashed.
    """
    allp = np.vstack(points)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo) * (1.0 + margin)
    half = np.maximum(half, 0.45 * float(np.max(half)))
    ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
    ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
    ax.set_zlim(centre[2] - half[2], centre[2] + half[2])
    ax.set_box_aspect(tuple(half))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")


def _fig2_sim1_path(model: RigModel, sim1: DirectDynamicsRun) -> Figure:
    fig = _new_figure(10.0, 7.0)
    ax = fig.add_subplot(projection="3d")
    path = _path_of_c_mm(model, sim1.alpha_rad, sim1.beta_rad)
    ax.plot(*path.T, color="tab:green", lw=2.5, label="path of C")
    drawn = [path]
    drawn += _draw_pose(
        ax, model, float(sim1.alpha_rad[0]), float(sim1.beta_rad[0]), actuators=True, faint=True
    )
    drawn += _draw_pose(
        ax, model, float(sim1.alpha_rad[-1]), float(sim1.beta_rad[-1]), actuators=True
    )
    ax.scatter(*path[0], color="tab:green", marker="^", s=40, depthshade=False, label="C at t = 0")
    _equal_3d(ax, drawn)
    # Looking across the tilt direction (x = y) shows the whole path of C.
    ax.view_init(elev=18.0, azim=-50.0)
    ax.set_title(
        "Simulation 1 (direct dynamics): path of C and final pose\n"
        f"t = {sim1.t_s[-1]:.3f} s, α = {math.degrees(sim1.alpha_rad[-1]):.1f}°, "
        f"β = {math.degrees(sim1.beta_rad[-1]):.1f}°  (start pose faint)"
    )
    fig.legend(loc="outside right upper", fontsize=9)
    return fig


def _fig3_sim1_angles_strokes(model: RigModel, sim1: DirectDynamicsRun) -> Figure:
    fig = _new_figure(8.0, 7.0)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = sim1.t_s
    # Not red/blue: those are the actuators in every figure.
    ax1.plot(t, np.degrees(sim1.alpha_rad), lw=2, color="tab:green", label="α")
    ax1.plot(t, np.degrees(sim1.beta_rad), lw=2, color="tab:orange", label="β")
    ax1.axhline(0.0, color="gray", lw=0.6)
    ax1.set_ylabel("angle (deg)")
    ax1.set_title("Simulation 1: gimbal angles α, β")
    ax1.legend(loc="best")
    ax1.grid(True, alpha=0.3)

    d1, d2 = sim1.d1_m * MM, sim1.d2_m * MM
    ax2.plot(t, d1, lw=2, color=ACTUATOR_COLOURS[0], label="d1 (actuator 1)")
    ax2.plot(t, d2, lw=2, color=ACTUATOR_COLOURS[1], label="d2 (actuator 2)")
    lo, hi = model.stroke_min_m * MM, model.stroke_max_m * MM
    for value, text in ((lo, "minimum"), (hi, "maximum")):
        ax2.axhline(value, color="black", ls="--", lw=1)
        ax2.text(t[0], value, f" {text} length {value:.0f} mm", va="bottom", fontsize=9)
    if sim1.limit_actuator is not None and sim1.limit is not None:
        d_end = (d1, d2)[sim1.limit_actuator - 1][-1]
        ax2.plot(t[-1], d_end, "o", ms=9, mfc="none", mec="black", mew=2)
        ax2.annotate(
            f"actuator {sim1.limit_actuator} reaches its {sim1.limit.value} stroke\n"
            f"at t = {t[-1]:.3f} s",
            xy=(t[-1], d_end),
            xytext=(0.55, 0.45),
            textcoords="axes fraction",
            fontsize=9,
            arrowprops={"arrowstyle": "->", "color": "black"},
        )
    # The paper's Fig. 3 shows the strokes within their limits; a little slack keeps
    # the dashed limit lines visible.
    span = hi - lo
    ax2.set_ylim(lo - 0.05 * span, hi + 0.08 * span)
    ax2.set_xlim(t[0], t[-1] * 1.02)
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("actuator length (mm)")
    ax2.set_title("Actuator lengths d1, d2")
    ax2.legend(loc="center left")
    ax2.grid(True, alpha=0.3)
    return fig


def _fig4_sim1_mz(sim1: DirectDynamicsRun) -> Figure:
    fig = _new_figure(8.0, 5.0)
    ax = fig.add_subplot()
    ax.plot(sim1.t_s, sim1.mz_n_m, lw=2, color="tab:purple", label="$M_{z''}$")
    ax.axhline(0.0, color="gray", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("moment on z'' (N·m)")
    ax.set_title("Simulation 1: moment on the z'' axis (z'' component of $M_O$, frame S)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return fig


def _fig6_sim2_path(model: RigModel, sim2: ConeRun) -> Figure:
    fig = _new_figure(10.0, 7.0)
    ax = fig.add_subplot(projection="3d")
    path = _path_of_c_mm(model, sim2.alpha_rad, sim2.beta_rad)
    ax.plot(*path.T, color="tab:green", lw=2.5, label="path of C")
    drawn = [path]
    drawn += _draw_pose(
        ax, model, float(sim2.alpha_rad[-1]), float(sim2.beta_rad[-1]), actuators=False
    )
    # Marking phi on the loop shows the sweep direction without an arrow artist.
    for deg in (0, 90, 180, 270):
        k = int(np.argmin(np.abs(np.degrees(sim2.phi_rad) - deg)))
        ax.scatter(*path[k], color="tab:green", s=25, depthshade=False)
        label_at = path[k] * np.array([1.22, 1.22, 1.0]) + np.array([0.0, 0.0, 12.0])
        ax.text(*label_at, f"φ = {deg}°", fontsize=10, ha="center")
    _equal_3d(ax, drawn)
    # Side-on to the final platform (it faces -y) so it does not hide the loop.
    ax.view_init(elev=24.0, azim=-18.0)
    ax.set_title(
        f"Simulation 2 (inverse dynamics): path of C, θ = {math.degrees(sim2.theta_rad):.0f}°, "
        "φ from 0 to 360°\nfinal pose at φ = 360°; actuators not drawn: "
        "they cannot reach this θ"
    )
    fig.legend(loc="outside right upper", fontsize=9)
    return fig


def _fig7_sim2_moment(sim2: ConeRun) -> Figure:
    fig = _new_figure(8.0, 7.0)
    ax1, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=(2.2, 1.0))
    phi = np.degrees(sim2.phi_rad)
    mx, my, mz = sim2.moment_n_m.T
    ax1.plot(phi, mz, lw=2, color="tab:purple", label="$M_{z''}$")
    ax1.axhline(0.0, color="gray", lw=0.6)
    zeros = np.arange(0.0, 361.0, 90.0)
    zero_values = np.interp(zeros, phi, mz)
    ax1.plot(
        zeros,
        zero_values,
        "o",
        ms=8,
        mfc="none",
        mec="black",
        mew=1.8,
        label="zeros at 0, 90, 180, 270, 360°",
    )
    ax1.set_ylabel("moment on z'' (N·m)")
    ax1.set_title(
        f"Simulation 2: moment on the z'' axis, θ = {math.degrees(sim2.theta_rad):.0f}°, "
        f"dφ/dt = {sim2.phi_rate_rad_s:g} rad/s"
    )
    ax1.legend(loc="upper right")
    ax1.grid(True, alpha=0.3)

    ax2.plot(phi, mx, lw=1.8, label="$M_{x''}$")
    ax2.plot(phi, my, lw=1.8, label="$M_{y''}$")
    ax2.axhline(0.0, color="gray", lw=0.6)
    ax2.set_ylabel("moment (N·m)")
    ax2.set_xlabel("φ (deg)")
    ax2.set_title("Other components of $M_O$ in S", fontsize=10)
    ax2.legend(loc="upper right", ncols=2)
    ax2.grid(True, alpha=0.3)
    ax2.set_xlim(0.0, 360.0)
    ax2.set_xticks(np.arange(0, 361, 90))
    return fig
