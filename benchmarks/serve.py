"""What ``pivot-vlm serve`` costs: (a) the time the server adds to a run over calling the
library in-process, and (b) how it holds up under many clients. The simulated VLM throughout;
the server is a real ``pivot-vlm serve`` process on 127.0.0.1 and the clients talk HTTP.

(a) target: p50 ≤ 15 ms. The same run (3 iterations × 3 instances, simulator at zero latency,
a small image) sequentially: through the server (POST /v1/runs, wait=true) and in-process
(``arun`` writing the same run folder, and with no folder at all).

(b) targets: runs per second ≥ 90 % of the ideal, p99 run time ≤ 1.3 × the ideal (3
latencies). ``--clients`` clients, each with its own HTTP connection, each running one run
after another (3 iterations × 3 instances, ``--latency`` simulated; the simulator's ±20 %
jitter is a function of the request, so every run of the benchmark has the same latencies)
for ``--seconds``; the ideal is ``clients / (iterations × latency)`` runs a second. Two loads,
one after the other on the same server: first **all at once** (every client posts its first
run at the same instant, on the server just started: a cold burst, then the load), then
**ramped** (the clients start one after another over one ideal run, as a fleet already at
work arrives). Every run counts: the rate is each client's runs over the time it spent on
them, summed over the clients (runs ended in a fixed window would also count the first
runs' fill, when nobody can have finished yet); the p99 is over all runs of the load. The
same load is then run in-process (the library alone, writing the same folders) for
comparison, in one process and split over ``--processes`` processes (what worker processes
would give on the machine).

(c) target: the server's resident memory flat across 1,000 runs (``--memory-runs``, 8
clients at zero latency, sampled every 100 runs).

    python benchmarks/serve.py [--runs 200] [--clients 64] [--seconds 30] [--latency 0.5]
        [--memory-runs 1100] [--skip-a] [--skip-b]
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import io
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

import httpx
import numpy as np
from PIL import Image

from pivot_vlm.engine.runner import arun
from pivot_vlm.server.requests import RunPlan, RunRequest, plan
from pivot_vlm.vlm.simulated import SimVLM

W, H = 160, 120
TARGET = (50.0, 60.0)


def small_image() -> bytes:
    """A 160×120 PNG with some texture (about 20 KB)."""
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:H, 0:W]
    arr = np.stack([x * 1.5, y * 2.0, (x + y) * 0.9], -1) + rng.integers(0, 24, (H, W, 3))
    buf = io.BytesIO()
    Image.fromarray(arr.clip(0, 255).astype(np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def request(image: bytes, iterations: int = 3, parallel: int = 3) -> dict:
    return {
        "instruction": "the red cup",
        "image": base64.b64encode(image).decode(),
        "vlm": "sim",
        "truth": {"point": list(TARGET)},
        "config": {"iterations": iterations, "parallel": parallel},
    }


def same_run(body: dict) -> RunPlan:
    """The run the server makes of ``body`` (its configuration, space and judge), so the
    library in-process runs exactly what the server runs."""
    req = RunRequest.model_validate({k: v for k, v in body.items() if k != "image"})
    image = base64.b64decode(body["image"])
    return plan(req, image, default_vlm=None, allow=("sim",), max_cost=None)


def start_server(
    data: Path, latency: float, max_runs: int, workers: int = 0
) -> tuple[subprocess.Popen, str]:
    args = [
        sys.executable, "-m", "pivot_vlm", "serve", "--no-demo", "--port", "0",
        "--data", str(data), "--sim-latency", str(latency), "--max-runs", str(max_runs),
        "--max-queue", str(max(64, max_runs)), "--no-cache",
    ]  # fmt: skip
    env = {**os.environ, "PIVOT_SERVE_WORKERS": str(workers)}
    proc = subprocess.Popen(args, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    if "serving on" not in line:
        proc.kill()
        raise SystemExit(f"the server did not start: {line.strip()}")
    return proc, line.split()[2]


def stop_server(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system) process ``pid`` has used."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


# --- (a) overhead -----------------------------------------------------------------------------


async def part_a_runs(
    url: str, image: bytes, runs: int, root: Path, pid: int
) -> dict[str, list[float]]:
    """``runs`` rounds, each one run of every kind in turn (so a busy machine's drift hits
    them alike): through the server as JSON and through the client as multipart, and the
    library in-process writing the same folder and writing none."""
    from pivot_vlm.client import AsyncClient

    truth = {"point": list(TARGET)}
    body = request(image)
    same = same_run(body)
    vlm = SimVLM(same.judge, "default", seed=0, latency_s=0.0)
    times: dict[str, list[float]] = {k: [] for k in ("json", "client", "folder", "bare")}
    inner: dict[str, list[float]] = {k: [] for k in times}  # each run's own wall_s
    cpu: dict[str, list[float]] = {k: [] for k in times}  # this process's, and the server's

    async with httpx.AsyncClient(base_url=url, timeout=60) as http, AsyncClient(url) as client:

        async def by_json() -> float:
            r = await http.post("/v1/runs", json=body)
            assert r.status_code == 200 and r.json()["status"] == "done", r.text[:200]
            return r.json()["wall_s"]

        async def by_client() -> float:
            result = await client.run(image, "the red cup", vlm="sim", truth=truth)
            assert result.ok, result.error
            return result.wall_s or 0.0

        async def in_process(folder: Path | None) -> float:
            result = await arun(
                image, "the red cup", vlm, same.space, same.config, out_dir=folder,
                ground_truth=truth, live_trace=folder is not None, report=False,
            )  # fmt: skip
            return result.wall_s

        for i in range(runs):
            order = ["json", "client", "folder", "bare"]
            for name in order[i % 4 :] + order[: i % 4]:
                start, c0, s0 = time.perf_counter(), time.process_time(), cpu_s(pid)
                if name == "json":
                    wall = await by_json()
                elif name == "client":
                    wall = await by_client()
                else:
                    wall = await in_process(root / f"run{i}" if name == "folder" else None)
                times[name].append(time.perf_counter() - start)
                inner[name].append(times[name][-1] - wall)
                cpu[name].append(time.process_time() - c0 + cpu_s(pid) - s0)
    return {
        **times,
        **{f"{k}-outside": v for k, v in inner.items()},
        **{f"{k}-cpu": v for k, v in cpu.items()},
    }


def part_a(runs: int) -> None:
    image = small_image()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        proc, url = start_server(root / "data", 0.0, 1)
        try:
            asyncio.run(part_a_runs(url, image, max(5, runs // 10), root / "warm", proc.pid))
            t = asyncio.run(part_a_runs(url, image, runs, root / "lib", proc.pid))
        finally:
            stop_server(proc)
    p50 = statistics.median
    print(f"(a) {runs} rounds, each one run of every kind in turn; 3 iterations x 3 instances, "
          f"sim latency 0, a {W}x{H} PNG ({len(image)} bytes)")  # fmt: skip
    rows = [
        ("server, JSON + base64   ", "json"),
        ("server, Python client   ", "client"),
        ("library, same run folder", "folder"),
        ("library, no folder      ", "bare"),
    ]
    for name, key in rows:
        times, outside, cpu = t[key], t[f"{key}-outside"], t[f"{key}-cpu"]
        print(f"    {name} p50 {p50(times) * 1e3:7.2f} ms  p90 {pct(times, 90) * 1e3:7.2f} ms  "
              f"outside the loop p50 {p50(outside) * 1e3:6.2f} ms  CPU (both processes) mean "
              f"{statistics.fmean(cpu) * 1e3:6.2f} ms")  # fmt: skip
    added = (p50(t["json"]) - p50(t["folder"])) * 1e3
    print(f"    the server adds p50 {added:.2f} ms over the library writing the same folder "
          f"(the client {(p50(t['client']) - p50(t['folder'])) * 1e3:.2f} ms; "
          f"{(p50(t['json']) - p50(t['bare'])) * 1e3:.2f} ms over writing no folder); "
          f"target <= 15 ms: {'met' if added <= 15 else 'MISSED'}")  # fmt: skip
    cpu_added = (statistics.fmean(t["json-cpu"]) - statistics.fmean(t["folder-cpu"])) * 1e3
    print(f"    CPU the server and its client add to a run: {cpu_added:.2f} ms (a process's CPU "
          f"is counted in 10 ms ticks: a mean over many runs)")  # fmt: skip


# --- (b) load ---------------------------------------------------------------------------------


# (b): each run's client, start and end (seconds since the load began)
Done = list[tuple[int, float, float]]


async def load(
    clients: int, stagger: float, seconds: float, one_run: Callable[[int], Awaitable[float | None]]
) -> Done:
    """``clients`` loops of ``await one_run(c)`` (the time its answer came, or None when the
    run failed), the c-th starting ``c × stagger / clients`` after the first and running for
    ``seconds``."""
    done: Done = []
    start = time.perf_counter()

    async def client(c: int) -> None:
        await asyncio.sleep(c * stagger / clients)
        deadline = time.perf_counter() + seconds
        while time.perf_counter() < deadline:
            t0 = time.perf_counter()
            if (t1 := await one_run(c)) is not None:
                done.append((c, t0 - start, t1 - start))

    await asyncio.gather(*(client(c) for c in range(clients)))
    return done


async def part_b_clients(
    url: str, body: dict, clients: int, seconds: float, ideal_run: float, pid: int
) -> tuple[dict[str, Done], list[tuple[int, float]], int]:
    """The two loads through HTTP, all at once then ramped, each client with its own HTTP
    client and connection as separate robots would have (one shared pool would cost the
    benchmark's process CPU that grows with the clients): each load's runs, RSS samples and
    the failures."""
    memory: list[tuple[int, float]] = []
    failures = finished = 0
    async with contextlib.AsyncExitStack() as stack:
        https = [
            await stack.enter_async_context(httpx.AsyncClient(base_url=url, timeout=120))
            for _ in range(clients)
        ]

        async def one_run(c: int) -> float | None:
            nonlocal failures, finished
            r = await https[c].post("/v1/runs", json=body)
            answered = time.perf_counter()  # before reading the JSON and sampling memory
            if r.status_code != 200 or r.json()["status"] != "done":
                failures += 1
                return None
            finished += 1
            if finished % 100 == 0:
                memory.append((finished, tree_rss_mib(pid)))
            return answered

        loads = {
            "all at once": await load(clients, 0.0, seconds, one_run),
            "ramped": await load(clients, ideal_run, seconds, one_run),
        }
    return loads, memory, failures


async def library_load(
    image: bytes, clients: int, seconds: float, latency: float, folder: Path, iterations: int
) -> Done:
    """The same load without the server: ``clients`` loops of ``arun`` in one event loop,
    each writing its run folder as the server does."""
    same = same_run(request(image, iterations=iterations))
    vlms = [SimVLM(same.judge, "default", seed=0, latency_s=latency) for _ in range(clients)]
    count = [0] * clients

    async def one_run(c: int) -> float:
        count[c] += 1
        await arun(
            image, "the red cup", vlms[c], same.space, same.config,
            out_dir=folder / f"c{c}-{count[c]}", ground_truth={"point": list(TARGET)},
            live_trace=True, report=False,
        )  # fmt: skip
        return time.perf_counter()

    return await load(clients, iterations * latency, seconds, one_run)


def summarise(name: str, done: Done, ideal_run: float, ideal_rate: float) -> tuple[float, float]:
    """Print the load's rate and run times (and its first wave's: each client's first run);
    returns (runs per second, p99 run time). The rate is the sum over the clients of 1 /
    their mean time a run: a closed loop's throughput."""
    if not done:
        print(f"    {name}: no run finished")
        return 0.0, float("inf")
    spans: dict[int, list[float]] = {}
    for c, t0, t1 in done:
        first, last, n = spans.get(c, [t0, t1, 0])
        spans[c] = [min(first, t0), max(last, t1), n + 1]
    rate = sum(n / (last - first) for first, last, n in spans.values())
    durations = [t1 - t0 for _, t0, t1 in done]
    p99 = pct(durations, 99)
    over = sum(1 for d in durations if d > 1.3 * ideal_run)
    print(
        f"    {name}: {rate:.2f} runs/s = {100 * rate / ideal_rate:.1f} % of the ideal "
        f"{ideal_rate:.2f} ({len(done)} runs by {len(spans)} clients); run time p50 "
        f"{statistics.median(durations):.3f} s, p99 {p99:.3f} s = {p99 / ideal_run:.2f} x the "
        f"ideal {ideal_run:g} s ({over} runs over 1.3 x)"
    )
    firsts: dict[int, float] = {}
    for c, t0, t1 in sorted(done, key=lambda d: d[1]):
        firsts.setdefault(c, t1 - t0)
    wave = sorted(firsts.values())
    print(f"      first runs: p50 {statistics.median(wave):.3f} s, max {wave[-1]:.3f} s = "
          f"{wave[-1] / ideal_run:.2f} x, {sum(1 for d in wave if d > 1.3 * ideal_run)} "
          "over 1.3 x")  # fmt: skip
    return rate, p99


def server_load(
    data: Path, body: dict, clients: int, seconds: float, latency: float, workers: int,
    ideal_run: float, ideal_rate: float,
) -> None:  # fmt: skip
    """(b) against one server (``workers`` worker processes): its figures, printed."""
    proc, url = start_server(data, latency, clients, workers)
    try:
        time.sleep(3.0 if workers else 0.0)  # the workers start in the background
        rss0, cpu0, mine = tree_rss_mib(proc.pid), tree_cpu_s(proc.pid), time.process_time()
        loads, memory, failures = asyncio.run(
            part_b_clients(url, body, clients, seconds, ideal_run, proc.pid)
        )
        rss_end, cpu = tree_rss_mib(proc.pid), tree_cpu_s(proc.pid) - cpu0
        mine = time.process_time() - mine
    finally:
        stop_server(proc)
    runs = sum(len(done) for done in loads.values())
    name = f"server, {workers} worker processes" if workers else "server, no workers"
    print(f"    {name}: failed {failures}; the server{' and its workers' if workers else ''} "
          f"used {cpu:.1f} s of CPU = {cpu / max(1, runs) * 1e3:.1f} ms a run; the clients "
          f"{mine:.1f} s = {mine / max(1, runs) * 1e3:.1f} ms a run")  # fmt: skip
    for how, done in loads.items():
        rate, p99 = summarise(how, done, ideal_run, ideal_rate)
        print(f"      targets: rate >= 90 %: {'met' if rate >= 0.9 * ideal_rate else 'MISSED'}; "
              f"p99 <= 1.3 x: {'met' if p99 <= 1.3 * ideal_run else 'MISSED'}")  # fmt: skip
    shown = ", ".join(f"{n}: {m:.0f}" for n, m in memory[:: max(1, len(memory) // 6)])
    print(f"      RSS MiB (the server process{' and its workers' if workers else ''}): at start "
          f"{rss0:.0f}; after N runs {shown}; end {rss_end:.0f}")  # fmt: skip
    by = dict(memory)
    if 100 in by and 1000 in by:
        print(f"      RSS from run 100 to run 1000: {by[1000] - by[100]:+.1f} MiB")


def tree_pids(pid: int) -> list[int]:
    """``pid`` and its children (a server's worker processes)."""
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        kids = []
    return [pid, *(int(k) for k in kids)]


def _tree_sum(pid: int, measure: Callable[[int], float]) -> float:
    """``measure`` summed over ``pid`` and its children (one that is gone counts 0)."""
    total = 0.0
    for p in tree_pids(pid):
        try:
            total += measure(p)
        except OSError:
            pass
    return total


def tree_cpu_s(pid: int) -> float:
    return _tree_sum(pid, cpu_s)


def tree_rss_mib(pid: int) -> float:
    return _tree_sum(pid, rss_mib)


def part_b(
    clients: int,
    seconds: float,
    latency: float,
    iterations: int = 3,
    processes: int = 2,
    workers: int = 2,
) -> None:
    image = small_image()
    body = request(image, iterations=iterations)
    ideal_run = iterations * latency
    ideal_rate = clients / ideal_run
    print(f"(b) {clients} clients x {seconds:g} s each, all at once then ramped, "
          f"{iterations} iterations x 3 instances, sim latency {latency:g} s (±20 % jitter, "
          "the same in every run), "
          f"{W}x{H} PNG")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for n, count in enumerate(sorted({0, workers})):
            data = Path(tmp) / f"data{n}"
            server_load(data, body, clients, seconds, latency, count, ideal_run, ideal_rate)
        c0 = time.process_time()
        lib = asyncio.run(
            library_load(image, clients, seconds, latency, Path(tmp) / "lib", iterations)
        )
        per_run = (time.process_time() - c0) / max(1, len(lib)) * 1e3
        summarise("library", lib, ideal_run, ideal_rate)
        print(f"      (the same load in-process, no server: {per_run:.1f} ms of CPU a run)")
        if processes > 1:
            split, cpu = library_processes(
                clients, seconds, latency, Path(tmp) / "split", iterations, processes
            )
            summarise(f"library, {processes} processes", split, ideal_run, ideal_rate)
            print(f"      (the same load split over {processes} processes of "
                  f"{clients // processes} loops each: {cpu:.1f} ms of CPU a run)")  # fmt: skip


def library_processes(
    clients: int, seconds: float, latency: float, folder: Path, iterations: int, processes: int
) -> tuple[Done, float]:
    """``library_load`` in ``processes`` processes at once, ``clients // processes`` loops
    each: what running the runs in worker processes would give on this machine."""
    args = [sys.executable, __file__, "--seconds", str(seconds), "--latency", str(latency),
            "--iterations", str(iterations),
            "--library-share", str(clients // processes)]  # fmt: skip
    procs = [
        subprocess.Popen([*args, str(folder / f"p{i}")], stdout=subprocess.PIPE, text=True)
        for i in range(processes)
    ]
    done: Done = []
    cpu = runs = 0.0
    for i, proc in enumerate(procs):
        out, _ = proc.communicate()
        got = json.loads(out.strip().splitlines()[-1])
        done += [(c + i * clients, t0, t1) for c, t0, t1 in got["done"]]
        cpu += got["cpu_s"]
        runs += len(got["done"])
    return done, cpu / max(1.0, runs) * 1e3


def library_share(
    clients: int, seconds: float, latency: float, folder: str, iterations: int
) -> None:
    """One process's share of ``library_processes``: its runs as JSON on stdout."""
    c0 = time.process_time()
    done = asyncio.run(
        library_load(small_image(), clients, seconds, latency, Path(folder), iterations)
    )
    print(json.dumps({"done": done, "cpu_s": time.process_time() - c0}))


async def memory_runs(url: str, body: dict, runs: int, clients: int, pid: int) -> list:
    samples: list[tuple[int, float]] = []
    started = finished = 0
    async with httpx.AsyncClient(base_url=url, timeout=120) as http:

        async def client() -> None:
            nonlocal started, finished
            while started < runs:
                started += 1
                r = await http.post("/v1/runs", json=body)
                assert r.status_code == 200 and r.json()["status"] == "done", r.text[:200]
                finished += 1
                if finished % 100 == 0:
                    samples.append((finished, tree_rss_mib(pid)))

        await asyncio.gather(*(client() for _ in range(clients)))
    return samples


def part_c(runs: int, clients: int = 8, workers: int = 0) -> None:
    """Resident memory across ``runs`` runs (zero latency, ``clients`` at once), of the
    server and its ``workers`` worker processes."""
    body = request(small_image())
    with tempfile.TemporaryDirectory() as tmp:
        proc, url = start_server(Path(tmp) / "data", 0.0, clients, workers)
        try:
            time.sleep(3.0 if workers else 0.0)  # the workers start in the background
            start = tree_rss_mib(proc.pid)
            samples = asyncio.run(memory_runs(url, body, runs, clients, proc.pid))
        finally:
            stop_server(proc)
    shown = ", ".join(f"{n}: {m:.1f}" for n, m in samples)
    print(f"(c) {runs} runs, {clients} clients, sim latency 0, {workers} worker processes: "
          f"RSS MiB (the server and its workers) at start "
          f"{start:.1f}; after N runs {shown}")  # fmt: skip
    by = dict(samples)
    if 100 in by and 1000 in by:
        print(f"    from run 100 to run 1000: {by[1000] - by[100]:+.1f} MiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=200, help="(a) runs each way")
    ap.add_argument("--clients", type=int, default=64, help="(b) concurrent clients")
    ap.add_argument("--seconds", type=float, default=30.0, help="(b) how long")
    ap.add_argument("--latency", type=float, default=0.5, help="(b) simulated latency (s)")
    ap.add_argument("--skip-a", action="store_true")
    ap.add_argument("--skip-b", action="store_true")
    ap.add_argument("--iterations", type=int, default=3, help="(b) iterations per run")
    ap.add_argument("--memory-runs", type=int, default=1100, help="(c) runs (0: skip)")
    ap.add_argument(
        "--workers", type=int, default=2,
        help="(b) also a server with this many worker processes (0: not)",
    )  # fmt: skip
    ap.add_argument(
        "--processes",
        type=int,
        default=2,
        help="(b) the in-process load also split over this many processes (<2: not)",
    )
    ap.add_argument(
        "--library-share", nargs=2, metavar=("CLIENTS", "FOLDER"), help=argparse.SUPPRESS
    )  # one process of --processes
    args = ap.parse_args()
    if args.library_share:
        share, folder = args.library_share
        library_share(int(share), args.seconds, args.latency, folder, args.iterations)
        return
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, load average {os.getloadavg()[0]:.2f}")  # fmt: skip
    if not args.skip_a:
        part_a(args.runs)
    if not args.skip_b:
        part_b(
            args.clients, args.seconds, args.latency, args.iterations, args.processes, args.workers
        )
    if args.memory_runs:
        part_c(args.memory_runs, workers=0)
        if args.workers:
            part_c(args.memory_runs, workers=args.workers)


if __name__ == "__main__":
    main()
