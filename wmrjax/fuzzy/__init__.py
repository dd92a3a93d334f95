"""Mamdani fuzzy inference in JAX with an exact closed-form centroid.

Public API
----------
Sets and variables (:mod:`wmrjax.fuzzy.sets`)
    ``FuzzySet``, ``triangle(name, a, b, c)``, ``trapezoid(name, a, b, c, d)``,
    ``FuzzyVariable(name, lo, hi, sets)``, ``uniform_triangles(name, lo, hi, labels)``.
Engine (:mod:`wmrjax.fuzzy.engine`)
    ``MamdaniEngine(inputs, output, rules, and_op, implication, aggregation,
    defuzzification)``; ``engine(*x)`` exact, ``engine.smooth(*x, temperature=...)``
    smooth, ``engine.evaluate(*x, path=...)``, ``engine.levels(*x)``,
    ``engine.aggregated_membership(u, *x)``.
The paper's controller (:mod:`wmrjax.fuzzy.paper`)
    ``paper_engine(and_op="min", implication="min", aggregation="max",
    defuzzification="centroid")``, ``PAPER_RULES``, ``PAPER_RULE_LABELS``, ``LABELS``,
    ``U_MAX`` (= 8/9).
Smooth variant (``engine.smooth``)
    ``DEFAULT_TEMPERATURE`` (0.05, a membership grade) and ``DOCUMENTED_DEVIATION``
    (temperature -> asserted bound on ``max |smooth - exact|`` for the paper's engine).

Module map: ``sets`` (static set geometry), ``ops`` (exact / smooth min-max algebra),
``membership`` (grades of crisp inputs), ``rules`` (rule table, firing, aggregation),
``centroid`` (exact defuzzification: structured closed form and general breakpoint
method), ``engine``, ``paper``. Private: ``_smooth`` (the smooth variant: its definition,
accuracy and derivatives), ``_stacked`` (the same engine in stacked form, for the
derivatives) and ``_quadrature`` (the smooth centroid without a closed form).
"""

from wmrjax.fuzzy._smooth import DEFAULT_TEMPERATURE, DOCUMENTED_DEVIATION
from wmrjax.fuzzy.engine import (
    AGGREGATIONS,
    AND_OPS,
    DEFUZZIFICATIONS,
    IMPLICATIONS,
    MamdaniEngine,
)
from wmrjax.fuzzy.paper import (
    LABELS,
    PAPER_RULE_LABELS,
    PAPER_RULES,
    U_MAX,
    paper_engine,
    paper_variable,
)
from wmrjax.fuzzy.sets import FuzzySet, FuzzyVariable, trapezoid, triangle, uniform_triangles

__all__ = [
    "AGGREGATIONS",
    "AND_OPS",
    "DEFAULT_TEMPERATURE",
    "DEFUZZIFICATIONS",
    "DOCUMENTED_DEVIATION",
    "IMPLICATIONS",
    "LABELS",
    "PAPER_RULES",
    "PAPER_RULE_LABELS",
    "U_MAX",
    "FuzzySet",
    "FuzzyVariable",
    "MamdaniEngine",
    "paper_engine",
    "paper_variable",
    "trapezoid",
    "triangle",
    "uniform_triangles",
]
