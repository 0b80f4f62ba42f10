"""Dataset spec strings → lazy iterables of examples.

``manifest:PATH`` (or a bare ``PATH.jsonl``), ``refcoco:DIR``, ``refcoco+:DIR``,
``refcocog:DIR``, ``where2place:DIR``, ``robospatial:DIR``, ``pointbench:DIR`` and
``hf:REPO_ID``. ``split`` is the split (RefCOCO*, RoboSpatial-Home, hub datasets) or the
category (Point-Bench); ``limit`` keeps the first examples, ``sample`` a seeded random subset
(:func:`sample_indices`, drawn over the examples' positions: one pass counts them, no image
is read). Errors in the spec or the files surface when ``load_dataset`` is called, not
halfway through a run. :func:`default_prompt` names the prompt template the paper used for a
dataset (RefCOCO's, appendix H.1, for the RefCOCO family).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

from pivot_vlm.datasets.example import Example
from pivot_vlm.datasets.hf_hub import HF_REPOS, load_hf
from pivot_vlm.datasets.manifest import read_manifest
from pivot_vlm.datasets.pointbench import load_pointbench
from pivot_vlm.datasets.refcoco import load_refcoco
from pivot_vlm.datasets.robospatial import load_robospatial
from pivot_vlm.datasets.where2place import load_where2place
from pivot_vlm.errors import ConfigError

__all__ = [
    "KINDS",
    "PAPER_PROMPTS",
    "default_prompt",
    "load_dataset",
    "sample_indices",
    "select_indices",
]


def _manifest(arg: str, split: str | None) -> Iterator[Example]:
    if split is not None:
        raise ConfigError("a manifest has no splits; write one manifest per split")
    path = Path(arg)
    if not path.is_file():
        raise ConfigError(f"manifest not found: {path}")
    it = read_manifest(path)
    first = next(it, None)  # parse the first row now, so a malformed file fails here
    return it if first is None else itertools.chain([first], it)


def _where2place(arg: str, split: str | None) -> Iterator[Example]:
    if split is not None:
        raise ConfigError("Where2Place has a single split; drop the split")
    return load_where2place(arg)


def _refcoco(variant: str) -> Callable[[str, str | None], Iterator[Example]]:
    def load(arg: str, split: str | None) -> Iterator[Example]:
        return load_refcoco(arg, variant=variant, split=split)

    return load


KINDS: dict[str, Callable[[str, str | None], Iterator[Example]]] = {
    "manifest": _manifest,
    "refcoco": _refcoco("refcoco"),
    "refcoco+": _refcoco("refcoco+"),
    "refcocog": _refcoco("refcocog"),
    "where2place": _where2place,
    "robospatial": lambda arg, split: load_robospatial(arg, split=split),
    "pointbench": lambda arg, split: load_pointbench(arg, category=split),
    "hf": lambda arg, split: load_hf(arg, split=split),
}


PAPER_PROMPTS: Mapping[str, str] = {
    "refcoco": "refcoco",
    "refcoco+": "refcoco",
    "refcocog": "refcoco",
}
"""Dataset kind → the built-in prompt template the paper used for it (appendix H.1's RefCOCO
prompt for the RefCOCO family); other datasets have none and get the generic ``default``."""


def default_prompt(spec: str) -> str | None:
    """The template :data:`PAPER_PROMPTS` gives the dataset ``spec`` names (a hub RefCOCO
    repo too), or None."""
    kind, sep, arg = spec.partition(":")
    if not sep:
        return None
    if kind == "hf":
        kind = HF_REPOS[arg][0] if arg in HF_REPOS else ""
    return PAPER_PROMPTS.get(kind)


def sample_indices(count: int, n: int, seed: int) -> tuple[int, ...]:
    """``n`` distinct positions of ``range(count)`` drawn at random with ``seed``, in
    increasing order (every position when ``n >= count``): the same for the same arguments."""
    for name, value, low in (("count", count, 0), ("sample", n, 1), ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ConfigError(f"{name} must be an integer >= {low}, got {value!r}")
    if n >= count:
        return tuple(range(count))
    rng = np.random.default_rng(seed)
    return tuple(sorted(int(i) for i in rng.choice(count, size=n, replace=False)))


def select_indices(examples: Iterable[Example], indices: Sequence[int]) -> Iterator[Example]:
    """The examples at ``indices`` (increasing positions), lazily; stops after the last."""
    wanted = set(indices)
    if not wanted:
        return
    last = max(wanted)
    for i, example in enumerate(examples):
        if i in wanted:
            yield example
        if i >= last:
            return


def load_dataset(
    spec: str,
    *,
    split: str | None = None,
    limit: int | None = None,
    sample: int | None = None,
    seed: int = 0,
) -> Iterator[Example]:
    """The examples ``spec`` names, lazily (images are read only when an example asks).

    ``limit`` keeps the first ``limit`` examples; ``sample`` a random ``sample`` of them
    instead, drawn with ``seed`` (:func:`sample_indices`; counting them reads the dataset's
    rows once, not its images), kept in the dataset's order.
    """
    if sample is not None:
        return load_counted(spec, split=split, limit=limit, sample=sample, seed=seed)[0]
    _check_limit(limit, sample)
    examples = _examples(spec, split)
    return examples if limit is None else itertools.islice(examples, limit)


def load_counted(
    spec: str,
    *,
    split: str | None = None,
    limit: int | None = None,
    sample: int | None = None,
    seed: int = 0,
) -> tuple[Iterator[Example], int]:
    """:func:`load_dataset`'s examples and how many there are, counted in one pass over the
    dataset's rows (its images unread): what a progress bar needs before the first."""
    _check_limit(limit, sample)
    if sample is None:
        count = sum(1 for _ in itertools.islice(_examples(spec, split), limit))
        return load_dataset(spec, split=split, limit=limit), count
    indices = sample_indices(sum(1 for _ in _examples(spec, split)), sample, seed)
    return select_indices(_examples(spec, split), indices), len(indices)


def _check_limit(limit: int | None, sample: int | None) -> None:
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 0):
        raise ConfigError(f"limit must be an integer >= 0, got {limit!r}")
    if sample is not None and limit is not None:
        raise ConfigError("give limit (the first examples) or sample (a random subset), not both")


def _examples(spec: str, split: str | None) -> Iterator[Example]:
    kind, sep, arg = spec.partition(":")
    if sep and kind in KINDS:
        if not arg:
            raise ConfigError(f"dataset spec {spec!r} needs a path or repo id after '{kind}:'")
        return KINDS[kind](arg, split)
    if spec.endswith(".jsonl"):
        return _manifest(spec, split)
    known = ", ".join(f"{k}:…" for k in KINDS)
    raise ConfigError(f"unknown dataset spec {spec!r}; use one of {known} or a .jsonl path")
