"""The paper's Figures 3-8 from Monte Carlo campaigns (matplotlib, the ``plot`` extra; Agg backend).

Frames: the data are local NED. The paper's ground frame is X_G = N, Y_G = E, Z_G = up = -D
(a reflection), so the 3-D figure plots (N, E, -D) and the top views put N on the horizontal axis and
E on the vertical one: then they look like the paper's figures (see paper-notes). Figures 5-7 show
the force F-bar = m (u - g) per axis (N, E, and up = -D for the paper's Z_G) against the thrust box (5).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from mavguide.guidance.polytope import Polytope  # noqa: E402
from sitl.montecarlo import Campaign, _atomic_write  # noqa: E402

FloatArray = npt.NDArray[np.float64]

GREY = "0.55"
DPI = 90


# --------------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------------
def polytope_faces(poly: Polytope, tol: float = 1e-6) -> list[FloatArray]:
    """The faces of a polytope as ordered vertex loops (k, 3), from its vertices and face planes."""
    faces = []
    V = np.asarray(poly.vertices)
    for a, b in zip(poly.A, poly.b, strict=True):
        on = V[np.abs(V @ a - b) < tol * (1.0 + abs(b))]
        if on.shape[0] < 3:
            continue
        c = on.mean(axis=0)
        u = on[0] - c
        u /= np.linalg.norm(u)
        w = np.cross(a, u)
        ang = np.arctan2((on - c) @ w, (on - c) @ u)
        faces.append(on[np.argsort(ang)])
    return faces


def convex_hull_2d(points: FloatArray) -> FloatArray:
    """Monotone-chain convex hull of (k, 2) points, counter-clockwise, no repeated end point."""
    pts = np.unique(np.round(points, 9), axis=0)
    if pts.shape[0] < 3:
        return pts

    def cross(o: FloatArray, a: FloatArray, b: FloatArray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[FloatArray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[FloatArray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def padded(arrays: Sequence[FloatArray], fill: float | None = None) -> FloatArray:
    """Stack runs of different lengths, each padded with its last sample (it hovers at the end), or
    with ``fill`` (NaN: a run that has ended no longer counts in a nanmean)."""
    n = max(a.shape[0] for a in arrays)
    out = np.empty((len(arrays), n) + arrays[0].shape[1:])
    for i, a in enumerate(arrays):
        out[i, : a.shape[0]] = a
        out[i, a.shape[0]:] = a[-1] if fill is None else fill
    return out


def _time_base(c: Campaign) -> FloatArray:
    return max(c.t_s, key=len)


def _desired_path(c: Campaign) -> FloatArray:
    start = np.asarray(c.summary["config"]["start_ned"], dtype=float)
    return np.vstack([start, c.waypoints_ned])


def _save(fig: Any, path: Path) -> Path:
    _atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=DPI))
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------------
def fig3_trajectories_3d(c: Campaign, path: Path) -> Path:
    """Fig. 3: every run in grey, the mean in blue, waypoints (*), desired path dashed, obstacles green."""
    fig = plt.figure(figsize=(6.4, 5.0))
    ax = fig.add_subplot(projection="3d")
    for o in c.obstacles():
        faces = [np.column_stack([f[:, 0], f[:, 1], -f[:, 2]]) for f in polytope_faces(o)]
        ax.add_collection3d(Poly3DCollection(faces, facecolor="tab:green", edgecolor="darkgreen",
                                             alpha=0.22, linewidth=0.5))
    for p in c.p_ned:
        ax.plot(p[:, 0], p[:, 1], -p[:, 2], color=GREY, linewidth=0.5, alpha=0.6)
    mean = padded(c.p_ned).mean(axis=0)
    ax.plot(mean[:, 0], mean[:, 1], -mean[:, 2], color="tab:blue", linewidth=1.8, label="mean")
    d = _desired_path(c)
    ax.plot(d[:, 0], d[:, 1], -d[:, 2], "r--", linewidth=1.2, label="desired")
    w = c.waypoints_ned
    ax.scatter(w[:, 0], w[:, 1], -w[:, 2], marker="*", s=80, color="k", label="waypoints", depthshade=False)
    ax.set_xlabel("N = X_G (m)")
    ax.set_ylabel("E = Y_G (m)")
    ax.set_zlabel("up = Z_G (m)")
    ax.set_title(f"Fig. 3: {len(c.p_ned)} runs, β = {c.beta_m:g} m")
    ax.legend(loc="upper left", fontsize=8)
    ax.view_init(elev=30, azim=140)  # from beyond w4, where no obstacle hides the paths
    ax.set_box_aspect((1.0, 1.0, 0.4))
    return _save(fig, path)


def _top_view(ax: Any, c: Campaign, title: str) -> None:
    for o in c.obstacles():
        hull = convex_hull_2d(np.asarray(o.vertices)[:, :2])
        ax.fill(hull[:, 0], hull[:, 1], color="tab:green", alpha=0.45, edgecolor="darkgreen")
    for p in c.p_ned:
        ax.plot(p[:, 0], p[:, 1], color=GREY, linewidth=0.5, alpha=0.6)
    mean = padded(c.p_ned).mean(axis=0)
    ax.plot(mean[:, 0], mean[:, 1], color="tab:blue", linewidth=1.6)
    d = _desired_path(c)
    ax.plot(d[:, 0], d[:, 1], "r--", linewidth=1.0)
    ax.plot(c.waypoints_ned[:, 0], c.waypoints_ned[:, 1], "k*", markersize=9)
    ax.set_xlabel("N = X_G (m)")
    ax.set_ylabel("E = Y_G (m)")
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, linewidth=0.3)
    s = c.summary
    ax.set_title(f"{title}: β = {c.beta_m:g} m, {s['collided_runs']}/{s['runs']} runs collided", fontsize=10)


def fig4_top_views(a: Campaign, b: Campaign, path: Path) -> Path:
    """Fig. 4: top views, (a) beside (b), N horizontal and E vertical as in the paper."""
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.8), sharex=True, sharey=True)
    _top_view(axes[0], a, "(a)")
    _top_view(axes[1], b, "(b)")
    fig.tight_layout()
    return _save(fig, path)


_AXES = (
    ("N = X_G", 0, 1.0, "fig5_u_north.png", "Fig. 5"),
    ("E = Y_G", 1, 1.0, "fig6_u_east.png", "Fig. 6"),
    ("up = Z_G", 2, -1.0, "fig7_u_up.png", "Fig. 7"),
)


def fig_u_axis(c: Campaign, axis: int, path: Path) -> Path:
    """Figs. 5-7: the force F-bar of every run on one axis against the thrust box (5) (red)."""
    label, k, sign, _, figname = _AXES[axis]
    cfg = c.config
    lo, hi = cfg.f_min_ned[k], cfg.f_max_ned[k]
    if sign < 0:
        lo, hi = -hi, -lo
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    for t, u in zip(c.t_s, c.u_ned, strict=True):
        ax.plot(t, sign * u[:, k], color=GREY, linewidth=0.5, alpha=0.6)
    for lim in (lo, hi):
        ax.axhline(lim, color="r", linewidth=1.2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"F̄ {label} (N)")
    ax.set_title(f"{figname}: control along {label}, β = {c.beta_m:g} m", fontsize=10)
    ax.grid(True, linewidth=0.3)
    fig.tight_layout()
    return _save(fig, path)


def fig8_speed(c: Campaign, path: Path) -> Path:
    """Fig. 8: speed of every run (grey), the mean (blue), the reference speed v-bar (red)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    for t, v in zip(c.t_s, c.v_ned, strict=True):
        ax.plot(t, np.linalg.norm(v, axis=1), color=GREY, linewidth=0.5, alpha=0.6)
    t = _time_base(c)
    speed = np.nanmean(np.linalg.norm(padded(c.v_ned, fill=np.nan), axis=2), axis=0)  # runs still flying
    ax.plot(t[: speed.shape[0]], speed[: t.shape[0]], color="tab:blue", linewidth=1.6,
            label="mean of the runs still flying")
    ax.axhline(c.config.speed_mps, color="r", linewidth=1.2, label="v̄")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("speed (m/s)")
    ax.set_title(f"Fig. 8: speed, β = {c.beta_m:g} m", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(True, linewidth=0.3)
    fig.tight_layout()
    return _save(fig, path)


def campaign_figures(c: Campaign, out_dir: Path) -> list[Path]:
    """Figures 3, 5, 6, 7, 8 of one campaign."""
    out = [fig3_trajectories_3d(c, out_dir / "fig3_trajectories_3d.png")]
    out += [fig_u_axis(c, i, out_dir / _AXES[i][3]) for i in range(3)]
    out.append(fig8_speed(c, out_dir / "fig8_speed.png"))
    return out


def comparison_figures(a: Campaign, b: Campaign, out_dir: Path) -> list[Path]:
    """Fig. 4 of (a) beside (b), and Figures 3, 5-8 of the second campaign (the paper's beta = 1.5)."""
    out = campaign_figures(b, out_dir)
    out.insert(1, fig4_top_views(a, b, out_dir / "fig4_top_views.png"))
    return out
