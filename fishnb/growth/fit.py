"""Growth curves through the sessions: von Bertalanffy (optimistix) and a straight line.

Each session contributes one point: its median length ``y_i`` (mm) at day
``t_i`` (days since the first session) with standard error ``s_i`` (from the
bootstrap in :mod:`fishnb.growth.sessions`).  Both models minimise the
weighted sum of squares ``sum_i ((L(t_i) - y_i) / s_i)^2``.

The von Bertalanffy curve ``L(t) = L_inf (1 - exp(-k (t - t0)))`` is solved in
the equivalent form ``L(t) = L_inf - (L_inf - L_0) exp(-k t)`` with
``L_0 = L(0)`` the length at the first session: ``(L_inf, log k, L_0)`` have
comparable scales, ``k`` stays positive, and for a fixed ``k`` the model is
linear in ``(L_inf, L_0)``.  That last fact gives a safe start: a grid over
``k`` with the linear least squares solved in closed form for each (variable
projection), then Levenberg-Marquardt from the best grid point.

Every fit of a data set - the fit itself, the leave-one-session-out fits used
for anomalies and the bootstrap refits - runs in *one* vmapped, jitted call
over rows of ``(y, w)`` with ``w = 1/s^2`` (0 masks a session out).  Session
arrays are padded to a multiple of :data:`PAD_SESSIONS`, so a notebook that
moves a filter slider re-uses the compiled solver.

With few sessions over a short span the plateau ``L_inf`` is barely seen: a
larger ``L_inf`` with a smaller ``k`` fits almost as well, the two correlate
close to -1, and only the growth rate over the sessions is known.
:func:`fit_von_bertalanffy` reports that correlation and says so in
``warnings``; :class:`LinearFit` then is the honest summary.
"""

from dataclasses import dataclass
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from fishnb.padding import padded_multiple, padded_size

PARAMETERS = ("L_inf_mm", "k_per_day", "t0_day")
PAD_SESSIONS = 8
# Rows (fit + leave-one-out + bootstrap refits) are padded to at least this
# many, so that a fit with and without its default 200 bootstrap refits share
# one compilation (several seconds); 256 rows solve in ~0.1 s.
MIN_ROWS = 256
K_GRID = 96
# Levenberg-Marquardt on 3 parameters converges in ~10-30 steps from the grid
# start; 200 leaves room for the flat valleys of weakly identified data.  A
# relative step of 1e-7 is far below any reported digit (1e-9 stalls in float64
# round-off on some rows).  Normal equations + Cholesky: 3x3, and quicker to
# compile than QR.
MAX_STEPS = 200
_SOLVER = optx.LevenbergMarquardt(rtol=1e-7, atol=1e-7, linear_solver=lx.Normal(lx.Cholesky()))


def von_bertalanffy_mm(day, L_inf_mm, k_per_day, t0_day):
    """``L(t) = L_inf (1 - exp(-k (t - t0)))`` (mm), broadcasting."""
    return L_inf_mm * (1.0 - np.exp(-k_per_day * (np.asarray(day, float) - t0_day)))


def _residuals(theta, args):
    day, length_mm, weight = args
    L_inf, log_k, L_0 = theta
    model = L_inf - (L_inf - L_0) * jnp.exp(-jnp.exp(log_k) * day)
    return (model - length_mm) * jnp.sqrt(weight)


