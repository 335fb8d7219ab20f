"""The experiment's figures: Figure 14 (the methods' per-frame errors over one T2 sequence,
transitions shaded) and the error budget per set (``budget.png``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulltrack.tools.io.atomic import atomic_path

__all__ = ["Figure14", "draw_figure14", "plot_budget", "plot_figure14"]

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


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # no display; chosen here, not on import, so importing is free
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """``fig`` as a PNG at ``path`` (atomically), and closed."""
    plt = _pyplot()
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return path


def plot_figure14(figure: Figure14, path: Path, title: str | None = None) -> Path:
    """Write ``figure`` as a PNG to ``path`` (atomically); ``title``: None for its own."""
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(10, 4.4), dpi=120)
    draw_figure14(ax, figure, title)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), fontsize=8,
              ncol=len(figure.per_frame_mm), frameon=False)
    fig.tight_layout()
    return _save(fig, path)


def draw_figure14(ax, figure: Figure14, title: str | None = None) -> None:
    """Figure 14 into the matplotlib axes ``ax`` (no legend): the transitions shaded, one
    curve per method with its RMS in the label, the true actions named above the curves."""
    per_frame, labels = figure.per_frame_mm, list(figure.labels)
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


# the budget's bars, floor to method: (key in a budget row, legend, colour)
_BARS = (("nearest_pose", "nearest training pose", "0.75"),
         ("model_floor", "model floor", "tab:green"),
         ("feature_optimum", "feature optimum", "tab:olive"),
         ("oracle", "oracle selection", "tab:purple"),
         ("M5", "M5", "tab:red"))


# the budget's selection half: who names the true action, away from transitions (the
# oracle track's model is held to the true action's, so it names nothing of its own)
_NAMING_BARS = tuple(b for b in _BARS if b[0] != "oracle")


def _naming_panel(ax, protocol: str, feature: str, table: dict,
                  target: float | None) -> None:
    """Per row, the share of frames away from transitions on which each of ``_NAMING_BARS``
    names the true action (``selection_away``), with the target as a line."""
    rows = list(table)
    x = np.arange(len(rows))
    width = 0.2
    for k, (key, label, color) in enumerate(_NAMING_BARS):
        vals = [(table[r].get("selection_away") or {}).get(key) for r in rows]
        ax.bar(x + (k - 1.5) * width, [np.nan if v is None else 100 * v for v in vals], width,
               label=label, color=color)
    if target is not None:
        ax.axhline(100 * target, color="k", lw=0.8, ls="--", label="target")
    ax.set_xticks(x, rows, fontsize=8)
    ax.set_ylim(0, 118)
    ax.set_ylabel("names the true action (%)")
    ax.set_title(f"Naming the action: {feature}, {protocol}", fontsize=10)
    ax.legend(fontsize=7, ncol=3, loc="upper left", frameon=False)


def plot_budget(results: dict, path: Path) -> Path | None:
    """The error budget per set (``results["budget"]``, the JSON form) as grouped bars, one
    row of panels per protocol and feature: on the left, per row (set, T) the nearest
    training pose, the model floor, the feature optimum, the oracle-selection track, M5 and
    the best of M1-M4 (named under its bar); on the right the selection half, the share of
    frames away from transitions on which the nearest training pose, the model floor, the
    feature optimum and M5 name the true action, and the target (``results["targets"]``).
    Returns ``path``, or None when there is no budget yet."""
    panels = [(p, f, table) for p, by_f in results.get("budget", {}).items()
              for f, table in by_f.items() if table]
    if not panels:
        return None
    target = next((t["targets"]["selection"] for t in results.get("targets", [])
                   if t.get("targets")), None)
    plt = _pyplot()
    fig, axes = plt.subplots(len(panels), 2, figsize=(16, 3.6 * len(panels)), dpi=100,
                             squeeze=False, gridspec_kw={"width_ratios": (2.2, 1)})
    width = 0.13
    for (ax, side), (protocol, feature, table) in zip(axes, panels):
        _naming_panel(side, protocol, feature, table, target)
        rows = list(table)
        x = np.arange(len(rows))
        for k, (key, label, color) in enumerate(_BARS):
            vals = [table[r].get(key) for r in rows]
            ax.bar(x + (k - 2.5) * width, [np.nan if v is None else v for v in vals], width,
                   label=label, color=color)
        best = []
        for r in rows:
            have = {m: table[r][m] for m in ("M1", "M2", "M3", "M4")
                    if table[r].get(m) is not None}
            best.append(min(have, key=have.get) if have else None)
        ax.bar(x + 2.5 * width, [np.nan if b is None else table[r][b] for r, b in zip(rows, best)],
               width, label="best of M1-M4", color="tab:blue")
        for xi, b, r in zip(x, best, rows):
            if b is not None:
                ax.text(xi + 2.5 * width, table[r][b], b, ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x, rows)
        ax.set_ylabel("RMS joint error (mm)")
        ax.set_title(f"Where the error comes from: {feature}, {protocol} protocol", fontsize=10)
        ax.legend(fontsize=7, ncol=5, loc="upper left", frameon=False)
        ax.set_ylim(0, ax.get_ylim()[1] * 1.15)
    fig.tight_layout()
    return _save(fig, path)
