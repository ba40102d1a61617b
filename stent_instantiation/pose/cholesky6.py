"""``H x = b`` for one symmetric positive-definite 6 x 6 system, on Python floats.

The pose refinements on one problem (:func:`~stent_instantiation.pose.refine.refine_one`,
the small re-solves of :mod:`~stent_instantiation.pose.neighbour_prior`) solve their
6 x 6 normal equations here. Written out by hand because NumPy's LAPACK call costs more
than the whole solve for one small system (a loop over the entries costs about three
times the written-out form on floats).
"""

from __future__ import annotations

import math

__all__ = ["solve_spd6"]


def solve_spd6(H: tuple[float, ...], b: list[float]) -> list[float] | None:
    """``H x = b`` for a symmetric positive-definite 6 × 6 ``H`` (its lower triangle, by rows).

    Cholesky ``H = L L^T`` written out (a loop costs three times more on floats);
    None if a pivot is not positive (not positive definite, or NaN).
    """
    (
        h00,
        h10,
        h11,
        h20,
        h21,
        h22,
        h30,
        h31,
        h32,
        h33,
        h40,
        h41,
        h42,
        h43,
        h44,
        h50,
        h51,
        h52,
        h53,
        h54,
        h55,
    ) = H
    s = h00
    if not s > 0.0:
        return None
    l00 = math.sqrt(s)
    l10 = h10 / l00
    s = h11 - l10 * l10
    if not s > 0.0:
        return None
    l11 = math.sqrt(s)
    l20 = h20 / l00
    l21 = (h21 - l20 * l10) / l11
    s = h22 - l20 * l20 - l21 * l21
    if not s > 0.0:
        return None
    l22 = math.sqrt(s)
    l30 = h30 / l00
    l31 = (h31 - l30 * l10) / l11
    l32 = (h32 - l30 * l20 - l31 * l21) / l22
    s = h33 - l30 * l30 - l31 * l31 - l32 * l32
    if not s > 0.0:
        return None
    l33 = math.sqrt(s)
    l40 = h40 / l00
    l41 = (h41 - l40 * l10) / l11
    l42 = (h42 - l40 * l20 - l41 * l21) / l22
    l43 = (h43 - l40 * l30 - l41 * l31 - l42 * l32) / l33
    s = h44 - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43
    if not s > 0.0:
        return None
    l44 = math.sqrt(s)
    l50 = h50 / l00
    l51 = (h51 - l50 * l10) / l11
    l52 = (h52 - l50 * l20 - l51 * l21) / l22
    l53 = (h53 - l50 * l30 - l51 * l31 - l52 * l32) / l33
    l54 = (h54 - l50 * l40 - l51 * l41 - l52 * l42 - l53 * l43) / l44
    s = h55 - l50 * l50 - l51 * l51 - l52 * l52 - l53 * l53 - l54 * l54
    if not s > 0.0:
        return None
    l55 = math.sqrt(s)
    b0, b1, b2, b3, b4, b5 = b
    y0 = b0 / l00
    y1 = (b1 - l10 * y0) / l11
    y2 = (b2 - l20 * y0 - l21 * y1) / l22
    y3 = (b3 - l30 * y0 - l31 * y1 - l32 * y2) / l33
    y4 = (b4 - l40 * y0 - l41 * y1 - l42 * y2 - l43 * y3) / l44
    y5 = (b5 - l50 * y0 - l51 * y1 - l52 * y2 - l53 * y3 - l54 * y4) / l55
    x5 = y5 / l55
    x4 = (y4 - l54 * x5) / l44
    x3 = (y3 - l43 * x4 - l53 * x5) / l33
    x2 = (y2 - l32 * x3 - l42 * x4 - l52 * x5) / l22
    x1 = (y1 - l21 * x2 - l31 * x3 - l41 * x4 - l51 * x5) / l11
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3 - l40 * x4 - l50 * x5) / l00
    return [x0, x1, x2, x3, x4, x5]
