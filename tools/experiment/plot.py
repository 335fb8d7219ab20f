"""Figure 14: the methods' per-frame errors over one T2 sequence, transitions shaded."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulltrack.tools.io.atomic import atomic_path

__all__ = ["Figure14", "plot_figure14"]

# M1/M2 (one model of all actions) dotted, M3/M4 (independent models) dashed, M5 solid
_STYLES = {"M1": ("tab:gray", ":"), "M2": ("tab:olive", ":"), "M3": ("tab:blue", "--"),
           "M4": ("tab:orange", "--"), "M5": ("tab:red", "-")}


@dataclass(frozen=True)
class Figure14:
    """What Figure 14 shows: per-frame errors of the methods over one test sequence.

    transitions : [start, stop) frames of the crossfade windows (shaded)
    labels : the true action of every frame (named above the curves)
    per_frame_mm : method -> (T,) per-frame RMS joint error (mm)
    """

    set: int
    sequence: str
    feature: str
    transitions: tuple[tuple[int, int], ...]
    labels: tuple[str, ...]
    per_frame_mm: dict[str, np.ndarray]

    @property
    def title(self) -> str:
        return (f"Set {self.set} T2 {self.sequence} ({self.feature}): per-frame RMS joint "
                "error")

    def to_dict(self) -> dict:
        """``results["figure14"]``."""
        return {"set": self.set, "sequence": self.sequence, "feature": self.feature,
                "transitions": [list(w) for w in self.transitions],
                "labels": list(self.labels), "per_frame_mm": dict(self.per_frame_mm)}


def plot_figure14(figure: Figure14, path: Path, title: str | None = None) -> Path:
    """Write ``figure`` as a PNG to ``path`` (atomically); ``title``: None for its own."""
    import matplotlib

    matplotlib.use("Agg")  # no display; chosen here, not on import, so importing is free
    import matplotlib.pyplot as plt

    per_frame, labels = figure.per_frame_mm, list(figure.labels)
    fig, ax = plt.subplots(figsize=(10, 4.4), dpi=120)
    for a, b in figure.transitions:
        ax.axvspan(a - 0.5, b - 0.5, color="0.85", lw=0, zorder=0)
    for m, curve in per_frame.items():
        color, ls = _STYLES.get(m, (None, "-"))
        ax.plot(np.arange(len(curve)), curve, ls, color=color, lw=1.8 if m == "M5" else 1.2,
                label=f"{m} (RMS {np.sqrt(np.mean(np.square(curve))):.0f} mm)")
    top = max(max(c) for c in per_frame.values()) if per_frame else 1.0
    start = 0
    for k in range(1, len(labels) + 1):
        if k == len(labels) or labels[k] != labels[start]:
            ax.text((start + k - 1) / 2, top * 1.04, labels[start].replace("_", " "),
                    ha="center", va="bottom", fontsize=9)
            start = k
    ax.set_ylim(0, top * 1.14)
    ax.set_xlim(-0.5, len(labels) - 0.5)
    ax.set_xlabel("frame (30 fps); grey: transitions")
    ax.set_ylabel("RMS joint error (mm)")
    ax.set_title(figure.title if title is None else title, fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), fontsize=8, ncol=len(per_frame),
              frameon=False)
    fig.tight_layout()
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return path
