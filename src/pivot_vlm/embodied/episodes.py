"""Closed-loop episodes in a world under the paper's configurations, and their summary tables.

Each configuration (:data:`PAPER_SETTINGS`, the four of the paper's Table 1: no iteration =
1 iteration × 1 call; no iteration × 3 parallel calls; 3 iterations; 3 iterations × 3
parallel) runs the same episodes: episode ``i`` resets the world with seed ``seed + i``, so
every configuration meets the same layouts and tasks and the comparison is paired. Per step
the folder gets the PIVOT traces, a ``steps.jsonl`` line (action, world info, oracle, calls,
time) and, with ``video``, one GIF per episode from the annotated frames.

Steps are counted for every episode (a failure counts the steps it used, up to
``max_steps``); ``success`` is the fraction of episodes that succeeded.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pivot_vlm.embodied.agents import VLMSource, make_agent, write_traces
from pivot_vlm.embodied.video import write_video
from pivot_vlm.engine.config import PivotConfig
from pivot_vlm.engine.optimizer import OptimizerConfig
from pivot_vlm.errors import ConfigError, NoAnswerError, PivotError
from pivot_vlm.validation import check_int
from pivot_vlm.vlm.base import closing
from pivot_vlm.worlds.base import MujocoWorld
from pivot_vlm.worlds.registry import make_world


@dataclass(frozen=True)
class Setting:
    """One configuration of the paper's tables: ``iterations`` × ``parallel`` PIVOT calls."""

    name: str
    iterations: int
    parallel: int

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "iterations": self.iterations, "parallel": self.parallel}


PAPER_SETTINGS: tuple[Setting, ...] = (  # grid order: iterations, then parallel calls
    Setting("no iteration", 1, 1),
    Setting("no iteration × 3 parallel", 1, 3),
    Setting("3 iterations", 3, 1),
    Setting("3 iterations × 3 parallel", 3, 3),
)

# The metrics each world reports, in table order: (name, what it is, format).
METRICS: dict[str, tuple[tuple[str, str, str], ...]] = {
    "pickplace": (
        ("success", "episodes with the fruit in the bowl", "pct"),
        ("steps", "pick-and-place attempts per episode", "num"),
        ("pick_error", "first attempt's pick error (m)", "m"),
        ("place_error", "first attempt's place error (m)", "m"),
    ),
    "manipulate": (
        ("success", "task done (picked up / set down near)", "pct"),
        ("steps", "steps per episode", "num"),
        ("reach", "gripper reached the object", "pct"),
        ("reach_steps", "steps to reach (episodes that reached)", "num"),
        ("grasp", "object grasped and lifted", "pct"),
    ),
    "navigate": (
        ("success", "ended within the success radius", "pct"),
        ("steps", "moves per episode", "num"),
        ("final_distance", "last distance to the thing (m)", "m"),
        ("blocked", "moves stopped by an obstacle", "pct"),
        ("out_of_view", "steps with the target out of view", "pct"),
    ),
}


@dataclass(frozen=True, eq=False)
class EpisodeResult:
    """One episode: its task, outcome, per-step records and its world's metrics."""

    setting: Setting
    index: int
    seed: int
    instruction: str
    success: bool
    steps: int
    stop: str
    calls: int
    wall_s: float
    metrics: dict[str, float | None]
    records: tuple[dict[str, Any], ...] = ()
    video: Path | None = None
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "setting": self.setting.to_dict(),
            "episode": self.index,
            "seed": self.seed,
            "instruction": self.instruction,
            "success": self.success,
            "steps": self.steps,
            "stop": self.stop,
            "calls": self.calls,
            "wall_s": round(self.wall_s, 4),
            "metrics": self.metrics,
            "video": None if self.video is None else str(self.video),
            "error": self.error,
        }


@dataclass(frozen=True, eq=False)
class SettingSummary:
    """Means over one configuration's episodes (None where no episode had the figure)."""

    setting: Setting
    episodes: tuple[EpisodeResult, ...]
    metrics: dict[str, float | None]

    def to_dict(self) -> dict[str, Any]:
        n = len(self.episodes)
        return {
            **self.setting.to_dict(),
            "episodes": n,
            "success": self.metrics["success"],
            "steps": self.metrics["steps"],
            "calls_per_episode": float(np.mean([e.calls for e in self.episodes])) if n else None,
            "wall_s": round(float(sum(e.wall_s for e in self.episodes)), 3),
            "metrics": {k: v for k, v in self.metrics.items() if k not in ("success", "steps")},
        }


