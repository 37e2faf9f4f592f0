"""Robustness study on 1 and N local workers (and optionally a Dask scheduler): whole-process wall time of
``tdcr-nlp study``, and whether rows.csv / summary.json are byte-identical.

    python scripts/bench_study_scaling.py --scenes 100 --workers 1 2 [--scheduler tcp://host:8786]

The shipped study has 1000 scenes (the first 250 with direct solves by every method); ``--scenes`` runs the
first ``N`` of the same seeded scenes (all with direct solves when N <= 250), so the per-scene time of a
reduced run overstates that of the full study, whose later 750 scenes are continuation only.
Run it once with a warm build cache (the first run builds the models).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--scheduler", default=None)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench_study_"))
    config = folder / "robustness.yaml"
    text = (ROOT / "configs/studies/robustness.yaml").read_text().replace("scenes: 1000", f"scenes: {args.scenes}")
    config.write_text(text)
    runs = [(f"--workers {w}", ["--workers", str(w)]) for w in args.workers]
    if args.scheduler:
        runs.append((f"--scheduler {args.scheduler}", ["--scheduler", args.scheduler]))
    outputs = []
    for label, flags in runs:
        out = folder / label.replace(" ", "_").replace("/", "_").replace(":", "_")
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "tdcr_nlp.cli", "study", str(config), "--out", str(out), "--quiet",
                               *flags],
                              cwd=ROOT, capture_output=True, text=True)
        elapsed = time.perf_counter() - start
        print(f"{label:>30}: {elapsed:7.1f} s for {args.scenes} scenes ({elapsed / args.scenes * 1e3:.0f} ms per "
              f"scene), exit {proc.returncode}")
        outputs.append(out)
    for out in outputs[1:]:
        same = all((out / name).read_bytes() == (outputs[0] / name).read_bytes()
                   for name in ("rows.csv", "summary.json"))
        print(f"{out.name}: rows.csv and summary.json byte-identical to {outputs[0].name}: {same}")


if __name__ == "__main__":
    main()
