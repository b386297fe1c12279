"""What a model is: variables, the two-slice graph, CPD tensors (no algorithms)."""

from dbnlab.model.dbn import DBN, Variable

__all__ = ["DBN", "Variable"]
