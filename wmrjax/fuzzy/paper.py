"""The paper's fuzzy reaching law (Keighobadi & Mohamadi 2011, Sec. IV, Fig. 4, Table I).

Inputs ``s`` and ``sdot`` (normalised) and output ``u_f`` each have 7 uniform triangular
sets NB, NM, NS, Z, PS, PM, PB with peaks ``-1, -2/3, ..., 1`` on ``[-1, 1]`` (half-width
1/3). The end sets extend 1/3 beyond the universe: for the inputs, which are clipped to
``[-1, 1]``, they are shoulders; for the output they are half triangles, so the centroid
of PB alone is ``1 - (1/3)/3 = 8/9``, the largest ``|u_f|``.

``PAPER_RULE_LABELS[i][j]`` is Table I: row ``i`` = the set of ``s``, column ``j`` = the
set of ``sdot``, both in the order NB..PB (the printed last row "PL" is PB, see
MODEL.md). ``u_f > 0`` when ``s < 0``; the controller uses ``u_r = -K_f u_f``.

``paper_engine(and_op="min", implication="min", aggregation="max",
defuzzification="centroid")`` returns the engine (the paper's choice is the default:
min AND, min implication, max aggregation, centroid); the keywords give variants.

Properties (tested): ``u(-s, -sdot) = -u(s, sdot)``, ``u(s, sdot) = u(sdot, s)`` (Table I
is symmetric), ``u(0, 0) = 0``, ``|u| <= 8/9``. **Not monotone**: although Table I is
non-increasing along rows and columns, the min-max-centroid surface is not -- where two
neighbouring rules share a consequent (e.g. (NB, NB) and (NM, NB) both give PB) that set's
clip level ``max(mu_NB(s), mu_NM(s))`` dips to 1/2 between the peaks, its clipped shape
widens towards the centre and the centroid moves against the table. ``u`` rises with
``s`` on ~8 % of the plane, by at most 0.0301 (from s = -0.833 to s = -0.712 at
sdot = -0.955, confirmed with scikit-fuzzy); likewise in ``sdot``. The variants with
product implication and product AND (max or sum aggregation), or with product
implication and sum aggregation, are monotone.
"""

from __future__ import annotations

import functools

from wmrjax.fuzzy.engine import MamdaniEngine
from wmrjax.fuzzy.sets import FuzzyVariable, uniform_triangles

__all__ = ["LABELS", "PAPER_RULES", "PAPER_RULE_LABELS", "U_MAX", "paper_engine", "paper_variable"]

LABELS = ("NB", "NM", "NS", "Z", "PS", "PM", "PB")

PAPER_RULE_LABELS = (
    ("PB", "PB", "PM", "PM", "PS", "PS", "Z"),  # s = NB
    ("PB", "PM", "PM", "PS", "PS", "Z", "NS"),  # s = NM
    ("PM", "PM", "PS", "PS", "Z", "NS", "NS"),  # s = NS
    ("PM", "PS", "PS", "Z", "NS", "NS", "NM"),  # s = Z
    ("PS", "PS", "Z", "NS", "NS", "NM", "NM"),  # s = PS
    ("PS", "Z", "NS", "NS", "NM", "NM", "NB"),  # s = PM
    ("Z", "NS", "NS", "NM", "NM", "NB", "NB"),  # s = PB (printed "PL")
)

#: Table I as output-set indices (0 = NB ... 6 = PB).
PAPER_RULES = tuple(tuple(LABELS.index(v) for v in row) for row in PAPER_RULE_LABELS)

#: Largest |u_f| of the paper engine (centroid of the half triangle PB).
U_MAX = 8.0 / 9.0


def paper_variable(name: str) -> FuzzyVariable:
    """7 uniform triangles NB..PB on ``[-1, 1]``."""
    return uniform_triangles(name, -1.0, 1.0, LABELS)


@functools.lru_cache(maxsize=64)
def paper_engine(
    and_op: str = "min",
    implication: str = "min",
    aggregation: str = "max",
    defuzzification: str = "centroid",
) -> MamdaniEngine:
    """The paper's FSMC engine ``u_f = engine(s, sdot)`` (or a variant)."""
    return MamdaniEngine(
        inputs=(paper_variable("s"), paper_variable("sdot")),
        output=paper_variable("u_f"),
        rules=PAPER_RULES,
        and_op=and_op,
        implication=implication,
        aggregation=aggregation,
        defuzzification=defuzzification,
    )
