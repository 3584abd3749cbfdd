"""ArUco motion capture: accuracy and per-frame time on synthetic ceiling-camera frames.

Frames are rendered with the original camera's intrinsics and distortion (1920x1080, the
``Controller`` set of ``camera_calib.json``) at the paper's 2.2 m, with the original 7.1 cm
two-marker boards of 5 robots at random non-overlapping poses, blur 0.8 px and noise 3 grey
levels, for a level camera and one pitched by 3 degrees. Each corner refinement (``edges``,
OpenCV's ``subpix`` and ``none``, the original controller's default) is combined with both
floor-plane modes; errors are against the rendered truth in the world frame of
:mod:`swarm_fg.groundtruth.pose`. Time per frame = detection + PnP + pose, side by side.

Writes ``benchmarks/results/mocap.json`` and ``mocap.md``.

    python benchmarks/bench_mocap.py [--frames 5] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from swarm_fg.groundtruth.camera import import_swarm_thesis_calibration
from swarm_fg.groundtruth.markers import swarm_thesis_marker_map
from swarm_fg.groundtruth.mocap import Frame, MocapSettings, run_mocap
from swarm_fg.groundtruth.synthetic import BoardInScene, board_pose_level_camera, render_boards

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "swarm-thesis"


def scene(cam, n_frames: int, rng: np.random.Generator, tilt_rad: float):
    mm = swarm_thesis_marker_map((2, 3, 4, 5, 6))
    truth, frames = {}, []
    for f in range(n_frames):
        placed, items = [], []
        for b in mm.boards:
            while True:
                x, y = rng.uniform(-0.9, 0.9), rng.uniform(-0.45, 0.45)
                if all(math.hypot(x - px, y - py) > 0.25 for px, py in placed):
                    break
            placed.append((x, y))
            th = rng.uniform(-math.pi, math.pi)
            truth[(f, b.robot)] = (x, y, th)
            R, t = board_pose_level_camera(x, y, th, b, 2.2, tilt_rad)
            items.append(BoardInScene(b, R, t))
        frames.append(Frame(f / 30.0, f, render_boards(cam, 1920, 1080, items, rng=rng, blur_sigma_px=0.8,
                                                       noise_sigma=3.0)))
    return mm, truth, frames


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    cam = import_swarm_thesis_calibration(DATA / "camera_calib.json")
    rows = []
    for tilt_deg in (0.0, 3.0):
        t0 = time.perf_counter()
        mm, truth, frames = scene(cam, args.frames, np.random.default_rng(args.seed), math.radians(tilt_deg))
        render_s = (time.perf_counter() - t0) / args.frames
        for refine in ("edges", "subpix", "none"):
            for plane in ("fit", "level"):
                t1 = time.perf_counter()
                res = run_mocap(frames, cam, mm, MocapSettings(plane=plane, corner_refinement=refine))
                per_frame_s = (time.perf_counter() - t1) / args.frames
                pos, head = [], []
                for g in res.ground_truth:
                    x, y, th = truth[(round(g.t * 30), g.robot)]
                    pos.append(math.hypot(g.x_m - x, g.y_m - y))
                    head.append(abs(math.remainder(g.theta_rad - th, 2 * math.pi)))
                rows.append({"tilt_deg": tilt_deg, "refine": refine, "plane": plane, "poses": len(pos),
                             "boards": 5 * args.frames, "pos_max_mm": 1000 * max(pos), "pos_mean_mm": 1000 * float(np.mean(pos)),
                             "heading_max_deg": math.degrees(max(head)), "heading_mean_deg": math.degrees(float(np.mean(head))),
                             "height_m": res.plane.height_m, "fitted_tilt_deg": res.plane.tilt_deg(),
                             "ms_per_frame": 1000 * per_frame_s, "render_ms_per_frame": 1000 * render_s})
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "mocap.json").write_text(json.dumps({"frames": args.frames, "seed": args.seed, "rows": rows}, indent=2))
    lines = ["| camera tilt | refinement | plane | poses | pos max (mm) | pos mean (mm) | heading max (deg) | "
             "heading mean (deg) | fitted height (m) | fitted tilt (deg) | ms/frame |", "|" + "---|" * 11]
    for r in rows:
        lines.append(f"| {r['tilt_deg']:.0f} deg | {r['refine']} | {r['plane']} | {r['poses']}/{r['boards']} | "
                     f"{r['pos_max_mm']:.2f} | {r['pos_mean_mm']:.2f} | {r['heading_max_deg']:.3f} | "
                     f"{r['heading_mean_deg']:.3f} | {r['height_m']:.4f} | {r['fitted_tilt_deg']:.2f} | "
                     f"{r['ms_per_frame']:.0f} |")
    (out / "mocap.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
