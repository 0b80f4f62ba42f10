"""The web demo (pivot_vlm.web): its logic in-process, without a browser or Gradio (the truth
set by clicking, the plan built from the form, the images and text it shows, a run followed
to its galleries and answer), then the page itself in a real browser against a real server:
log in, upload, set the truth, run, see the iterations and the answer, and request nothing
outside the server."""

from __future__ import annotations

import importlib.util
import re
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from PIL import Image
from pydantic import ValidationError

from fakes import browser
from pivot_vlm.errors import ConfigError
from pivot_vlm.server.app import ServeSettings, create_app
from pivot_vlm.server.errors import APIError
from pivot_vlm.spaces import Arrow2D, ImagePoint
from pivot_vlm.vlm.simulated import PROFILES
from pivot_vlm.web import views
from pivot_vlm.web.demo import ANSWER, ANSWER_IMAGE, FILES, GALLERY, RUN_ID, STATUS, follow, login
from pivot_vlm.web.follow import Follower
from pivot_vlm.web.plans import Form, Source, example, make_plan, vlm_choices

ROOT = Path(__file__).resolve().parents[1]
GREEN = np.array(views.CHOSEN)
YELLOW = np.array((255, 215, 0))


def _source(w: int = 320, h: int = 240) -> Source:
    rng = np.random.default_rng(0)
    return Source.from_image(Image.fromarray(rng.integers(60, 200, (h, w, 3), np.uint8)), "x.png")


def _near(img: Image.Image, xy: tuple[float, float], colour: np.ndarray, r: int = 3) -> bool:
    a = np.asarray(img.convert("RGB")).astype(int)
    x, y = int(xy[0]), int(xy[1])
    patch = a[max(0, y - r) : y + r + 1, max(0, x - r) : x + r + 1]
    return bool((np.abs(patch - colour).sum(-1) < 40).any())


# -- the truth, set by clicking -------------------------------------------------------------


def test_a_click_sets_a_point_a_second_a_box_a_third_starts_again() -> None:
    size = (320, 240)
    truth = views.click(None, (200, 50), size)
    assert truth == {"point": [200.0, 50.0]}
    truth = views.click(truth, (100, 150), size)
    assert truth == {"box": [100.0, 50.0, 200.0, 150.0]}  # corners in either order
    assert views.click(truth, (10, 20), size) == {"point": [10.0, 20.0]}
    # a second click on (almost) the same pixel moves the point; a click off the image clamps
    assert views.click({"point": [10, 20]}, (11, 20), size) == {"point": [11.0, 20.0]}
    assert views.click(None, (400, -5), size) == {"point": [320.0, 0.0]}


def test_the_truth_is_stated_and_drawn() -> None:
    assert "Click on the image" in views.truth_text(None)
    assert "(100, 50) – (200, 150)" in views.truth_text({"box": [100, 50, 200, 150]})
    src = _source()
    drawn = views.with_truth(src.image, {"box": [100, 50, 200, 150]})
    assert _near(drawn, (100, 100), YELLOW) and not _near(src.image, (100, 100), YELLOW)


# -- the plan built from the form -----------------------------------------------------------

SETTINGS = ServeSettings(data=Path("unused"))


def test_the_form_becomes_the_apis_plan() -> None:
    form = Form("Go to the door.", "sim:weak", "arrow", "bottom", 4.0, 2.0, 6.0, 7.0)
    ready = make_plan(form, _source(), {"box": [10, 20, 60, 90]}, SETTINGS)
    cfg = ready.config
    assert (cfg.iterations, cfg.parallel, cfg.optimizer.samples, cfg.top_k, cfg.seed) == (
        4, 2, 6, 3, 7,
    )  # fmt: skip
    assert isinstance(ready.space, Arrow2D) and ready.space.origin == (160.0, 240.0)
    assert ready.vlm == "sim:weak" and ready.truth == {"box": [10, 20, 60, 90]}
    assert ready.request["config"]["iterations"] == 4  # what request.json records
    point = make_plan(Form("Find it.", "sim", "point", "bottom"), _source(), {"point": [5, 6]},
                      SETTINGS)  # fmt: skip
    assert isinstance(point.space, ImagePoint) and point.truth == {"point": [5.0, 6.0]}


