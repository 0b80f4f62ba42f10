"""Answer quality with the simulated VLM: error against the target, iterations × parallel.

Two settings, both printed as tables (simulator figures, not a real model's):

``--grid`` (the original study): ≥ 200 seeded point tasks (random targets on a 640×480 image),
N = 1–5 × E = 1–3 for one ``--profile``. The floor is the error the profile's persistent bias
alone causes (the distance from the target to where the simulator believes it is, brought
inside the image where marks can be drawn), which no amount of iterating can remove.

the default (issue 13's side-by-side setting): 24 seeded 960×640 scenes with one target shape
each, the cells 1×1, 3×1 and 3×3 with the calls they spent, for the oracles
``oracle-perfect`` and ``oracle-noisy`` (the k labels nearest where they believe the target
is; no confusion) and the ``default`` profile (which confuses crowded marks), beside the
official demo's figures reported in the issue; then error against calls spent (1–9 calls,
the aggregation call, early stopping) so the cheapest configuration meeting an error target
can be read off. Error is |answer − target centre| / W, mean over the scenes.

    python benchmarks/quality.py [--scenes 24] [--answer best] [--aggregate fit] [--preset X]
    python benchmarks/quality.py --no-table --calls 3×3,5×3   # only those rows of calls
    python benchmarks/quality.py --grid [--tasks 200] [--profile default] [--workers 2]
    python benchmarks/quality.py --zoom [--scenes 48] [--half small]   # zoom off and on
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from pivot_vlm import NoAnswerError, PivotConfig, PointJudge, SimVLM, run
from pivot_vlm.engine.presets import preset_config
from pivot_vlm.prompting.render import MarkStyle, mark_radius

W, H = 640, 480
ITERATIONS = (1, 2, 3, 4, 5)
PARALLEL = (1, 2, 3)

# issue 13's setting
SW, SH = 960, 640
PROFILES = ("oracle-perfect", "oracle-noisy", "default")
CELLS = ((1, 1), (3, 1), (3, 3))
# the official demo's figures as the issue reports them: (error / W, calls)
DEMO = {
    "oracle-perfect": ((0.106, 2), (0.055, 4), (0.046, 13)),
    "oracle-noisy": ((0.119, 2), (0.111, 4), (0.086, 13)),
}
# (N, E, extra settings) spanning 1-9 calls, the aggregation call, and early stopping
BY_CALLS: tuple[tuple[int, int, dict[str, Any]], ...] = (
    (1, 1, {}),
    (2, 1, {}),
    (1, 2, {}),
    (3, 1, {}),
    (1, 3, {}),
    (4, 1, {}),
    (2, 2, {}),
    (5, 1, {}),
    (2, 2, {"aggregate": "vlm"}),
    (6, 1, {}),
    (3, 2, {}),
    (2, 3, {}),
    (7, 1, {}),
    (8, 1, {}),
    (4, 2, {}),
    (9, 1, {}),
    (3, 3, {}),
    (3, 3, {"aggregate": "vlm"}),
    (3, 3, {"early_stop": 0.05}),
    (5, 3, {}),
    (5, 3, {"early_stop": 0.03}),
    (3, 3, {"agree_stop": 0.02}),
    (3, 3, {"agree_stop": 0.05}),
    (5, 3, {"agree_stop": 0.02}),
    (5, 3, {"agree_stop": 0.05}),
)
OPTIMIZER_FIELDS = ("samples", "init_samples", "spread", "min_std", "shrink")
# settings that shape the scene, not the run: its size and the target's half-size (a fraction
# of the width; "small" scenes keep the target within 2 % of the image's area)
SCENE_FIELDS = ("width", "height", "half")
HALF = {"issue": (0.03, 0.06), "small": (0.01, 0.03)}  # small: at most 0.55 % of the area


def config(n: int, e: int, seed: int, settings: dict[str, Any]) -> PivotConfig:
    """A config from a preset (``settings["preset"]``, default: the library's defaults) with
    ``settings`` on top; optimizer fields (samples, init_samples, spread, …) go there and
    ``radius`` (pixels) into the marks' style."""
    settings = {k: v for k, v in settings.items() if k not in SCENE_FIELDS}
    name = settings.pop("preset", None)
    opt = {k: settings.pop(k) for k in OPTIMIZER_FIELDS if k in settings}
    if "radius" in settings:
        settings["style"] = MarkStyle(radius=settings.pop("radius"))
    return preset_config(name, iterations=n, parallel=e, seed=seed, optimizer=opt, **settings)


def scene(
    seed: int, size: tuple[int, int] = (SW, SH), half: str = "issue"
) -> tuple[np.ndarray, np.ndarray, float]:
    """A seeded scene (default 960×640) with one target shape; (image, target centre, the
    target's half-size in pixels). ``half`` names the range of half-sizes (``HALF``)."""
    sw, sh = size
    rng = np.random.default_rng(20_000 + seed)
    target = rng.uniform([0.1 * sw, 0.1 * sh], [0.9 * sw, 0.9 * sh])
    img = Image.fromarray(rng.integers(90, 160, (sh // 8, sw // 8, 3), np.uint8)).resize((sw, sh))
    lo, hi = HALF[half]
    size_px = rng.uniform(lo, hi) * sw
    box = [*(target - size_px), *(target + size_px)]
    color = tuple(int(c) for c in rng.integers(0, 256, 3))
    draw = ImageDraw.Draw(img)
    (draw.ellipse if rng.random() < 0.5 else draw.rectangle)(box, fill=color)
    return np.asarray(img), target, float(size_px)


def scene_floor(
    vlm: SimVLM, target: np.ndarray, w: int, h: int, radius: float | None = None
) -> float:
    """The error the bias alone causes: from the target to the markable point nearest to
    where the simulator believes the target is (marks stay inside the image)."""
    r = mark_radius(w, h) if radius is None else radius
    believed = np.clip(target + vlm.bias_px(w), [r, r], [w - r, h - r])
    return float(np.linalg.norm(believed - target)) / w


def scene_run(job: tuple[str, int, int, int, dict[str, Any]]) -> tuple[float, ...]:
    """(error / W, calls, floor, hit) of one run on one scene (error NaN: no answer at all;
    hit: the answer inside the target's box)."""
    profile, seed, n, e, settings = job
    sw, sh = settings.get("width", SW), settings.get("height", SH)
    img, target, half = scene(seed, (sw, sh), settings.get("half", "issue"))
    vlm = SimVLM(PointJudge(*target), profile, seed=seed)
    floor = scene_floor(vlm, target, sw, sh, settings.get("radius"))
    try:
        result = run(img, "Point at the shape.", vlm, config=config(n, e, seed, settings))
    except NoAnswerError as exc:
        return np.nan, float(exc.calls), floor, 0.0
    off = np.array(result.pixel) - target
    hit = float(np.all(np.abs(off) <= half))
    return float(np.hypot(*off)) / sw, float(result.calls), floor, hit


def measure(
    pool: ProcessPoolExecutor,
    profiles: tuple[str, ...],
    cells: tuple[tuple[int, int, dict[str, Any]], ...],
    scenes: int,
) -> dict[tuple[str, int], np.ndarray]:
    """(profile, cell index) → array (scenes, 4) of error, calls, floor, hit."""
    keys = [(p, i) for p in profiles for i in range(len(cells))]
    jobs = [(p, s, *cells[i][:2], cells[i][2]) for p, i in keys for s in range(scenes)]
    out = np.array(list(pool.map(scene_run, jobs, chunksize=4)))
    return {k: out[j * scenes : (j + 1) * scenes] for j, k in enumerate(keys)}


def mean_sem(x: np.ndarray) -> tuple[float, float]:
    x = x[~np.isnan(x)]
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0


def issue_tables(args: argparse.Namespace, settings: dict[str, Any]) -> None:
    start = time.perf_counter()
    cells = tuple((n, e, settings) for n, e in CELLS)
    wanted = args.calls.split(",")
    rows = [(n, e, x) for n, e, x in BY_CALLS if any(w in _label(n, e, x) for w in wanted)]
    by_calls = tuple((n, e, {**settings, **extra}) for n, e, extra in rows)
    with ProcessPoolExecutor(args.workers) as pool:
        table = {} if args.no_table else measure(pool, PROFILES, cells, args.scenes)
        costs = measure(pool, PROFILES, by_calls, args.scenes) if not args.no_calls else {}
    shown = ", ".join(f"{k}={v}" for k, v in settings.items()) or "library defaults"
    print(
        f"SIMULATED oracles and profile; {args.scenes} scenes {SW}x{SH}, one target each; "
        f"{shown}; {time.perf_counter() - start:.0f} s"
    )
    if table:
        print("error / W (± s.e.m. over the scenes) and calls per run (mean)")
        print(f"{'profile':15s} {'N×E':5s} {'official demo (issue)':>22s} {'pivot-vlm':>22s}")
    for p in PROFILES if table else ():
        floor = table[(p, 0)][:, 2].mean()
        for i, (n, e) in enumerate(CELLS):
            m, s = mean_sem(table[(p, i)][:, 0])
            calls = table[(p, i)][:, 1].mean()
            demo = f"{DEMO[p][i][0]:.3f} ({DEMO[p][i][1]})" if p in DEMO else "—"
            ratio = f" = {m / floor:.2f}× floor" if floor > 0 and p != "oracle-perfect" else ""
            print(f"{p:15s} {n}×{e:<3d} {demo:>22s} {m:>9.4f} ±{s:.4f} ({calls:.0f}){ratio}")
        if floor > 0:
            print(f"{p:15s} floor (mean error the persistent bias alone causes) = {floor:.4f}")
    if args.no_calls:
        return
    print("\nerror / W against calls spent (mean calls per run; early stopping varies them)")
    head = "".join(f"{p:>24s}" for p in PROFILES)
    print(f"{'configuration':28s}{head}")
    for i, (n, e, extra) in enumerate(rows):
        label = _label(n, e, extra)
        row = ""
        for p in PROFILES:
            m, s = mean_sem(costs[(p, i)][:, 0])
            row += f"{m:>11.4f} ±{s:.4f} ({costs[(p, i)][:, 1].mean():4.1f})"
        print(f"{label:28s}{row}")


ZOOMS = (None, 0.4, 0.25, 0.15)
ZOOM_CELLS = ((3, 1), (3, 3), (5, 3))


def zoom_table(args: argparse.Namespace, settings: dict[str, Any]) -> None:
    """Zoom off and on (each smallest crop in ``ZOOMS``) on scenes with small targets (a
    half-size of 0.01-0.03 W: at most 0.55 % of the image's area), paired by scene."""
    start = time.perf_counter()
    base = {**settings, "half": args.half}
    cells = tuple((n, e, {**base, "zoom": z}) for n, e in ZOOM_CELLS for z in ZOOMS)
    with ProcessPoolExecutor(args.workers) as pool:
        got = measure(pool, PROFILES, cells, args.scenes)
    print(
        f"SIMULATED oracles and profile; {args.scenes} scenes {SW}x{SH}, targets '{args.half}' "
        f"(half-size {HALF[args.half][0]}-{HALF[args.half][1]} W); "
        f"{time.perf_counter() - start:.0f} s"
    )
    print("error / W ± s.e.m.; hit = answer inside the target's box; Δ = paired error − off")
    for p in PROFILES:
        print(f"{p}")
        for c, (n, e) in enumerate(ZOOM_CELLS):
            off = got[(p, c * len(ZOOMS))]
            for z_i, z in enumerate(ZOOMS):
                cur = got[(p, c * len(ZOOMS) + z_i)]
                m, s = mean_sem(cur[:, 0])
                d, ds = mean_sem(cur[:, 0] - off[:, 0])
                delta = "" if z is None else f"  Δ {d:+.4f} ±{ds:.4f}"
                zoom = "off" if z is None else f"{z}"
                hit = 100 * np.mean(cur[:, 3])
                print(
                    f"  {n}×{e} zoom {zoom:5s} {m:.4f} ±{s:.4f}  hit {hit:5.1f} %"
                    f"  ({cur[:, 1].mean():.1f} calls){delta}"
                )


def _label(n: int, e: int, extra: dict[str, Any]) -> str:
    return f"{n}×{e}" + "".join(f" {k}={v}" for k, v in extra.items())


def task(args: tuple[int, str, dict[str, Any]]) -> tuple[float, np.ndarray]:
    """(floor, errors[iterations, parallel]) for one seeded task of the grid study."""
    seed, profile, settings = args
    rng = np.random.default_rng(10_000 + seed)
    target = rng.uniform([0.05 * W, 0.05 * H], [0.95 * W, 0.95 * H])
    img = np.full((H, W, 3), 127, np.uint8)
    errors = np.zeros((len(ITERATIONS), len(PARALLEL)))
    floor = 0.0
    for i, n in enumerate(ITERATIONS):
        for j, e in enumerate(PARALLEL):
            vlm = SimVLM(PointJudge(*target), profile, seed=seed)
            floor = scene_floor(vlm, target, W, H)
            cfg = config(n, e, seed, settings)
            try:
                result = run(img, "Point at the target.", vlm, config=cfg)
            except NoAnswerError:  # every call of the run failed to parse: no answer at all
                errors[i, j] = np.nan
                continue
            errors[i, j] = float(np.hypot(*(np.array(result.pixel) - target))) / W
    return floor, errors


def grid(args: argparse.Namespace, settings: dict[str, Any]) -> None:
    start = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = [(s, args.profile, settings) for s in range(args.tasks)]
        results = list(pool.map(task, jobs, chunksize=4))
    floors = np.array([f for f, _ in results])
    errors = np.stack([e for _, e in results])  # tasks × iterations × parallel
    answered = (~np.isnan(errors)).sum(axis=0)
    mean = np.nanmean(errors, axis=0)
    sem = np.nanstd(errors, axis=0, ddof=1) / np.sqrt(answered)
    floor = floors.mean()
    shown = ", ".join(f"{k}={v}" for k, v in settings.items()) or "library defaults"
    print(
        f"profile={args.profile} (SIMULATED VLM) tasks={args.tasks} image={W}x{H} "
        f"{shown}; {time.perf_counter() - start:.0f} s"
    )
    print(f"floor (mean error the bias alone causes, / width) = {floor:.4f}")
    print("mean error / width (± s.e.m.), rows: iterations, columns: parallel")
    print("      " + "".join(f"{'E=' + str(e):>18s}" for e in PARALLEL))
    for i, n in enumerate(ITERATIONS):
        cells = "".join(f"{mean[i, j]:>10.4f} ±{sem[i, j]:.4f}" for j in range(len(PARALLEL)))
        print(f"N={n:<4d}{cells}")
    print("runs with no answer (every call unparseable; left out of the means), per cell:")
    for i, n in enumerate(ITERATIONS):
        print(
            f"N={n:<4d}"
            + "".join(f"{len(errors) - answered[i, j]:>18d}" for j in range(len(PARALLEL)))
        )
    if floor > 0:
        print("ratio error / floor")
        for i, n in enumerate(ITERATIONS):
            print(
                f"N={n:<4d}" + "".join(f"{mean[i, j] / floor:>18.3f}" for j in range(len(PARALLEL)))
            )
    falls_n = all(mean[i + 1, j] < mean[i, j] for i in range(2) for j in range(len(PARALLEL)))
    falls_e = all(mean[i, j + 1] < mean[i, j] for i in range(len(ITERATIONS)) for j in range(2))
    print(
        f"error falls with iterations (N=1→3, every E): {falls_n}; "
        f"with parallel (E=1→3, every N): {falls_e}"
    )
    print(
        f"N=1 E=1: {mean[0, 0]:.4f} of the width; N=3 E=3: {mean[2, 2]:.4f}"
        + (f" = {mean[2, 2] / floor:.3f}× floor" if floor > 0 else "")
    )


def settings_from(args: argparse.Namespace) -> dict[str, Any]:
    """The settings given on the command line (the rest stay the preset's)."""
    names = ("preset", "answer", "aggregate", "samples", "init_samples", "spread", "early_stop")
    names += ("agree_stop",)
    return {k: getattr(args, k) for k in names if getattr(args, k) is not None}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", action="store_true", help="the original N×E grid, one profile")
    ap.add_argument("--scenes", type=int, default=24)
    ap.add_argument("--no-calls", action="store_true", help="skip error against calls")
    ap.add_argument("--no-table", action="store_true", help="skip the issue's table")
    ap.add_argument("--zoom", action="store_true", help="zoom off and on, small targets")
    ap.add_argument("--half", default="small", help="--zoom's targets: small | issue")
    ap.add_argument(
        "--calls",
        default="",
        help="only the rows of calls whose label has one of these (comma-separated)",
    )
    ap.add_argument("--preset", default=None)
    ap.add_argument("--answer", default=None)
    ap.add_argument("--aggregate", default=None)
    ap.add_argument("--spread", type=float, default=None)
    ap.add_argument("--early-stop", type=float, default=None)
    ap.add_argument("--agree-stop", type=float, default=None)
    ap.add_argument("--tasks", type=int, default=200)
    ap.add_argument("--profile", default="default")
    ap.add_argument("--samples", type=int, default=None)
    ap.add_argument("--init-samples", type=int, default=None)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    if args.grid:
        grid(args, settings_from(args))
    elif args.zoom:
        zoom_table(args, settings_from(args))
    else:
        issue_tables(args, settings_from(args))


if __name__ == "__main__":
    main()
