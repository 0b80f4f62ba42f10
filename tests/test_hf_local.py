"""HFVLM against tiny, randomly initialised local models (offline, CPU).

Each model is built from a config, with a tokenizer made here over a made-up vocabulary and
a chat template written here, saved to a folder and loaded back through HFVLM: nothing is
downloaded. Its answers are gibberish, which is the point: the runner must record them, not
crash on them.
"""

from __future__ import annotations

import asyncio
import io
import json
import os
import time
from importlib.util import find_spec

import pytest
from PIL import Image

import pivot_vlm
from pivot_vlm import ConfigError, ImagePart, Message, NoAnswerError, PivotConfig, TextPart
from pivot_vlm.engine.optimizer import OptimizerConfig
from pivot_vlm.parsing.selection import parse_selection
from pivot_vlm.vlm.hf_local import HFVLM

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"
# torch and transformers are imported by the tests that run, not at collection: every test
# worker collects this file, and importing them takes seconds
pytestmark = pytest.mark.skipif(
    any(find_spec(m) is None for m in ("torch", "transformers", "tokenizers")),
    reason="needs torch, transformers and tokenizers (the [hf] extra)",
)

WORDS = [str(i) for i in range(1, 21)] + (
    "the a cup point at label labels , . : [ ] answer mark system user assistant best"
).split()
TEMPLATE_PARTS = (
    "{% if m['content'] is string %}{{ m['content'] }}{% else %}{% for c in m['content'] %}"
    "{% if c['type'] == 'image' %}IMAGE{% else %}{{ c['text'] }}{% endif %}{% endfor %}"
    "{% endif %}"
)


def _tokenizer(special: list[str], **tokens: str):
    import transformers
    from tokenizers import Tokenizer, models, pre_tokenizers

    vocab = {t: i for i, t in enumerate(["<unk>", *special, *WORDS])}
    tok = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    return transformers.PreTrainedTokenizerFast(
        tokenizer_object=tok,
        unk_token="<unk>",
        additional_special_tokens=[t for t in special if t not in tokens.values()],
        **tokens,
    )


def _idefics3(folder):
    import torch
    import transformers
    from transformers.models.idefics3.image_processing_pil_idefics3 import (
        Idefics3ImageProcessorPil,
    )

    rows = [f"<row_{i}_col_{j}>" for i in range(1, 7) for j in range(1, 7)]
    image_tokens = ["<image>", "<fake_token_around_image>", "<end_of_utterance>", "<global-img>"]
    tok = _tokenizer(
        ["<pad>", "<s>", *image_tokens, *rows],
        pad_token="<pad>",
        bos_token="<s>",
        eos_token="<end_of_utterance>",
    )
    template = (
        "{% for m in messages %}{{ m['role'] | capitalize }}: "
        + TEMPLATE_PARTS.replace("IMAGE", "<image>")
        + "<end_of_utterance>\n{% endfor %}{% if add_generation_prompt %}Assistant:{% endif %}"
    )
    images = Idefics3ImageProcessorPil(
        do_image_splitting=False, size={"longest_edge": 32}, max_image_size={"longest_edge": 32}
    )
    processor = transformers.Idefics3Processor(
        image_processor=images, tokenizer=tok, image_seq_len=4, chat_template=template
    )
    config = transformers.Idefics3Config(
        text_config=dict(
            model_type="llama",
            vocab_size=len(tok),
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=2,
            num_attention_heads=2,
            num_key_value_heads=1,
            max_position_embeddings=1024,
            pad_token_id=tok.pad_token_id,
            bos_token_id=tok.bos_token_id,
            eos_token_id=tok.eos_token_id,
        ),
        vision_config=dict(
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=32,
            patch_size=8,
        ),
        scale_factor=2,
        image_token_id=tok.convert_tokens_to_ids("<image>"),
        pad_token_id=tok.pad_token_id,
    )
    torch.manual_seed(0)
    transformers.AutoModelForImageTextToText.from_config(config).save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder


def _qwen2_vl_processor(tok, template):
    import transformers

    """A Qwen2VLProcessor without a video processor.

    transformers 5 makes the video processor a required part, and every video processor
    needs torchvision; images alone do not, so without torchvision the check of that part is
    skipped while the processor is built.
    """
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
        Qwen2VLImageProcessorPil,
    )
    from transformers.processing_utils import ProcessorMixin

    images = Qwen2VLImageProcessorPil(size={"shortest_edge": 28 * 28, "longest_edge": 56 * 56})
    check = ProcessorMixin.check_argument_for_proper_class
    ProcessorMixin.check_argument_for_proper_class = lambda self, name, arg: (
        None if arg is None else check(self, name, arg)
    )
    try:
        return transformers.Qwen2VLProcessor(
            image_processor=images, tokenizer=tok, video_processor=None, chat_template=template
        )
    finally:
        ProcessorMixin.check_argument_for_proper_class = check


def _qwen2_vl(folder):
    import torch
    import transformers

    special = [
        "<|endoftext|>",
        "<|im_start|>",
        "<|im_end|>",
        "<|vision_start|>",
        "<|vision_end|>",
        "<|image_pad|>",
        "<|video_pad|>",
    ]
    tok = _tokenizer(special, pad_token="<|endoftext|>", eos_token="<|im_end|>")
    ids = tok.convert_tokens_to_ids
    template = (
        "{% for m in messages %}<|im_start|>{{ m['role'] }}\n"
        + TEMPLATE_PARTS.replace("IMAGE", "<|vision_start|><|image_pad|><|vision_end|>")
        + "<|im_end|>\n{% endfor %}{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
    )
    config = transformers.Qwen2VLConfig(
        text_config=dict(
            vocab_size=len(tok),
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=2,
            num_attention_heads=2,
            num_key_value_heads=1,
            max_position_embeddings=1024,
            rope_parameters={
                "rope_type": "default",
                "rope_theta": 10000.0,
                "mrope_section": [2, 3, 3],
            },
            pad_token_id=tok.pad_token_id,
            eos_token_id=tok.eos_token_id,
            bos_token_id=None,
        ),
        vision_config=dict(
            depth=1, embed_dim=32, hidden_size=32, num_heads=2, patch_size=14, spatial_merge_size=2
        ),
        image_token_id=ids("<|image_pad|>"),
        video_token_id=ids("<|video_pad|>"),
        vision_start_token_id=ids("<|vision_start|>"),
        vision_end_token_id=ids("<|vision_end|>"),
    )
    torch.manual_seed(0)
    transformers.AutoModelForImageTextToText.from_config(config).save_pretrained(folder)
    processor = _qwen2_vl_processor(tok, template)
    # what processor.save_pretrained writes, less the missing video processor
    tok.save_pretrained(folder)
    processor.image_processor.save_pretrained(folder)
    (folder / "processor_config.json").write_text(
        json.dumps({"processor_class": "Qwen2VLProcessor"})
    )
    (folder / "chat_template.jinja").write_text(template)
    return folder, processor


def _has_torchvision() -> bool:
    try:
        import torchvision  # noqa: F401
    except Exception:
        return False
    return True


@pytest.fixture(scope="module")
def idefics3_dir(tmp_path_factory):
    return _idefics3(tmp_path_factory.mktemp("idefics3"))


@pytest.fixture(scope="module")
def qwen2_vl(tmp_path_factory):
    return _qwen2_vl(tmp_path_factory.mktemp("qwen2_vl"))


@pytest.fixture(scope="module")
def idefics3(idefics3_dir):
    return HFVLM(str(idefics3_dir))


@pytest.fixture(scope="module")
def qwen(qwen2_vl):
    folder, processor = qwen2_vl
    if _has_torchvision():
        return HFVLM(str(folder))
    return HFVLM(str(folder), processor=processor)  # the model still loads from the folder


@pytest.fixture(params=["idefics3", "qwen2_vl"])
def vlm(request):
    return request.getfixturevalue("idefics3" if request.param == "idefics3" else "qwen")


def _png(w: int = 64, h: int = 48) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (200, 30, 30)).save(buf, format="PNG")
    return buf.getvalue()


def _messages(text: str = "point at the cup") -> list[Message]:
    return [
        Message("system", (TextPart("answer with a label"),)),
        Message("user", (ImagePart(_png(), "image/png", 64, 48), TextPart(text))),
    ]


