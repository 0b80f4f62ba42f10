"""A local vision-language model through Hugging Face ``transformers`` (no server, no key).

``HFVLM("HuggingFaceTB/SmolVLM-256M-Instruct")`` or ``HFVLM("/models/qwen2-vl")`` loads the
processor and the model once (``AutoProcessor`` and ``AutoModelForImageTextToText``), from a
local folder or the hub cache, when it is made; the parallel instances of a run all use that
one object, and generation runs one call at a time, in a worker thread, so the event loop
stays free. Nothing is kept beyond the object: no process-wide model cache. The chat is
built with the processor's own chat template.

Options (constructor ``default_options``, overridden per call): ``max_tokens`` (sent as
``max_new_tokens``, default 256), ``temperature`` (0 or unset: greedy unless the model's own
generation config samples; above 0: sampling), ``top_p``, ``top_k``, ``seed``,
``repetition_penalty``, ``stop`` (a string or a list, as ``stop_strings``) and
``generate_kwargs`` (a dict passed to ``model.generate`` as is, for anything else).

Needs the ``hf`` extra: ``pip install 'pivot-vlm[hf]'``. The cost of a call is unknown
(``cost_usd`` None): the model runs here.
"""

from __future__ import annotations

import asyncio
import importlib.util
import io
import os
import re
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pivot_vlm.errors import ConfigError, ImageError, VLMError, VLMRequestError, VLMServerError
from pivot_vlm.hub import hub_host, hub_offline
from pivot_vlm.validation import check_float, check_int
from pivot_vlm.vlm.base import Completion, ImagePart, Message, TextPart, Usage
from pivot_vlm.vlm.provider_common import Masker

OPTIONS = (
    "max_tokens",
    "temperature",
    "top_p",
    "top_k",
    "seed",
    "repetition_penalty",
    "stop",
    "generate_kwargs",
)
DEFAULT_MAX_TOKENS = 256
DTYPES = ("auto", "float32", "float16", "bfloat16")
INSTALL = "pip install 'pivot-vlm[hf]'"
_TOKEN_PATTERN = re.compile(r"\bhf_[A-Za-z0-9]{8,}")  # a Hugging Face access token


