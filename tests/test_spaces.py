"""Action spaces: bounds, sampling, clipping, marks; the protocol fits a custom space."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from pivot_vlm import (
    ActionSpace,
    Arrow2D,
    ConfigError,
    ImagePoint,
    PivotConfig,
    PointJudge,
    SimVLM,
    run,
)
from pivot_vlm.engine.optimizer import OptimizerConfig
from pivot_vlm.marks import Mark
from pivot_vlm.spaces import MarkCenters, distance


def test_image_point_covers_whole_image() -> None:
    space = ImagePoint(640, 480)
    pts = space.sample(np.random.default_rng(0), 5000)
    assert pts.shape == (5000, 2)
    assert pts.min(axis=0) == pytest.approx([0, 0], abs=2)
    assert pts.max(axis=0) == pytest.approx([640, 480], abs=2)
    assert np.allclose(space.clip(np.array([[-5, 500], [10, 10]])), [[0, 480], [10, 10]])
    (m,) = space.to_marks(np.array([[12.5, 30.0]]), [4], 9.0)
    assert m == Mark(4, (12.5, 30.0), 9.0)


def test_arrow_offsets_respect_image_and_length() -> None:
    space = Arrow2D.from_image(640, 480, "bottom", max_length=200)
    assert space.origin == (320, 480)
    offs = space.sample(np.random.default_rng(1), 2000)
    assert np.all(np.linalg.norm(offs, axis=1) <= 200 + 1e-9)
    ends = offs + space.origin
    assert np.all((ends >= 0) & (ends <= [640, 480]))
    assert offs[:, 1].max() <= 0  # from the bottom edge, arrows point up into the image
    clipped = space.clip(np.array([[0.0, -1000.0], [500.0, 0.0]]))
    assert np.allclose(np.linalg.norm(clipped, axis=1), 200)
    (m,) = space.to_marks(np.array([[10.0, -100.0]]), [2], 8.0)
    assert m.origin == (320, 480) and m.center == (330, 380)


def test_arrow_origin_errors() -> None:
    with pytest.raises(ConfigError, match="outside"):
        Arrow2D.from_image(100, 100, (150.0, 10.0))
    with pytest.raises(ConfigError, match="origin"):
        Arrow2D.from_image(100, 100, "top")
    with pytest.raises(ConfigError, match="max_length"):
        Arrow2D.from_image(100, 100, "center", max_length=0)


def test_distance_broadcasts() -> None:
    assert distance(np.array([[0, 0], [3, 4]]), np.array([0, 0])).tolist() == [0, 5]
    assert ImagePoint(9, 9).distance(np.array([3.0, 4.0]), np.zeros(2)) == 5
    space = Arrow2D.from_image(100, 100, "center")
    assert space.distance(np.array([[6.0, 8.0]]), np.array([[0.0, 0.0]])).tolist() == [10]


@dataclass(frozen=True)
class PolarReach:
    """A space defined outside the package: an angle and a reach from a robot's base pixel,
    drawn as arrows — the shape of the embodied spaces (navigation, 3-D deltas) to come."""

    base: tuple[float, float]
    reach: float

    @property
    def low(self) -> np.ndarray:
        return np.array([-np.pi, 0.0])

    @property
    def high(self) -> np.ndarray:
        return np.array([0.0, self.reach])

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(self.low, self.high, size=(n, 2))

    def clip(self, actions: np.ndarray) -> np.ndarray:
        return np.clip(np.atleast_2d(actions), self.low, self.high)

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Between the arrows' end points: angle and reach alone are not comparable."""
        (pa,), (pb,) = (self.to_marks(np.atleast_2d(x), [0], 1.0) for x in (a, b))
        return np.float64(np.hypot(pa.center[0] - pb.center[0], pa.center[1] - pb.center[1]))

    def to_marks(self, actions: np.ndarray, labels: Sequence[int], radius: float) -> list[Mark]:
        bx, by = self.base
        out = []
        for lab, (theta, r) in zip(labels, np.atleast_2d(actions), strict=True):
            end = (bx + r * np.cos(theta), by + r * np.sin(theta))
            depth = r / self.reach  # a depth cue: farther ones drawn smaller and bluer
            out.append(
                Mark(
                    int(lab),
                    end,
                    radius * (1.2 - 0.4 * depth),
                    self.base,
                    (int(255 * (1 - depth)), 0, int(255 * depth)),
                    depth,
                )
            )
        return out


