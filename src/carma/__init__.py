"""carma: situational grounding of human-robot group interaction (CARMA).

From observations of several people and a robot at a table, carma produces uniquely
identified actor-action-object triplets over time and keeps them in a persistent Memory.
"""

from carma.config import Configuration, RunConfig
from carma.errors import CarmaError, ConfigError, DatasetError, MemoryStoreError, ReasonerError, VLMResponseError
from carma.types import Action, Frame, PersonView, TimedTriplet, Triplet

__version__ = "0.1.0"

__all__ = [
    "Action",
    "CarmaError",
    "ConfigError",
    "Configuration",
    "DatasetError",
    "Frame",
    "MemoryStoreError",
    "PersonView",
    "ReasonerError",
    "RunConfig",
    "TimedTriplet",
    "Triplet",
    "VLMResponseError",
    "__version__",
]
