"""Ask/tell state of one PIVOT instance: the sampling distribution, candidates, and refit.

``ask()`` returns labelled candidates and where they are drawn; ``tell(ranked_labels)`` takes
the VLM's selection (best first) and refits. The optimiser never talks to a VLM and never
draws, so the runner can drive many instances at once and tests can drive one by hand.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from pivot_vlm.engine.distributions import (
    COVARIANCE_TYPES,
    CovarianceType,
    Gaussian,
    fit_gaussian,
    rank_weights,
)
from pivot_vlm.errors import ConfigError
from pivot_vlm.marks import Mark
from pivot_vlm.spaces.base import ActionSpace, MarkCenters, extent
from pivot_vlm.validation import check_float, check_int

# the first iteration's count in PivotConfig's default optimizer (docs/benchmarks.md, issue 13)
DEFAULT_INIT_SAMPLES = 25
# init_samples="area": the first iteration's marks cover this fraction of the image (25 marks
# of the default radius cover 2.5 % of issue 13's 960x640 scenes)
AREA_COVERAGE = 0.025


@dataclass(frozen=True)
class OptimizerConfig:
    """How one instance samples and refits.

    ``samples`` candidates per iteration (``init_samples`` on the first, which covers the whole
    space; None: ``samples``, as the paper; ``PivotConfig``'s default is 25; ``"area"``: as many
    as cover :data:`AREA_COVERAGE` of the image with marks of the run's radius, at least
    ``samples`` and at most 99, so a smaller radius or a longer image gets more); ``min_std`` is the
    spread floor as a fraction of each dimension's extent; ``shrink`` scales the spread when the
    VLM picks a single candidate; ``gap`` is the least empty space between two circles, in
    radii; ``max_tries`` bounds the rounds of re-sampling (each widens the spread by ``widen``)
    spent looking for marks that neither overlap nor leave the image. ``spread`` scales every
    refit's standard deviation (1: the fit as it is; below 1 contracts faster, above 1 explores
    more), before the floor applies.
    """

    samples: int = 10
    init_samples: int | Literal["area"] | None = None
    covariance: CovarianceType = "isotropic"
    min_std: float = 0.01
    shrink: float = 0.5
    gap: float = 0.25
    max_tries: int = 12
    widen: float = 1.25
    spread: float = 1.0

    def __post_init__(self) -> None:
        check_int("samples", self.samples, 1, 99)
        if self.init_samples is not None and self.init_samples != "area":
            if isinstance(self.init_samples, str):
                raise ConfigError(
                    f"init_samples must be an integer or 'area', got {self.init_samples!r}"
                )
            check_int("init_samples", self.init_samples, 1, 99)
        if self.covariance not in COVARIANCE_TYPES:
            raise ConfigError(
                f"covariance must be one of {COVARIANCE_TYPES}, got {self.covariance!r}"
            )
        check_float("min_std", self.min_std, 0.0, 1.0)
        check_float("shrink", self.shrink, 0.0, 1.0, low_open=True)
        check_float("gap", self.gap, 0.0, 10.0)
        check_int("max_tries", self.max_tries, 1, 1000)
        check_float("widen", self.widen, 1.0, 10.0)
        check_float("spread", self.spread, 0.0, 10.0, low_open=True)

    def samples_at(
        self, iteration: int, image_size: tuple[int, int] = (0, 0), radius: float = 1.0
    ) -> int:
        """Candidates on ``iteration``; ``init_samples="area"`` reads the image's size and
        the marks' radius (pixels)."""
        if iteration != 0 or self.init_samples is None:
            return self.samples
        if self.init_samples == "area":
            w, h = image_size
            count = round(AREA_COVERAGE * w * h / (np.pi * max(radius, 1e-9) ** 2))
            return int(np.clip(count, self.samples, 99))
        return self.init_samples

    @property
    def fewest(self) -> int:
        """The fewest candidates any iteration asks for."""
        first = self.init_samples
        return self.samples if first is None or first == "area" else min(self.samples, first)

    @property
    def most(self) -> int:
        """The most candidates any iteration may ask for."""
        first = self.init_samples
        return 99 if first == "area" else max(self.samples, first or 0)