@pytest.mark.parametrize(
    ("form", "source", "truth", "says"),
    [
        (Form("Find it.", "sim:default"), None, {"point": [1, 1]}, "Upload an image"),
        (Form("  ", "sim:default"), "src", {"point": [1, 1]}, "Type an instruction"),
        (Form("Find it.", "sim:default"), "src", None, "click on the image to set one"),
        (Form("Find it.", "openai:gpt-4o"), "src", None, "is not allowed here"),
        (Form("Find it.", None), "src", {"point": [1, 1]}, "Choose a VLM"),
        (Form("Find it.", "sim", iterations=11), "src", None, "Iterations must be from 1 to 10"),
        (Form("Find it.", "sim", seed=-1), "src", {"point": [1, 1]}, "Seed must be an integer"),
    ],
)
def test_a_bad_form_is_one_sentence(form: Form, source: Any, truth: Any, says: str) -> None:
    with pytest.raises((APIError, ValidationError)) as caught:
        make_plan(form, _source() if source else None, truth, SETTINGS)
    text = views.sentence(caught.value)
    assert says in text
    assert "\n" not in text and text[0].isupper() and text.endswith(".")


def test_every_error_is_one_sentence_never_a_traceback() -> None:
    assert views.sentence(ConfigError("top_k must be at most 3")) == "Top_k must be at most 3."
    try:
        {}["x"]
    except KeyError as exc:
        text = views.sentence(exc)
    assert text == "Something went wrong on the server (KeyError); its log says more."
    long = views.sentence(ConfigError("a\nb " * 500))
    assert "\n" not in long and len(long) <= 400


def test_the_page_offers_the_allowed_vlms() -> None:
    choices, open_ = vlm_choices(SETTINGS)
    assert choices[0] == "sim:default" and not open_
    assert set(choices) == {f"sim:{name}" for name in PROFILES} >= {"sim:perfect", "sim:weak"}
    lab = ServeSettings(vlm="openai:gpt-4o", allow_vlm=("openai:*", "sim:perfect"))
    choices, open_ = vlm_choices(lab)
    assert choices == ["openai:gpt-4o", "sim:perfect"] and open_  # other openai: specs typed


def test_an_example_brings_its_image_instruction_space_and_truth() -> None:
    ex = example("tabletop")
    assert ex.source.image.size == (960, 640) and ex.space == "arrow" and ex.origin == "bottom"
    assert ex.truth == {"box": [560.0, 300.0, 680.0, 420.0]} and "blue block" in ex.instruction
    ready = make_plan(Form(ex.instruction, "sim:tabletop", ex.space, ex.origin), ex.source,
                      ex.truth, SETTINGS)  # fmt: skip
    assert ready.image.size == (960, 640)


# -- what the page shows --------------------------------------------------------------------


def test_the_chosen_labels_are_ringed() -> None:
    img = Image.new("RGB", (200, 100), (128, 128, 128))
    marks = [{"label": 1, "center": [40, 50], "radius": 10}, {"label": 2, "center": [80, 25],
             "radius": 10}]  # fmt: skip
    ringed = views.mark_chosen(img, marks, [2], scale=2.0)  # the sent image is twice the size
    assert _near(ringed, (160, 50 - 24), GREEN) and not _near(ringed, (80, 100 - 24), GREEN)
    assert views.caption({"iteration": 1, "selected": [2, 5]}) == "iteration 2: chose 2, 5"
    assert "failed" in views.caption({"iteration": 0, "error": "timeout"})


def test_the_answer_is_drawn_with_the_truth() -> None:
    src = _source()
    truth = {"box": [100.0, 50.0, 200.0, 150.0]}
    drawn = views.answer_image(src.image, ImagePoint(320, 240), [150, 100], truth)
    assert _near(drawn, (150, 100), GREEN, r=1) and _near(drawn, (100, 100), YELLOW)
    arrow = views.answer_image(src.image, Arrow2D.from_image(320, 240, "bottom"), [0, -100], None)
    assert _near(arrow, (160, 140), GREEN, r=1)  # the head of an arrow from the bottom centre


def test_the_answer_text_says_hit_or_miss_distance_calls_cost_and_links() -> None:
    summary = {
        "id": "r1", "status": "done", "vlm": "sim:default", "calls": 9, "wall_s": 0.5,
        "answer": {"pixel": [150.25, 99.5], "action": [150.25, 99.5]},
        "usage": {"cost_usd": 0.0}, "hit": True, "error_px": 12.34, "error_w": 0.0386,
    }  # fmt: skip
    text = views.answer_text(summary, simulated=True, links=True)
    assert "pixel (150.2, 99.5)" in text and "**HIT** · 12.3 px" in text and "0.039" in text
    assert "9 calls · $0.0000" in text and "SIMULATED" in text
    assert "[report](/v1/runs/r1/report)" in text and "[trace](/v1/runs/r1/trace)" in text
    locked = views.answer_text(summary | {"hit": False}, simulated=False, links=False)
    assert (
        "**MISS**" in locked and "SIMULATED" not in locked and "/v1/runs/r1/report)" not in locked
    )
    failed = views.answer_text({"id": "r2", "status": "failed", "error": "no usable selection",
                                "calls": 3, "vlm": "x"}, simulated=False, links=True)  # fmt: skip
    assert "Run failed" in failed and "No usable selection." in failed