def _grid_start(day, length_mm, weight):
    """Best ``(L_inf, log k, L_0)`` over a log grid of ``k`` (0.05/span ... 30/span per day), and whether it is at an end.

    For fixed ``k`` the curve ``A + C exp(-k t)`` is linear in ``A = L_inf`` and
    ``C = L_0 - L_inf``; the 2x2 weighted normal equations are solved exactly.
    Only rising curves (``C < 0``) with ``A > 0`` count.
    """
    used = weight > 0
    span = jnp.maximum(jnp.max(jnp.where(used, day, -jnp.inf)) - jnp.min(jnp.where(used, day, jnp.inf)), 1.0)
    k = jnp.exp(jnp.linspace(jnp.log(0.05 / span), jnp.log(30.0 / span), K_GRID))
    e = jnp.exp(-k[:, None] * day[None, :])
    sw, se, see = weight.sum(), (weight * e).sum(1), (weight * e * e).sum(1)
    sy, sey = (weight * length_mm).sum(), (weight * e * length_mm).sum(1)
    det = sw * see - se**2
    safe = jnp.where(jnp.abs(det) > 1e-12 * sw * see, det, 1.0)
    A = (see * sy - se * sey) / safe
    C = (sw * sey - se * sy) / safe
    cost = (weight * (A[:, None] + C[:, None] * e - length_mm) ** 2).sum(1)
    ok = (jnp.abs(det) > 1e-12 * sw * see) & (C < 0) & (A > 0)
    best = jnp.argmin(jnp.where(ok, cost, jnp.inf))
    first = jnp.min(jnp.where(used, length_mm, jnp.inf))
    fallback = jnp.array([1.5 * jnp.max(jnp.where(used, length_mm, 0.0)), jnp.log(1.0 / span), jnp.where(used.any(), first, 0.0)])
    theta = jnp.where(ok.any(), jnp.stack([A[best], jnp.log(k[best]), A[best] + C[best]]), fallback)
    at_edge = ~ok.any() | (best == 0) | (best == K_GRID - 1)
    return theta, at_edge


@eqx.filter_jit
def _fit_rows(day, length_mm, weight):
    """Fit every row of ``length_mm, weight`` (rows, sessions) at the shared ``day`` (sessions,).

    Returns ``theta`` (rows, 3) = ``(L_inf, log k, L_0)``, ``converged`` and
    ``grid_edge`` (rows,).
    """

    def one(y, w):
        theta0, at_edge = _grid_start(day, y, w)
        solution = optx.least_squares(_residuals, _SOLVER, theta0, args=(day, y, w), max_steps=MAX_STEPS, throw=False)
        return solution.value, solution.result == optx.RESULTS.successful, at_edge

    return jax.vmap(one)(length_mm, weight)


