"""Trajectory metrics: how far given (or refined) camera poses are from the true ones.

# Shapes: N poses.

Poses are camera-to-world [N, 4, 4] in metres (any scene unit reads as metres: ×100 is then
"cm" of that unit). The absolute trajectory error (ATE) is the root mean square over the poses
of the position error ``|c_i − c*_i|`` and of the rotation error ``angle(R_i R*_iᵀ)``:

- raw: in the frame the poses are given in, which is what counts when robots share one map;
- aligned: after the rigid transform (rotation and translation, no scale) that best maps the
  given centres onto the true ones (Horn / Umeyama, ``rigid_alignment``), the error of the
  trajectory's shape alone, as the SLAM benchmarks report it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ddnerf.data.pose_noise import rotation_angle
from ddnerf.io import write_figure


def position_errors(given: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``|c_i − c*_i|`` per pose, [N], in the poses' units."""
    g, t = _checked(given, true)
    return np.linalg.norm(g[:, :3, 3] - t[:, :3, 3], axis=1)


def rotation_errors(given: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``angle(R_i R*_iᵀ)`` per pose, [N], in degrees."""
    g, t = _checked(given, true)
    return np.degrees(rotation_angle(g[:, :3, :3] @ np.swapaxes(t[:, :3, :3], 1, 2)))


def rigid_alignment(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The rigid transform A [4, 4] (no scale) minimising ``Σ |R src_i + t − dst_i|²`` over
    points [N, 3] (Umeyama 1991 with s = 1; Horn 1987).

    With the means μ_s, μ_d and ``Σ = Σ_i (dst_i − μ_d)(src_i − μ_s)ᵀ = U S Vᵀ``:
    ``R = U diag(1, 1, det(U Vᵀ)) Vᵀ`` (a rotation, never a reflection), ``t = μ_d − R μ_s``.
    Fewer than 3 points, or points on one line, leave rotations about that line undetermined;
    the SVD picks one of them.
    """
    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((dst - mu_d).T @ (src - mu_s))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    a = np.eye(4)
    a[:3, :3] = u @ d @ vt
    a[:3, 3] = mu_d - a[:3, :3] @ mu_s
    return a


def aligned(given: np.ndarray, true: np.ndarray) -> np.ndarray:
    """The given poses moved by ``rigid_alignment`` of their centres onto the true ones:
    ``A G_i``, float64 [N, 4, 4]."""
    g, t = _checked(given, true)
    return rigid_alignment(g[:, :3, 3], t[:, :3, 3]) @ g


def ate(given: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """Raw ATE of the given poses against the true ones: ``translation_cm`` (RMSE of the
    position errors ×100, metres to cm) and ``rotation_deg`` (RMSE of the rotation errors)."""
    return {
        "translation_cm": 100.0 * _rms(position_errors(given, true)),
        "rotation_deg": _rms(rotation_errors(given, true)),
    }


def trajectory_errors(given: np.ndarray, true: np.ndarray) -> dict[str, dict[str, float]]:
    """``{"raw": ate(given, true), "aligned": ate(aligned(given, true), true)}``."""
    return {"raw": ate(given, true), "aligned": ate(aligned(given, true), true)}


def given_pose_errors(poses: np.ndarray, true_poses: np.ndarray | None) -> dict[str, Any]:
    """An agent's ``ate_given`` for results.json: ``trajectory_errors`` of the poses its views
    were given against their true ones (``Views.true_poses``); {} when those are the same."""
    if true_poses is None:
        return {}
    return {"ate_given": trajectory_errors(poses, true_poses)}


def plot_trajectories(poses_dir: Path, agents: int, out_path: Path) -> None:
    """``trajectories.png``: each agent's camera centres seen from above (x, y), true (when
    known), given and refined, from ``poses_dir/agent_<rank>.npz`` (``tasks.refine``); one
    panel per agent, in one shared frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = [poses_dir / f"agent_{r}.npz" for r in range(agents)]
    data = [np.load(f) for f in files if f.exists()]
    if not data:
        return
    fig, axes = plt.subplots(1, len(data), figsize=(4.2 * len(data), 4.2), squeeze=False)
    styles = {"true": ("k", "-", "true"), "given": ("tab:red", "--", "given"),
              "refined": ("tab:blue", "-", "refined")}
    for rank, (ax, d) in enumerate(zip(axes[0], data)):
        for name, (color, line, label) in styles.items():
            if name in d:
                c = d[name][:, :3, 3]
                ax.plot(c[:, 0], c[:, 1], line, color=color, lw=1.2, label=label)
        if "true" in d:
            raw = 100 * _rms(position_errors(d["given"], d["true"]))
            fixed = 100 * _rms(position_errors(d["refined"], d["true"]))
            ax.set_title(f"agent {rank}: ATE {raw:.1f} → {fixed:.1f} cm", fontsize=10)
        else:
            ax.set_title(f"agent {rank}", fontsize=10)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    write_figure(out_path, fig, dpi=110)
    plt.close(fig)


def plot_registration(per_agent: list[dict[str, Any]], out_path: Path) -> None:
    """``registration.png``: per round, each registering robot's median residual against its
    neighbours' maps (cm) and, where the truth is known, its frame's error (cm and degrees),
    from results.json's ``registration`` (``tasks.register``); nothing when no robot
    registered."""
    rows = [(a["rank"], a["registration"]["rounds"]) for a in per_agent
            if a.get("registration", {}).get("rounds")]
    if not rows:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    known = any(f["error_cm"] is not None for _, fits in rows for f in fits)
    panels = [("residual_cm", "median residual vs neighbours' maps, cm")]
    if known:
        panels += [("error_cm", "frame error, cm"), ("error_deg", "frame error, °")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), squeeze=False)
    for ax, (key, title) in zip(axes[0], panels):
        for rank, fits in rows:
            ax.plot([f["round"] for f in fits], [f[key] for f in fits], label=f"agent {rank}")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("round")
        ax.set_yscale("log")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    write_figure(out_path, fig, dpi=110)
    plt.close(fig)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _checked(given: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both as float64 [N, 4, 4] of the same N >= 1, else ValueError naming the shapes."""
    g, t = np.asarray(given, dtype=np.float64), np.asarray(true, dtype=np.float64)
    if g.ndim != 3 or g.shape[1:] != (4, 4) or g.shape != t.shape or len(g) == 0:
        raise ValueError(
            f"poses of shapes {g.shape} and {t.shape}: need two [N, 4, 4] with the same N >= 1"
        )
    return g, t
