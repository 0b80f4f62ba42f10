"""Google's Gemini API (``generateContent``) as a VLM, through the official ``google-genai`` SDK.

One HTTP request per call: the SDK's retries are pinned to a single attempt, and its
automatic continuation and function calling (which send follow-up requests) are off, because
:class:`~pivot_vlm.vlm.reliable.ReliableVLM` owns retries and rate limits for every provider.
Every SDK failure becomes a :class:`~pivot_vlm.errors.VLMError` subclass with a one-line
message that never holds a secret: the API key and the credentials of ``base_url`` are masked
(:class:`~pivot_vlm.vlm.provider_common.Masker`) there, in the name and in what the SDK logs.
"""

from __future__ import annotations

import asyncio
import importlib
import json
import math
import os
import re
import time
import weakref
from collections.abc import Mapping, Sequence
from typing import Any

from pivot_vlm.errors import (
    ConfigError,
    VLMAuthError,
    VLMConnectionError,
    VLMError,
    VLMRateLimitError,
    VLMRefusalError,
    VLMRequestError,
    VLMServerError,
    VLMTimeoutError,
)
from pivot_vlm.validation import check_float, check_int
from pivot_vlm.vlm.base import Completion, ImagePart, Message, TextPart, Usage
from pivot_vlm.vlm.provider_common import (
    Masker,
    broke_mid_body,
    check_options,
    check_price,
    innermost_text,
    retry_after,
)

API_VERSION = "v1beta"  # the version Google documents generateContent under
OPTIONS = ("max_tokens", "temperature", "top_p", "seed", "stop")
# finish reasons that mean the answer was withheld on policy grounds
REFUSAL_REASONS = frozenset(
    {
        "SAFETY",
        "PROHIBITED_CONTENT",
        "BLOCKLIST",
        "SPII",
        "IMAGE_SAFETY",
        "IMAGE_PROHIBITED_CONTENT",
        "MODEL_ARMOR",
    }
)
_KEY_PATTERN = re.compile(r"AIza[0-9A-Za-z_\-]{6,}")
_VERSION_SUFFIX = re.compile(r"^(?P<base>.+?)/(?P<version>v\d+(?:alpha|beta)?\d*)/*$")