def fit_rows(day, length_mm, sd_mm, mask=None):
    """Von Bertalanffy fits of many data sets sharing ``day`` (n,): ``length_mm`` (rows, n), ``sd_mm`` (n,) or (rows, n).

    ``mask`` (rows, n) drops sessions per row.  Returns natural parameters
    ``(rows, 3)`` = ``L_inf_mm, k_per_day, t0_day`` and ``converged``,
    ``grid_edge`` (rows,).  Sessions are padded to a multiple of
    :data:`PAD_SESSIONS` and rows to a power of two (at least
    :data:`MIN_ROWS`), so that few shapes - hence few compilations - occur.
    """
    length_mm = np.atleast_2d(np.asarray(length_mm, float))
    rows, n = length_mm.shape
    weight = np.broadcast_to(1.0 / np.asarray(sd_mm, float) ** 2, (rows, n)).copy()
    if mask is not None:
        weight = np.where(mask, weight, 0.0)
    weight = np.where(np.isfinite(weight) & np.isfinite(length_mm), weight, 0.0)
    padded = padded_multiple(n, PAD_SESSIONS)
    # Extra rows repeat the first (a vmapped while loop runs until its slowest row is done).
    extra = np.zeros(padded_size(rows, MIN_ROWS) - rows, int)
    pad = lambda values: np.pad(np.concatenate([values, values[extra]]), ((0, 0), (0, padded - n)))
    theta, converged, edge = _fit_rows(
        jnp.asarray(np.pad(np.asarray(day, float), (0, padded - n))),
        jnp.asarray(pad(np.nan_to_num(length_mm))),
        jnp.asarray(pad(weight)),
    )
    theta, converged, edge = np.asarray(theta)[:rows], np.asarray(converged)[:rows], np.asarray(edge)[:rows]
    L_inf, k, L_0 = theta[:, 0], np.exp(theta[:, 1]), theta[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        t0 = np.log(1.0 - L_0 / L_inf) / k
    natural = np.stack([L_inf, k, t0], axis=1)
    return natural, converged & np.isfinite(natural).all(1), edge


def _jacobian(day, L_inf_mm, k_per_day, t0_day):
    """``dL/d(L_inf, k, t0)`` at ``day`` (n,) -> (n, 3)."""
    decay = np.exp(-k_per_day * (np.asarray(day, float) - t0_day))
    return np.stack([1.0 - decay, L_inf_mm * (day - t0_day) * decay, -L_inf_mm * k_per_day * decay], axis=-1)


def _covariance(design, weight):
    """``(J^T W J)^-1``, or NaN when singular (judged on the unit-diagonal scaling, as parameters differ by 1e4 in scale)."""
    information = design.T @ (weight[:, None] * design)
    scale = np.sqrt(np.diag(information))
    if not np.all(scale > 0):
        return np.full(information.shape, np.nan)
    scaled = information / np.outer(scale, scale)
    if np.linalg.cond(scaled) > 1e12:
        return np.full(information.shape, np.nan)
    return np.linalg.inv(scaled) / np.outer(scale, scale)


def _scale(chi2: float, dof: int, absolute_sigma: bool) -> float:
    """Variance factor: 1 with trusted ``s_i``, else ``max(1, chi2/dof)`` (Birge ratio; never shrinks the errors)."""
    if absolute_sigma or dof <= 0:
        return 1.0
    return max(1.0, chi2 / dof)


def _correlation(covariance):
    sd = np.sqrt(np.diag(covariance))
    with np.errstate(invalid="ignore", divide="ignore"):
        return covariance / np.outer(sd, sd)


@dataclass(frozen=True)
class Bootstrap:
    """Refits on resampled sessions: robust sd (half the 16-84 % range) and 95 % percentile interval per parameter."""

    draws: np.ndarray  # (B, p), NaN where a refit gave no finite parameters
    names: tuple
    converged_fraction: float

    def summary(self) -> dict:
        out = {"n": int(len(self.draws)), "converged_fraction": round(self.converged_fraction, 4)}
        for name, column in zip(self.names, self.draws.T):
            ok = column[np.isfinite(column)]
            if len(ok) < 10:
                out[name] = {"sd": None, "ci95": [None, None]}
                continue
            q = np.quantile(ok, [0.025, 0.16, 0.84, 0.975])
            out[name] = {"sd": float((q[2] - q[1]) / 2), "ci95": [float(q[0]), float(q[3])]}
        return out

    def central_region(self, fraction: float = 0.96) -> "CentralRegion":
        """The refits of ``L_inf`` and ``k`` that are finite, the box holding the central ``fraction`` of each, and how many lie outside it."""
        draws = self.draws[np.isfinite(self.draws[:, :2]).all(1), :2]
        tail = (1.0 - fraction) / 2
        low, high = np.quantile(draws, [tail, 1.0 - tail], axis=0) if len(draws) else (np.full(2, np.nan),) * 2
        return CentralRegion(draws, low, high, int(np.sum(((draws < low) | (draws > high)).any(1))))


class CentralRegion(NamedTuple):
    """:meth:`Bootstrap.central_region`: finite ``(L_inf, k)`` refits ``(m, 2)``, the box ``low``-``high`` and the count outside it."""

    draws: np.ndarray
    low: np.ndarray
    high: np.ndarray
    outside: int


@dataclass(frozen=True)
class GrowthFit:
    """A von Bertalanffy fit: parameters (mm, 1/day, day), their covariance, and whether they mean anything.

    ``covariance`` is the Gauss-Newton ``(J^T W J)^-1`` in ``PARAMETERS``
    order, multiplied by ``sigma_scale``.  ``identifiable`` is False when the
    plateau is not pinned down (see ``warnings``).
    """

    L_inf_mm: float
    k_per_day: float
    t0_day: float
    covariance: np.ndarray
    chi2: float
    dof: int
    sigma_scale: float
    converged: bool
    n_sessions: int
    span_days: float
    warnings: tuple = ()
    bootstrap: Bootstrap | None = None

    @property
    def values(self) -> np.ndarray:
        return np.array([self.L_inf_mm, self.k_per_day, self.t0_day])

    @property
    def sd(self) -> dict:
        return dict(zip(PARAMETERS, np.sqrt(np.diag(self.covariance))))

    @property
    def correlation(self) -> np.ndarray:
        return _correlation(self.covariance)

    @property
    def identifiable(self) -> bool:
        return not self.warnings

    def predict(self, day):
        """Curve and its 1-sigma band at ``day``: ``(length_mm, sd_mm)`` (delta method on ``covariance``)."""
        day = np.asarray(day, float)
        design = _jacobian(day, *self.values)
        variance = np.einsum("...i,ij,...j->...", design, self.covariance, design)
        return von_bertalanffy_mm(day, *self.values), np.sqrt(np.maximum(variance, 0.0))

    def ellipse(self, radius: float = 1.0, n: int = 100) -> np.ndarray | None:
        """The Gauss-Newton ``radius``-sigma ellipse of ``(L_inf, k)``, ``(2, n)`` points (None when the covariance is not finite)."""
        covariance = self.covariance[:2, :2]
        if not np.isfinite(covariance).all():
            return None
        values, vectors = np.linalg.eigh(covariance)
        circle = np.stack([np.cos(np.linspace(0, 2 * np.pi, n)), np.sin(np.linspace(0, 2 * np.pi, n))])
        return self.values[:2, None] + vectors @ (radius * np.sqrt(np.maximum(values, 0))[:, None] * circle)


@dataclass(frozen=True)
class LinearFit:
    """``L(t) = intercept + slope t``: weighted least squares with covariance (intercept, slope)."""

    intercept_mm: float
    slope_mm_per_day: float
    covariance: np.ndarray
    chi2: float
    dof: int
    sigma_scale: float
    n_sessions: int

    @property
    def slope_sd(self) -> float:
        return float(np.sqrt(self.covariance[1, 1]))

    def predict(self, day):
        day = np.asarray(day, float)
        design = np.stack([np.ones_like(day), day], axis=-1)
        variance = np.einsum("...i,ij,...j->...", design, self.covariance, design)
        return self.intercept_mm + self.slope_mm_per_day * day, np.sqrt(np.maximum(variance, 0.0))


@dataclass(frozen=True)
class IdentifiabilityLimits:
    """When a von Bertalanffy fit is reported as meaningful (else it is reported with a warning and the line is preferred)."""

    min_sessions: int = 4
    max_relative_sd_L_inf: float = 0.3
    max_relative_sd_k: float = 0.5
    max_abs_correlation: float = 0.995


def fit_linear(day, length_mm, sd_mm, absolute_sigma: bool = False) -> LinearFit:
    """Weighted straight line through the session medians; needs 2 sessions (3 for an error estimate from the scatter)."""
    day, length_mm, sd_mm = (np.asarray(v, float) for v in (day, length_mm, sd_mm))
    weight = 1.0 / sd_mm**2
    design = np.stack([np.ones_like(day), day], axis=1)
    covariance = _covariance(design, weight)
    intercept, slope = covariance @ (design.T @ (weight * length_mm))
    chi2 = float((weight * (intercept + slope * day - length_mm) ** 2).sum())
    dof = len(day) - 2
    scale = _scale(chi2, dof, absolute_sigma)
    return LinearFit(float(intercept), float(slope), covariance * scale, chi2, dof, scale, len(day))


def held_out_linear(day, length_mm, sd_mm):
    """Each session predicted by the line through the others: ``(expected_mm, sd_mm)`` (n,), NaN below 3 sessions."""
    n = len(day)
    expected, sd = np.full(n, np.nan), np.full(n, np.nan)
    if n < 3:
        return expected, sd
    for i in range(n):
        keep = np.arange(n) != i
        expected[i], sd[i] = fit_linear(day[keep], length_mm[keep], sd_mm[keep]).predict(day[i])
    return expected, sd


def held_out_von_bertalanffy(day, length_mm, sd_mm, leave_one_out, absolute_sigma: bool = False):
    """Each session predicted by the curve fitted to the others (rows of ``leave_one_out``): ``(expected_mm, sd_mm)``."""
    n = len(day)
    expected, sd = np.full(n, np.nan), np.full(n, np.nan)
    for i, values in enumerate(leave_one_out):
        keep = np.arange(n) != i
        if n - 1 < 3 or not np.isfinite(values).all():
            continue
        weight = 1.0 / sd_mm[keep] ** 2
        chi2 = float((weight * (von_bertalanffy_mm(day[keep], *values) - length_mm[keep]) ** 2).sum())
        covariance = _covariance(_jacobian(day[keep], *values), weight) * _scale(chi2, n - 4, absolute_sigma)
        design = _jacobian(day[i], *values)
        expected[i] = von_bertalanffy_mm(day[i], *values)
        sd[i] = np.sqrt(max(float(design @ covariance @ design), 0.0))
    return expected, sd


def assess(values, covariance, converged, grid_edge, n_sessions, limits: IdentifiabilityLimits) -> tuple:
    """Reasons, in words, why a von Bertalanffy fit does not pin down ``L_inf`` and ``k`` (empty when it does)."""
    sd = np.sqrt(np.abs(np.diag(covariance)))
    L_inf, k = values[0], values[1]
    rho = _correlation(covariance)[0, 1]
    reasons = []
    if n_sessions < limits.min_sessions:
        reasons.append(f"only {n_sessions} sessions: a 3-parameter curve needs at least {limits.min_sessions} to be checked against the data")
    if not converged:
        reasons.append("the solver did not converge")
    if grid_edge:
        reasons.append("the data show no clear slowing of growth (best k at the end of the search range)")
    if not np.all(np.isfinite(sd)):
        reasons.append("the parameters are not determined (singular information matrix)")
    else:
        if sd[0] > limits.max_relative_sd_L_inf * abs(L_inf):
            reasons.append(f"L_inf is uncertain ({L_inf:.1f} +- {sd[0]:.1f} mm): the plateau is not yet visible")
        if sd[1] > limits.max_relative_sd_k * abs(k):
            reasons.append(f"k is uncertain ({k:.4f} +- {sd[1]:.4f} per day)")
        if abs(rho) > limits.max_abs_correlation:
            reasons.append(f"L_inf and k are almost interchangeable (correlation {rho:+.3f})")
    return tuple(reasons)


def fit_von_bertalanffy(
    day,
    length_mm,
    sd_mm,
    bootstrap_length_mm=None,
    absolute_sigma: bool = False,
    limits: IdentifiabilityLimits = IdentifiabilityLimits(),
) -> tuple[GrowthFit, np.ndarray]:
    """Fit ``L(t) = L_inf (1 - exp(-k (t - t0)))`` to session medians, with leave-one-out and bootstrap refits.

    Args:
        day: (n,) days since the first session.
        length_mm, sd_mm: (n,) session medians and their standard errors.
        bootstrap_length_mm: optional (B, n) resampled medians; each row is
            refitted with the same weights, in the same compiled call.
        absolute_sigma: trust ``sd_mm`` as is; by default the covariance is
            scaled up by ``chi2/dof`` when the sessions scatter more than
            their errors say.

    Returns ``(fit, leave_one_out)``: the :class:`GrowthFit` and the (n, 3)
    parameters fitted without each session (NaN where that fit failed).
    """
    day, length_mm, sd_mm = (np.asarray(v, float) for v in (day, length_mm, sd_mm))
    n = len(day)
    boot = np.empty((0, n)) if bootstrap_length_mm is None else np.asarray(bootstrap_length_mm, float)
    rows = np.concatenate([length_mm[None], np.broadcast_to(length_mm, (n, n)), boot])
    mask = np.ones(rows.shape, bool)
    mask[1 : n + 1] = ~np.eye(n, dtype=bool)
    natural, converged, edge = fit_rows(day, rows, sd_mm, mask)
    values = natural[0]
    weight = 1.0 / sd_mm**2
    residual = von_bertalanffy_mm(day, *values) - length_mm
    chi2 = float((weight * residual**2).sum())
    dof = n - 3
    scale = _scale(chi2, dof, absolute_sigma)
    covariance = _covariance(_jacobian(day, *values), weight) * scale
    warnings = assess(values, covariance, bool(converged[0]), bool(edge[0]), n, limits)
    leave_one_out = np.where(converged[1 : n + 1, None], natural[1 : n + 1], np.nan)
    bootstrap = None
    if len(boot):
        # An unconverged refit has crawled far along the L_inf-k valley: keep it
        # (it is what the resample says), so that the percentiles see the long tail.
        bootstrap = Bootstrap(natural[n + 1 :], PARAMETERS, float(converged[n + 1 :].mean()))
    fit = GrowthFit(*map(float, values), covariance, chi2, dof, scale, bool(converged[0]), n, float(np.ptp(day)), warnings, bootstrap)
    return fit, leave_one_out
