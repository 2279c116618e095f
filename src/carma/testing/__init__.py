"""Tools for testing code that uses carma, without a model, a network or the dataset.

* :class:`ScriptedReasoner` (``--reasoner test``): answers from a script, records what it
  was asked (like pydantic-ai's ``TestModel``).
"""

from carma.testing.reasoner import ScriptedReasoner

__all__ = ["ScriptedReasoner"]
