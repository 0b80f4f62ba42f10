"""What every simulated world shares: a MuJoCo model behind the gymnasium API.

A world renders one named camera offscreen (``MUJOCO_GL=egl`` on a machine without a
display) into an observation ``{"rgb": HxWx3 uint8, "depth": HxW float32}`` plus its own
proprioception. Depth is metres along the optical axis, as MuJoCo's depth renderer gives it
and as :class:`~pivot_vlm.camera.Camera` expects. Episodes end after ``max_steps`` steps or
``max_seconds`` of wall time (``truncated``, with ``info["timeout"]`` saying which).

Each world also states its task in words (``instruction``) and its ground truth
(``oracle()``), which only a simulated VLM and the evaluation may read.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from pivot_vlm.camera import Camera
from pivot_vlm.errors import ConfigError
from pivot_vlm.validation import check_float, check_int


@dataclass(frozen=True, eq=False)
class Oracle:
    """The ground truth of the current step, for a simulated VLM and for scoring.

    ``target`` is the world point (metres) the next action should bring the robot (or the
    held object) to; ``reference`` is the action the world itself would take towards it, in
    the world's action space; ``points`` names every 3-D point of the task (e.g. ``pick`` and
    ``place``); ``phase`` says which part of a multi-part task is under way.
    """

    target: np.ndarray
    reference: np.ndarray
    points: Mapping[str, np.ndarray] = field(default_factory=dict)
    phase: str = "reach"

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", _frozen(self.target))
        object.__setattr__(self, "reference", _frozen(self.reference))
        pts = {k: _frozen(v) for k, v in self.points.items()}
        object.__setattr__(self, "points", MappingProxyType(pts))

    def to_dict(self) -> dict[str, Any]:
        return {
            "target": [float(v) for v in self.target],
            "reference": [float(v) for v in self.reference],
            "points": {k: [float(v) for v in p] for k, p in self.points.items()},
            "phase": self.phase,
        }


def _frozen(values: Any) -> np.ndarray:
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class WorldConfig:
    """Settings every world takes: image size, episode bounds."""

    width: int = 320
    height: int = 240
    max_steps: int = 10
    max_seconds: float = 120.0

    def __post_init__(self) -> None:
        check_int("width", self.width, 32, 4096)
        check_int("height", self.height, 32, 4096)
        check_int("max_steps", self.max_steps, 1, 10_000)
        check_float("max_seconds", self.max_seconds, 0.0, 86_400.0, low_open=True)


class MujocoWorld(gym.Env):
    """Base class: model, data, an offscreen renderer and the episode bounds.

    Subclasses build their MJCF in ``__init__`` (then call :meth:`_load`), lay the scene out
    in ``_reset_scene``, act in ``_apply`` and describe the task in ``instruction``/``oracle``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}
    camera_name = "head"

    def __init__(self, config: WorldConfig, render_mode: str | None = "rgb_array") -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.config = config
        self.render_mode = render_mode
        self.steps = 0
        self._start = time.perf_counter()
        self._renderer: mujoco.Renderer | None = None  # one GL context for colour and depth

    # -- set-up ------------------------------------------------------------------------------

    def _load(self, xml: str, proprio: Mapping[str, spaces.Space]) -> None:
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        h, w = self.config.height, self.config.width
        self.observation_space = spaces.Dict(
            {
                "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
                "depth": spaces.Box(0.0, np.inf, (h, w), np.float32),
                **proprio,
            }
        )

    def _body(self, name: str) -> int:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)

    # -- gymnasium ---------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        self.steps = 0
        self._start = time.perf_counter()
        self._reset_scene(self.np_random, options or {})
        mujoco.mj_forward(self.model, self.data)
        return self._observation(), self._info({})

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        arr = np.asarray(action, dtype=float).reshape(-1)
        shape = self.action_space.shape
        if arr.shape != shape or not np.all(np.isfinite(arr)):
            raise ConfigError(f"action must be {shape[0]} finite numbers, got {arr.tolist()}")
        self.steps += 1
        info = self._apply(arr)
        mujoco.mj_forward(self.model, self.data)
        info = self._info(info)
        terminated = bool(info["success"])
        timeout = None
        if not terminated and self.steps >= self.config.max_steps:
            timeout = "max_steps"
        elif not terminated and time.perf_counter() - self._start > self.config.max_seconds:
            timeout = "max_seconds"
        info["timeout"] = timeout
        return self._observation(), float(terminated), terminated, timeout is not None, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        return self._rgb()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer = None

    # -- views -------------------------------------------------------------------------------

    @property
    def camera(self) -> Camera:
        """The camera the observation's images are taken with, at its current pose."""
        return Camera.from_mujoco(
            self.model, self.data, self.camera_name, self.config.width, self.config.height
        )

    def _render(self, depth: bool) -> np.ndarray:
        """The camera's colour (or ``depth``) image, from one renderer: one GL context."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.config.height, self.config.width)
        r = self._renderer
        if depth:
            r.enable_depth_rendering()
        try:
            r.update_scene(self.data, camera=self.camera_name)
            return r.render()
        finally:
            r.disable_depth_rendering()

    def _rgb(self) -> np.ndarray:
        return self._render(depth=False).copy()

    def _depth(self) -> np.ndarray:
        return self._render(depth=True).astype(np.float32, copy=True)

    def _observation(self) -> dict[str, np.ndarray]:
        return {"rgb": self._rgb(), "depth": self._depth(), **self._proprio()}

    # -- for subclasses ----------------------------------------------------------------------

    @property
    def instruction(self) -> str:
        raise NotImplementedError

    def oracle(self) -> Oracle:
        raise NotImplementedError

    def _reset_scene(self, rng: np.random.Generator, options: Mapping[str, Any]) -> None:
        raise NotImplementedError

    def _apply(self, action: np.ndarray) -> dict[str, Any]:
        raise NotImplementedError

    def _proprio(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        """``info`` completed with the task's state (at least ``success``)."""
        raise NotImplementedError

    def _simulate(self, seconds: float) -> None:
        """Advance the physics by ``seconds``."""
        for _ in range(round(seconds / self.model.opt.timestep)):
            mujoco.mj_step(self.model, self.data)

    def _target_in_view(self, point: np.ndarray) -> bool:
        return bool(self.camera.in_view(np.asarray(point, float)[None, :])[0])


def clip_norm(vector: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    """``vector`` scaled down to length ``limit`` if longer; whether it was."""
    n = float(np.linalg.norm(vector))
    if n <= limit:
        return vector.copy(), False
    return vector * (limit / n), True


def spread_points(
    rng: np.random.Generator,
    low: np.ndarray,
    high: np.ndarray,
    radii: list[float],
    gap: float,
    tries: int = 2000,
) -> np.ndarray:
    """One random point per radius in the box [low, high] with no two discs closer than
    ``gap`` (rejection sampling; the worlds are sparse enough that it never runs out)."""
    placed: list[np.ndarray] = []
    for r in radii:
        for _ in range(tries):
            p = rng.uniform(np.asarray(low) + r, np.asarray(high) - r)
            if all(
                np.linalg.norm(p - q) >= r + rq + gap for q, rq in zip(placed, radii, strict=False)
            ):
                placed.append(p)
                break
        else:
            raise RuntimeError("could not lay out the scene; the workspace is too crowded")
    return np.array(placed)
