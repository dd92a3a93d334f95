"""The claims of the paper's section V, each with a precise criterion, checked on numbers.

:func:`evaluate_claims` is a pure function of per-run metric arrays (the dicts of
:func:`wmrjax.analysis.metrics.summarise`, one (n,) array per key, per controller): one dict of
arrays for the ``nominal`` scenario and one for the ``paper`` scenario (uncertainty,
disturbance and noise). It returns one record per claim: the paper's statement, where the
paper makes it, the criterion, the measured numbers, the verdict and, where the verdict
needs one, a note on why. The criteria were fixed from the paper's text before any
result was looked at; thresholds are stated in SI units:

* "error after settling" is ``rms_pos_settled`` (RMS of ``|q_d - q|`` over ``t >= 5 s``),
  "max error after settling" ``max_pos_settled``, "whole-run" errors ``rms_pos``;
* orientation uses the heading consistent with the model (``rms_heading_model``): the
  paper's own ψ_d is not reachable in this model (a perfect tracker settles 0.080 rad
  away, MODEL.md), so ``rms_heading_paper`` is reported but not judged;
* torque claims use the right wheel, as the paper's Figs. 8 and 14 do;
* every statistic is over the non-diverged runs; divergences are counted apart.

Nothing here tunes anything: the numbers come from the controllers' documented default
gains (:func:`wmrjax.analysis.reproduction.reproduce` runs them; ``python -m
tuning.reproduce`` writes the table).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["CONTROLLERS", "CRITERIA", "claims_markdown", "evaluate_claims", "verdicts"]

#: The three controllers the claims compare, in the paper's order.
CONTROLLERS = ("fl", "smc", "fsmc")

#: Thresholds of the criteria (fixed before looking at any result).
TRACK_MAX_ERROR_M = 0.01  # C1: 1 cm, 0.4 % of the 2.50 m radius of the paper's circle
GROWTH_FACTOR = 2.0  # C4: "much more" = at least twice the SMCs' growth
ROBUST_P95_ERROR_M = 0.01  # C5: 1 cm
ROBUST_P95_HEADING_RAD = 0.05  # C5: 2.9 degrees, five times the heading noise (0.01 rad)

#: Claim id -> (paper's statement, where, criterion).
CRITERIA: dict[str, tuple[str, str, str]] = {
    "C1": ("All three controllers track the reference circle with significant accuracy.",
           "Sec. V, Fig. 5 (nominal)",
           "Nominal scenario: no run of FL, SMC or FSMC diverges, and for each the worst "
           f"max |q_d - q| over t >= settle time is < {TRACK_MAX_ERROR_M * 100:g} cm."),
    "C2": ("Without uncertainty, FL tracks position and orientation better than the "
           "sliding-mode controllers.",
           "Sec. V, Figs. 6, 7, 9 (nominal)",
           "Nominal scenario: FL's median whole-run RMS position error and its median RMS "
           "heading error (model heading) are both smaller than SMC's and FSMC's."),
    "C3": ("Without uncertainty, FL needs significantly larger driving torques.",
           "Sec. V, Fig. 8 (nominal)",
           "Nominal scenario: FL's median RMS and median peak |T_R| are both larger than "
           "SMC's and FSMC's."),
    "C4": ("Under modelling uncertainty and noise, FL is highly sensitive: its error grows "
           "much more than that of SMC and FSMC.",
           "Sec. V, Figs. 10-13; Sec. VI",
           "Growth = median RMS position error after settling on 'paper' minus that on "
           f"'nominal'; holds if FL's growth >= {GROWTH_FACTOR:g} x the larger of SMC's and "
           "FSMC's."),
    "C5": ("SMC and FSMC stay robust, with small tracking errors, under uncertainty and "
           "noise.",
           "Sec. V, Figs. 10-13",
           "'paper' scenario: for both SMC and FSMC no run diverges, the 95th percentile of "
           f"the RMS position error after settling is < {ROBUST_P95_ERROR_M * 100:g} cm and "
           f"that of the RMS heading error (model) is < {ROBUST_P95_HEADING_RAD:g} rad."),
    "C6": ("FSMC gives more reliable tracking than SMC.",
           "Sec. V (Figs. 10-13); abstract (less chattering)",
           "'paper' scenario, FSMC below SMC on all three: (a) 95th percentile of the RMS "
           "position error after settling (spread), (b) worst max |q_d - q| after settling "
           "(worst case), (c) median chattering index."),
    "C7": ("The sliding-mode controllers request small driving torques, bounded to a small "
           "upper level, while FL's are considerably large.",
           "Sec. V, Fig. 14 (uncertainty and noise)",
           "'paper' scenario, for SMC and for FSMC: median RMS T_R below FL's and worst "
           "peak |T_R| below FL's."),
}


# ---------------------------------------------------------------------------- helpers
def _ok(m: Mapping[str, Any]) -> np.ndarray:
    return ~np.asarray(m["diverged"], dtype=bool).ravel()


def _vals(m: Mapping[str, Any], key: str) -> np.ndarray:
    return np.asarray(m[key], dtype=np.float64).ravel()[_ok(m)]


def _stat(m: Mapping[str, Any], key: str, how: str) -> float:
    v = _vals(m, key)
    if v.size == 0:
        return float("nan")
    if how == "median":
        return float(np.median(v))
    if how == "p95":
        return float(np.percentile(v, 95))
    if how == "worst":
        return float(np.max(v))
    raise ValueError(how)  # pragma: no cover


def _n_div(m: Mapping[str, Any]) -> int:
    return int(np.sum(np.asarray(m["diverged"], dtype=bool)))


def _lt(a: float, b: float) -> bool:
    """a < b, False when either is nan."""
    return bool(np.isfinite(a) and np.isfinite(b) and a < b)


def _f(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _record(cid: str, holds: bool, measured: dict[str, Any], note: str = "",
            parts: dict[str, bool] | None = None) -> dict[str, Any]:
    claim, where, criterion = CRITERIA[cid]
    out = {"id": cid, "claim": claim, "where": where, "criterion": criterion,
           "holds": bool(holds), "measured": measured}
    if parts is not None:
        out["parts"] = {k: bool(v) for k, v in parts.items()}
    out["note"] = note
    return out


def _mm(x: float) -> str:
    return f"{1e3 * x:.3g} mm" if np.isfinite(x) else "n/a"


# ---------------------------------------------------------------------------- claims
def evaluate_claims(nominal: Mapping[str, Mapping[str, Any]],
                    paper: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Check claims C1-C7 (see :data:`CRITERIA`).

    Args:
        nominal: ``{"fl"|"smc"|"fsmc": {metric: (n_nom,) array}}`` on the ``nominal``
            scenario (deterministic, so one run per controller is enough).
        paper: the same on the ``paper`` scenario (a Monte-Carlo ensemble).

    Returns:
        A list of records ``{"id", "claim", "where", "criterion", "holds", "measured",
        ["parts"], "note"}``; ``measured`` holds plain floats (``None`` for nan).
    """
    for name in CONTROLLERS:
        for which, d in (("nominal", nominal), ("paper", paper)):
            if name not in d:
                raise ValueError(f"evaluate_claims: {which} has no controller {name!r}")
    fl, smc, fsmc = CONTROLLERS
    sm = (smc, fsmc)
    out = []

    # C1 ------------------------------------------------------------------------------
    worst = {c: _stat(nominal[c], "max_pos_settled", "worst") for c in CONTROLLERS}
    ndiv = {c: _n_div(nominal[c]) for c in CONTROLLERS}
    holds = all(ndiv[c] == 0 and _lt(worst[c], TRACK_MAX_ERROR_M) for c in CONTROLLERS)
    note = "" if holds else "; ".join(
        f"{c}: {ndiv[c]} diverged, worst max error {_mm(worst[c])}" for c in CONTROLLERS
        if not (ndiv[c] == 0 and _lt(worst[c], TRACK_MAX_ERROR_M)))
    out.append(_record("C1", holds, {
        "worst_max_pos_settled_m": {c: _f(worst[c]) for c in CONTROLLERS},
        "n_diverged": ndiv,
        "paper_median_rms_pos_settled_m": {c: _f(_stat(paper[c], "rms_pos_settled", "median"))
                                           for c in CONTROLLERS},
    }, note))

    # C2 ------------------------------------------------------------------------------
    pos = {c: _stat(nominal[c], "rms_pos", "median") for c in CONTROLLERS}
    hdg = {c: _stat(nominal[c], "rms_heading_model", "median") for c in CONTROLLERS}
    hdg_p = {c: _stat(nominal[c], "rms_heading_paper", "median") for c in CONTROLLERS}
    p_pos = all(_lt(pos[fl], pos[c]) for c in sm)
    p_hdg = all(_lt(hdg[fl], hdg[c]) for c in sm)
    beat_pos = [c for c in sm if not _lt(pos[fl], pos[c])]
    beat_hdg = [c for c in sm if not _lt(hdg[fl], hdg[c])]
    note = ""
    if beat_pos or beat_hdg:
        note = (f"Median whole-run RMS position error: FL {_mm(pos[fl])}, SMC {_mm(pos[smc])}, "
                f"FSMC {_mm(pos[fsmc])}; all tiny. ")
        if beat_pos:
            note += f"FL's position error is not the smallest ({', '.join(beat_pos)} lower). "
        if beat_hdg:
            note += f"FL's heading error is not the smallest ({', '.join(beat_hdg)} lower). "
        if fsmc in beat_pos + beat_hdg:
            note += ("FL's PD law leaves the small error of the zero-order hold (the torque is "
                     "held over each 1 ms sample while the reference accelerates); FSMC's "
                     "integral term and fuzzy reaching term act as extra feedback and shrink "
                     "it further. ")
        if smc in beat_pos + beat_hdg:
            note += "SMC beats FL here despite its sign-law chattering. "
    out.append(_record("C2", p_pos and p_hdg, {
        "median_rms_pos_m": {c: _f(pos[c]) for c in CONTROLLERS},
        "median_rms_heading_model_rad": {c: _f(hdg[c]) for c in CONTROLLERS},
        "median_rms_heading_paper_rad (not judged)": {c: _f(hdg_p[c]) for c in CONTROLLERS},
    }, note.strip(), parts={"position": p_pos, "orientation": p_hdg}))

    # C3 ------------------------------------------------------------------------------
    rms = {c: _stat(nominal[c], "rms_torque_R", "median") for c in CONTROLLERS}
    peak = {c: _stat(nominal[c], "peak_torque_R", "median") for c in CONTROLLERS}
    p_rms = all(_lt(rms[c], rms[fl]) for c in sm)
    p_peak = all(_lt(peak[c], peak[fl]) for c in sm)
    note = ""
    if not (p_rms and p_peak):
        note = (f"Median RMS T_R: FL {rms[fl]:.3g}, SMC {rms[smc]:.3g}, FSMC {rms[fsmc]:.3g} "
                "N m. On the nominal plant, started on the reference, FL applies the torque "
                "the reference needs (its feedback terms stay ~0); SMC and FSMC apply the "
                "same equivalent torque plus a reaching term M^ K_d^-1 w: SMC's sign law "
                "switches w = ±rho every sample (a torque square wave), FSMC's fuzzy term "
                "is ~0 this close to the surface, so its torque equals FL's to a few "
                "digits. The paper's larger FL torques need an initial error, other gains "
                "or torque limits it does not state.")
    out.append(_record("C3", p_rms and p_peak, {
        "median_rms_torque_R_Nm": {c: _f(rms[c]) for c in CONTROLLERS},
        "median_peak_torque_R_Nm": {c: _f(peak[c]) for c in CONTROLLERS},
    }, note, parts={"rms": p_rms, "peak": p_peak}))

    # C4 ------------------------------------------------------------------------------
    nom = {c: _stat(nominal[c], "rms_pos_settled", "median") for c in CONTROLLERS}
    pap = {c: _stat(paper[c], "rms_pos_settled", "median") for c in CONTROLLERS}
    growth = {c: pap[c] - nom[c] for c in CONTROLLERS}
    ref_growth = max(growth[c] for c in sm)
    ratio = growth[fl] / ref_growth if ref_growth > 0 else float("inf")
    holds = bool(np.isfinite(growth[fl]) and np.isfinite(ref_growth)
                 and growth[fl] >= GROWTH_FACTOR * ref_growth)
    if holds:
        note = ("FL has no integral action: the constant part of the torque disturbance and "
                "the model error (±20 % mass, inertia, CoM offset) leave a steady error "
                "that the PID surface of SMC/FSMC integrates away.")
    else:
        note = (f"FL's error grows {ratio:.2g} x as much as the SMCs' (criterion: >= "
                f"{GROWTH_FACTOR:g} x).")
    out.append(_record("C4", holds, {
        "median_rms_pos_settled_nominal_m": {c: _f(nom[c]) for c in CONTROLLERS},
        "median_rms_pos_settled_paper_m": {c: _f(pap[c]) for c in CONTROLLERS},
        "growth_m": {c: _f(growth[c]) for c in CONTROLLERS},
        "fl_growth_over_smcs": _f(ratio),
        "n_diverged_paper": {c: _n_div(paper[c]) for c in CONTROLLERS},
    }, note))

    # C5 ------------------------------------------------------------------------------
    p95 = {c: _stat(paper[c], "rms_pos_settled", "p95") for c in CONTROLLERS}
    p95h = {c: _stat(paper[c], "rms_heading_model", "p95") for c in CONTROLLERS}
    ndiv = {c: _n_div(paper[c]) for c in CONTROLLERS}
    parts = {}
    for c in sm:
        parts[f"{c}_no_divergence"] = ndiv[c] == 0
        parts[f"{c}_p95_error"] = _lt(p95[c], ROBUST_P95_ERROR_M)
        parts[f"{c}_p95_heading"] = _lt(p95h[c], ROBUST_P95_HEADING_RAD)
    holds = all(parts.values())
    note = "" if holds else "failed: " + ", ".join(k for k, v in parts.items() if not v)
    out.append(_record("C5", holds, {
        "n_diverged": ndiv,
        "p95_rms_pos_settled_m": {c: _f(p95[c]) for c in CONTROLLERS},
        "p95_rms_heading_model_rad": {c: _f(p95h[c]) for c in CONTROLLERS},
    }, note, parts=parts))

    # C6 ------------------------------------------------------------------------------
    spread = {c: p95[c] for c in sm}
    wc = {c: _stat(paper[c], "max_pos_settled", "worst") for c in sm}
    chat = {c: _stat(paper[c], "chattering_index", "median") for c in sm}
    parts = {"a_spread": _lt(spread[fsmc], spread[smc]),
             "b_worst_case": _lt(wc[fsmc], wc[smc]),
             "c_chattering": _lt(chat[fsmc], chat[smc])}
    holds = all(parts.values())
    margins = {"a_spread": (spread[smc] - spread[fsmc]) / spread[smc],
               "b_worst_case": (wc[smc] - wc[fsmc]) / wc[smc],
               "c_chattering": (chat[smc] - chat[fsmc]) / chat[smc]}
    close = [k for k, v in margins.items() if np.isfinite(v) and abs(v) < 0.05]
    note = ""
    if holds and close:
        note = ("Holds, by small margins: " + ", ".join(f"{k} {100 * margins[k]:.1f} %"
                                                       for k in close)
                + " (FSMC relative to SMC); a worst case over runs is itself a noisy "
                "statistic, so a different sample of runs can reverse a near-tie.")
    if not holds:
        bad = [k for k, v in parts.items() if not v]
        note = ("FSMC is not below SMC on: " + ", ".join(bad) + ". The two share the PID "
                "surface and the equivalent control and differ only in the reaching term. "
                "Near s = 0 the sign law pushes with the full rho = 0.5, FSMC's fuzzy "
                "term only with ~K_f u_f(s/g_s, sdot/g_ds), which starts from 0, so model "
                "error and disturbance are rejected less completely; and its sdot input is "
                "a difference of the noisy s over one sample, so under measurement noise it "
                "switches too (chattering index FSMC "
                f"{chat[fsmc]:.3g} vs SMC {chat[smc]:.3g} N m/s).")
    out.append(_record("C6", holds, {
        "p95_rms_pos_settled_m": {c: _f(spread[c]) for c in sm},
        "worst_max_pos_settled_m": {c: _f(wc[c]) for c in sm},
        "median_chattering_index_Nm_per_s": {c: _f(chat[c]) for c in sm},
        "median_hf_fraction_R": {c: _f(_stat(paper[c], "hf_fraction_R", "median"))
                                 for c in sm},
        "relative_margin_smc_minus_fsmc": {k: _f(v) for k, v in margins.items()},
    }, note, parts=parts))

    # C7 ------------------------------------------------------------------------------
    rms = {c: _stat(paper[c], "rms_torque_R", "median") for c in CONTROLLERS}
    peak = {c: _stat(paper[c], "peak_torque_R", "worst") for c in CONTROLLERS}
    parts = {}
    for c in sm:
        parts[f"{c}_rms_below_fl"] = _lt(rms[c], rms[fl])
        parts[f"{c}_peak_below_fl"] = _lt(peak[c], peak[fl])
    holds = all(parts.values())
    note = ""
    if not holds:
        bad = [k for k, v in parts.items() if not v]
        note = ("failed: " + ", ".join(bad) + ". The reaching term is mapped through the "
                "model, T = M^(qdd_d + K_d^-1 (... + w)): SMC's sign law switches w = ±rho "
                "at the sample rate, a torque square wave of amplitude ~|M^| rho, with or "
                "without noise; FSMC's fuzzy term is driven by the noisy s and its "
                "differenced sdot and switches too; FL's PD feedback only passes the "
                "measurement noise through k_p and k_d (chattering index FL "
                f"{_stat(paper[fl], 'chattering_index', 'median'):.3g}, SMC "
                f"{_stat(paper[smc], 'chattering_index', 'median'):.3g}, FSMC "
                f"{_stat(paper[fsmc], 'chattering_index', 'median'):.3g} N m/s).")
    out.append(_record("C7", holds, {
        "median_rms_torque_R_Nm": {c: _f(rms[c]) for c in CONTROLLERS},
        "worst_peak_torque_R_Nm": {c: _f(peak[c]) for c in CONTROLLERS},
    }, note, parts=parts))
    return out