class HFVLM:
    """A ``transformers`` image-text-to-text model, run locally.

    ``model_or_path`` is a hub id or a local folder; ``device`` where the model runs
    (``"cpu"``, ``"cuda"``, ``"cuda:1"``, ``"mps"``); ``dtype`` its weights' type
    (``"float32"``, ``"float16"``, ``"bfloat16"``, ``"auto"``; None: transformers' default);
    ``max_image_side`` the longest image side the runner should send (None: no limit).
    ``model``/``processor`` take objects already loaded instead of loading them from
    ``model_or_path`` (either or both), for tests and for models built by hand.
    """

    simulated = False

    def __init__(
        self,
        model_or_path: str,
        *,
        device: str = "cpu",
        dtype: str | None = None,
        name: str | None = None,
        max_image_side: int | None = None,
        default_options: Mapping[str, Any] | None = None,
        model: Any = None,
        processor: Any = None,
    ) -> None:
        if not isinstance(model_or_path, str | Path) or not str(model_or_path):
            raise ConfigError("model_or_path must be a non-empty hub id or folder")
        if dtype is not None and dtype not in DTYPES:
            raise ConfigError(f"dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
        if max_image_side is not None:
            check_int("max_image_side", max_image_side, 1, 1_000_000)
        self.model_or_path = str(model_or_path)
        self.name = name or f"hf:{self.model_or_path}"
        self.device = device
        self.dtype = dtype
        self.max_image_side = max_image_side
        self.default_options = dict(default_options or {})
        _check_options(self.default_options)
        loads = processor is None or model is None
        _check_installed(("torch", "transformers") if loads else ("torch",))
        # a wrong folder or an unreachable hub is said before torch takes seconds to import
        ref = _ref(self.model_or_path) if loads else ""
        self._torch = _import_torch()
        if processor is None:
            processor = _load_processor(ref, self.name)
        if model is None:
            model = _load_model(ref, device, dtype, self.name)
        self.model = model
        self.processor = processor
        self._lock = threading.Lock()  # one generation at a time on this model

    async def complete(self, messages: Sequence[Message], **options: Any) -> Completion:
        merged = {**self.default_options, **options}
        _check_options(merged)
        if self.default_options.get("generate_kwargs") and options.get("generate_kwargs"):
            merged["generate_kwargs"] = {
                **self.default_options["generate_kwargs"],
                **options["generate_kwargs"],
            }
        conversation = [self._turn(m) for m in messages]
        start = time.perf_counter()
        text, tokens_in, tokens_out, finish = await asyncio.to_thread(
            self._generate, conversation, merged
        )
        return Completion(
            text,
            Usage(tokens_in, tokens_out, None),
            time.perf_counter() - start,
            self.model_or_path,
            finish,
        )

    def _turn(self, m: Message) -> dict[str, Any]:
        content: list[dict[str, Any]] = []
        for part in m.parts:
            if isinstance(part, TextPart):
                content.append({"type": "text", "text": part.text})
            elif isinstance(part, ImagePart):
                content.append({"type": "image", "image": self._image(part)})
        return {"role": m.role, "content": content}

    def _image(self, part: ImagePart) -> Any:
        from PIL import Image

        try:
            with Image.open(io.BytesIO(part.data)) as img:
                return img.convert("RGB")
        except Exception as exc:
            raise ImageError(
                f"{self.name}: cannot decode a {part.mime} image ({_one_line(exc)})"
            ) from None

    def _generate(
        self, conversation: list[dict[str, Any]], options: Mapping[str, Any]
    ) -> tuple[str, int, int, str]:
        torch = self._torch
        model, processor = self.model, self.processor
        kwargs, seed = self._generate_kwargs(options)
        with self._lock:
            try:
                inputs = processor.apply_chat_template(
                    conversation,
                    add_generation_prompt=True,
                    tokenize=True,
                    return_dict=True,
                    return_tensors="pt",
                )
            except Exception as exc:
                raise VLMRequestError(
                    f"{self.name}: the processor cannot build this chat ({_one_line(exc)})"
                ) from None
            inputs = _to_model(inputs, model, torch)
            prompt_ids = inputs["input_ids"]
            try:
                with torch.inference_mode():
                    if seed is not None:
                        torch.manual_seed(int(seed))  # under the lock: this call's draws only
                    output = model.generate(**inputs, **kwargs)
            except VLMError:
                raise
            except Exception as exc:
                oom = getattr(torch, "OutOfMemoryError", None)
                if oom is not None and isinstance(exc, oom):
                    raise VLMServerError(f"{self.name}: out of memory ({_one_line(exc)})") from None
                raise VLMRequestError(
                    f"{self.name}: generation failed ({_one_line(exc)})"
                ) from None
        sequences = getattr(output, "sequences", output)
        n_in = int(prompt_ids.shape[-1])
        new = sequences[0, n_in:]
        new_ids = [int(t) for t in new.tolist()]
        pad = _ids(getattr(getattr(model, "generation_config", None), "pad_token_id", None))
        while new_ids and new_ids[-1] in pad:  # padding after an early end is no output
            new_ids.pop()
        text = _decode(processor, new_ids)
        eos = _ids(getattr(getattr(model, "generation_config", None), "eos_token_id", None))
        limit = kwargs["max_new_tokens"]
        hit_limit = len(new_ids) >= limit and not (new_ids and new_ids[-1] in eos)
        return text, n_in, len(new_ids), "length" if hit_limit else "stop"

    def _generate_kwargs(self, options: Mapping[str, Any]) -> tuple[dict[str, Any], Any]:
        kwargs: dict[str, Any] = {"max_new_tokens": DEFAULT_MAX_TOKENS}
        seed = None
        for key, value in options.items():
            if value is None:
                continue
            if key == "max_tokens":
                check_int("max_tokens", value, 1, 10_000_000)
                kwargs["max_new_tokens"] = int(value)
            elif key == "temperature":
                check_float("temperature", value, 0.0, 100.0)
                if value > 0:
                    kwargs["do_sample"] = True
                    kwargs["temperature"] = float(value)
                else:
                    kwargs["do_sample"] = False
            elif key == "top_p":
                check_float("top_p", value, 0.0, 1.0, low_open=True)
                kwargs["top_p"] = float(value)
            elif key == "top_k":
                check_int("top_k", value, 1, 10_000_000)
                kwargs["top_k"] = int(value)
            elif key == "repetition_penalty":
                check_float("repetition_penalty", value, 0.0, 100.0, low_open=True)
                kwargs["repetition_penalty"] = float(value)
            elif key == "seed":
                check_int("seed", value, 0, 2**63 - 1)
                seed = value
            elif key == "stop":
                stops = [value] if isinstance(value, str) else list(value)
                if stops:
                    kwargs["stop_strings"] = stops
                    kwargs["tokenizer"] = getattr(self.processor, "tokenizer", self.processor)
        kwargs.update(options.get("generate_kwargs") or {})
        check_int("max_new_tokens", kwargs["max_new_tokens"], 1, 10_000_000)
        return kwargs, seed


def _ref(model_or_path: str) -> str:
    """A local folder, the hub id's cached snapshot, or the hub id itself when the hub can be
    reached; otherwise a ConfigError at once (the hub client would retry for minutes)."""
    local = Path(model_or_path).expanduser()
    if local.exists():
        return str(local.resolve())
    try:
        from huggingface_hub import snapshot_download

        return str(snapshot_download(model_or_path, local_files_only=True))
    except Exception:  # not cached (or not a valid id): the hub must have it
        pass
    if hub_offline():
        said = " (HF_HUB_OFFLINE is set)" if os.environ.get("HF_HUB_OFFLINE") else ""
        raise ConfigError(
            f"hf:{model_or_path} is not a local folder nor in the Hugging Face cache, and "
            f"{hub_host()} cannot be reached{said}: download it where there is network, or "
            "give its folder"
        )
    return model_or_path


def _load_processor(ref: str, name: str) -> Any:
    """The processor for this folder or hub id (as :func:`_ref` gives it)."""
    transformers = _import_transformers()
    try:
        return transformers.AutoProcessor.from_pretrained(ref)
    except Exception as exc:
        raise ConfigError(f"{name}: cannot load the processor: {_why(exc)}") from None


def _load_model(ref: str, device: str, dtype: str | None, name: str) -> Any:
    """The model for this folder or hub id (as :func:`_ref` gives it), on ``device`` in
    ``dtype``."""
    torch = _import_torch()
    transformers = _import_transformers()
    auto_model = _auto_model_class(transformers)
    kwargs: dict[str, Any] = {}
    if dtype is not None:
        value = "auto" if dtype == "auto" else getattr(torch, dtype)
        major = int(str(transformers.__version__).split(".")[0])
        kwargs["dtype" if major >= 5 else "torch_dtype"] = value
    try:
        model = auto_model.from_pretrained(ref, **kwargs)
        model.to(device)
        model.eval()
    except Exception as exc:
        raise ConfigError(f"{name}: cannot load the model: {_why(exc)}") from None
    return model


def _check_installed(names: Sequence[str]) -> None:
    """A ConfigError naming the install when one of ``names`` is missing, found without
    importing it (torch takes seconds)."""
    for name in names:
        try:
            found = importlib.util.find_spec(name) is not None
        except ValueError:  # in sys.modules without a spec: it is there
            found = True
        except ImportError:
            found = False
        if not found:
            raise _missing(name)


def _missing(name: str) -> ConfigError:
    return ConfigError(f"hf: the Hugging Face provider needs {name}: {INSTALL}")


def _import_torch() -> Any:
    try:
        import torch
    except ImportError:
        raise _missing("torch") from None
    return torch


def _import_transformers() -> Any:
    try:
        import transformers
    except ImportError:
        raise _missing("transformers") from None
    return transformers


def _auto_model_class(transformers: Any) -> Any:
    """The auto class for chat VLMs in the installed transformers (older: Vision2Seq)."""
    for name in ("AutoModelForImageTextToText", "AutoModelForVision2Seq"):
        cls = getattr(transformers, name, None)
        if cls is not None:
            return cls
    raise ConfigError(
        f"transformers {transformers.__version__} has no image-text-to-text models: {INSTALL}"
    )


def _to_model(inputs: Any, model: Any, torch: Any) -> Any:
    """The processor's tensors on the model's device; floating ones in the model's dtype."""
    device = getattr(model, "device", None)
    dtype = getattr(model, "dtype", None)
    moved = {}
    for key, value in dict(inputs).items():
        if isinstance(value, torch.Tensor):
            if device is not None:
                value = value.to(device)
            if dtype is not None and value.is_floating_point():
                value = value.to(dtype)
        moved[key] = value
    return moved


def _decode(processor: Any, ids: list[int]) -> str:
    decoder = processor if hasattr(processor, "decode") else processor.tokenizer
    return str(decoder.decode(ids, skip_special_tokens=True)).strip()


def _ids(value: Any) -> set[int]:
    if value is None:
        return set()
    if isinstance(value, int):
        return {value}
    try:
        return {int(v) for v in value}
    except TypeError:
        return set()


def _check_options(options: Mapping[str, Any]) -> None:
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise ConfigError(
            f"unknown option(s) {', '.join(unknown)} for a Hugging Face VLM; "
            f"use {', '.join(OPTIONS)} (generate_kwargs for anything else)"
        )
    extra = options.get("generate_kwargs")
    if extra is not None and not isinstance(extra, Mapping):
        raise ConfigError(f"generate_kwargs must be a mapping, got {type(extra).__name__}")
    stop = options.get("stop")
    if stop is not None and not (isinstance(stop, str) or all(isinstance(s, str) for s in stop)):
        raise ConfigError("stop must be a string or a list of strings")


def _why(exc: BaseException) -> str:
    text = _one_line(exc)
    if "torchvision" in text.lower():
        return "this model's processor needs torchvision (pip install torchvision)"
    return text


def _one_line(exc: BaseException | str) -> str:
    """One line, with the hub token and the credentials of ``HF_ENDPOINT`` masked: a failed
    download names the URL it tried."""
    text = str(exc) if isinstance(exc, str) else (f"{type(exc).__name__}: {exc}")
    env = os.environ
    tokens = (env.get("HF_TOKEN"), env.get("HUGGING_FACE_HUB_TOKEN"))
    mask = Masker.of(*tokens, urls=[env.get("HF_ENDPOINT")], key_like=_TOKEN_PATTERN)
    text = " ".join(mask(text).split())
    return text[:500] + ("…" if len(text) > 500 else "")
