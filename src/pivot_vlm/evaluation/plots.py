"""The paper's plots from an evaluation (PNG, matplotlib): error against iterations,
parallel calls and samples, and error after each iteration."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

from pivot_vlm.evaluation.summary import ConfigSummary

AXES = ("iterations", "parallel", "samples")
# each baseline its own colour and line style, so the three never look alike
BASELINE_STYLES = {
    "text": {"color": "tab:red", "linestyle": "--"},
    "direct": {"color": "tab:purple", "linestyle": "-."},
    "random": {"color": "tab:gray", "linestyle": ":"},
}
LABELS = {"iterations": "iterations N", "parallel": "parallel calls E", "samples": "samples M"}


def _figure():  # type: ignore[no-untyped-def]
    """A function making one figure drawn off-screen, or None without matplotlib. Figures
    made without pyplot leave the caller's backend and pyplot's figure list alone."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        return None
    return lambda: Figure(figsize=(7.5, 3.8), dpi=110)


def write_plots(
    summaries: Sequence[ConfigSummary], out_dir: Path, metric: str = "distance"
) -> list[Path] | None:
    """One PNG per grid axis that varies among PIVOT configurations, with a line per
    combination of the other settings, plus the error-per-iteration curve; None without
    matplotlib (``pip install pivot-vlm[eval]``)."""
    figure = _figure()
    if figure is None:
        return None
    pivot = [s for s in summaries if s.settings.get("method") == "pivot" and metric in s.metrics]
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for axis in AXES:
        if len({s.settings[axis] for s in pivot}) < 2:
            continue
        others = [
            k
            for k in pivot[0].settings
            if k not in (axis, "method") and len({str(p.settings.get(k)) for p in pivot}) > 1
        ]
        lines: dict[str, list[ConfigSummary]] = defaultdict(list)
        for s in pivot:
            lines[", ".join(f"{k}={s.settings.get(k)}" for k in others)].append(s)
        fig = figure()
        ax = fig.subplots()
        for rest, group in lines.items():
            group.sort(key=lambda s: s.settings[axis])
            xs = [s.settings[axis] for s in group]
            ys = [s.metrics[metric].mean for s in group]
            es = [s.metrics[metric].std for s in group]
            ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=_short(rest, axis))
        _baselines(ax, summaries, metric)
        ax.set_xlabel(LABELS[axis])
        ax.set_ylabel(metric)
        ax.set_title(f"{metric} against {LABELS[axis]}")
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_locator(_integers())
        if len(lines) > 1 or any(s.settings.get("method") != "pivot" for s in summaries):
            _legend_outside(ax)
        fig.tight_layout()
        path = out_dir / f"{metric}_vs_{axis}.png"
        fig.savefig(path)
        written.append(path)
    curve = _per_iteration(figure, pivot, out_dir)
    if curve is not None:
        written.append(curve)
    return written


def _per_iteration(figure, pivot: Sequence[ConfigSummary], out_dir: Path) -> Path | None:  # type: ignore[no-untyped-def]
    with_iters = [s for s in pivot if any(m.startswith("distance@") for m in s.metrics)]
    if not with_iters:
        return None
    fig = figure()
    ax = fig.subplots()
    for s in with_iters:
        steps = sorted((int(m.partition("@")[2]), st) for m, st in s.metrics.items() if "@" in m)
        ax.plot([i for i, _ in steps], [st.mean for _, st in steps], marker="o", label=s.label)
    ax.set_xlabel("iteration")
    ax.set_ylabel("distance after the iteration")
    ax.set_title("error per iteration")
    ax.grid(alpha=0.3)
    ax.xaxis.set_major_locator(_integers())
    _legend_outside(ax)
    fig.tight_layout()
    path = out_dir / "distance_per_iteration.png"
    fig.savefig(path)
    return path


def _baselines(ax, summaries: Sequence[ConfigSummary], metric: str) -> None:  # type: ignore[no-untyped-def]
    for s in summaries:
        method = str(s.settings.get("method"))
        if method != "pivot" and metric in s.metrics:
            style = BASELINE_STYLES.get(method, {"color": "black", "linestyle": "--"})
            ax.axhline(s.metrics[metric].mean, linewidth=1.2, label=s.label, **style)


def _integers():  # type: ignore[no-untyped-def]
    """Ticks at whole numbers only: iterations, parallel calls and samples are counts."""
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(integer=True)


def _legend_outside(ax) -> None:  # type: ignore[no-untyped-def]
    """The legend beside the axes, never over the data."""
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)


def _short(rest: str, axis: str) -> str:
    return rest or f"by {axis}"
