"""Figures of one run: mAP50 per round, the map (a simulator run: the house with the
trajectory, the UCB heatmap and the selected frames; a replay run: the replayed trajectories
in pick order and the selected frames) and the selected frames with their labels."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from eal.loop import ActiveLearningRounds, RoundLoop
    from eal.robot import ReplayLoop

__all__ = ["plot_run"]


def plot_run(loop: ActiveLearningRounds, out: Path) -> list[Path]:
    """Writes the run's figures into ``out`` and returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eal.envs.house.preview import draw_boxes

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    rounds = [m["round"] for m in loop.metrics]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(rounds, [m["map50"] for m in loop.metrics], marker="o")
    ax.set_xticks(rounds)  # whole rounds only
    ax.set_xlabel("round (annotation batches)")
    ax.set_ylabel("mAP50 (held-out set)")
    from eal.experiments.report import method_name

    cfg = loop.config
    method = f"{cfg.score} / {'replay' if cfg.env == 'replay' else cfg.agent}"
    where = f"replay {Path(cfg.data or '').name}" if cfg.env == "replay" \
        else f"house {cfg.house}"
    ax.set_title(f"{method_name(method)}, {where}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(out / "map50.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    from eal.loop import RoundLoop

    walked = isinstance(loop, RoundLoop)
    written.append(out / ("house_map.png" if walked else "replay_map.png"))
    fig = _house_map(plt, loop) if walked else _replay_map(plt, loop)
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    frames = sorted(loop.annotated)[:24]
    if frames:
        cols = min(6, len(frames))
        rows = (len(frames) + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.2 * rows), squeeze=False)
        for ax in axes.ravel():
            ax.axis("off")
        for ax, f in zip(axes.ravel(), frames, strict=False):
            ax.imshow(draw_boxes(loop.buffer.frames[f], loop.annotated[f],
                                 loop.detector.class_names))
            ax.set_title(f"frame {f}", fontsize=7)
        fig.tight_layout()
        written.append(out / "selected_frames.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
    return written


def _house_map(plt, loop: RoundLoop):
    lattice = loop.env.lattice
    fig, ax = plt.subplots(figsize=(6, 6 * lattice.height / max(lattice.width, 1) + 0.5))
    ax.imshow(~lattice.reachable, cmap="Greys", alpha=0.6, origin="lower")
    ucb = getattr(loop.agent, "last_ucb", None)
    if ucb is not None:
        heat = np.where(lattice.reachable, ucb.max(axis=(2, 3)), np.nan)
        im = ax.imshow(heat, cmap="viridis", origin="lower", alpha=0.75)
        fig.colorbar(im, ax=ax, shrink=0.7, label="max UCB over yaw and pitch")
    if loop.trajectory:
        cells = lattice.states_of(np.asarray(loop.trajectory))
        ax.plot(cells[:, 1], cells[:, 0], color="tab:red", lw=1, alpha=0.8, label="trajectory")
    if loop.annotated:
        sel = lattice.states_of(np.asarray([loop.buffer.states[f] for f in loop.annotated]))
        ax.scatter(sel[:, 1], sel[:, 0], marker="*", s=80, color="gold", edgecolor="k",
                   zorder=3, label="annotated frames")
    ax.set_xlabel("j (x, 25 cm cells)")
    ax.set_ylabel("i (y, 25 cm cells)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def _replay_map(plt, loop: ReplayLoop):
    fig, ax = plt.subplots(figsize=(6, 5))
    cmap = plt.get_cmap("viridis")
    for order, t in enumerate(loop.chosen):
        poses = loop.dataset.trajectories[t].poses
        ax.plot(poses[:, 0], poses[:, 1], lw=1, color=cmap(order / max(len(loop.chosen), 1)),
                label="replayed (first to last)" if order == 0 else None)
    if loop.annotated:
        refs = [loop.frame_refs[f] for f in loop.annotated]
        xy = np.array([loop.dataset.trajectories[t].poses[k, :2] for t, k in refs])
        ax.scatter(xy[:, 0], xy[:, 1], marker="*", s=80, color="gold", edgecolor="k",
                   zorder=3, label="annotated frames")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig
