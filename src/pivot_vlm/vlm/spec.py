"""VLM spec strings (``sim:default``, ``openai:gpt-4o``, ``ollama:llava`` …) → VLM objects.

Real providers are wrapped, innermost first, in :class:`~pivot_vlm.vlm.reliable.ReliableVLM`
(retries, shared rate limits) and, when a cache file is given,
:class:`~pivot_vlm.vlm.cache.CachedVLM` (a hit is neither rate-limited nor paid for).
"""

from __future__ import annotations

import base64
import json
import os
import urllib.request
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from urllib.parse import unquote, urlencode, urlsplit, urlunsplit

from pivot_vlm.errors import ConfigError, PivotError
from pivot_vlm.judges import Judge
from pivot_vlm.vlm.base import VLM
from pivot_vlm.vlm.cache import CachedVLM, CompletionCache
from pivot_vlm.vlm.provider_common import mask_url, split_query
from pivot_vlm.vlm.reliable import RateLimiter, ReliableVLM, RetryPolicy
from pivot_vlm.vlm.scripted import ReplayVLM
from pivot_vlm.vlm.simulated import PROFILES, SimVLM

PROVIDERS = ("openai", "ollama", "vllm", "anthropic", "gemini")
OLLAMA_URL = "http://localhost:11434/v1"
VLLM_URL = "http://localhost:8000/v1"
# Used only when no model is named and a key is found; name one with --vlm to choose.
DEFAULT_MODELS = {
    "openai": "gpt-4o",
    "anthropic": "claude-3-5-sonnet-latest",
    "gemini": "gemini-2.0-flash",
}
SPEC_HELP = (
    f"sim[:{'|'.join(PROFILES)}] (simulated; needs a ground truth), replay:TRACE_DIR, "
    "openai:MODEL, ollama:MODEL, vllm:MODEL, anthropic:MODEL, gemini:MODEL, hf:MODEL_OR_FOLDER"
)


@dataclass(frozen=True)
class ProviderOptions:
    """How real providers are reached and guarded.

    ``base_url`` overrides the provider's address (tests, gateways, OpenRouter, Azure-style
    endpoints); ``max_concurrent``/``per_minute`` are shared by every instance of a run;
    ``cache`` is a SQLite file of completions; ``prices`` overrides the price table;
    ``device`` is where a local ``hf:`` model runs (``cpu``, ``cuda``, ``cuda:1``, ``mps``).
    Its repr shows ``base_url`` with its credentials masked.
    """

    base_url: str | None = None
    timeout_s: float = 120.0
    detail: str | None = None
    retry: RetryPolicy = field(default_factory=RetryPolicy)
    max_concurrent: int | None = 8
    per_minute: int | None = None
    cache: str | Path | None = None
    prices: Mapping[str, object] | None = None
    device: str = "cpu"

    def __repr__(self) -> str:
        shown = {f.name: getattr(self, f.name) for f in fields(self)}
        if self.base_url:
            shown["base_url"] = mask_url(self.base_url)
        return f"ProviderOptions({', '.join(f'{k}={v!r}' for k, v in shown.items())})"


def is_simulated(spec: str | None) -> bool:
    """Whether ``spec`` names the simulated VLM (``sim`` or ``sim:PROFILE``)."""
    return bool(spec) and str(spec).strip().split(":", 1)[0] == "sim"


def make_vlm(
    spec: str,
    *,
    judge: Judge | None = None,
    seed: int = 0,
    latency_s: float | None = None,
    provider: ProviderOptions | None = None,
    limiter: RateLimiter | None = None,
    cache: CompletionCache | None = None,
) -> VLM:
    """The VLM a spec string names; ConfigError says what is wrong and what is allowed.

    ``limiter`` and ``cache``, when given, are shared instead of new ones made from
    ``provider`` (a server keeps one limiter per provider and one cache for every model).
    """
    provider_name, _, arg = spec.strip().partition(":")
    if provider_name == "sim":
        if judge is None:
            raise ConfigError(
                "the simulated VLM needs a ground truth to answer from: give --sim-target X,Y "
                "or --sim-box X0,Y0,X1,Y1"
            )
        return SimVLM(judge, arg or "default", seed=seed, latency_s=latency_s)
    if provider_name == "replay":
        if not arg:
            raise ConfigError("replay needs a trace: replay:PATH_TO_TRACE_DIR")
        try:
            return ReplayVLM.from_trace(arg)
        except PivotError as exc:  # a missing or foreign trace is bad input
            raise ConfigError(str(exc)) from None
    if provider_name in PROVIDERS:
        if not arg:
            raise ConfigError(f"{provider_name} needs a model: {provider_name}:MODEL")
        opts = provider or ProviderOptions()
        limiter = limiter or RateLimiter(opts.max_concurrent, opts.per_minute)
        guarded = ReliableVLM(_provider(provider_name, arg, opts), opts.retry, limiter)
        return _cached(guarded, opts, cache)
    if provider_name == "hf":
        if not arg:
            raise ConfigError("hf needs a model: hf:MODEL_ID_OR_FOLDER")
        from pivot_vlm.vlm.hf_local import HFVLM

        opts = provider or ProviderOptions()
        local: VLM = HFVLM(arg, device=opts.device)  # local: nothing to retry or rate-limit
        return _cached(local, opts, cache)
    raise ConfigError(f"unknown VLM spec {spec!r}; use {SPEC_HELP}")


