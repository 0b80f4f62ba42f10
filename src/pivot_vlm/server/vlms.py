"""The server's models, shared by every run: one client per spec, one concurrency and
requests-per-minute limit per provider (so ``--concurrency``/``--rpm`` hold across runs), and
one completion cache. Simulated VLMs are made per run: each answers from its run's truth."""

from __future__ import annotations

from pivot_vlm.judges import Judge
from pivot_vlm.vlm.base import VLM, aclose
from pivot_vlm.vlm.cache import CompletionCache
from pivot_vlm.vlm.reliable import RateLimiter
from pivot_vlm.vlm.spec import ProviderOptions, is_simulated, make_vlm


class VLMPool:
    """Hands each run its VLM; ``aclose`` closes the shared clients."""

    def __init__(self, provider: ProviderOptions, sim_latency: float | None = None) -> None:
        self.provider = provider
        self.sim_latency = sim_latency
        self._shared: dict[str, VLM] = {}
        self._limiters: dict[str, RateLimiter] = {}
        self._cache = None if provider.cache is None else CompletionCache(provider.cache)

    def get(self, spec: str, judge: Judge | None, seed: int) -> VLM:
        """The VLM for one run of ``spec`` (``judge``: the run's truth, for the simulator)."""
        if is_simulated(spec):
            return make_vlm(spec, judge=judge, seed=seed, latency_s=self.sim_latency)
        kind = spec.split(":", 1)[0]
        if spec not in self._shared:
            p = self.provider
            limiter = self._limiters.setdefault(kind, RateLimiter(p.max_concurrent, p.per_minute))
            self._shared[spec] = make_vlm(spec, provider=p, limiter=limiter, cache=self._cache)
        return self._shared[spec]

    def check(self, spec: str) -> None:
        """Fail now (ConfigError) if ``spec`` cannot be made, e.g. a provider's key is unset."""
        if not is_simulated(spec):
            self.get(spec, None, 0)

    async def aclose(self) -> None:
        for vlm in self._shared.values():
            await aclose(vlm)
        if self._cache is not None:
            self._cache.close()