def test_loads_from_folder_and_completes(vlm):
    assert vlm.simulated is False
    assert vlm.name == f"hf:{vlm.model_or_path}"
    c = asyncio.run(vlm.complete(_messages(), max_tokens=6, generate_kwargs={"min_new_tokens": 6}))
    assert isinstance(c.text, str)
    assert c.usage.input_tokens > 10  # the chat, with the image's tokens
    assert c.usage.output_tokens == 6
    assert c.usage.cost_usd is None
    assert c.finish_reason == "length"
    assert c.model == vlm.model_or_path
    assert c.latency_s > 0


def test_gibberish_parses_without_raising(vlm):
    for seed in range(4):
        c = asyncio.run(vlm.complete(_messages(), max_tokens=12, temperature=1.0, seed=seed))
        assert c.finish_reason in ("stop", "length")
        assert 1 <= c.usage.output_tokens <= 12
        parse_selection(c.text, range(1, 11))


def test_seed_repeats_a_sampled_answer(idefics3):
    first = asyncio.run(idefics3.complete(_messages(), max_tokens=8, temperature=1.0, seed=7))
    again = asyncio.run(idefics3.complete(_messages(), max_tokens=8, temperature=1.0, seed=7))
    assert first.text == again.text


def test_full_run_records_the_responses(vlm, photo):
    records = []
    config = PivotConfig(
        iterations=1,
        parallel=2,
        optimizer=OptimizerConfig(samples=4),
        top_k=2,
        vlm_options=(("max_tokens", 12), ("temperature", 1.0)),
    )
    try:
        result = pivot_vlm.run(
            photo, "Point at the cup.", vlm, config=config, on_call=records.append
        )
    except NoAnswerError:
        pass
    else:
        assert result.trace.calls == len(records)
    iterations = [r for r in records if r.instance is not None]
    assert len(iterations) == 2
    for r in iterations:
        assert r.error is None
        assert isinstance(r.response, str)
        assert r.usage.input_tokens > 0 and r.usage.output_tokens > 0


def test_loaded_once_for_parallel_instances(idefics3_dir, monkeypatch):
    import transformers

    loads = []
    auto = transformers.AutoModelForImageTextToText
    original = auto.from_pretrained.__func__

    def counting(cls, *args, **kwargs):
        loads.append(args[0])
        return original(cls, *args, **kwargs)

    monkeypatch.setattr(auto, "from_pretrained", classmethod(counting))
    vlm = HFVLM(str(idefics3_dir))
    assert len(loads) == 1

    async def both():  # two parallel instances share the one model, one generation at a time
        return await asyncio.gather(
            vlm.complete(_messages(), max_tokens=4), vlm.complete(_messages(), max_tokens=4)
        )

    first, second = asyncio.run(both())
    assert first.text == second.text and len(loads) == 1  # greedy, on one model


def test_qwen2_vl_folder_without_torchvision_is_a_config_error(qwen2_vl):
    if _has_torchvision():
        pytest.skip("torchvision is installed: the folder loads (see the qwen fixture)")
    folder, _ = qwen2_vl
    with pytest.raises(ConfigError, match="torchvision") as err:
        HFVLM(str(folder))
    assert "\n" not in str(err.value)


def test_missing_folder_offline_is_a_quick_one_line_config_error(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")  # no hub: the answer must not wait for one
    start = time.perf_counter()
    with pytest.raises(ConfigError, match="not a local folder nor in the Hugging Face cache"):
        HFVLM(str(tmp_path / "no-such-model"))
    assert time.perf_counter() - start < 10
    with pytest.raises(ConfigError, match="HF_HUB_OFFLINE is set") as err:
        HFVLM("someone/not-cached-model")
    assert "\n" not in str(err.value)


def test_bad_options_are_config_errors(idefics3):
    with pytest.raises(ConfigError, match="unknown option"):
        asyncio.run(idefics3.complete(_messages(), max_token=3))
    with pytest.raises(ConfigError, match="max_tokens"):
        asyncio.run(idefics3.complete(_messages(), max_tokens=0))
    with pytest.raises(ConfigError, match="dtype"):
        HFVLM("x", dtype="int3")


def test_missing_extra_names_the_install(monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "torch", None)
    with pytest.raises(ConfigError, match=r"pip install 'pivot-vlm\[hf\]'"):
        HFVLM("some/model")