@dataclass(frozen=True, eq=False)
class Summary:
    """Every configuration's summary for one world and VLM."""

    world: str
    vlm: str
    simulated: bool
    seed: int
    samples: int
    max_steps: int
    settings: tuple[SettingSummary, ...]
    out_dir: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The summary as plain JSON types (the ``--json`` object)."""
        return _jsonable(
            {
                "world": self.world,
                "vlm": self.vlm,
                "simulated": self.simulated,
                "seed": self.seed,
                "samples": self.samples,
                "max_steps": self.max_steps,
                "configurations": [s.to_dict() for s in self.settings],
                "out": None if self.out_dir is None else str(self.out_dir),
                **self.extra,
            }
        )

    def to_markdown(self) -> str:
        """The paper's table shape: one row per metric, one column per configuration."""
        n = ", ".join(str(len(s.episodes)) for s in self.settings)
        who = (
            f"SIMULATED VLM ({self.vlm}), not a real model: the numbers show the method's "
            "trend under the simulator's error model, not any model's ability"
            if self.simulated
            else f"VLM {self.vlm}"
        )
        lines = [
            f"### {self.world}: {who}",
            "",
            f"episodes per configuration: {n}; seed {self.seed}; {self.samples} samples per "
            f"iteration; at most {self.max_steps} steps",
            "",
            "| metric | " + " | ".join(s.setting.name for s in self.settings) + " |",
            "|---|" + "---:|" * len(self.settings),
        ]
        for name, what, fmt in METRICS[self.world]:
            cells = [_fmt(s.metrics.get(name), fmt) for s in self.settings]
            lines.append(f"| {name} ({what}) | " + " | ".join(cells) + " |")
        iters = sorted(
            {k for s in self.settings for k in s.metrics if "_iter" in k},
            key=lambda k: (k.split("_error_iter")[0], int(k.rsplit("iter", 1)[1])),
        )
        for name in iters:
            role, i = name.split("_error_iter")
            cells = [_fmt(s.metrics.get(name), "m") for s in self.settings]
            lines.append(f"| {role} error after iteration {i} (m) | " + " | ".join(cells) + " |")
        calls = [_fmt(s.to_dict()["calls_per_episode"], "num") for s in self.settings]
        lines.append("| VLM calls per episode | " + " | ".join(calls) + " |")
        return "\n".join(lines)


def _fmt(value: float | None, fmt: str) -> str:
    if value is None:
        return "–"
    if fmt == "pct":
        return f"{100 * value:.0f}%"
    if fmt == "m":
        return f"{value:.3f}"
    return f"{value:.2f}"


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        return float(value) if np.isfinite(value) else None
    return value


def _episode_metrics(
    world: str, infos: list[dict[str, Any]], extras: list[dict[str, float]], steps: int
) -> dict[str, float | None]:
    last = infos[-1] if infos else {}
    out: dict[str, float | None] = {
        "success": float(bool(last.get("success"))),
        "steps": float(steps),
    }
    if world == "pickplace":
        acted = [i for i in infos if "pick_error" in i]
        out["pick_error"] = acted[0]["pick_error"] if acted else None
        out["place_error"] = acted[0]["place_error"] if acted else None
        for k, v in (extras[0] if extras else {}).items():
            out[k] = v
    elif world == "manipulate":
        out["reach"] = float(bool(last.get("reached")))
        out["reach_steps"] = last.get("reach_steps")
        out["grasp"] = float(bool(last.get("grasped")))
    else:
        out["final_distance"] = last.get("distance")
        out["blocked"] = float(np.mean([bool(i.get("blocked")) for i in infos])) if infos else None
        out["out_of_view"] = float(np.mean([not i["seen"] for i in infos])) if infos else None
    return out


