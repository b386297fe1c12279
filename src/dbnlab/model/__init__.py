"""What a model is: variables, the two-slice graph, CPD tensors (no algorithms).

:class:`DBN` and :class:`Variable` (:mod:`dbnlab.model.dbn`); data validation and encoding
(:mod:`dbnlab.model.data`: :func:`encode`, :class:`Encoded`); model files
(:mod:`dbnlab.model.io`); sampling (:mod:`dbnlab.model.sampling`); pgmpy in and out
(:mod:`dbnlab.model.pgmpy_io`).
"""

from dbnlab.model.data import Encoded, encode
from dbnlab.model.dbn import DBN, Variable

__all__ = ["DBN", "Encoded", "Variable", "encode"]