@dataclass(frozen=True, eq=False)
class Candidates:
    """What ``ask`` proposes: actions (n, d), their labels and their marks, in label order.

    ``shortfall`` counts the candidates that could not be placed without crowding.
    """

    iteration: int
    actions: np.ndarray
    labels: tuple[int, ...]
    marks: tuple[Mark, ...]
    shortfall: int = 0

    def action_of(self, label: int) -> np.ndarray:
        return self.actions[self.labels.index(label)]


@dataclass(frozen=True, eq=False)
class Step:
    """What ``tell`` did: the valid labels it used (best first) and the distribution after.

    ``kept`` is True when the selection held no valid label and the distribution was kept.
    """

    iteration: int
    selected: tuple[int, ...]
    selected_actions: np.ndarray
    distribution: Gaussian | None
    kept: bool


class PivotOptimizer:
    """Cross-entropy-style search over ``space`` driven by ranked selections."""

    def __init__(
        self,
        space: ActionSpace,
        *,
        image_size: tuple[int, int],
        radius: float,
        config: OptimizerConfig | None = None,
        rng: np.random.Generator,
        initial: Gaussian | None = None,
    ) -> None:
        self.space = space
        self.image_size = image_size
        self.radius = float(radius)
        self.config = config or OptimizerConfig()
        self.rng = rng
        # None: uniform over the whole space; ``initial`` starts from a guess instead
        self.distribution: Gaussian | None = initial
        self.best: np.ndarray | None = None
        # per call with a valid selection: (its rank-weighted mean, the variance per dimension
        # of the distribution its candidates were drawn from); read by engine.answers
        self.votes: list[tuple[np.ndarray, float]] = []
        self.iteration = 0
        self._pending: Candidates | None = None
        self._extent = extent(space)

    @property
    def spread(self) -> float:
        """Largest standard deviation as a fraction of its dimension's extent (1 before a fit)."""
        if self.distribution is None:
            return 1.0
        return float(np.max(self.distribution.std / np.maximum(self._extent, 1e-12)))

    def ask(
        self,
        bounds: tuple[float, float, float, float] | None = None,
        radius: float | None = None,
    ) -> Candidates:
        """Sample this iteration's candidates; call ``tell`` before asking again.

        ``bounds`` (x0, y0, x1, y1 pixels; default: the whole image) is where the marks must
        lie and ``radius`` their radius (default: the optimizer's): a zoomed query shows
        only a crop, with smaller marks in pixels of the image as given.
        """
        if self._pending is not None:
            raise RuntimeError("ask() called twice without tell()")
        n = self.config.samples_at(self.iteration, self.image_size, self.radius)
        w, h = self.image_size
        box = (0.0, 0.0, float(w), float(h)) if bounds is None else bounds
        actions, marks = self._sample_spaced(n, box, self.radius if radius is None else radius)
        labels = tuple(range(1, len(marks) + 1))
        self._pending = Candidates(self.iteration, actions, labels, tuple(marks), n - len(marks))
        return self._pending

    def tell(self, ranked_labels: Sequence[int]) -> Step:
        """Refit to the labels the VLM chose, best first; invalid labels are ignored."""
        cand = self._pending
        if cand is None:
            raise RuntimeError("tell() called without a pending ask()")
        self._pending = None
        self.iteration += 1
        seen: list[int] = []
        for lab in ranked_labels:
            if lab in cand.labels and lab not in seen:
                seen.append(lab)
        if not seen:
            return Step(
                cand.iteration, (), np.empty((0, cand.actions.shape[1])), self.distribution, True
            )
        chosen = np.stack([cand.action_of(lab) for lab in seen])
        self.best = chosen[0].copy()
        self.votes.append((rank_weights(len(chosen)) @ chosen, self._sampling_variance()))
        self.distribution = fit_gaussian(
            chosen,
            kind=self.config.covariance,
            min_std=self.config.min_std * self._extent,
            low=np.asarray(self.space.low, float),
            high=np.asarray(self.space.high, float),
            prior=self.distribution,
            shrink=self.config.shrink,
            scale=self.config.spread,
        )
        return Step(cand.iteration, tuple(seen), chosen, self.distribution, False)

    def _sampling_variance(self) -> float:
        """Mean variance per dimension of where this call's candidates came from (uniform
        over the space before the first fit)."""
        if self.distribution is None:
            return float(np.mean(self._extent**2) / 12.0)
        return float(np.mean(np.diag(self.distribution.cov)))

    def _draw(self, n: int, widen: float) -> np.ndarray:
        if self.distribution is None or widen == np.inf:
            return self.space.sample(self.rng, n)
        return self.space.clip(self.distribution.sample(self.rng, n, widen))

    def _sample_spaced(
        self, n: int, box: tuple[float, float, float, float], radius: float
    ) -> tuple[np.ndarray, list[Mark]]:
        """Draw until ``n`` marks fit in ``box`` without overlapping, widening as needed.

        Each round's draws are taken in order: a draw is kept when its mark lies inside
        ``box`` and clears every mark kept so far (by ``gap`` radii of the larger of the two).
        The distances of one round are computed at once, as a matrix, and the greedy pass over
        it keeps exactly the draws that testing them one by one would keep. The marks come
        labelled 1, 2, … in the order kept; a space with :class:`MarkCenters` has marks made
        only for the draws kept."""
        x0, y0, x1, y1 = box
        gap = self.config.gap
        kept_actions: list[np.ndarray] = []
        kept_marks: list[Mark] = []
        centers = np.empty((0, 2))
        radii = np.empty(0)
        widen = 1.0
        placed = isinstance(self.space, MarkCenters)
        for _ in range(self.config.max_tries):
            draws = self._draw(4 * n, widen)
            if placed:
                xy = self.space.mark_centers(draws)
                xs, ys, rs = xy[:, 0], xy[:, 1], np.full(len(draws), float(radius))
            else:
                marks = self.space.to_marks(draws, range(len(draws)), radius)
                xs = np.array([float(m.center[0]) for m in marks])
                ys = np.array([float(m.center[1]) for m in marks])
                rs = np.array([float(m.radius) for m in marks])
            ok = (x0 + rs <= xs) & (xs <= x1 - rs) & (y0 + rs <= ys) & (ys <= y1 - rs)
            if len(centers):  # clear of the marks kept in earlier rounds
                ok &= ~_crowded(centers, radii, xs, ys, rs, gap).any(axis=1)
            # only the draws still in the running meet each other: crowded[b, a] says that
            # the b-th of them, tested after the a-th was kept, would be too close to it
            free = np.flatnonzero(ok)
            fx, fy, fr = xs[free], ys[free], rs[free]
            crowded = _crowded(np.stack([fx, fy], axis=1), fr, fx, fy, fr, gap)
            live = np.ones(len(free), dtype=bool)
            kept: list[int] = []  # this round's, in order
            for a, i in enumerate(free.tolist()):
                if not live[a]:
                    continue  # too close to a draw kept earlier in this round
                kept.append(i)
                kept_actions.append(draws[i])
                if not placed:
                    kept_marks.append(replace(marks[i], label=len(kept_actions)))
                if len(kept_actions) == n:
                    return self._kept(kept_actions, kept_marks, radius)
                live &= ~crowded[:, a]
            if kept:
                centers = np.vstack([centers, np.stack([xs[kept], ys[kept]], axis=1)])
                radii = np.append(radii, rs[kept])
            widen *= self.config.widen
            if not kept_actions and widen > self.config.widen ** (self.config.max_tries // 2):
                widen = np.inf  # the fitted spread finds no room at all: sample uniformly
        if not kept_actions:
            w, h = self.image_size
            raise ConfigError(
                f"no mark of radius {radius:.1f} px fits inside the {w}x{h} image; "
                "use a smaller radius or a larger image"
            )
        return self._kept(kept_actions, kept_marks, radius)

    def _kept(
        self, actions: list[np.ndarray], marks: list[Mark], radius: float
    ) -> tuple[np.ndarray, list[Mark]]:
        """The kept draws as one array, with their marks (made now for a space with
        :class:`MarkCenters`)."""
        stacked = np.stack(actions)
        if marks:
            return stacked, marks
        return stacked, self.space.to_marks(stacked, range(1, len(actions) + 1), radius)


def _crowded(
    centers: np.ndarray,
    radii: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    rs: np.ndarray,
    gap: float,
) -> np.ndarray:
    """``[j, i]``: a mark at ``(xs[j], ys[j])`` of radius ``rs[j]`` is closer to the mark at
    ``centers[i]`` of radius ``radii[i]`` than their radii plus ``gap`` times the larger."""
    d = np.hypot(centers[None, :, 0] - xs[:, None], centers[None, :, 1] - ys[:, None])
    return d < radii[None, :] + rs[:, None] + gap * np.maximum(radii[None, :], rs[:, None])
