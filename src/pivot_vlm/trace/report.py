"""A run's trace folder as one self-contained HTML page, for a person to read.

The page shows what was asked, which VLM answered (flagged loudly when it is a simulated one),
what the run cost, the answer, and every call: one row per instance with its iterations side
by side, each with the annotated image, the labels chosen, the raw response and the prompt.
Images are embedded as ``data:`` URLs of small JPEG thumbnails (at most 720 px a side, so a
run on a large photo still gives a page of a few MB), each linking by a relative path to its
full-size file in the folder; the styles are inline, so the file opens offline, can be mailed
or archived alone, and loads nothing from anywhere. Only PNG or JPEG files inside the trace
folder are read. All text taken from the trace is escaped (a response may contain markup);
missing images become placeholders, and a failed run still gets a page with what it recorded.
The same trace (and the same Pillow) gives the same bytes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from pivot_vlm.errors import PivotError
from pivot_vlm.trace.formatting import (
    as_list,
    as_map,
    as_records,
    as_text,
    bounds,
    esc,
    group_key,
    kv,
    num,
    seconds,
    sort_order,
    truth_text,
    usd,
    vec,
    vec_text,
)
from pivot_vlm.trace.reading import scan_trace
from pivot_vlm.trace.report_cells import IterationRows, call_cell, cells_row
from pivot_vlm.trace.schema import CALL_LISTS
from pivot_vlm.trace.thumbnails import context_gallery, linked_thumbnail

__all__ = ["render_report", "write_report"]

_CSS = """
*{box-sizing:border-box}
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;color:#1d2430;
background:#f5f6f8;margin:0;padding:20px 24px}
h1{font-size:20px;margin:0 0 4px}h2{font-size:16px;margin:26px 0 10px}
h3{font-size:14px;margin:16px 0 8px}
.card{background:#fff;border:1px solid #dde1e7;border-radius:8px;padding:12px 14px}
.muted{color:#6b7585}.small{font-size:12px}
.banner{background:#fff3cd;border:2px solid #e0a800;color:#5c4400;border-radius:8px;
padding:10px 14px;margin:12px 0;font-weight:600}
.failed{background:#fdecea;border:2px solid #d93025;color:#6b1410;border-radius:8px;
padding:10px 14px;margin:12px 0}
.instruction{font-size:16px;margin:8px 0}
dl.kv{display:grid;grid-template-columns:max-content 1fr;gap:2px 14px;margin:0}
dl.kv dt{color:#6b7585}dl.kv dd{margin:0;font-variant-numeric:tabular-nums}
.summary{display:flex;flex-wrap:wrap;gap:14px}.summary>.card{flex:1 1 260px}
.answer{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start}
img.big{display:block;max-width:480px;width:100%;height:auto;border-radius:6px;
border:1px solid #dde1e7;margin:6px 0}
.row{display:flex;gap:12px;overflow-x:auto;padding-bottom:6px;align-items:flex-start}
.cell{flex:0 0 384px;width:384px}
a.full{display:block;width:fit-content;max-width:100%}
.cell img{display:block;max-width:360px;width:100%;height:auto;border-radius:4px;
border:1px solid #dde1e7;margin:6px 0}
.missing{width:360px;max-width:100%;height:120px;display:flex;align-items:center;
justify-content:center;background:#eceef2;border:1px dashed #a9b0bc;border-radius:4px;
color:#6b7585;font-size:12px;margin:6px 0;text-align:center;padding:6px}
.chip{display:inline-block;min-width:22px;padding:0 6px;margin:1px 2px;border-radius:10px;
background:#eceef2;text-align:center;font-size:12px}
.chip.sel{background:#1a7f37;color:#fff;font-weight:700}
.badge{display:inline-block;padding:0 7px;border-radius:10px;font-size:12px;
background:#eceef2;color:#3b4452}
.badge.warn{background:#fff3cd;color:#5c4400}.badge.bad{background:#fdecea;color:#8a1c13}
.badge.ok{background:#dcf5e3;color:#14532d}
pre{white-space:pre-wrap;word-break:break-word;background:#f5f6f8;border:1px solid #e4e7ec;
border-radius:4px;padding:6px 8px;margin:4px 0;font:12px/1.4 ui-monospace,Menlo,Consolas,
monospace;max-height:260px;overflow:auto}
.err{color:#8a1c13}
details{margin:4px 0}summary{cursor:pointer;color:#3b4452;font-size:12px}
table.marks{border-collapse:collapse;font-size:12px;margin:4px 0}
table.marks td,table.marks th{padding:1px 8px 1px 0;text-align:left}
table.marks tr.sel td{color:#1a7f37;font-weight:700}
footer{margin-top:28px}
"""


EMBED_LIMIT = 48  # calls; a longer run's report embeds only the last iteration per instance


def write_report(folder: str | Path) -> Path:
    """Read ``folder/trace.json`` and write ``folder/report.html``; returns the report's path.
    The trace is read one call at a time and the page written as it is made, so neither is
    held whole (a long run's calls are brief cards; see :func:`render_report`)."""
    out = Path(folder)
    path = out / "report.html"
    tmp = path.with_suffix(".html.tmp")
    with scan_trace(out / "trace.json") as scan:
        try:
            with tmp.open("w", encoding="utf-8") as f:
                for i, part in enumerate(_page(scan.fields, scan.counts, scan.calls, out)):
                    if i:
                        f.write("\n")
                    f.write(part)
            tmp.replace(path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise PivotError(f"cannot write the report to {path}: {exc.strerror or exc}") from None
        except BaseException:  # the trace could not be read after all: no half page is left
            tmp.unlink(missing_ok=True)
            raise
    return path


def render_report(trace: Mapping[str, Any], folder: Path, *, embed_limit: int = EMBED_LIMIT) -> str:
    """The HTML page for ``trace``; image paths in it are read relative to ``folder``.

    A run of more than ``embed_limit`` calls embeds thumbnails only for each instance's last
    iteration, the direct guess, the aggregation and the answer; its other calls are compact
    cards linking to their images, so the page stays a usable size for any allowed run.
    """
    counts = {k: len(as_records(trace.get(k))) for k in CALL_LISTS}

    def calls() -> Iterator[tuple[str, Mapping[str, Any]]]:
        for k in CALL_LISTS:
            for r in as_records(trace.get(k)):
                yield k, r

    return "\n".join(_page(trace, counts, calls, Path(folder), embed_limit))


def _page(
    trace: Mapping[str, Any],
    counts: Mapping[str, int],
    calls: Callable[[], Iterable[tuple[str, Mapping[str, Any]]]],
    folder: Path,
    embed_limit: int = EMBED_LIMIT,
) -> Iterator[str]:
    """The page's parts, to be joined by newlines: ``trace`` gives the top-level fields,
    ``counts`` the calls per list, and ``calls()`` the calls themselves, read once."""
    calls_n = sum(counts.get(k, 0) for k in CALL_LISTS)
    compact = calls_n > embed_limit
    vlm = as_map(trace.get("vlm"))
    title = f"PIVOT — {as_text(trace.get('instruction'))}"
    yield from (
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; '
        "img-src data:; style-src 'unsafe-inline'\">",
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{esc(title)}</title>",
        f"<style>{_CSS}</style></head><body>",
        _header(trace, vlm),
    )
    if trace.get("error"):
        yield _failure(trace, folder, calls_n)
    yield _summary(trace)
    if trace.get("answer") is not None:
        yield _answer(trace, folder)
    yield context_gallery(trace, folder)
    init: list[str] = []
    aggregation: list[str] = []
    groups = IterationRows(compact, folder)
    for part, r in calls():  # the one pass over the calls; only what the page shows is kept
        if part == "iterations":
            groups.add(r)
        else:
            (init if part == "init_calls" else aggregation).append(call_cell(r, folder))
    if init:
        start = as_map(trace.get("init")).get("pixel")
        where = (
            "no point: the instances started uniform"
            if start is None
            else ("the instances started around pixel " + esc(vec_text(start)))
        )
        yield "<h2>Direct guess</h2>"
        yield (
            '<p class="muted small">The plain image and a direct-pointing question, asked once '
            f"before the iterations; {where}.</p>"
        )
        yield cells_row(init)
    yield from _instances(trace, groups)
    if aggregation:
        yield "<h2>Aggregation</h2>"
        yield (
            '<p class="muted small">The instances\' answers, drawn as marks, shown to the VLM '
            "to pick the best.</p>"
        )
        yield cells_row(aggregation)
    yield f'<footer class="muted small">{esc(trace.get("schema"))} · pivot-vlm report</footer>'
    yield "</body></html>\n"


# -- sections ---------------------------------------------------------------------------------


def _header(trace: Mapping[str, Any], vlm: Mapping[str, Any]) -> str:
    out = [
        "<header>",
        "<h1>PIVOT run</h1>",
        f'<div class="instruction"><span class="muted">Instruction:</span> '
        f"<strong>{esc(trace.get('instruction'))}</strong></div>",
        f'<div><span class="muted">VLM:</span> <code>{esc(vlm.get("name", "?"))}</code></div>',
    ]
    if vlm.get("simulated"):
        out.append(
            '<div class="banner" role="alert">SIMULATED VLM — the answers in this report come '
            "from a simulated VLM, not a real model. They say nothing about how a real VLM "
            "would do.</div>"
        )
    out.append("</header>")
    return "\n".join(out)


def _failure(trace: Mapping[str, Any], folder: Path, n: int) -> str:
    out = [
        '<section class="failed" role="alert"><h2 style="margin-top:0">Run failed</h2>',
        f"<pre>{esc(trace.get('error'))}</pre>",
        f"<div>The run ended without an answer; the {n} call(s) it recorded are shown below.</div>",
    ]
    if trace.get("answer_image") is None and trace.get("source_image"):
        out.append("<details><summary>input image</summary>")
        out.append(linked_thumbnail(folder, trace.get("source_image"), "input image", cls="big"))
        out.append("</details>")
    out.append("</section>")
    return "\n".join(out)


def _summary(trace: Mapping[str, Any]) -> str:
    cfg = as_map(trace.get("config"))
    usage = as_map(trace.get("usage"))
    space = as_map(trace.get("space"))
    rows = [
        ("iterations", cfg.get("iterations")),
        ("samples", cfg.get("samples")),
        ("parallel", cfg.get("parallel")),
        ("aggregate", cfg.get("aggregate")),
        ("top_k", cfg.get("top_k")),
        ("seed", cfg.get("seed")),
        ("prompt", cfg.get("prompt")),
    ]
    for key in ("init_samples", "early_stop", "max_calls"):
        if cfg.get(key) is not None:
            rows.append((key, cfg.get(key)))
    if "covariance" in cfg:
        rows.append(("covariance", cfg.get("covariance")))
    size = trace.get("image_size")
    cost = usage.get("cost_usd")
    run = [
        ("calls", trace.get("calls")),
        ("wall time", seconds(trace.get("wall_s"))),
        ("input tokens", usage.get("input_tokens")),
        ("output tokens", usage.get("output_tokens")),
        ("cost", "unknown" if cost is None else usd(cost)),
        ("space", space.get("type")),
        ("bounds", bounds(space)),
        ("image", "×".join(num(v) for v in size) if isinstance(size, list) else size),
    ]
    return (
        '<h2>Run</h2><div class="summary">'
        f'<div class="card"><h3 style="margin-top:0">Config</h3>{kv(rows)}</div>'
        f'<div class="card"><h3 style="margin-top:0">Cost</h3>{kv(run)}</div></div>'
    )


def _answer(trace: Mapping[str, Any], folder: Path) -> str:
    answer = as_map(trace.get("answer"))
    rows = [("action", vec_text(answer.get("action"))), ("pixel", vec_text(answer.get("pixel")))]
    truth = trace.get("ground_truth", as_map(trace.get("meta")).get("ground_truth"))
    if truth is not None:
        rows.append(("ground truth", truth_text(truth)))
    table = ""
    instances = [i for i in as_list(answer.get("instances")) if isinstance(i, Mapping)]
    if instances:
        lines = [
            '<table class="marks"><tr><th>instance</th><th>answer</th>'
            "<th>iterations</th><th>stop</th></tr>"
        ]
        for inst in instances:
            act = inst.get("action")
            lines.append(
                f"<tr><td>{esc(inst.get('instance'))}</td>"
                f"<td>{'none' if act is None else vec(act)}</td>"
                f"<td>{esc(inst.get('iterations'))}</td><td>{esc(inst.get('stop'))}</td></tr>"
            )
        lines.append("</table>")
        table = "<h3>Instances</h3>" + "".join(lines)
    image = trace.get("answer_image")
    pic = (
        linked_thumbnail(folder, image, "answer", cls="big")
        if image
        else '<div class="missing">no answer image</div>'
    )
    return (
        f"<h2>Answer</h2>{_verdict(truth, as_map(answer.get('truth')))}"
        f'<div class="answer">{pic}<div class="card">{kv(rows)}{table}</div></div>'
    )


def _verdict(truth: Any, result: Mapping[str, Any]) -> str:
    """The headline against a recorded ground truth: hit or miss, and how far off."""
    px, w = result.get("error_px"), result.get("error_w")
    if truth is None or not isinstance(px, int | float) or not isinstance(w, int | float):
        return ""
    far = f"{px:.1f} px ({w:.3f} of the image width)"
    hit = result.get("hit")
    if hit is None:
        return f'<p class="verdict">The answer is {esc(far)} from the ground-truth point.</p>'
    word, cls = ("HIT", "ok") if hit else ("MISS", "bad")
    where = "inside" if hit else "outside"
    return (
        f'<p class="verdict"><span class="badge {cls}">{word}</span> the answer is {where} the '
        f"ground truth, {esc(far)} from its centre.</p>"
    )


def _instances(trace: Mapping[str, Any], groups: IterationRows) -> Iterator[str]:
    """The iterations section's parts, an instance's row at a time."""
    stops: dict[Any, Mapping[str, Any]] = {}
    for inst in as_list(as_map(trace.get("answer")).get("instances")):
        if isinstance(inst, Mapping):
            stops[group_key(inst.get("instance"))] = inst
            groups.ensure(group_key(inst.get("instance")))
    yield "<h2>Iterations</h2>"
    if not groups.records:
        yield '<p class="muted">No VLM call was recorded.</p>'
    elif groups.compact:
        yield (
            '<p class="muted small">A long run: only each instance\'s last iteration is shown in '
            "full; the others link to their images (the prompts and replies are in "
            "trace.json).</p>"
        )
    for key in sorted(groups.records, key=sort_order):
        head = f"Instance {esc(key)}"
        info = stops.get(key)
        if info is not None:
            act = info.get("action")
            head += (
                f' <span class="muted small">answer {"none" if act is None else vec(act)}'
                f" · stop: {esc(info.get('stop'))}</span>"
            )
        yield f"<h3>{head}</h3>"
        row = groups.row(key)
        yield '<p class="muted small">no calls</p>' if row is None else row
