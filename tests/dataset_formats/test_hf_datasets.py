"""The hf: path's row conversion, on parquet written and read by Hugging Face datasets."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

from pivot_vlm.datasets import BoxTarget
from pivot_vlm.datasets.hf_hub import examples_from_rows, load_hf, undecoded
from pivot_vlm.datasets.refcoco import load_refcoco
from pivot_vlm.errors import ConfigError

if importlib.util.find_spec("datasets") is None:
    pytest.skip("Hugging Face datasets is not installed", allow_module_level=True)


@pytest.fixture(scope="module")
def datasets() -> ModuleType:
    """Hugging Face datasets, imported by the tests that use it (not by every worker that
    collects this file: it takes a second)."""
    datasets = pytest.importorskip("datasets")
    if not hasattr(datasets, "load_dataset"):  # shadowed
        pytest.skip("Hugging Face datasets is not installed")
    return datasets


POLYGON = "[(0.25, 0.5), (0.5, 0.5), (0.5, 1.0), (0.25, 1.0)]"


def _refcoco_parquet(datasets: ModuleType, path: Path, png: bytes) -> Path:
    features = datasets.Features(
        {
            "question_id": datasets.Value("string"),
            "image": datasets.Image(),
            "question": datasets.Value("string"),
            "answer": datasets.Sequence(datasets.Value("string")),
            "segmentation": datasets.Sequence(datasets.Value("float32")),
            "bbox": datasets.Sequence(datasets.Value("float32")),
            "iscrowd": datasets.Value("int8"),
            "file_name": datasets.Value("string"),
        }
    )
    ds = datasets.Dataset.from_dict(
        {
            "question_id": ["77"],
            "image": [{"bytes": png, "path": None}],
            "question": ["Please carefully observe the area circled in the image."],
            "answer": [["left zebra", "zebra on the left"]],
            "segmentation": [[4.0, 6.0, 20.0, 6.0, 20.0, 18.0, 4.0, 18.0]],
            "bbox": [[4.0, 6.0, 16.0, 12.0]],
            "iscrowd": [0],
            "file_name": ["COCO_train2014_000000000077.jpg"],
        },
        features=features,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.to_parquet(str(path))
    return path


def test_streamed_rows_keep_images_encoded(
    datasets: ModuleType, tmp_path: Path, scene, encode
) -> None:
    png = encode(scene(32, 24, (4, 6, 20, 18)), "PNG")
    path = _refcoco_parquet(datasets, tmp_path / "data" / "val-00000-of-00001.parquet", png)
    stream = datasets.load_dataset("parquet", data_files=str(path), split="train", streaming=True)
    examples = list(examples_from_rows("refcoco", undecoded(stream), "val"))
    assert [e.instruction for e in examples] == ["left zebra", "zebra on the left"]
    assert examples[0].target == BoxTarget(4, 6, 20, 18)
    assert examples[0].image == png  # still the encoded bytes: decoded only when asked
    assert examples[0].load_image().size == (32, 24)
    # the same datasets-written file through the local (pyarrow) adapter
    (local,) = list(load_refcoco(tmp_path, split="val"))[:1]
    assert local.target == examples[0].target and local.image == png


def test_decoded_rows_are_accepted_too(datasets: ModuleType, tmp_path: Path, scene, encode) -> None:
    png = encode(scene(100, 80, (25, 40, 50, 80)), "PNG")
    features = datasets.Features(
        {
            "category": datasets.Value("string"),
            "question": datasets.Value("string"),
            "answer": datasets.Value("string"),
            "img": datasets.Image(),
        }
    )
    ds = datasets.Dataset.from_dict(
        {
            "category": ["context", "configuration"],
            "question": ["Point left of the bowl. Your answer should be tuples.", "Is it?"],
            "answer": [POLYGON, "yes"],
            "img": [{"bytes": png, "path": None}] * 2,
        },
        features=features,
    )
    (ex,) = list(examples_from_rows("robospatial", ds, "context"))  # rows hold PIL images
    assert ex.instruction == "Point left of the bowl."
    assert ex.load_image().size == (100, 80)
    assert ex.target.load()[60, 37]


def test_unknown_repo_lists_supported() -> None:
    with pytest.raises(
        ConfigError, match=r"no adapter for hub dataset 'me/mine'.*lmms-lab/RefCOCO"
    ):
        load_hf("me/mine")
    with pytest.raises(ConfigError, match="not pointing"):
        load_hf("chanhee-luke/RoboSpatial-Home", split="configuration")


def test_an_unreachable_hub_is_one_line_at_once(
    datasets: ModuleType, monkeypatch: pytest.MonkeyPatch
) -> None:
    import time

    from pivot_vlm.errors import PivotError

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    start = time.perf_counter()
    with pytest.raises(PivotError, match="cannot be reached"):
        next(iter(load_hf("lmms-lab/RefCOCO", split="val")))
    with pytest.raises(PivotError, match="not in the Hugging Face cache"):
        load_hf("wentao-yuan/where2place")
    assert time.perf_counter() - start < 5  # not the hub client's minutes of retries
