"""Which parameters of a linear fit its design can determine, and why not.

A least-squares fit ``y = X beta + e`` determines parameter k only through
the part of column ``x_k`` that the other columns cannot reproduce, ``r_k =
x_k - X_{-k} X_{-k}^+ x_k``: its standard error is ``sigma_e / ||r_k||``
(``1 / ||r_k||^2`` is the k-th diagonal element of ``(X^T X)^-1``, the
variance inflation of k in physical units). A parameter is taken as
determined when ``||r_k||`` (root-sum-square over the equations, in the
column's own unit) reaches the column's ``minimum``. The minima are physical
(:mod:`analysis.calibration` uses 1 deg/s of rate, 0.1 g of specific force,
one equation for a constant), so a column excited only by the Earth rate
(0.004 deg/s) or a specific force that never changes is refused, while the
smallest real excitation (a pair of rate plateaus) passes by orders of
magnitude. Exact rank deficiency is the limiting case ``||r_k|| = 0``.

Two passes, so that reasons name the cause: first a column whose whole
norm is below its minimum is missing (its input is absent: "no rate plateaus
about z"; assuming a value for it moves the others by at most that tiny
input times the assumption's error); then, without those, a column whose
independent part is below its minimum cannot be separated from the other
such columns (their inputs are proportional over these equations, e.g. a
specific force that is the same in every position and the bias). Dropping
columns only enlarges the independent parts of the rest, so the columns left
are all determined, and (for exact dependence) their estimates do not depend
on the values assumed for the dropped ones. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class DesignColumn:
    """One parameter's column of a design matrix.

    ``values`` (n,) in the column's unit; ``minimum`` the independent
    excitation (root-sum-square, same unit) needed to determine it;
    ``label`` how reasons name the parameter; ``missing`` the reason when
    its input is absent, ``unvaried`` when its input is the same in every
    equation (so that it cannot be told from the bias)."""

    values: np.ndarray
    minimum: float
    label: str
    missing: str = ""
    unvaried: str = ""


def independent_parts(x: np.ndarray) -> np.ndarray:
    """``||r_k||`` of every column of ``x`` (n, p): the norm of the part of
    column k that the other columns cannot reproduce."""
    out = np.empty(x.shape[1])
    for k in range(x.shape[1]):
        others, col = np.delete(x, k, axis=1), x[:, k]
        if others.shape[1]:
            col = col - others @ np.linalg.lstsq(others, col, rcond=None)[0]
        out[k] = np.linalg.norm(col)
    return out


def undetermined(columns: list[DesignColumn]) -> dict[int, str]:
    """{column index: reason} of the parameters the design cannot determine."""
    reasons = {k: c.missing for k, c in enumerate(columns) if np.linalg.norm(c.values) < c.minimum}
    kept = [k for k in range(len(columns)) if k not in reasons]
    if not kept:
        return reasons
    parts = independent_parts(np.column_stack([columns[k].values for k in kept]))
    tied = [k for k, r in zip(kept, parts) if r < columns[k].minimum]
    unvaried = {k: columns[k].unvaried for k in tied
                if columns[k].unvaried and np.linalg.norm(columns[k].values - columns[k].values.mean()) < columns[k].minimum}
    for k in tied:
        if k in unvaried:
            reasons[k] = unvaried[k]
            continue
        partners = [columns[j].label for j in tied if j != k]
        why = "; ".join(dict.fromkeys(v for j, v in unvaried.items() if j != k))
        reasons[k] = (f"cannot be separated from {', '.join(partners)}" + (f" ({why})" if why else
                      ": their inputs are proportional over these steps") if partners
                      else "its input is nearly a combination of the other inputs over these steps")
    return reasons
