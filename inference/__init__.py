"""How it is fitted: MaxEnt, margin, EM, SVI, NUTS, actor-critic; diagnostics; prediction."""

__all__: list[str] = []