class GeminiVLM:
    """A Gemini model behind ``POST {base_url}/v1beta/models/{model}:generateContent``.

    ``api_key`` falls back to ``GEMINI_API_KEY`` then ``GOOGLE_API_KEY`` and is sent as
    ``x-goog-api-key``; ``base_url`` falls back to ``GOOGLE_GEMINI_BASE_URL`` (read by the SDK),
    and a trailing API version in it (``…/v1beta``) is used as the version. ``price`` is USD
    per million input and output tokens (None: cost unknown). ``default_options``
    (``max_tokens``, ``temperature``, ``top_p``, ``seed``, ``stop``) are overridden by a call's.
    """

    simulated = False

    def __init__(
        self,
        model: str,
        *,
        base_url: str | None = None,
        api_key: str | None = None,
        name: str | None = None,
        timeout_s: float = 120.0,
        max_image_side: int = 3072,
        price: tuple[float, float] | None = None,
        default_options: Mapping[str, Any] | None = None,
    ) -> None:
        try:
            import pydantic
            from google import genai
            from google.genai import errors, types
        except ImportError:
            raise ConfigError(
                "the gemini provider needs the Google GenAI SDK: pip install 'pivot-vlm[gemini]'"
            ) from None
        if not model or not model.strip():
            raise ConfigError("gemini needs a model name, e.g. gemini:gemini-2.0-flash")
        check_float("timeout_s", timeout_s, 0.0, 86400.0, low_open=True)
        check_int("max_image_side", max_image_side, 1, 100_000)
        key = api_key or os.environ.get("GEMINI_API_KEY") or os.environ.get("GOOGLE_API_KEY") or ""
        key = key.strip()
        if not key:
            raise ConfigError(
                "gemini needs an API key: set GEMINI_API_KEY (or GOOGLE_API_KEY) or pass api_key"
            )
        shown_url = base_url or os.environ.get("GOOGLE_GEMINI_BASE_URL")  # the SDK reads it
        self._mask = Masker.of(key, urls=[shown_url], key_like=_KEY_PATTERN)
        self.model = model.strip()
        self.name = self._mask.line(name or f"gemini:{self.model}")
        self.max_image_side = max_image_side
        self.timeout_s = float(timeout_s)
        self.price = check_price(price)
        self.default_options = dict(default_options or {})
        check_options(self.name, self.default_options, OPTIONS)
        self._key = key
        self._types = types
        self._errors = errors
        self._invalid = (errors.UnknownApiResponseError, pydantic.ValidationError)
        version = API_VERSION
        if base_url:  # the version is read off the path; the query stays on the URL
            base_url, sep, query = base_url.strip().partition("?")
            if m := _VERSION_SUFFIX.match(base_url):
                base_url, version = m["base"], m["version"]
            base_url += sep + query
        http_options = types.HttpOptions(
            base_url=base_url or None,
            api_version=version,
            timeout=max(1, round(self.timeout_s * 1000)),  # milliseconds in this SDK
            retry_options=types.HttpRetryOptions(attempts=1),  # no SDK retries, implicit too
        )
        self._genai = genai
        self._http_options = http_options
        # one client per event loop: an SDK client's connection pool belongs to one loop
        self._clients: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, Any] = (
            weakref.WeakKeyDictionary()
        )
        # built now, so a bad key or address fails here; the first loop to call takes it
        self._unbound: list[Any] = [self._new_client()]

    def _new_client(self) -> Any:
        try:
            # vertexai=False: the Developer API, whatever GOOGLE_GENAI_USE_VERTEXAI says
            return self._genai.Client(
                api_key=self._key, vertexai=False, http_options=self._http_options
            )
        except ValueError as exc:
            raise ConfigError(f"{self.name}: {self._mask.line(str(exc))}") from None

    def _client(self) -> Any:
        loop = asyncio.get_running_loop()
        client = self._clients.get(loop)
        if client is None:
            try:
                client = self._unbound.pop()  # taken once, even by loops in two threads
            except IndexError:
                client = self._new_client()
            self._clients[loop] = client
        return client

    async def aclose(self) -> None:
        """Close the client of the running event loop, and the first one if no loop took it
        (others close with their loops)."""
        clients = [self._clients.pop(asyncio.get_running_loop(), None), *self._unbound]
        self._unbound.clear()
        for client in clients:
            if client is not None:
                await client.aio.aclose()

    async def complete(self, messages: Sequence[Message], **options: Any) -> Completion:
        """One generateContent request; the first candidate's text, its usage and cost."""
        types = self._types
        opts = {k: v for k, v in {**self.default_options, **options}.items() if v is not None}
        check_options(self.name, opts, OPTIONS)
        system, contents = self._to_gemini(messages)
        config: dict[str, Any] = {
            # each would send follow-up requests of its own
            "automatic_continuation": False,
            "automatic_function_calling": types.AutomaticFunctionCallingConfig(disable=True),
        }
        if system:
            config["system_instruction"] = system
        for ours, theirs in (
            ("temperature", "temperature"),
            ("top_p", "top_p"),
            ("seed", "seed"),
            ("max_tokens", "max_output_tokens"),
        ):
            if ours in opts:
                config[theirs] = opts[ours]
        if "stop" in opts:
            stop = opts["stop"]
            config["stop_sequences"] = [stop] if isinstance(stop, str) else list(stop)
        try:
            config_model = types.GenerateContentConfig(**config)
        except ValueError as exc:  # pydantic's ValidationError: an option of the wrong type
            raise ConfigError(self._say(f"invalid options ({innermost_text(exc)})")) from None
        start = time.perf_counter()
        try:
            reply = await self._client().aio.models.generate_content(
                model=self.model, contents=contents, config=config_model
            )
        except Exception as exc:
            error = self._error(exc)
            if error is None:
                raise
            raise error from None
        latency = time.perf_counter() - start
        return self._completion(reply, latency)

    def _to_gemini(self, messages: Sequence[Message]) -> tuple[str, list[Any]]:
        """Our messages as the system instruction and a list of ``Content``."""
        types = self._types
        system: list[str] = []
        contents: list[Any] = []
        for m in messages:
            if m.role == "system":
                if m.images:
                    raise ConfigError(f"{self.name}: a system message can carry text only")
                system.append(m.text)
                continue
            parts = []
            for p in m.parts:
                if isinstance(p, TextPart):
                    parts.append(types.Part.from_text(text=p.text))
                elif isinstance(p, ImagePart):
                    parts.append(types.Part.from_bytes(data=p.data, mime_type=p.mime))
            role = "model" if m.role == "assistant" else "user"
            contents.append(types.Content(role=role, parts=parts))
        return "\n\n".join(s for s in system if s), contents

    def _completion(self, reply: Any, latency: float) -> Completion:
        feedback = getattr(reply, "prompt_feedback", None)
        blocked = getattr(feedback, "block_reason", None)
        if blocked:
            why = _word(blocked)
            detail = getattr(feedback, "block_reason_message", None)
            raise VLMRefusalError(
                self._say(f"the prompt was blocked ({why}{': ' + detail if detail else ''})")
            )
        candidates = getattr(reply, "candidates", None)
        if not candidates:
            raise VLMServerError(self._say("malformed response (no candidates)"))
        candidate = candidates[0]
        finish = _word(getattr(candidate, "finish_reason", None))
        if finish in REFUSAL_REASONS:
            raise VLMRefusalError(
                self._say(f"the model declined to answer (finishReason={finish})")
            )
        content = getattr(candidate, "content", None)
        parts = getattr(content, "parts", None) or []
        text = "".join(
            p.text for p in parts if isinstance(p.text, str) and not getattr(p, "thought", False)
        )
        meta = getattr(reply, "usage_metadata", None)
        if meta is None:
            usage = Usage()  # no counts given: cost unknown rather than zero
        else:
            in_tok = meta.prompt_token_count or 0
            # thinking tokens are billed as output
            out_tok = (meta.candidates_token_count or 0) + (meta.thoughts_token_count or 0)
            cost = None
            if self.price is not None:
                cost = (in_tok * self.price[0] + out_tok * self.price[1]) / 1e6
            usage = Usage(in_tok, out_tok, cost)
        model = getattr(reply, "model_version", None)
        return Completion(
            text=self._mask.configured(text),
            usage=usage,
            latency_s=latency,
            model=self._mask.configured(model) if isinstance(model, str) and model else self.model,
            finish_reason=finish,
        )

    def _error(self, exc: Exception) -> VLMError | None:
        """The VLMError for an SDK or transport failure (None: not one, let it propagate)."""
        if isinstance(exc, self._errors.APIError):
            return self._status_error(exc)
        timeouts, transports, truncations = _transport_errors()
        if isinstance(exc, timeouts):
            return VLMTimeoutError(self._say(f"no answer within {self.timeout_s:g} s"))
        if isinstance(exc, truncations) or (isinstance(exc, transports) and broke_mid_body(exc)):
            return VLMServerError(self._say(f"truncated response body ({innermost_text(exc)})"))
        if isinstance(exc, transports):
            return VLMConnectionError(self._say(f"cannot reach the API ({innermost_text(exc)})"))
        if isinstance(exc, (json.JSONDecodeError, UnicodeDecodeError, *self._invalid)):
            return VLMServerError(self._say(f"malformed response body ({innermost_text(exc)})"))
        if isinstance(exc, ValueError):
            return VLMRequestError(self._say(f"request not sent: {exc}"))
        return None

    def _status_error(self, exc: Any) -> VLMError:
        code = int(exc.code or 0)
        status = exc.status or ""
        message = exc.message or str(exc)
        what = f"HTTP {code}{' ' + status if status else ''}: {message}"
        if code == 429:
            retry = retry_after(getattr(exc.response, "headers", None))
            if retry is None:
                retry = _retry_info(exc.details)
            return VLMRateLimitError(self._say(f"rate limited, {what}"), retry_after=retry)
        if code in (401, 403) or (code == 400 and "API_KEY_INVALID" in str(exc.details)):
            return VLMAuthError(self._say(f"credentials refused, {what}"))
        if code == 408:
            return VLMTimeoutError(self._say(what))
        if code >= 500:
            return VLMServerError(
                self._say(f"server error, {what}"),
                retry_after=retry_after(getattr(exc.response, "headers", None)),
            )
        return VLMRequestError(self._say(f"request rejected, {what}"))

    def _say(self, text: str) -> str:
        return f"{self.name}: {self._mask.line(text)}"


