"""Stopping when the instances agree: one decision for all, after each iteration, in step."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from pivot_vlm import ConfigError, PivotConfig, PointJudge, SimVLM, run
from pivot_vlm.engine.agreement import Agreement

TARGET = (200.0, 90.0)


def sim(profile: str = "perfect") -> SimVLM:
    return SimVLM(PointJudge(*TARGET), profile)


def test_instances_that_agree_stop_together(photo: Path) -> None:
    cfg = PivotConfig(iterations=8, parallel=3, agree_stop=0.05)
    result = run(photo, "x", sim(), config=cfg)
    stops = {r.stop for r in result.instances}
    assert stops == {"agreed"}
    done = {r.iterations for r in result.instances}
    assert len(done) == 1 and done.pop() < 8  # all at the same iteration, before the last
    assert result.calls == 3 * result.instances[0].iterations
    assert np.hypot(*(np.array(result.pixel) - TARGET)) < 10
    assert [a["stop"] for a in result.trace.answer["instances"]] == ["agreed"] * 3
    # the same seed stops at the same iteration with the same answer
    again = run(photo, "x", sim(), config=cfg)
    assert again.calls == result.calls and np.allclose(again.action, result.action)


def test_no_agreement_runs_every_iteration(photo: Path) -> None:
    cfg = PivotConfig(iterations=3, parallel=3, agree_stop=1e-6)
    result = run(photo, "x", sim("oracle-noisy"), config=cfg)
    assert {r.stop for r in result.instances} == {"iterations"} and result.calls == 9


def test_one_instance_is_not_stopped_by_agreement(photo: Path) -> None:
    result = run(photo, "x", sim(), config=PivotConfig(iterations=4, parallel=1, agree_stop=0.5))
    assert result.instances[0].stop == "iterations" and result.calls == 4


def test_a_stopped_instance_counts_with_its_last_answer() -> None:
    async def go() -> tuple[bool, bool]:
        check = Agreement(2, 0.1, np.array([100.0, 100.0]))
        check.leave(1, np.array([50.0, 50.0]))  # stopped already (its own early stop)
        near = await check.report(0, 0, np.array([55.0, 50.0]))
        far = await check.report(0, 1, np.array([90.0, 50.0]))
        return near, far

    assert asyncio.run(go()) == (True, False)


def test_nobody_agrees_without_an_answer() -> None:
    async def go() -> bool:
        check = Agreement(2, 0.5, np.array([10.0]))
        waiting = asyncio.create_task(check.report(0, 0, np.array([5.0])))
        await asyncio.sleep(0)
        assert not waiting.done()  # waits for instance 1
        check.leave(1, None)  # it stopped without any answer
        return await waiting

    assert asyncio.run(go()) is False


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5])
def test_agree_stop_is_validated(bad: float) -> None:
    with pytest.raises(ConfigError, match="agree_stop"):
        PivotConfig(agree_stop=bad)
