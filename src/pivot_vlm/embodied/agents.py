"""How PIVOT acts in each world: observation → PIVOT query (or two) → the world's action.

An agent turns a world's observation into the policy's input (the camera, the depth image,
the end-effector) and, for the simulated VLM only, the step's ground truth as a judge built
from ``world.oracle()``. A real VLM never sees the judge. ``vlm`` is a VLM, or a function
``judge -> VLM`` (the simulator) called once per PIVOT run with that run's ground truth.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from pivot_vlm.embodied.pick_place_policy import apick_place
from pivot_vlm.embodied.policy import Observation, PivotPolicy
from pivot_vlm.embodied.targets import TargetJudge
from pivot_vlm.engine.config import PivotConfig
from pivot_vlm.engine.result import PivotResult
from pivot_vlm.judges import Judge
from pivot_vlm.spaces.end_effector import plane_point
from pivot_vlm.trace.records import Trace
from pivot_vlm.vlm.base import VLM
from pivot_vlm.worlds.base import MujocoWorld
from pivot_vlm.worlds.manipulate import ManipulateWorld
from pivot_vlm.worlds.navigate import NavigateWorld
from pivot_vlm.worlds.pickplace import PickPlaceWorld

VLMSource = VLM | Callable[[Judge], VLM]


@dataclass(frozen=True, eq=False)
class Decision:
    """One step's choice: the world action, the VLM calls it took, the annotated frame, and
    what to record (``chosen``: the answer in the policy's terms; ``metrics``: per-step
    figures such as the pick error after each PIVOT iteration)."""

    action: np.ndarray
    calls: int
    frame: Image.Image
    traces: Mapping[str, Trace]
    chosen: Mapping[str, Any] = field(default_factory=dict)
    metrics: Mapping[str, float] = field(default_factory=dict)


def _model(vlm: VLMSource, judge: Judge) -> VLM:
    return vlm if hasattr(vlm, "complete") else vlm(judge)  # type: ignore[operator,return-value]


def _side_by_side(images: list[Image.Image]) -> Image.Image:
    w = sum(im.width for im in images)
    h = max(im.height for im in images)
    out = Image.new("RGB", (w, h), (255, 255, 255))
    x = 0
    for im in images:
        out.paste(im.convert("RGB"), (x, 0))
        x += im.width
    return out


class PolicyAgent:
    """Navigation and manipulation: one :class:`PivotPolicy` step per world step."""

    def __init__(self, world: MujocoWorld, vlm: VLMSource, config: PivotConfig) -> None:
        if isinstance(world, NavigateWorld):
            cfg = config if config.prompt != "default" else _with_prompt(config, "navigation")
            self.policy = PivotPolicy.navigation(
                vlm, cfg, max_distance=world.cfg.max_move, max_angle_deg=60.0
            )
        elif isinstance(world, ManipulateWorld):
            cfg = (
                config
                if config.prompt != "default"
                else _with_prompt(config, "manipulation_online_direct")
            )
            self.policy = PivotPolicy.end_effector(
                vlm, cfg, max_step=world.cfg.max_step, workspace=(world.ws_low, world.ws_high)
            )
        else:
            raise TypeError(
                f"PolicyAgent drives navigate or manipulate, not {type(world).__name__}"
            )
        self.world = world

    def _judge(self) -> TargetJudge:
        w, oracle = self.world, self.world.oracle()
        camera = w.camera
        if isinstance(w, NavigateWorld):
            base = oracle.points["base"]
            return TargetJudge(camera, oracle.target, 0.3, w.obstacle_discs(exclude=w.target), base)
        return TargetJudge(camera, oracle.target, 0.03)

    async def act(self, obs: Mapping[str, np.ndarray]) -> Decision:
        w = self.world
        observation = Observation(
            rgb=obs["rgb"],
            instruction=w.instruction,
            camera=w.camera,
            depth=obs["depth"],
            ee_position=obs.get("ee_pos"),
            judge=self._judge(),
        )
        step = await self.policy.aact(observation)
        action = np.asarray(step.action, float)
        if isinstance(w, ManipulateWorld):
            action = np.append(action, 0.0)  # gripper: left to the world's grasp primitives
        chosen = step.to_dict()
        chosen.pop("trace", None)
        return Decision(action, step.result.calls, step.frame, {"": step.result.trace}, chosen)


class PickPlaceAgent:
    """RAVENS-style: two concurrent PIVOT runs over image points (what to pick, where to
    place it), lifted to the table through the depth image."""

    def __init__(self, world: PickPlaceWorld, vlm: VLMSource, config: PivotConfig) -> None:
        self.world = world
        self.vlm = vlm
        self.config = config if config.prompt != "default" else _with_prompt(config, "ravens")

    async def act(self, obs: Mapping[str, np.ndarray]) -> Decision:
        w = self.world
        camera, oracle = w.camera, w.oracle()
        judges = {r: TargetJudge(camera, oracle.points[r], 0.03) for r in ("pick", "place")}
        res = await apick_place(
            obs["rgb"],
            w.instruction,
            lambda role: _model(self.vlm, judges[role]),
            self.config,
            camera=camera,
            depth=obs["depth"],
        )
        points = []
        for point, result in ((res.pick_point, res.pick), (res.place_point, res.place)):
            if point is None:  # no valid depth at the pixel: the table plane instead
                point = plane_point(camera, np.asarray(result.pixel, float), 0.0)
            points.append(np.zeros(3) if point is None else point)
        action = np.concatenate([points[0][:2], points[1][:2]])
        metrics: dict[str, float] = {}
        for role, result in (("pick", res.pick), ("place", res.place)):
            for i, err in enumerate(iteration_errors(result, camera, oracle.points[role]), 1):
                metrics[f"{role}_error_iter{i}"] = err
        frame = _side_by_side([_answer_image(res.pick), _answer_image(res.place)])
        chosen = {
            "pick_object": res.pick_object,
            "place_target": res.place_target,
            "pick_pixel": list(res.pick_pixel),
            "place_pixel": list(res.place_pixel),
            "pick_point": [float(v) for v in points[0]],
            "place_point": [float(v) for v in points[1]],
        }
        traces = {"pick": res.pick.trace, "place": res.place.trace}
        return Decision(action, res.pick.calls + res.place.calls, frame, traces, chosen, metrics)


def iteration_errors(result: PivotResult, camera: Any, truth: np.ndarray) -> list[float]:
    """Table-plane error (metres, horizontal) of the fitted mean after each PIVOT iteration,
    averaged over the parallel instances: the paper's error per iteration."""
    by_iteration: dict[int, list[float]] = {}
    for rec in result.trace.iterations:
        if rec.distribution is None:
            continue
        hit = plane_point(camera, np.asarray(rec.distribution["mean"], float), float(truth[2]))
        if hit is not None:
            by_iteration.setdefault(rec.index, []).append(
                float(np.linalg.norm(hit[:2] - truth[:2]))
            )
    return [float(np.mean(by_iteration[i])) for i in sorted(by_iteration)]


def _answer_image(result: PivotResult) -> Image.Image:
    img = result.trace.answer_image
    return img if img is not None else result.trace.source


def _with_prompt(config: PivotConfig, prompt: str) -> PivotConfig:
    from dataclasses import replace

    return replace(config, prompt=prompt)


def make_agent(
    world: MujocoWorld, vlm: VLMSource, config: PivotConfig
) -> PolicyAgent | PickPlaceAgent:
    """The agent for ``world`` (the paper's prompt for it unless ``config`` names another)."""
    if isinstance(world, PickPlaceWorld):
        return PickPlaceAgent(world, vlm, config)
    return PolicyAgent(world, vlm, config)


def write_traces(traces: Mapping[str, Trace], folder: Path) -> None:
    """Each PIVOT run's trace of a step (a decision's, or a failed one's) into ``folder`` (or
    ``folder/<role>``)."""
    for role, trace in traces.items():
        trace.write(folder / role if role else folder)
