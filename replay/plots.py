"""Pictures written as files a user can open (matplotlib, the ``plot`` extra)."""

from __future__ import annotations

from pathlib import Path

from engine.clip import ClipFeatures
from engine.skeleton import MODEL_JOINTS


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise ImportError("plots need matplotlib: pip install 'mocaprec[plot]'") from exc
    return plt


def plot_keyspaces(clip: ClipFeatures, out: str | Path) -> Path:
    """Keyspace timeline: one row per model joint, one bar per keyspace coloured by its code.

    Thin black ticks above a row mark space noise (absorbed runs).
    """
    plt = _pyplot()
    from replay.cli import code_letters

    fps = clip.body.fps
    cmap = plt.get_cmap("tab20")
    fig, ax = plt.subplots(figsize=(12, 6.5), layout="constrained")
    for row, model in enumerate(MODEL_JOINTS):
        y = len(MODEL_JOINTS) - 1 - row
        ks = clip.keyspaces[model]
        for code, start, length in ks.absorbed:
            ax.broken_barh([(start / fps, length / fps)], (y - 0.4, 0.8), color=cmap(int(code)))
            if length / fps > 0.25:
                ax.text(
                    (start + length / 2) / fps,
                    y,
                    code_letters(int(code)),
                    ha="center",
                    va="center",
                    fontsize=6,
                )
        for _, start, length in ks.noise:
            ax.plot(
                [start / fps, (start + length) / fps], [y + 0.45, y + 0.45], color="black", lw=1
            )
    ax.set_yticks(range(len(MODEL_JOINTS)), list(reversed(MODEL_JOINTS)))
    ax.set_xlabel("seconds")
    ax.set_xlim(0, max(clip.motion.n_frames / fps, 1e-3))
    ax.set_title(
        f"{Path(clip.motion.source).name}: keyspaces per joint "
        "(F front, L left, H high, X far; black: space noise)"
    )
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(c)) for c in range(16)]
    fig.legend(
        handles,
        [f"{c:2d} {code_letters(c)}" for c in range(16)],
        loc="outside right",
        fontsize=7,
        title="code",
    )
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