def test_the_login_takes_the_token_as_password() -> None:
    assert login(None) is None
    check = login("s3cret")
    assert check is not None and check("anyone", "s3cret") and not check("anyone", "s3cre")


# -- a run followed in-process --------------------------------------------------------------


def test_a_run_fills_each_instances_gallery_then_shows_the_answer(tmp_path: Path) -> None:
    from starlette.testclient import TestClient

    settings = ServeSettings(data=tmp_path / "serve", sim_latency=0.0)
    gr = SimpleNamespace(update=lambda **kw: kw)  # the one Gradio call the handler makes
    form = Form("Point at the box.", "sim:perfect", iterations=3, parallel=2, samples=8)
    src, truth = _source(), {"box": [100.0, 50.0, 200.0, 150.0]}

    async def collect(manager: Any) -> list[dict[int, Any]]:
        return [u async for u in follow(gr, manager, settings, form, src, truth)]

    with TestClient(create_app(settings)) as client:
        updates = client.portal.call(collect, client.app.state.manager)
        bad = client.portal.call(
            lambda m: _first(follow(gr, m, settings, Form("x", "sim"), src, None)),
            client.app.state.manager,
        )
    first, *calls, final = updates
    assert first[RUN_ID] and first[GALLERY + 1] == {"value": [], "visible": True}
    assert first[GALLERY + 2]["visible"] is False  # only the instances run are shown
    assert len(calls) == 6 and all("calls answered by SIMULATED" in u[STATUS] for u in calls)
    galleries = {k - GALLERY: v for u in calls for k, v in u.items() if k >= GALLERY}
    assert sorted(galleries) == [0, 1] and all(len(g) == 3 for g in galleries.values())
    for path, caption in galleries[0]:
        assert Path(path).suffix == ".jpg" and caption.startswith("iteration ")
    assert "**HIT**" in final[ANSWER] and "6 calls" in final[ANSWER]
    assert _near(final[ANSWER_IMAGE], (150, 100), GREEN, r=15)
    assert sorted(Path(f).name for f in final[FILES]) == ["report.html", "trace.json"]
    assert not Path(galleries[0][0][0]).exists()  # the page's copies go when the run ends
    assert bad == {STATUS: "**Error:** " + views.sentence(APIError(422, "no_truth", ""))}


def test_stop_cancels_the_run_and_the_page_says_so(tmp_path: Path) -> None:
    from starlette.testclient import TestClient

    settings = ServeSettings(data=tmp_path / "serve", sim_latency=0.05)
    gr = SimpleNamespace(update=lambda **kw: kw)
    form = Form("Point at the box.", "sim:default", iterations=10, parallel=1, samples=8)

    async def stop_after_a_call(manager: Any) -> list[dict[int, Any]]:
        updates = []
        async for update in follow(gr, manager, settings, form, _source(), {"point": [9, 9]}):
            updates.append(update)
            if len(updates) == 2:  # the first call is in: what the Stop button does
                manager.cancel(updates[0][RUN_ID])
        return updates

    with TestClient(create_app(settings)) as client:
        updates = client.portal.call(stop_after_a_call, client.app.state.manager)
    assert "Run cancelled" in updates[-1][ANSWER] and ANSWER_IMAGE not in updates[-1]
    assert len(updates) < 12  # far fewer than the 10 calls planned


async def _first(gen: Any) -> Any:
    async for update in gen:
        return update


def test_a_call_whose_image_is_missing_is_skipped(tmp_path: Path) -> None:
    follower = Follower(tmp_path, tmp_path, 2)
    assert follower.add({"type": "call", "stage": "iteration", "instance": 0, "image": "x"}) is None
    assert follower.add({"type": "call", "stage": "aggregate", "instance": None}) is None
    assert follower.galleries == [[], []]


def test_the_space_entry_serves_a_real_model_only_with_a_token() -> None:
    spec = importlib.util.spec_from_file_location("space_app", ROOT / "app.py")
    assert spec is not None and spec.loader is not None
    space = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(space)  # importing it starts nothing (uvicorn runs under __main__)
    assert space.settings({}).allowed == ("sim", "sim:*")
    with pytest.raises(SystemExit, match="PIVOT_SERVE_TOKEN"):
        space.settings({"PIVOT_VLM": "openai:gpt-4o"})
    lab = space.settings({"PIVOT_VLM": "openai:gpt-4o", "PIVOT_SERVE_TOKEN": "t",
                          "PIVOT_ALLOW_VLM": "openai:*, sim", "PIVOT_MAX_COST": "0.5"})  # fmt: skip
    assert lab.allowed == ("openai:*", "sim") and lab.token == "t" and lab.max_cost == 0.5


