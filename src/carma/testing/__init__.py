"""Tools for testing code that uses carma, without a model, a network or the dataset.

* :class:`ScriptedReasoner` (``--reasoner test``): answers from a script, records what it
  was asked (like pydantic-ai's ``TestModel``);
* :mod:`carma.testing.variants`: the same recording as another camera or room would give
  it (resolution, distance, white balance, lighting, compression, noise, blur, mirror);
* :mod:`carma.testing.synthetic`: synthetic RGB-D table scenes with known objects.
"""

from carma.testing.reasoner import ScriptedReasoner

__all__ = ["ScriptedReasoner"]