def _transport_errors() -> tuple[tuple[type, ...], tuple[type, ...], tuple[type, ...]]:
    """(timeouts, transport failures, truncated bodies) of whichever HTTP libraries are here.

    The SDK sends through httpx2, httpx or aiohttp, whichever is installed, and lets their
    exceptions through unwrapped.
    """
    timeouts: list[type] = [TimeoutError]
    transports: list[type] = [OSError]
    truncations: list[type] = []
    for name in ("httpx2", "httpx"):
        try:
            lib = importlib.import_module(name)
        except ImportError:
            continue
        timeouts.append(lib.TimeoutException)
        transports.append(lib.TransportError)
    try:
        aiohttp = importlib.import_module("aiohttp")
    except ImportError:
        pass
    else:
        truncations.append(aiohttp.ClientPayloadError)
        transports.append(aiohttp.ClientError)
    return tuple(timeouts), tuple(transports), tuple(truncations)


def _word(value: Any) -> str | None:
    """An SDK enum's wire word (``FinishReason.MAX_TOKENS`` → ``"MAX_TOKENS"``)."""
    if value is None:
        return None
    word = getattr(value, "value", value)
    return str(word)


def _retry_info(details: Any) -> float | None:
    """Seconds from a ``google.rpc.RetryInfo`` error detail (``"retryDelay": "7s"``)."""
    error = details.get("error", details) if isinstance(details, dict) else None
    items = error.get("details") if isinstance(error, dict) else None
    for item in items if isinstance(items, list) else ():
        delay = item.get("retryDelay") if isinstance(item, dict) else None
        if isinstance(delay, str) and delay.endswith("s"):
            try:
                seconds = float(delay[:-1])
            except ValueError:
                continue
            if math.isfinite(seconds):
                return max(0.0, seconds)
    return None