def verdicts(claims: Sequence[Mapping[str, Any]]) -> dict[str, bool]:
    """``{claim id: holds}``."""
    return {c["id"]: bool(c["holds"]) for c in claims}


def _fmt_measured(m: Any) -> str:
    if isinstance(m, Mapping):
        return ", ".join(f"{k} {_fmt_measured(v)}" for k, v in m.items())
    if isinstance(m, float):
        return f"{m:.3g}"
    if m is None:
        return "n/a"
    return str(m)


def claims_markdown(claims: Sequence[Mapping[str, Any]], header: str = "") -> str:
    """A Markdown table of the claims (id, claim, criterion, measured, verdict, note)."""
    lines = []
    if header:
        lines += [header, ""]
    lines += ["| id | claim (where) | criterion | measured | holds? | note |",
              "|---|---|---|---|---|---|"]
    for c in claims:
        measured = "<br>".join(f"{k}: {_fmt_measured(v)}" for k, v in c["measured"].items())
        if c.get("parts"):
            measured += "<br>parts: " + ", ".join(
                f"{k} {'yes' if v else 'no'}" for k, v in c["parts"].items())
        cells = [c["id"], f"{c['claim']} ({c['where']})", c["criterion"], measured,
                 "**yes**" if c["holds"] else "**no**", c.get("note", "")]
        lines.append("| " + " | ".join(str(x).replace("|", "\\|") for x in cells) + " |")
    return "\n".join(lines) + "\n"


def claims_text(claims: Sequence[Mapping[str, Any]]) -> str:
    """A plain-text version for the terminal."""
    out = []
    for c in claims:
        out.append(f"{c['id']} [{'HOLDS' if c['holds'] else 'DOES NOT HOLD'}] {c['claim']}")
        out.append(f"    criterion: {c['criterion']}")
        for k, v in c["measured"].items():
            out.append(f"    {k}: {_fmt_measured(v)}")
        if c.get("parts"):
            out.append("    parts: " + ", ".join(f"{k}={'yes' if v else 'no'}"
                                                 for k, v in c["parts"].items()))
        if c.get("note"):
            out.append(f"    note: {c['note']}")
    return "\n".join(out)
