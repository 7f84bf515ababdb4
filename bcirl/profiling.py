"""Counting what JAX compiles: the cost a user pays before the first result.

`CompileCounter` listens to JAX's monitoring events while it is open and records how many
XLA programs were compiled and how long tracing, lowering and compiling took, so tests can
assert that a second fit compiles nothing and benchmarks can split wall time into compile
and execute.
"""

from __future__ import annotations

import dataclasses

import jax

__all__ = ["CompileCounter"]

_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"  # compiled or loaded
_CACHE_HIT = "/jax/compilation_cache/cache_hits"  # loaded from the persistent cache
_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    _BACKEND_COMPILE,
)


@dataclasses.dataclass
class CompileCounter:
    """Context manager: `with CompileCounter() as c: ...`, then `c.compiles` (XLA backend
    compilations; programs loaded from the persistent cache are counted in `c.cache_hits`
    instead) and `c.seconds` (tracing + lowering + compiling or loading)."""

    compiles: int = 0
    seconds: float = 0.0
    cache_hits: int = 0

    def _listen(self, event: str, duration: float, **_) -> None:
        if event == _BACKEND_COMPILE:
            self.compiles += 1
        if event in _COMPILE_EVENTS:
            self.seconds += float(duration)

    def _count_hit(self, event: str, **_) -> None:
        if event == _CACHE_HIT:
            # The backend-compile event also wraps a load from the cache: not a compilation.
            self.cache_hits += 1
            self.compiles -= 1

    def __enter__(self) -> CompileCounter:
        self.compiles, self.seconds, self.cache_hits = 0, 0.0, 0
        jax.monitoring.register_event_duration_secs_listener(self._listen)
        jax.monitoring.register_event_listener(self._count_hit)
        return self

    def __exit__(self, *exc) -> None:
        jax.monitoring.unregister_event_duration_listener(self._listen)
        jax.monitoring.unregister_event_listener(self._count_hit)
