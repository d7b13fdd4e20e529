"""Run the fuzz tests far longer than CI does and print the budget that ran clean.

python benchmarks/fuzz_long.py [--examples 20000]

The same hypothesis tests as tests/test_robustness.py (random bytes and mutated valid JPEG,
PNG, compressedDepth images through the decoders; random and mutated JSON Lines and TOML
through the detections-file parser and the config loader): only clean errors are allowed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = [
    "test_fuzz_image_decoders_random_bytes",
    "test_fuzz_image_decoders_mutated_images",
    "test_fuzz_detections_file_and_config",
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=20000, help="examples per fuzz test")
    args = ap.parse_args()
    env = dict(os.environ, OBJTRACK_FUZZ_EXAMPLES=str(args.examples))
    t = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
         "tests/test_robustness.py", "-k", " or ".join(TESTS)],
        cwd=ROOT, env=env,
    )  # fmt: skip
    secs = time.perf_counter() - t
    verdict = "clean" if res.returncode == 0 else "FAILED (see above)"
    print(f"{len(TESTS)} fuzz tests x {args.examples} examples: {verdict} in {secs:.0f} s")
    sys.exit(res.returncode)


if __name__ == "__main__":
    main()
