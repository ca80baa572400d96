"""Figures of one run: mAP50 per round, the run's map (each collector draws its own:
:meth:`eal.loop.collector.Collector.draw_map`) and the selected frames with their labels."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from eal.loop import ActiveLearningRounds

__all__ = ["plot_run"]


def plot_run(loop: ActiveLearningRounds, out: Path) -> list[Path]:
    """Writes the run's figures into ``out`` and returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eal.drawing import draw_boxes

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    rounds = [m["round"] for m in loop.metrics]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(rounds, [m["map50"] for m in loop.metrics], marker="o")
    ax.set_xticks(rounds)  # whole rounds only
    ax.set_xlabel("round (annotation batches)")
    ax.set_ylabel("mAP50 (held-out set)")
    from eal.method_names import method_name

    ax.set_title(f"{method_name(loop.method)}, {loop.where}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(out / "map50.png")
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    drawn = loop.collector.draw_map(plt, sorted(loop.annotated))
    if drawn is not None:
        name, fig = drawn
        written.append(out / name)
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