def test_custom_space_runs_end_to_end() -> None:
    space = PolarReach(base=(160.0, 230.0), reach=200.0)
    assert isinstance(space, ActionSpace)
    assert space.distance(np.array([-np.pi / 2, 100.0]), np.array([-np.pi / 2, 40.0])) == (
        pytest.approx(60.0)
    )
    target = (250.0, 100.0)
    result = run(
        np.full((240, 320, 3), 128, np.uint8),
        "Reach the target.",
        SimVLM(PointJudge(*target), "perfect"),
        space,
        # angle and reach differ in units, so each dimension gets its own spread
        PivotConfig(
            iterations=4, parallel=1, seed=3, optimizer=OptimizerConfig(covariance="diagonal")
        ),
    )
    assert result.action.shape == (2,)
    assert result.pixel == space.to_marks(result.action[None], [0], 10.0)[0].center
    assert np.hypot(result.pixel[0] - target[0], result.pixel[1] - target[1]) < 20
    marks = result.trace.iterations[0].marks
    assert all(m.origin == (160.0, 230.0) and m.color is not None for m in marks)


@pytest.mark.parametrize(
    "space", [ImagePoint(160, 120), Arrow2D(160, 120, origin=(30, 100), max_length=90)]
)
def test_mark_centers_are_exactly_where_to_marks_draws(space: ActionSpace) -> None:
    assert isinstance(space, MarkCenters)
    actions = space.sample(np.random.default_rng(0), 50)
    marks = space.to_marks(actions, range(50), 7.0)
    assert space.mark_centers(actions).tolist() == [list(m.center) for m in marks]


@dataclass(frozen=True)
class Undeclared:
    """A space with no ``mark_centers``: the optimiser reads its marks' centres instead."""

    inner: ActionSpace

    low = property(lambda self: self.inner.low)
    high = property(lambda self: self.inner.high)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return self.inner.sample(rng, n)

    def clip(self, actions: np.ndarray) -> np.ndarray:
        return self.inner.clip(actions)

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.inner.distance(a, b)

    def to_marks(self, actions: np.ndarray, labels: Sequence[int], radius: float) -> list[Mark]:
        return self.inner.to_marks(actions, labels, radius)


@pytest.mark.parametrize("space", [ImagePoint(160, 120), Arrow2D.from_image(160, 120, "center")])
@pytest.mark.parametrize("radius", [10.0, 25.0])  # 25: the first round cannot place them all
def test_the_optimiser_proposes_the_same_candidates_with_or_without_mark_centers(
    space: ActionSpace, radius: float
) -> None:
    from pivot_vlm.engine.optimizer import PivotOptimizer

    config = OptimizerConfig(init_samples=25)
    proposed = []
    for s in (space, Undeclared(space)):
        opt = PivotOptimizer(
            s, image_size=(160, 120), radius=radius, config=config, rng=np.random.default_rng(4)
        )
        rounds = []
        for _ in range(4):  # 25 candidates first, then refits
            cand = opt.ask()
            rounds.append((cand.actions.tolist(), cand.labels, cand.marks, cand.shortfall))
            opt.tell(cand.labels[2:5])
        proposed.append(rounds)
    assert not isinstance(Undeclared(space), MarkCenters)
    assert proposed[0] == proposed[1]
    if radius == 25.0:
        assert proposed[0][0][3] > 0  # a shortfall: the search ran out of room, both ways


@pytest.mark.parametrize("space", [ImagePoint(160, 120), Undeclared(ImagePoint(160, 120))])
def test_no_room_for_a_mark_is_the_same_error_with_or_without_mark_centers(
    space: ActionSpace,
) -> None:
    from pivot_vlm.engine.optimizer import PivotOptimizer

    opt = PivotOptimizer(space, image_size=(160, 120), radius=90.0, rng=np.random.default_rng(0))
    with pytest.raises(ConfigError, match="no mark of radius 90.0 px fits inside the 160x120"):
        opt.ask()
