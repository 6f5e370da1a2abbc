"""APA-style numbers and sentences."""
from __future__ import annotations

import math

CORRECTION_NAMES = {"gg": "Greenhouse-Geisser", "hf": "Huynh-Feldt"}


def p_value(p: float) -> str:
    """'p = .011', 'p < .001'; no leading zero, as APA asks for bounded statistics."""
    if p is None or not math.isfinite(p):
        return "p = n/a"
    if p < 0.001:
        return "p < .001"
    return f"p = {bounded(p, 3)}"


def bounded(x: float, digits: int) -> str:
    s = f"{x:.{digits}f}"
    if s.startswith("0."):
        return s[1:]
    if s.startswith("-0."):
        return "-" + s[2:]
    return s


def dof(x: float) -> str:
    return str(int(round(x))) if abs(x - round(x)) < 1e-9 else f"{x:.2f}"


def effect_sentence(row) -> str:
    """'F(2, 16) = 6.10, p = .011, partial eta^2 = .43, generalised eta^2 = .12' (+ correction)."""
    text = (f"F({dof(row['df1_rep'])}, {dof(row['df2_rep'])}) = {row['F']:.2f}, "
            f"{p_value(row['p_rep'])}, partial eta^2 = {bounded(row['eta2_partial'], 2)}, "
            f"generalised eta^2 = {bounded(row['eta2_generalized'], 2)}")
    if row["correction"] in CORRECTION_NAMES:
        eps = row["eps_gg"] if row["correction"] == "gg" else row["eps_hf"]
        text += f" ({CORRECTION_NAMES[row['correction']]} corrected, epsilon = {bounded(eps, 2)})"
    return text


def sphericity_sentence(row) -> str:
    if row["df1"] < 2:
        return "two levels: sphericity holds trivially"
    if not math.isfinite(row["mauchly_p"]):
        return (f"Mauchly's test not computable (n - 1 = {int(row['n']) - 1} < {int(row['df1'])} "
                f"contrasts); GG epsilon = {bounded(row['eps_gg'], 2)}")
    return (f"Mauchly's W = {bounded(row['mauchly_W'], 3)}, chi^2({dof(row['mauchly_df'])}) = "
            f"{row['mauchly_chi2']:.2f}, {p_value(row['mauchly_p'])}; epsilon GG = "
            f"{bounded(row['eps_gg'], 3)}, HF = {bounded(row['eps_hf'], 3)}")


def stars(p: float) -> str:
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else "n.s."


def number(x: float, sig: int = 3) -> str:
    """Compact number for tables: 3 significant digits, no scientific notation for usual sizes."""
    if x is None or not math.isfinite(x):
        return "" if x is None or math.isnan(x) else ("inf" if x > 0 else "-inf")
    if x == 0:
        return "0"
    mag = math.floor(math.log10(abs(x)))
    if -4 <= mag < 6:
        return f"{x:.{max(sig - 1 - mag, 0)}f}"
    return f"{x:.{sig - 1}e}"
