"""Peak memory of one run writing a folder, against the number of calls (issue 10).

Target: flat in the number of calls — a run spools each call to disk as it comes (its image,
its record), writes trace.json record by record, and the report reads it back the same way.
Each size runs in a fresh subprocess, so ``ru_maxrss`` is that size's own peak.

    python benchmarks/memory.py                       # iterations 10, 30, 100 × parallel 64
    python benchmarks/memory.py --iterations 10 100 --parallel 64 --live
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time


def one(iterations: int, parallel: int, live: bool) -> dict[str, float]:
    """One run in this process; its peak RSS (MiB), the RSS before it, its wall time, sizes."""
    import numpy as np

    from pivot_vlm import PivotConfig, PointJudge, SimVLM, run
    from pivot_vlm.engine.runner import arun

    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    vlm = SimVLM(PointJudge(200, 120), "default", seed=0)
    config = PivotConfig(iterations=iterations, parallel=parallel, seed=0)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        if live:
            import asyncio

            result = asyncio.run(
                arun(
                    image,
                    "Point at the bright spot.",
                    vlm,
                    config=config,
                    out_dir=tmp,
                    live_trace=True,
                )
            )
        else:
            result = run(image, "Point at the bright spot.", vlm, config=config, out_dir=tmp)
        wall = time.perf_counter() - start
        trace_mb = result.trace_path.stat().st_size / 2**20
        report_mb = result.report_path.stat().st_size / 2**20
        calls = result.calls
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    return {
        "calls": calls,
        "before_mib": before,
        "peak_mib": peak,
        "wall_s": wall,
        "trace_mib": trace_mb,
        "report_mib": report_mb,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, nargs="+", default=[10, 30, 100])
    parser.add_argument("--parallel", type=int, default=64)
    parser.add_argument("--live", action="store_true", help="rewrite trace.json after every call")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(one(args.iterations[0], args.parallel, args.live)))
        return
    mode = "live trace.json" if args.live else "trace.json at the end"
    print(f"320×240 image, simulated VLM, parallel {args.parallel}, {mode}; a fresh process each")
    peaks = []
    for n in args.iterations:
        cmd = [
            sys.executable,
            __file__,
            "--child",
            "--iterations",
            str(n),
            "--parallel",
            str(args.parallel),
        ] + (["--live"] if args.live else [])
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        peaks.append(r["peak_mib"])
        print(
            f"iterations {n:>4}: {r['calls']:>6} calls  peak RSS {r['peak_mib']:6.1f} MiB "
            f"(imports {r['before_mib']:5.1f})  wall {r['wall_s']:6.1f} s  "
            f"trace.json {r['trace_mib']:6.1f} MiB  report.html {r['report_mib']:5.1f} MiB"
        )
    print(f"peak spread: {max(peaks) - min(peaks):.1f} MiB")


if __name__ == "__main__":
    main()
