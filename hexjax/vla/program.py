"""What a traced program does, counted from its jaxpr (backend-independent, nothing compiled).

At batch 1 the policy is bound by kernel launches, not arithmetic, so the number of matrix
products one call executes is a figure of merit of its own: ``executed_dots`` counts them, a loop
body ``length`` times, in whatever order the program runs them. ``baked_bytes`` says how much data
a program closes over: XLA compiles each closed-over array into the program as a constant, so a
jitted closure over a model's parameters copies every weight into its HLO (204 MB of it for
``small``); parameters belong in the arguments.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator

import jax.extend.core as jex


def _subjaxprs(params: dict) -> Iterator[jex.Jaxpr]:
    for value in params.values():
        for item in value if isinstance(value, tuple | list) else (value,):
            if isinstance(item, jex.ClosedJaxpr):
                yield item.jaxpr
            elif isinstance(item, jex.Jaxpr):
                yield item


def executed_dots(jaxpr: jex.Jaxpr, shapes: set | None = None, times: int = 1) -> int:
    """How many ``dot_general``s one run of ``jaxpr`` executes (a scan body counts ``length``
    times), only those with an operand of one of ``shapes`` if given. A Pallas kernel counts as
    one, whatever tiles it multiplies inside: one launch (``hexjax.vla.fused_dit``)."""
    n = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "pallas_call":
            n += times if shapes is None else 0
            continue
        if eqn.primitive.name == "dot_general" and (
            shapes is None or any(tuple(v.aval.shape) in shapes for v in eqn.invars)
        ):
            n += times
        inner = times * eqn.params["length"] if eqn.primitive.name == "scan" else times
        n += sum(executed_dots(sub, shapes, inner) for sub in _subjaxprs(eqn.params))
    return n


def dot_precisions(jaxpr: jex.Jaxpr) -> Counter:
    """The ``dot_general``s written in ``jaxpr`` (each once, loop bodies included), counted by
    the precision they carry: ``"default"`` where none or DEFAULT was asked for (which lets XLA
    use TF32 for float32 operands on A100 and H100 GPUs), else its name, e.g. ``"HIGHEST"``."""
    counts: Counter = Counter()
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            precision = eqn.params.get("precision")
            if isinstance(precision, tuple):
                precision = precision[0]
            name = "DEFAULT" if precision is None else precision.name
            counts["default" if name == "DEFAULT" else name] += 1
        for sub in _subjaxprs(eqn.params):
            counts.update(dot_precisions(sub))
    return counts


def baked_bytes(traced) -> int:
    """Bytes of the arrays a traced program (``jax.jit(f).trace(...)``) closes over, which its
    compilation embeds as constants."""
    return int(sum(getattr(c, "nbytes", 0) for c in traced.jaxpr.consts))
