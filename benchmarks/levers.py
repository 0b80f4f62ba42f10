"""Issue 13's levers, measured: each variant of the paper's algorithm on the same scenes.

Every row changes one setting of the ``paper`` preset (the algorithm as it was) and runs the
cells 1×1, 3×1 and 3×3 on issue 13's 960×640 scenes (``quality.scene``) with the SIMULATED
oracles ``oracle-perfect`` and ``oracle-noisy`` and the ``default`` profile. Prints mean error
/ W ± s.e.m. over the scenes; the scenes are the same for every row, so rows compare paired.

    python benchmarks/levers.py [--scenes 48] [--rows init,answer,aggregate,spread]
    python benchmarks/levers.py --rows area --base preset=default,radius=8
    python benchmarks/levers.py --rows area --base preset=default,width=1280,height=480

``--base`` also takes the scene's ``width``/``height`` and ``half`` (``quality.HALF``) and the
marks' ``radius`` in pixels.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
from quality import CELLS, PROFILES, mean_sem, measure

ROWS: dict[str, tuple[tuple[str, dict[str, Any]], ...]] = {
    "paper": (("paper preset", {}),),
    "init": tuple((f"init_samples={m}", {"init_samples": m}) for m in (15, 20, 25, 30, 40)),
    "init-high": tuple((f"init_samples={m}", {"init_samples": m}) for m in (25, 30)),
    "answer": (("answer=mean", {"answer": "mean"}), ("answer=votes", {"answer": "votes"})),
    "aggregate": tuple((f"aggregate={a}", {"aggregate": a}) for a in ("median", "pool", "vlm")),
    "spread": tuple((f"spread={s}", {"spread": s}) for s in (0.7, 0.85, 1.25)),
    "area": (
        ("init_samples=25", {"init_samples": 25}),
        ("init_samples=area", {"init_samples": "area"}),
    ),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=48)
    ap.add_argument("--rows", default="paper,init,answer,aggregate,spread")
    ap.add_argument("--base", default="", help="settings under every row, e.g. init_samples=25")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--paired", action="store_true", help="each row's difference from row 1")
    args = ap.parse_args()
    base: dict[str, Any] = {"preset": "paper"}
    for item in filter(None, args.base.split(",")):
        k, _, v = item.partition("=")
        base[k] = int(v) if v.isdigit() else (float(v) if v[:1].isdigit() else v)
    rows = [r for name in args.rows.split(",") for r in ROWS[name]]
    start = time.perf_counter()
    print(
        f"SIMULATED; {args.scenes} scenes; each row on top of {base}; "
        "error / W ± s.e.m. (calls); cells 1×1 | 3×1 | 3×3"
    )
    print(f"{'row':22s}" + "".join(f"{p:>66s}" for p in PROFILES))
    first: dict[tuple[str, int], np.ndarray] = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for label, extra in rows:
            cells = tuple((n, e, {**base, **extra}) for n, e in CELLS)
            got = measure(pool, PROFILES, cells, args.scenes)
            first = first or got
            line, paired = f"{label:22s}", f"{'  Δ paired, − row 1':22s}"
            for p in PROFILES:
                for i in range(len(CELLS)):
                    m, s = mean_sem(got[(p, i)][:, 0])
                    line += f" {m:.4f}±{s:.4f}({np.mean(got[(p, i)][:, 1]):.0f})"
                    d, ds = mean_sem(got[(p, i)][:, 0] - first[(p, i)][:, 0])
                    paired += f" {d:+.4f}±{ds:.4f}   "
                line += " |"
                paired += " |"
            print(line, flush=True)
            if got is not first and args.paired:
                print(paired, flush=True)
    print(f"{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
