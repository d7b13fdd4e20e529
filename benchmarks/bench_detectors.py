"""Latency per 640x480 frame of each real model (median of >= 20 runs), 1 and 2 threads,
and the share of time outside session.run (pre/post-processing, NMS).

    python benchmarks/bench_detectors.py [../shared/models]
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from objtrack_cli.io.detectors import load_detector


def main() -> None:
    root = Path(
        sys.argv[1]
        if len(sys.argv) > 1
        else Path(__file__).resolve().parents[2] / "shared" / "models"
    )
    img_path = root.parent / "data" / "tum_fr3_cabinet" / "raw_imgs" / "0010_rgb_raw.jpg"
    img = (
        cv2.imread(str(img_path))
        if img_path.exists()
        else np.random.default_rng(0).integers(0, 255, (480, 640, 3), np.uint8)
    )
    for model in sorted(root.glob("*/*.onnx")):
        for threads in (1, 2):
            det = load_detector(model, threads=threads)
            for _ in range(3):
                det(img)
            det.timing = {"pre": 0.0, "model": 0.0, "post": 0.0, "frames": 0}
            per = []
            for _ in range(25):
                before = dict(det.timing)
                det(img)
                per.append(sum(det.timing[k] - before[k] for k in ("pre", "model", "post")))
            t = det.timing
            outside = (t["pre"] + t["post"]) / t["model"]
            print(
                f"{model.stem:24s} threads {threads}: median {1000 * np.median(per):.1f} ms/frame, outside session.run {100 * outside:.0f}% of model time"
            )


if __name__ == "__main__":
    main()
