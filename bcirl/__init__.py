"""bcirl: learning what demonstrators want, with JAX and NumPyro."""

from bcirl import inference, models, tasks
from bcirl.models import Demonstrations, Features, InputError, TabularMDP

__version__ = "0.1.0"

__all__ = ["InputError", "TabularMDP", "Features", "Demonstrations", "models", "inference",
           "tasks", "__version__"]
