"""Pictures a person can look at without a viewer (issue 14): the demo's per-frame errors with
the selected actions, and a still frame of a track (hull and skeletons over a camera image).

Both are drawn with matplotlib (Agg, no display) from the project's own data: the curves with
the experiment's Figure 14 code (``experiment.plot.draw_figure14``), the still frame by
projecting the hull's surface voxels and the joints through the camera's calibration
(``Camera.project``), as the recording's camera views do through their pinholes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from hulltrack.motion.skeleton import BONES
from hulltrack.recon.camera import Camera
from hulltrack.tools.experiment.plot import Figure14, _pyplot, _save, draw_figure14
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.hulls import HullSet
from hulltrack.tools.recordings import estimate_world
from hulltrack.tools.rrlog import ESTIMATE_COLOR, MODEL_COLORS, TRUTH_COLOR, height_colors

__all__ = ["label_runs", "plot_errors_and_selection", "plot_still_frame", "still_frame_of_track"]


def label_runs(values: Sequence[str]) -> list[tuple[int, int, str]]:
    """Runs of equal values as (start, stop, value)."""
    out, start = [], 0
    for k in range(1, len(values) + 1):
        if k == len(values) or values[k] != values[start]:
            out.append((start, k, values[start]))
            start = k
    return out


def plot_errors_and_selection(per_frame_mm: Mapping[str, np.ndarray], labels: Sequence[str],
                              selected: Mapping[str, Sequence[str]],
                              transitions: Sequence[tuple[int, int]], path: Path,
                              title: str) -> Path:
    """Figure 14 of one sequence (every method's per-frame RMS joint error, the transitions
    shaded) above a strip per method of the action it selected at each frame, under the true
    action's strip. ``selected``: method -> per-frame action names; writes a PNG to ``path``
    (atomically) and returns it."""
    plt = _pyplot()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    actions = list(dict.fromkeys([*labels, *(a for s in selected.values() for a in s)]))
    color = {a: MODEL_COLORS[k % len(MODEL_COLORS)] / 255.0 for k, a in enumerate(actions)}
    rows = [("truth", list(labels)), *((m, list(s)) for m, s in selected.items())]
    fig, (ax, strip) = plt.subplots(2, 1, figsize=(10, 4.4 + 0.28 * len(rows)), dpi=110,
                                    sharex=True,
                                    gridspec_kw={"height_ratios": [4.0, 0.3 * len(rows)]})
    figure = Figure14(0, "demo", "volume", tuple(tuple(w) for w in transitions), tuple(labels),
                      dict(per_frame_mm))
    draw_figure14(ax, figure, "")
    fig.suptitle(title, fontsize=10)
    ax.set_xlabel("")
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=8,
              ncol=len(per_frame_mm), frameon=False)
    for y, (_, values) in enumerate(rows):
        for a, b, v in label_runs(values):
            strip.barh(y, b - a, left=a - 0.5, height=0.8, color=color[v], lw=0)
    for a, b in transitions:  # over the strips, so that the changes of action line up
        strip.axvspan(a - 0.5, b - 0.5, color="0.5", alpha=0.3, lw=0)
    strip.set_yticks(range(len(rows)), [r for r, _ in rows], fontsize=8)
    strip.set_ylim(len(rows) - 0.5, -0.5)
    strip.set_xlabel("frame (30 fps); grey: transitions; strips: the true and the selected "
                     "action")
    strip.legend(handles=[plt.Rectangle((0, 0), 1, 1, color=color[a]) for a in actions],
                 labels=actions, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8,
                 frameon=False)
    fig.tight_layout()
    return _save(fig, path)


def plot_still_frame(image: np.ndarray, camera: Camera, surface_points: np.ndarray,
                     skeletons: Mapping[str, np.ndarray], path: Path,
                     title: str | None = None) -> Path:
    """One camera image with the hull's surface voxels (coloured by height, as in the
    recording) and the skeletons ("truth", "estimate": (17, 3) world joints) projected through
    the camera; points behind the camera are left out. Writes a PNG to ``path`` (atomically)
    and returns it."""
    plt = _pyplot()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    h, w = image.shape[:2]
    fig, ax = plt.subplots(figsize=(w / 100, h / 100), dpi=100)
    ax.imshow(image)
    pts = np.asarray(surface_points, float).reshape(-1, 3)
    if len(pts):
        uv, depth = camera.project(pts)
        front = depth > 0
        ax.scatter(uv[front, 0], uv[front, 1], s=1.5, c=height_colors(pts[front, 2]) / 255.0,
                   alpha=0.35, lw=0)
    colors = {"truth": TRUTH_COLOR, "estimate": ESTIMATE_COLOR}
    for k, (which, joints) in enumerate(skeletons.items()):
        uv, depth = camera.project(np.asarray(joints, float))
        c = np.array(colors.get(which, (255, 255, 255))) / 255.0
        lw = 3.2 if which == "truth" else 1.4  # the truth wider, beneath: both stay visible
        for p, q in BONES:
            if depth[p] > 0 and depth[q] > 0:
                ax.plot(uv[[p, q], 0], uv[[p, q], 1], "-", color=c, lw=lw, zorder=2 + k)
        ax.plot(uv[depth > 0, 0], uv[depth > 0, 1], "o", color=c, ms=lw + 1, label=which,
                zorder=2 + k)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_axis_off()
    if skeletons:
        ax.legend(loc="lower right", fontsize=7, frameon=False, labelcolor="white")
    if title:
        ax.set_title(title, fontsize=8)
    fig.subplots_adjust(0, 0, 1, 0.94 if title else 1)
    return _save(fig, path)


def still_frame_of_track(cap: Capture, hulls: HullSet, result, frame: int, camera: str,
                         path: Path) -> Path:
    """The still frame of a track recording at ``frame`` seen by ``camera``: its image, the
    hull's surface and the true (when the capture has mocap) and estimated skeletons, placed
    as in the recording (``recordings.estimate_world``)."""
    truth = cap.motion()
    skeletons = {"estimate": estimate_world(result, truth, hulls)[frame]}
    if truth is not None:
        skeletons = {"truth": truth.positions()[frame], **skeletons}
    label = f", true action {cap.labels[frame]}" if cap.labels else ""
    return plot_still_frame(cap.image(frame, camera), cap.camera(camera),
                            hulls.surface_points(frame), skeletons, path,
                            title=f"{Path(cap.root).name} frame {frame}, {camera}: "
                                  f"{result.method} selects {result.selected_action[frame]}"
                                  f"{label}")