def _provider(name: str, model: str, opts: ProviderOptions) -> VLM:
    from pivot_vlm.vlm.pricing import price_for

    price = price_for(f"{name}:{model}", opts.prices)  # type: ignore[arg-type]
    cost = None if price is None else (price.input_per_mtok, price.output_per_mtok)
    if name in ("openai", "ollama", "vllm"):
        from pivot_vlm.vlm.openai_compat import OpenAIVLM

        base_url, key = opts.base_url, None
        if name == "ollama":
            base_url = base_url or _ollama_url()
            key = os.environ.get("OLLAMA_API_KEY", "ollama")
        elif name == "vllm":
            base_url = base_url or os.environ.get("VLLM_BASE_URL", VLLM_URL)
            key = os.environ.get("VLLM_API_KEY", "EMPTY")
        return OpenAIVLM(
            model,
            base_url=base_url,
            api_key=key,
            name=f"{name}:{model}",
            detail=opts.detail,  # type: ignore[arg-type]
            timeout_s=opts.timeout_s,
            price=cost,
        )
    if name == "anthropic":
        from pivot_vlm.vlm.anthropic import AnthropicVLM

        return AnthropicVLM(model, base_url=opts.base_url, timeout_s=opts.timeout_s, price=cost)
    from pivot_vlm.vlm.gemini import GeminiVLM

    return GeminiVLM(model, base_url=opts.base_url, timeout_s=opts.timeout_s, price=cost)


def _cached(vlm: VLM, opts: ProviderOptions, cache: CompletionCache | None) -> VLM:
    if cache is not None:
        return CachedVLM(vlm, cache)
    if opts.cache is None:
        return vlm
    return CachedVLM(vlm, CompletionCache(opts.cache))


def default_cache_path() -> Path:
    """Where completions are cached unless told otherwise: ``$PIVOT_CACHE`` or the user's
    cache folder (``$XDG_CACHE_HOME``, else ``~/.cache``)."""
    if os.environ.get("PIVOT_CACHE"):
        return Path(os.environ["PIVOT_CACHE"]).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "pivot-vlm" / "completions.sqlite"


def _ollama_url() -> str:
    host = os.environ.get("OLLAMA_HOST")
    if not host:
        return OLLAMA_URL
    if "://" not in host:
        host = f"http://{host}"
    return host.rstrip("/") + "/v1"


def detect_vlm(env: Mapping[str, str] | None = None, probe: bool = True) -> tuple[str, str] | None:
    """The first configured provider as (spec, why): an API key in the environment, then a
    local Ollama or vLLM server that answers within a moment; None when there is none."""
    env = os.environ if env is None else env
    if env.get("OPENAI_API_KEY"):
        return f"openai:{DEFAULT_MODELS['openai']}", "OPENAI_API_KEY is set"
    if env.get("ANTHROPIC_API_KEY"):
        return f"anthropic:{DEFAULT_MODELS['anthropic']}", "ANTHROPIC_API_KEY is set"
    for key in ("GEMINI_API_KEY", "GOOGLE_API_KEY"):
        if env.get(key):
            return f"gemini:{DEFAULT_MODELS['gemini']}", f"{key} is set"
    if not probe:
        return None
    for name, url in (("ollama", _ollama_url()), ("vllm", env.get("VLLM_BASE_URL", VLLM_URL))):
        model = _first_model(url)
        if model:
            return f"{name}:{model}", f"a {name} server answers at {mask_url(url)}"
    return None


def _first_model(base_url: str, timeout_s: float = 0.3) -> str | None:
    """The first model an OpenAI-compatible server lists at ``/models``, if it answers (a
    base URL's user and password are sent as Basic credentials, its query kept)."""
    base, query = split_query(base_url)
    try:
        parts = urlsplit(base)
        headers = {}
        if parts.username is not None:
            pair = f"{unquote(parts.username)}:{unquote(parts.password or '')}"
            headers["Authorization"] = "Basic " + base64.b64encode(pair.encode()).decode()
        netloc = parts.netloc.rpartition("@")[2]
        path = parts.path.rstrip("/") + "/models"
        url = urlunsplit(parts._replace(netloc=netloc, path=path, query=urlencode(query)))
        request = urllib.request.Request(url, headers=headers)
        with urllib.request.urlopen(request, timeout=timeout_s) as r:
            data = json.loads(r.read(1_000_000))
        return str(data["data"][0]["id"])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return None
