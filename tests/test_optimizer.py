"""Ask/tell: the first iteration covers the space, marks never crowd, refits follow the VLM."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pivot_vlm import Arrow2D, ConfigError, ImagePoint, OptimizerConfig
from pivot_vlm.engine.optimizer import PivotOptimizer


def make(
    w: int = 640, h: int = 480, radius: float = 10.0, seed: int = 0, **cfg: object
) -> PivotOptimizer:
    return PivotOptimizer(
        ImagePoint(w, h),
        image_size=(w, h),
        radius=radius,
        config=OptimizerConfig(**cfg),
        rng=np.random.default_rng(seed),  # type: ignore[arg-type]
    )


def assert_spaced(opt: PivotOptimizer, cand) -> None:  # type: ignore[no-untyped-def]
    w, h = opt.image_size
    c = np.array([m.center for m in cand.marks])
    r = np.array([m.radius for m in cand.marks])
    assert np.all(c[:, 0] - r >= 0) and np.all(c[:, 0] + r <= w)
    assert np.all(c[:, 1] - r >= 0) and np.all(c[:, 1] + r <= h)
    d = np.hypot(*(c[:, None, :] - c[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert np.all(d >= r[:, None] + r[None, :])


def test_first_iteration_covers_the_whole_image() -> None:
    centers = []
    for seed in range(40):
        opt = make(seed=seed)
        centers.append(opt.ask().actions)
    pts = np.concatenate(centers)
    # every quadrant of the image gets candidates, not a fixed window around the centre
    for qx in (0, 1):
        for qy in (0, 1):
            inside = (pts[:, 0] // 320 == qx) & (pts[:, 1] // 240 == qy)
            assert inside.sum() > 50


def test_tell_refits_around_the_choice() -> None:
    opt = make()
    cand = opt.ask()
    best = cand.labels[4]
    step = opt.tell([best, cand.labels[0]])
    assert step.selected == (best, cand.labels[0]) and not step.kept
    assert np.allclose(opt.best, cand.action_of(best))
    assert step.distribution is not None and opt.spread < 1.0


def test_invalid_answer_keeps_the_distribution() -> None:
    opt = make()
    opt.ask()
    opt.tell([3])
    before = opt.distribution
    opt.ask()
    step = opt.tell([99, -1])
    assert step.kept and step.selected == () and opt.distribution is before
    assert opt.iteration == 2


def test_ask_tell_alternate() -> None:
    opt = make()
    opt.ask()
    with pytest.raises(RuntimeError):
        opt.ask()
    opt.tell([])
    with pytest.raises(RuntimeError):
        opt.tell([1])


def test_init_samples_and_seeding() -> None:
    a, b = make(init_samples=20, seed=4), make(init_samples=20, seed=4)
    ca, cb = a.ask(), b.ask()
    assert len(ca.labels) == 20 and np.array_equal(ca.actions, cb.actions)
    a.tell([1])
    b.tell([1])
    assert len(a.ask().labels) == 10


def test_crowding_widens_instead_of_overlapping() -> None:
    opt = make(radius=12.0)
    opt.ask()
    opt.tell([1])
    for _ in range(4):  # collapse the distribution onto one point
        c = opt.ask()
        assert_spaced(opt, c)
        opt.tell([c.labels[0]])
    assert len(c.labels) == 10 and c.shortfall == 0


def test_shortfall_is_bounded_and_reported() -> None:
    # 30 circles of radius 20 cannot fit in a 100×100 image: fewer come back, quickly
    opt = make(100, 100, radius=20.0, samples=30, max_tries=5)
    c = opt.ask()
    assert 1 <= len(c.labels) < 30 and c.shortfall == 30 - len(c.labels)
    assert_spaced(opt, c)
    with pytest.raises(ConfigError, match="fits inside"):
        make(30, 30, radius=20.0).ask()


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ConfigError, match="samples"):
        OptimizerConfig(samples=0)
    with pytest.raises(ConfigError, match="covariance"):
        OptimizerConfig(covariance="spherical")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="shrink"):
        OptimizerConfig(shrink=0.0)


@settings(max_examples=60, deadline=None)
@given(
    w=st.integers(120, 1600),
    h=st.integers(120, 1200),
    seed=st.integers(0, 10**6),
    n=st.integers(1, 16),
    picks=st.lists(st.integers(1, 16), max_size=5),
    arrow=st.booleans(),
)
def test_sampling_properties(
    w: int, h: int, seed: int, n: int, picks: list[int], arrow: bool
) -> None:
    space = Arrow2D.from_image(w, h, "bottom") if arrow else ImagePoint(w, h)
    opt = PivotOptimizer(
        space,
        image_size=(w, h),
        radius=8.0,
        config=OptimizerConfig(samples=n),
        rng=np.random.default_rng(seed),
    )
    for _ in range(3):
        c = opt.ask()
        assert 1 <= len(c.labels) <= n and c.labels == tuple(range(1, len(c.labels) + 1))
        assert_spaced(opt, c)
        assert np.all(c.actions >= space.low - 1e-9) and np.all(c.actions <= space.high + 1e-9)
        step = opt.tell(picks)
        assert set(step.selected) <= set(c.labels)
        if step.distribution is not None:
            assert np.all(step.distribution.mean >= space.low - 1e-9)
            assert np.all(step.distribution.mean <= space.high + 1e-9)


def test_init_samples_area_scales_with_image_and_radius() -> None:
    cfg = OptimizerConfig(init_samples="area")
    # 25 marks of the default radius (0.022 of the shorter side) cover 2.5 % of 960x640
    assert cfg.samples_at(0, (960, 640), 0.022 * 640) == 25
    assert cfg.samples_at(0, (960, 640), 8.0) == 76  # a smaller radius: more marks
    assert cfg.samples_at(0, (1280, 480), 0.022 * 480) == 44  # a longer image: more
    assert cfg.samples_at(0, (960, 640), 40.0) == 10  # never fewer than later iterations
    assert cfg.samples_at(0, (4000, 4000), 2.0) == 99  # nor more than labels allow
    assert cfg.samples_at(1, (960, 640), 8.0) == 10
    opt = make(960, 640, radius=8.0, init_samples="area")
    assert len(opt.ask().labels) == 76
    with pytest.raises(ConfigError, match="init_samples must be an integer or 'area'"):
        OptimizerConfig(init_samples="lots")  # type: ignore[arg-type]


def _one_by_one(opt: PivotOptimizer, n: int, radius: float) -> tuple[np.ndarray, list]:
    """The spacing rule tested draw by draw (what ``_sample_spaced`` did before its distances
    were computed a round at a time): the reference its samples must match exactly."""
    w, h = opt.image_size
    kept_a: list[np.ndarray] = []
    kept_m: list = []
    centers, radii, widen = np.empty((0, 2)), np.empty(0), 1.0
    for _ in range(opt.config.max_tries):
        draws = opt._draw(4 * n, widen)
        marks = opt.space.to_marks(draws, range(len(draws)), radius)
        for action, mark in zip(draws, marks, strict=True):
            (x, y), r = mark.center, mark.radius
            if not (r <= x <= w - r and r <= y <= h - r):
                continue
            if len(centers):
                d = np.hypot(centers[:, 0] - x, centers[:, 1] - y)
                if np.any(d < radii + r + opt.config.gap * np.maximum(radii, r)):
                    continue
            kept_a.append(action)
            kept_m.append(mark)
            centers, radii = np.vstack([centers, (x, y)]), np.append(radii, r)
            if len(kept_m) == n:
                return np.stack(kept_a), kept_m
        widen *= opt.config.widen
        if not kept_m and widen > opt.config.widen ** (opt.config.max_tries // 2):
            widen = np.inf
    return np.stack(kept_a), kept_m


@pytest.mark.parametrize(
    ("size", "samples", "fitted"),
    [
        ((640, 480), 10, False),
        ((160, 120), 25, False),
        ((160, 120), 10, True),
        ((300, 40), 12, True),
    ],
)
def test_spaced_samples_are_exactly_the_one_by_one_rule(
    size: tuple[int, int], samples: int, fitted: bool
) -> None:
    """Same seed, same candidates and the same random state after: runs stay reproducible."""
    from pivot_vlm.engine.distributions import Gaussian

    for seed in range(25):
        got = []
        for way in ("matrix", "reference"):
            opt = make(*size, seed=seed, samples=samples)
            if fitted:  # a narrow fit: crowded rounds, widening
                opt.distribution = Gaussian(
                    np.array([size[0] * 0.4, size[1] * 0.5]), np.diag([9.0, 9.0]), "isotropic"
                )
            box = (0.0, 0.0, float(size[0]), float(size[1]))
            if way == "matrix":
                actions, marks = opt._sample_spaced(samples, box, 10.0)
            else:
                actions, marks = _one_by_one(opt, samples, 10.0)
            got.append((actions.tobytes(), [m.center for m in marks], opt.rng.random()))
        assert got[0] == got[1], seed