# -- the page in a real browser -------------------------------------------------------------

TOKEN = "demo-token-1234"


@pytest.fixture(scope="module")
def page_server(tmp_path_factory: pytest.TempPathFactory) -> Any:
    why = browser.missing()
    if why:
        pytest.skip(why)
    data = tmp_path_factory.mktemp("demo")
    with browser.demo_server(data, "--sim-latency", "0.3", "--token", TOKEN) as url:
        yield url


def test_the_page_runs_pivot_live_and_requests_nothing_outside(page_server: str, photo: Path):
    from selenium.webdriver import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    with browser.chromium() as d:
        browser.requested_urls(d)  # what the browser did on its own before the page
        wait = WebDriverWait(d, 60, poll_frequency=0.1)

        def text(css: str) -> str:
            found = d.find_elements(By.CSS_SELECTOR, css)
            return found[0].text if found else ""

        d.get(page_server + "/")  # the token is asked first: the demo is no open door
        wait.until(lambda _: d.find_elements(By.CSS_SELECTOR, "input[type=password]"))
        assert not d.find_elements(By.CSS_SELECTOR, "#run")
        d.find_element(By.CSS_SELECTOR, "input[type=text]").send_keys("me")
        d.find_element(By.CSS_SELECTOR, "input[type=password]").send_keys(TOKEN)
        d.find_element(By.XPATH, "//button[normalize-space()='Login']").click()

        wait.until(lambda _: d.find_elements(By.CSS_SELECTOR, "#image input[type=file]"))
        assert "SIMULATED" in text("#vlm-banner")
        d.find_element(By.CSS_SELECTOR, "#image input[type=file]").send_keys(str(photo))
        shown = wait.until(lambda _: d.find_elements(By.CSS_SELECTOR, "#image img"))[0]
        wait.until(lambda _: int(shown.get_attribute("naturalWidth") or 0) == 320)

        d.find_element(By.ID, "run").click()  # nothing typed yet: one sentence says so
        wait.until(lambda _: "Error:" in text("#status"))
        assert "Type an instruction" in text("#status") and "Traceback" not in text("#status")
        d.find_element(By.CSS_SELECTOR, "#instruction textarea").send_keys("Point at the box.")

        def click(dx: int, dy: int) -> None:  # offsets from the image's centre, in CSS px
            img = d.find_elements(By.CSS_SELECTOR, "#image img")[0]
            ActionChains(d).move_to_element_with_offset(img, dx, dy).click().perform()

        click(-60, -40)
        wait.until(lambda _: "point" in text("#truth"))
        click(20, 30)
        wait.until(lambda _: "box" in text("#truth"))
        corners = [float(v) for v in re.findall(r"\d+", text("#truth"))[:4]]
        assert np.allclose(corners, [100, 80, 180, 150], atol=3), text("#truth")

        started = time.monotonic()
        d.find_element(By.ID, "run").click()
        wait.until(lambda _: "Running:" in text("#status") or "Answer" in text("#answer"))
        # the galleries fill as calls are answered: one image per iteration and instance
        # (the answer and the three counts read in one script: one browser command a poll)
        state = lambda: d.execute_script(  # noqa: E731
            "return [(document.querySelector('#answer') || {}).innerText || '',"
            " [1, 2, 3].map(i => document.querySelectorAll(`#instance-${i} img`).length)];"
        )
        partial = []  # gallery counts seen before the answer: the page updates as calls come

        def answered(_: Any) -> bool:
            answer, now = state()
            done = "Answer: pixel" in answer
            if not done and 0 < sum(now) < 9:
                partial.append(now)
            return done

        wait.until(answered)
        wait.until(lambda _: state()[1] == [3, 3, 3])
        assert partial, "the galleries were filled only at the end"
        answer = text("#answer")
        assert re.search(r"(HIT|MISS) · \d+\.\d px from the truth", answer), answer
        assert "9 calls" in answer and "SIMULATED" in answer
        listed = "".join(text("#files").split())  # each name is shown as stem and suffix
        assert "report.html" in listed and "trace.json" in listed
        for img in d.find_elements(By.CSS_SELECTOR, "#instance-1 img, #answer-image img"):
            wait.until(lambda _, img=img: int(img.get_attribute("naturalWidth") or 0) > 0)
        assert time.monotonic() - started < 60

        urls = browser.requested_urls(d)
    assert any("/gradio_api/upload" in u for u in urls)  # the log did see the page's requests
    assert browser.outside(urls) == []
    assert browser.outside(["https://fonts.googleapis.com/css", "data:,", "blob:x"]) == [
        "https://fonts.googleapis.com/css"
    ]
