"""Site names that ArviZ can store: a NumPyro handler for models composed under `scope`.

`numpyro.handlers.scope` joins a prefix to each site name with `/` by default, and an xarray
DataTree (ArviZ 1.x) reads `/` as a group path, so `arviz.from_numpyro` refuses such a model's
samples. `arviz_names(model)` rewrites every `/` in the names of its sites and of its plates'
frames (the ArviZ dims) to a divider that DataTree accepts, whatever scopes a model (or code it
calls) nests; `scope(..., divider=".")` does the same for the scopes one writes oneself.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpyro.infer
import numpyro.infer.initialization  # noqa: F401
from numpyro.primitives import CondIndepStackFrame, Messenger

from .errors import InputError

__all__ = ["arviz_names"]

# ArviZ 1.x's `from_numpyro` reads the attribute `numpyro.infer.initialization`; when arviz is
# imported before numpyro (its lazy loader then loads numpyro), the package lacks that
# attribute although the submodule is loaded, and every `from_numpyro` fails with an
# AttributeError. Restore the attribute Python's import would normally have set.
if not hasattr(numpyro.infer, "initialization"):
    numpyro.infer.initialization = sys.modules["numpyro.infer.initialization"]


class arviz_names(Messenger):  # noqa: N801 (a NumPyro handler, named like numpyro.handlers)
    """Rewrite `/` in site and plate names to `divider` (default `.`).

    Use it outermost, around the whole model, so it sees the names after every `scope`
    inside: `MCMC(NUTS(arviz_names(model)))`, then `arviz.from_numpyro(mcmc,
    log_likelihood=True)` holds `morning.weights`, `morning.demonstrations`, ...

    Args:
        fn: the model (a callable with NumPyro primitives), or None to use as a context.
        divider: the replacement for `/`: a non-empty string without `/`.
    """

    def __init__(self, fn: Callable | None = None, divider: str = ".") -> None:
        if not isinstance(divider, str) or not divider or "/" in divider:
            raise InputError(f"divider must be a non-empty string without '/', got "
                             f"{divider!r}")
        self.divider = divider
        super().__init__(fn)

    def process_message(self, msg) -> None:
        if msg.get("name"):
            msg["name"] = msg["name"].replace("/", self.divider)
        if msg.get("cond_indep_stack"):
            msg["cond_indep_stack"] = [
                CondIndepStackFrame(frame.name.replace("/", self.divider), frame.dim,
                                    frame.size)
                for frame in msg["cond_indep_stack"]]