async def arun_episode(
    world: MujocoWorld,
    world_name: str,
    vlm: VLMSource,
    config: PivotConfig,
    setting: Setting,
    index: int,
    seed: int,
    out_dir: Path | None = None,
    video: bool = False,
) -> EpisodeResult:
    """One episode of ``world`` (reset with ``seed``) acted in by PIVOT with ``config``."""
    start = time.perf_counter()
    obs, info = world.reset(seed=seed)
    instruction = world.instruction
    agent = make_agent(world, vlm, config)
    folder = None if out_dir is None else out_dir / f"episode_{index:03d}"
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    infos: list[dict[str, Any]] = []
    extras: list[dict[str, float]] = []
    records: list[dict[str, Any]] = []
    frames: list[Image.Image] = []
    calls, stop, error = 0, "max_steps", None
    for step in range(world.config.max_steps):
        seen = bool(info.get("target_in_view", True))
        oracle = world.oracle()
        t0 = time.perf_counter()
        try:
            decision = await agent.act(obs)
        except NoAnswerError as exc:  # nothing usable: the robot stands still this step
            # no move was made, so none of the last move's flags (blocked, clipped) repeat
            info = {**info, "blocked": False, "clipped": False, "unreachable": False}
            info.update(no_answer=True, seen=seen)
            infos.append(info)
            calls += exc.calls  # paid for even though nothing came of them
            records.append(
                _jsonable(
                    {"step": step, "no_answer": str(exc), "oracle": oracle.to_dict(),
                     "calls": exc.calls}
                )
            )  # fmt: skip
            if folder is not None:
                write_traces(exc.traces, folder / f"step_{step:03d}")
            error = str(exc)
            continue
        calls += decision.calls
        obs, _, terminated, truncated, info = world.step(decision.action)
        info = {**info, "seen": seen}
        infos.append(info)
        extras.append(dict(decision.metrics))
        frames.append(decision.frame)
        record = {
            "step": step,
            "action": decision.action,
            "chosen": dict(decision.chosen),
            "oracle": oracle.to_dict(),
            "info": info,
            "metrics": dict(decision.metrics),
            "calls": decision.calls,
            "wall_s": time.perf_counter() - t0,
        }
        records.append(_jsonable(record))
        if folder is not None:
            write_traces(decision.traces, folder / f"step_{step:03d}")
        if terminated:
            stop = "success"
            break
        if truncated:
            stop = info["timeout"] or "max_steps"
            break
    if infos and infos[-1].get("success"):
        stop = "success"
    metrics = _episode_metrics(world_name, infos, extras, len(infos))
    path = None
    if folder is not None:
        with open(folder / "steps.jsonl", "w", encoding="utf-8") as fh:
            for r in records:
                fh.write(json.dumps(r) + "\n")
        if video and frames:
            last = Image.fromarray(obs["rgb"]).resize(frames[0].size)
            path = write_video([*frames, last], folder / "episode.gif", fps=1.0)
    result = EpisodeResult(
        setting=setting,
        index=index,
        seed=seed,
        instruction=instruction,
        success=bool(metrics["success"]),
        steps=len(infos),
        stop=stop,
        calls=calls,
        wall_s=time.perf_counter() - start,
        metrics=metrics,
        records=tuple(records),
        video=path,
        error=error,
    )
    if folder is not None:
        (folder / "episode.json").write_text(json.dumps(_jsonable(result.to_dict()), indent=1))
    return result


def _mean(values: Sequence[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def summarise(setting: Setting, episodes: Sequence[EpisodeResult]) -> SettingSummary:
    names = sorted({k for e in episodes for k in e.metrics})
    metrics = {k: _mean([e.metrics.get(k) for e in episodes]) for k in names}
    return SettingSummary(setting, tuple(episodes), metrics)


async def arun_episodes(
    world_name: str,
    vlm: VLMSource,
    *,
    vlm_name: str,
    simulated: bool,
    episodes: int = 10,
    settings: Sequence[Setting] = PAPER_SETTINGS,
    samples: int = 10,
    seed: int = 0,
    max_steps: int | None = None,
    world_settings: dict[str, Any] | None = None,
    out_dir: str | Path | None = None,
    video: bool = False,
    on_episode: Callable[[EpisodeResult], None] | None = None,
) -> Summary:
    """Run ``episodes`` episodes of ``world_name`` under each of ``settings``.

    ``vlm`` is a VLM or a function ``judge -> VLM`` (the simulator; see
    :mod:`pivot_vlm.embodied.agents`). ``on_episode`` sees each episode as it ends.
    """
    check_int("episodes", episodes, 1, 100_000)
    if not settings:
        raise ConfigError("give at least one configuration to run")
    opts = dict(world_settings or {})
    if max_steps is not None:
        opts["max_steps"] = max_steps
    world = make_world(world_name, **opts)
    out = None if out_dir is None else Path(out_dir)
    summaries = []
    try:
        for setting in settings:
            config = PivotConfig(
                iterations=setting.iterations,
                parallel=setting.parallel,
                optimizer=OptimizerConfig(samples=samples),
                seed=seed,
                top_k=min(3, samples),
                answer="best",  # issue 13's defaults were measured on images, not in the worlds
            )
            folder = None if out is None else out / _slug(setting.name)
            results = []
            for i in range(episodes):
                cfg = replace(config, seed=seed + 1000 * i)
                r = await arun_episode(
                    world, world_name, vlm, cfg, setting, i, seed + i, folder, video
                )
                results.append(r)
                if on_episode is not None:
                    on_episode(r)
            summaries.append(summarise(setting, results))
    finally:
        world.close()
    summary = Summary(
        world=world_name,
        vlm=vlm_name,
        simulated=simulated,
        seed=seed,
        samples=samples,
        max_steps=world.config.max_steps,
        settings=tuple(summaries),
        out_dir=out,
    )
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(summary.to_dict(), indent=1))
        (out / "summary.md").write_text(summary.to_markdown() + "\n")
    return summary


def run_episodes(world_name: str, vlm: VLMSource, **kwargs: Any) -> Summary:
    """Synchronous :func:`arun_episodes`."""
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return asyncio.run(closing(arun_episodes(world_name, vlm, **kwargs), vlm))
    raise PivotError("run_episodes() was called inside a running event loop: use arun_episodes")


def _slug(name: str) -> str:
    keep = "".join(c if c.isalnum() else "_" for c in name.lower())
    return "_".join(p for p in keep.split("_") if p)
