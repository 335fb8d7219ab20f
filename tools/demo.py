"""``hulltrack demo``: the whole pipeline on the built-in procedural studio, no data files.

Training subject: walk and jog. Test subject (other body proportions): walk -> jog -> walk.
Synthesize, reconstruct, describe, train the three kinds of bank, track with M1-M5, print the
RMS table and M5's error budget (``tracker.budget.track_budget``), write one rerun recording
of the test sequence and two pictures: ``demo.png`` (every method's per-frame error, the
transitions shaded, and the actions each selected) and ``still.png`` (a frame of M5's track:
hull and skeletons over a camera image).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Literal

import numpy as np

from hulltrack.motion.procedural import procedural_sequence, transition_intervals
from hulltrack.motion.registry import BANK_KINDS, METHOD_BANK_KIND
from hulltrack.recon.camera import ring_rig
from hulltrack.tools import logs
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.jsonio import write_json
from hulltrack.tools.pictures import label_runs, plot_errors_and_selection, still_frame_of_track
from hulltrack.tools.pipeline import evaluate, reconstruct, respread_message, track, train
from hulltrack.tools.recon_settings import ReconSettings
from hulltrack.tools.studio.synth import synthesize_capture
from hulltrack.tools.subjects import body_params
from hulltrack.tracker.budget import budget_summary

log = logging.getLogger(__name__)
TRANSITION_FRAMES = 15  # procedural_sequence's default: the crossfades shaded in demo.png


def run_demo(out: Path = Path("demo_out"), rrd: Path | None | Literal["in out"] = "in out",
             size: tuple[int, int] = (512, 384), particles: int = 500, seed: int = 0,
             train_frames: int = 90, test_frames: int = 60, iters: int | None = None,
             progress: bool = True) -> dict:
    """Run the demo; returns the results dict (also written to ``out/results.json``).

    ``rrd``: the rerun recording of M5's track; by default ``out/demo.rrd`` (as ``hulltrack
    demo``), None for none.
    """
    t0 = time.perf_counter()
    out = Path(out)
    rrd = out / "demo.rrd" if rrd == "in out" else rrd
    out.mkdir(parents=True, exist_ok=True)
    cameras = ring_rig(8, size=size)
    recon = ReconSettings()
    caps = {}
    plan = {
        "train_walk": ([("walk", train_frames)], "training", seed),
        "train_jog": ([("jog", train_frames)], "training", seed + 1),
        "test_walk_jog_walk": ([("walk", test_frames), ("jog", test_frames), ("walk", test_frames)],
                               "test", seed + 2),
    }
    for name, (segments, body, s) in plan.items():
        path = out / "captures" / name
        if not (path / "capture.json").exists():
            motion = procedural_sequence(segments, fps=30.0, body=body_params(body), seed=s)
            synthesize_capture(motion, path, cameras=cameras, size=size, fps=30.0, seed=s,
                               progress=progress)
        caps[name] = path
    actions = {"walk": caps["train_walk"], "jog": caps["train_jog"]}
    banks = {}
    for kind in BANK_KINDS:
        bank_dir = out / "banks" / kind
        train(actions, bank_dir, kind=kind, feature="volume", recon=recon, iters=iters, seed=seed,
              progress=progress, overwrite=True)
        banks[kind] = bank_dir
    results, tracks = {}, {}
    test = caps["test_walk_jog_walk"]
    for method, kind in METHOD_BANK_KIND.items():
        result = track(test, banks[kind], method=method, particles=particles, seed=seed,
                       recon=recon, out=out / "tracks" / f"{method}.npz",
                       rrd=rrd if method == "M5" else None, progress=progress,
                       compare=[out / "tracks" / f"{m}.npz" for m in METHOD_BANK_KIND
                                if m != method])
        note = respread_message(result)
        if note:
            log.info(note)
        # M5's error budget: where its millimetres come from (tracker.budget.track_budget)
        results[method] = evaluate(result, test, budget=method == "M5", bank=banks[kind])
        tracks[method] = result
    table = format_table(results)
    budget = results["M5"]["budget"]
    first, *rest = budget_summary(budget)
    logs.result("\n".join([table, "", f"M5's {first}", *rest]))
    summary = {"seconds": time.perf_counter() - t0, "size": list(size), "particles": particles,
               "methods": {m: {k: r[k] for k in ("rms_mm", "selection_accuracy",
                                                 "selection_accuracy_away")}
                           for m, r in results.items()},
               "M5_budget": {k: budget[k] for k in ("frames", "rms_mm", "steps_mm",
                                                    "naming_away")}}
    write_json(out / "results.json", summary)
    pictures = write_pictures(out, Capture.open(test), tracks, results, recon,
                              frame=test_frames + test_frames // 2)
    log.info("wrote the pictures %s", ", ".join(str(p) for p in pictures))
    log.info(f"wrote captures, banks and tracks under {out}/, the results in {out / 'results.json'}")
    if rrd is not None:
        log.info(f"wrote the recording {rrd}: open it with `rerun {rrd}` (or .venv/bin/rerun {rrd})")
    log.info(f"demo took {summary['seconds']:.0f} s")
    return summary


def format_table(results: dict[str, dict]) -> str:
    """Markdown table: RMS (mm) and model-selection accuracy per method (all frames / away
    from transitions, more than 15 frames from a change of action)."""

    def pct(v) -> str:
        return "-" if v is None or not np.isfinite(v) else f"{100 * v:.0f}%"

    lines = ["| method | RMS (mm) | selected = true action (all / away) |", "|---|---|---|"]
    for m, r in results.items():
        lines.append(f"| {m} | {r['rms_mm']:.1f} | {pct(r.get('selection_accuracy'))} / "
                     f"{pct(r.get('selection_accuracy_away'))} |")
    return "\n".join(lines)


def write_pictures(out: Path, cap: Capture, tracks: dict, results: dict,
                   recon: ReconSettings, frame: int, camera: str | None = None) -> list[Path]:
    """``out/demo.png``: every method's per-frame error with the transitions shaded (the
    experiment's Figure 14) and the action each selected per frame; ``out/still.png``: M5's
    track at ``frame`` over ``camera``'s image (default: the second camera, a side view of the
    treadmill subject). Returns both paths."""
    labels = list(cap.labels)
    curves = {m: np.asarray(r["per_frame_mm"]) for m, r in results.items()}
    figure = plot_errors_and_selection(
        curves, labels, {m: t.selected_action for m, t in tracks.items()},
        transition_intervals(labels, TRANSITION_FRAMES), Path(out) / "demo.png",
        title=f"demo: test subject, {' -> '.join(a for _, _, a in label_runs(labels))}: "
              "per-frame RMS joint error")
    hulls = reconstruct(cap, recon, progress=False)  # the cached hulls the tracks used
    camera = camera or cap.camera_names[min(1, len(cap.camera_names) - 1)]
    still = still_frame_of_track(cap, hulls, tracks["M5"], min(frame, cap.n_frames - 1), camera,
                                 Path(out) / "still.png")
    return [figure, still]

