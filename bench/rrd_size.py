"""Size of a track recording per frame (issue 14): how much each ``--rrd-images`` level costs.

Takes a demo output folder (``hulltrack demo --out DIR``; default ``demo_out``): tracks its
test capture (walk -> jog -> walk, 180 frames, 8 cameras) with M5 and the independent bank
(500 particles, seed 0, as the demo), and records the track with the other methods' tracks
compared, once per image level (``--levels``, default 1 5 10 0: images on every frame, every
5th, every 10th, none). Reports per level the file's size, bytes per frame, the share of what
the level adds (camera images, silhouettes, solid hull; level 0 is the rest), and for level 0
the uncompressed size per entity group. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hulltrack.tools import rrlog
from hulltrack.tools.pipeline import track


def _by_entity(rrd: Path) -> dict[str, float]:
    """Uncompressed (Arrow) megabytes per top entity group: where the non-image size goes."""
    from rerun.chunk import RrdReader

    groups: dict[str, float] = {}
    for chunk in RrdReader(str(rrd)).stream():
        parts = str(chunk.entity_path).strip("/").split("/")
        key = "/".join(parts[:3] if parts[0] == "world" else parts[:1])
        groups[key] = groups.get(key, 0.0) + chunk.to_record_batch().nbytes / 1e6
    return {k: round(v, 2) for k, v in sorted(groups.items(), key=lambda kv: -kv[1])}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("demo_out", type=Path, nargs="?", default=Path("demo_out"))
    ap.add_argument("--levels", type=int, nargs="+", default=[1, 5, 10, 0])
    args = ap.parse_args(argv)
    cap = args.demo_out / "captures" / "test_walk_jog_walk"
    if not (cap / "capture.json").exists():
        cap = args.demo_out / "test_walk_jog_walk"
    bank = args.demo_out / "banks" / "independent"
    compare = [args.demo_out / "tracks" / f"{m}.npz" for m in ("M1", "M2", "M3", "M4")]
    out: dict = {"capture": str(cap), "levels": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for level in args.levels:
            rrd = Path(tmp) / f"track{level}.rrd"
            with rrlog.options(images_every=level):
                result = track(cap, bank, method="M5", particles=500, seed=0, rrd=rrd,
                               progress=False, compare=compare)
            size = rrd.stat().st_size
            if level == 0:
                out["arrow_mb_by_entity"] = _by_entity(rrd)
            out["frames"] = result.n_frames
            out["levels"][level] = {"bytes": size, "mb": round(size / 1e6, 1),
                                    "kb_per_frame": round(size / result.n_frames / 1e3, 1)}
            print(f"--rrd-images {level}: {size / 1e6:.1f} MB, "
                  f"{size / result.n_frames / 1e3:.0f} kB per frame", file=sys.stderr)
    if 0 in out["levels"]:
        rest = out["levels"][0]["bytes"]
        for v in out["levels"].values():
            v["detail_share"] = round(1 - rest / v["bytes"], 3)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
