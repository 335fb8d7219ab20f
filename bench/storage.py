"""What storing a capture's frames as video does (issue 14): size, silhouettes and the track.

The same small synthetic studio is written three times, once per ``synth --frames-as``
storage (png, lossless-video = FFV1, video = MPEG-4 mp4v): training captures of walk and jog
(training subject) and a walk -> jog test capture (test subject), ``--size`` (320x240), 8
cameras, the same seeds. Per storage: the frames' bytes per camera and frame; the extracted
silhouettes (the reconstruction's, 15 mm voxels) against the exact ones the renderer wrote
(IoU, mean over frames and cameras) and against the PNG capture's extracted ones; and an
independent bank trained on that storage's training captures, tracking its test capture with
M5 (``--particles``, seed 0): the RMS joint error. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from hulltrack.motion.procedural import procedural_sequence
from hulltrack.recon.camera import ring_rig
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.silhouettes import load_silhouette
from hulltrack.tools.pipeline import (
    DEFAULT_RECON,
    evaluate,
    hull_entry,
    reconstruct,
    track,
    train,
)
from hulltrack.tools.studio.synth import FRAME_STORAGE, synthesize_capture
from hulltrack.tools.subjects import body_params


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks (1 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def frame_bytes(cap: Path) -> int:
    """Bytes of the frames (PNG files or videos) of a capture."""
    return sum(p.stat().st_size for p in (cap / "frames").rglob("*") if p.is_file())


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--frames", type=int, default=40, help="frames per action")
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--iters", type=int, default=60)
    ap.add_argument("--out", type=Path, default=None, help="keep the captures here")
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.split("x"))
    cams = ring_rig(8, size=size)
    plan = {"walk": ([("walk", args.frames)], "training", 0),
            "jog": ([("jog", args.frames)], "training", 1),
            "test": ([("walk", args.frames), ("jog", args.frames)], "test", 2)}
    motions = {k: procedural_sequence(seg, fps=30.0, body=body_params(b), seed=s)
               for k, (seg, b, s) in plan.items()}
    report: dict = {"size": list(size), "cameras": len(cams), "frames_per_action": args.frames,
                    "particles": args.particles, "storage": {}}
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        extracted_png = None
        for storage, suffix in FRAME_STORAGE.items():
            t0 = time.perf_counter()
            caps = {}
            for name, motion in motions.items():
                caps[name] = root / storage / name
                if not (caps[name] / "capture.json").exists():
                    synthesize_capture(motion, caps[name], cameras=cams, size=size,
                                       seed=plan[name][2], video=suffix, progress=False)
            test = Capture.open(caps["test"])
            n, names = test.n_frames, test.camera_names
            reconstruct(test, DEFAULT_RECON, progress=False)
            folder = hull_entry(test, DEFAULT_RECON).file("silhouettes")
            masks = {(i, c): load_silhouette(folder, i, c) for i in range(n) for c in names}
            exact = [iou(m, test.true_silhouette(i, c)) for (i, c), m in masks.items()]
            if extracted_png is None:
                extracted_png = masks
            vs_png = [iou(m, extracted_png[k]) for k, m in masks.items()]
            bank = root / storage / "bank"
            train({"walk": caps["walk"], "jog": caps["jog"]}, bank, iters=args.iters,
                  progress=False)
            result = track(caps["test"], bank, method="M5", particles=args.particles, seed=0,
                           progress=False)
            ev = evaluate(result, test)
            row = {"bytes_per_camera_frame": round(frame_bytes(caps["test"]) / (n * len(names))),
                   "silhouette_iou_vs_exact": round(float(np.mean(exact)), 4),
                   "silhouette_iou_vs_png": round(float(np.mean(vs_png)), 4),
                   "silhouette_iou_vs_png_min": round(float(np.min(vs_png)), 4),
                   "m5_rms_mm": round(float(ev["rms_mm"]), 2),
                   "selection_accuracy": round(float(ev["selection_accuracy"]), 3),
                   "seconds": round(time.perf_counter() - t0, 1)}
            report["storage"][storage] = row
            print(f"{storage}: {row}", file=sys.stderr)
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
