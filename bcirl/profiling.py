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

_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    _BACKEND_COMPILE,
)


@dataclasses.dataclass
class CompileCounter:
    """Context manager: `with CompileCounter() as c: ...`, then `c.compiles` (XLA backend
    compilations; persistent-cache hits are not compilations) and `c.seconds` (tracing +
    lowering + compiling)."""

    compiles: int = 0
    seconds: float = 0.0

    def _listen(self, event: str, duration: float, **_) -> None:
        if event == _BACKEND_COMPILE:
            self.compiles += 1
        if event in _COMPILE_EVENTS:
            self.seconds += float(duration)

    def __enter__(self) -> CompileCounter:
        self.compiles, self.seconds = 0, 0.0
        jax.monitoring.register_event_duration_secs_listener(self._listen)
        return self

    def __exit__(self, *exc) -> None:
        jax.monitoring.unregister_event_duration_listener(self._listen)
