"""Deprecated: :mod:`uni6d.inference.estimator` (this path is removed in the next release)."""

from uni6d._compat import alias_module

alias_module(__name__, "uni6d.inference.estimator")
