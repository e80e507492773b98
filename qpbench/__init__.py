"""qpbench: the RHC quadratic programs of a Panda arm as a QP-solver benchmark."""

__version__ = "0.1.0"
