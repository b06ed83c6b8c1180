"""Continuous-discrete (hybrid) extended Kalman filter core (thesis §5.6, Algorithm 1, eqs. 5.34–5.37).

Model. A continuous plant ẋ = f(x, u, w, t) with white process noise w ~ N(0, Q δ(t−τ)) (Q a
power spectral density) and discrete measurements y_k = h(x_k, u_k, m_k), m_k ~ N(0, R_k)
(eqs. 5.34–5.35). Simon, *Optimal State Estimation* (2006), §13.2.3 ("hybrid EKF").

Error state. The state may live on a manifold (a unit quaternion, say): the *nominal* state x is
an ambient vector (``n_state`` numbers) that :func:`propagate` integrates with ``f`` and
``project`` puts back on the manifold; the covariance P describes an *error state* δx in the
tangent space (``n_error`` numbers) through ``retract(x, δx) = x ⊞ δx`` and its inverse
``local(x, y) = y ⊟ x``. For a Euclidean state both are ``+``/``−`` and everything below is the
textbook filter. The error dynamics are found by autodiff, never by hand (eq. 5.37 generalised):

    e(δx, w, s) = [x̂ ⊕ s·f(x̂, u, 0)] ⊟ [(x̂ ⊞ δx) ⊕ s·f(x̂ ⊞ δx, u, w)]   (ambient Euler step of length s)
    δẋ = ∂e/∂s |_{s=0}  ⇒  A = ∂δẋ/∂δx |_{0,0},  L = ∂δẋ/∂w |_{0,0}     (jax.jacfwd of jax.jvp)

Covariance (eq. 5.36): Ṗ = A P + P Aᵀ + L Q Lᵀ. Time update: classical RK4 on (x̂, P) jointly, A and
L re-evaluated at every stage's x̂; then x̂ projected and P symmetrised.

Measurement update (Algorithm 1): H = ∂h(x̂ ⊞ δx, u, 0)/∂δx, M = ∂h/∂m (jax.jacfwd), innovation
r = y − h(x̂, u, 0), S = H P Hᵀ + M R Mᵀ, K = P Hᵀ S⁻¹ (Cholesky solve, :mod:`mauv.core.linalg`: no LAPACK call that a vmapped batch could deadlock on), δx = K r,
x̂⁺ = x̂ ⊞ δx, Joseph form P⁺ = (I − KH) P (I − KH)ᵀ + K M R Mᵀ Kᵀ (the thesis' Algorithm 1
prints the last term as K M R M [ᵀ] Kᵀ with a garbled transpose), then the error-state reset
P⁺ ← G P⁺ Gᵀ with G = ∂[(x̂⁻ ⊞ (δx + ε)) ⊟ x̂⁺]/∂ε (identity for a Euclidean state; for an
attitude it is the I − ½[δθ]× of the multiplicative EKF, Markley & Crassidis 2014 §6.2).

Consider states (Schmidt–Kalman filter; S. F. Schmidt 1966; Zanetti & D'Souza, "Recursive
implementations of the Schmidt-Kalman 'consider' filter", J. Astronaut. Sci. 60, 2013). Error
components flagged in ``consider`` are carried in P (their variance and cross-covariances) but never
corrected: their rows of K are set to zero, K_c = 0, and the Joseph form — valid for *any* gain —
keeps P the true covariance of the errors for that suboptimal gain. The estimated rows keep the
optimal gain K_e = (P_ee H_eᵀ + P_ec H_cᵀ) S⁻¹, so a constant but unknown error (an instrument
misalignment, say) widens the estimated states' covariance where it matters instead of being
either ignored (over-confidence) or estimated through a weakly observable bilinear term (drift).

Inert components. ``HybridModel.active`` may list the error components that ``f`` depends on;
for the others ∂f/∂δx = 0 exactly (e.g. sensor calibration states, which enter only h), so A is
differentiated along the active directions only and its other columns are zero — the same A with
fewer forward-mode tangents.

Health. :func:`covariance_fault` checks a covariance for non-finite entries, asymmetry and loss of
positive-definiteness and names the offending error-state component, so a filter can stop with
a diagnosis instead of producing NaNs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp

from mauv.core import linalg
from mauv.core.integrators import rk4_step

Array = Any

#: Fault kinds of :func:`covariance_fault` (code = kind·FAULT_BASE + offending index).
FAULT_BASE = 1000
FAULT_NONFINITE = 1
FAULT_ASYMMETRIC = 2
FAULT_NOT_PD = 3
_FAULT_WORDS = {
    FAULT_NONFINITE: "the covariance has a non-finite entry in the row of",
    FAULT_ASYMMETRIC: "the covariance lost symmetry, worst in the row of",
    FAULT_NOT_PD: "the covariance is not positive definite, along",
}


def _euclidean_retract(x, dx):
    return x + dx


def _euclidean_local(x, y):
    return y - x


def _identity(x):
    return x


@dataclass(frozen=True)
class HybridModel:
    """A continuous plant for :func:`propagate`: ``f(x, u, w, t) -> ẋ`` (ambient, ``n_state``).

    ``n_error`` error-state and ``n_noise`` process-noise dimensions; ``retract``, ``local`` and
    ``project`` as in the module docstring (defaults: Euclidean). ``active``: indices of the error
    components that ``f`` depends on (None = all); the others must not enter ``f`` (their columns of
    A are zero; their own rates may still depend on the noise w). Hashable, so it can be static.
    """

    f: Callable
    n_state: int
    n_error: int
    n_noise: int
    retract: Callable = _euclidean_retract
    local: Callable = _euclidean_local
    project: Callable = _identity
    active: tuple[int, ...] | None = None


def error_jacobians(model: HybridModel, x, u, t):
    """(A, L) of the error dynamics at x̂ = ``x`` (module docstring), by forward-mode autodiff.

    With ``model.active`` set, A is differentiated along those error directions only and its other
    columns are zero (see "Inert components" in the module docstring).
    """
    dtype = x.dtype
    active = None if model.active is None else jnp.asarray(model.active, int)
    n_dir = model.n_error if active is None else len(model.active)
    zero_dx = jnp.zeros(n_dir, dtype)
    zero_w = jnp.zeros(model.n_noise, dtype)
    f_hat = model.f(x, u, zero_w, t)

    def error_rate(dx_dir, w):
        dx = dx_dir if active is None else jnp.zeros(model.n_error, dtype).at[active].set(dx_dir)

        def error_after(s):
            xt = model.retract(x, dx)
            return model.local(x + s * f_hat, xt + s * model.f(xt, u, w, t))

        return jax.jvp(error_after, (jnp.asarray(0.0, dtype),), (jnp.asarray(1.0, dtype),))[1]

    a, l = jax.jacfwd(error_rate, argnums=(0, 1))(zero_dx, zero_w)
    if active is not None:
        a = jnp.zeros((model.n_error, model.n_error), dtype).at[:, active].set(a)
    return a, l


def covariance_rate(a, p, l, q):
    """Ṗ = A P + P Aᵀ + L Q Lᵀ (thesis eq. 5.36)."""
    ap = a @ p
    return ap + ap.T + l @ q @ l.T


def symmetrize(p):
    return 0.5 * (p + p.T)


def propagate(model: HybridModel, x, p, u, q, t, dt):
    """Time update over ``dt`` with the input ``u`` held: RK4 on (x̂, P) jointly (Algorithm 1).

    ``q`` is the process-noise PSD (n_noise × n_noise). Returns (x̂⁻, P⁻) with x̂⁻ projected
    onto the manifold and P⁻ symmetrised.
    """
    zero_w = jnp.zeros(model.n_noise, x.dtype)

    def derivative(state):
        xs, ps = state
        a, l = error_jacobians(model, xs, u, t)
        return (model.f(xs, u, zero_w, t), covariance_rate(a, ps, l, q)), None

    (x_new, p_new), _ = rk4_step(derivative, (x, p), dt)
    return model.project(x_new), symmetrize(p_new)


def measurement_jacobians(model: HybridModel, h: Callable, x, u, n_noise: int):
    """(ŷ, H, M) of ``h(x, u, m)`` at x̂: H = ∂h(x̂ ⊞ δx)/∂δx, M = ∂h/∂m at δx = 0, m = 0."""
    dtype = x.dtype
    zero_dx = jnp.zeros(model.n_error, dtype)
    zero_m = jnp.zeros(n_noise, dtype)
    y_hat = h(x, u, zero_m)
    hm, mm = jax.jacfwd(lambda dx, m: h(model.retract(x, dx), u, m), argnums=(0, 1))(zero_dx, zero_m)
    return y_hat, hm, mm


def update(
    model: HybridModel, h: Callable, x, p, y, r, u=None, valid=True, residual: Callable | None = None, mask=None,
    consider=None,
):
    """Measurement update in Joseph form (Algorithm 1), skipped where ``valid`` is false.

    ``h(x, u, m) -> ŷ`` with measurement noise m of covariance ``r``; ``residual(y, ŷ)`` defaults
    to ``y − ŷ``. ``mask`` (bool per component of y, default all) drops components: their rows of
    H and M and their innovation are zeroed and S gets 1 on their diagonal, so K has zero columns
    for them and the update equals the update with the kept components alone (several sensors of
    different rates can share one stacked update). ``consider`` (bool per error component, default
    none) marks Schmidt consider states: their rows of K are zero, so they keep their nominal value
    while the Joseph form carries their covariance and cross-covariances (module docstring). Returns ``(x̂⁺, P⁺, info)`` where ``info``
    has the innovation ``nu``, its covariance ``s``, the gain ``k`` and the normalised
    innovation squared ``nis`` = νᵀ S⁻¹ ν.
    """
    r = jnp.atleast_2d(r)
    y_hat, hm, mm = measurement_jacobians(model, h, x, u, r.shape[0])
    nu = (y - y_hat) if residual is None else residual(y, y_hat)
    if mask is not None:
        keep = jnp.asarray(mask, bool)
        nu = jnp.where(keep, nu, 0.0)
        hm = jnp.where(keep[:, None], hm, 0.0)
        mm = jnp.where(keep[:, None], mm, 0.0)
    mrm = mm @ r @ mm.T
    s = symmetrize(hm @ p @ hm.T + mrm)
    if mask is not None:
        s = s + jnp.diag(jnp.where(keep, 0.0, 1.0))
    chol = linalg.cholesky(s)
    k = linalg.cho_solve(chol, hm @ p).T  # K = P Hᵀ S⁻¹ (S, P symmetric)
    if consider is not None:
        k = jnp.where(jnp.asarray(consider, bool)[:, None], 0.0, k)  # Schmidt: K_c = 0
    dx = k @ nu
    x_plus = model.retract(x, dx)
    ikh = jnp.eye(model.n_error, dtype=p.dtype) - k @ hm
    p_plus = ikh @ p @ ikh.T + k @ mrm @ k.T
    reset = jax.jacfwd(lambda e: model.local(x_plus, model.retract(x, dx + e)))(jnp.zeros_like(dx))
    p_plus = symmetrize(reset @ p_plus @ reset.T)
    x_plus = model.project(x_plus)
    nis = nu @ linalg.cho_solve(chol, nu)
    x_out = jnp.where(valid, x_plus, x)
    p_out = jnp.where(valid, p_plus, p)
    return x_out, p_out, {"nu": nu, "s": s, "k": k, "nis": jnp.where(valid, nis, 0.0)}


def covariance_fault(p, rtol: float = 1e-6):
    """Health code of a covariance: 0 if sane, else ``kind·FAULT_BASE + i`` naming component ``i``.

    Checks, in this order: every entry finite (i = first row with a non-finite entry); symmetric,
    |P_ij − P_ji| ≤ rtol·√(|P_ii P_jj|) (i = the row of the worst violation); positive definite:
    a Cholesky factor exists (i = the most negative diagonal entry if there is one, else the
    component whose conditional variance given all others, 1/(P⁻¹)_ii, is smallest relative to its
    variance P_ii — the state that the others "explain" beyond its own variance; among tied ones,
    such as the two of a pair correlated beyond ±1, the one with the smallest variance).
    """
    finite_rows = jnp.all(jnp.isfinite(p), axis=1)
    safe = jnp.where(jnp.isfinite(p), p, 0.0)
    diag = jnp.diag(safe)
    scale = jnp.sqrt(jnp.abs(jnp.outer(diag, diag))) + jnp.finfo(p.dtype).tiny
    asym = jnp.abs(safe - safe.T) / scale
    sym = symmetrize(safe)
    chol = linalg.cholesky(sym)
    not_pd = ~jnp.all(jnp.isfinite(chol)) | jnp.any(diag <= 0.0)
    # correlation form keeps the inverse well scaled whatever the units of the states
    d = jnp.sqrt(jnp.where(diag > 0.0, diag, 1.0))
    corr_inv_diag = jnp.diag(linalg.inv(sym / jnp.outer(d, d)))
    relative_conditional = jnp.where(jnp.isfinite(corr_inv_diag) & (corr_inv_diag != 0.0), 1.0 / corr_inv_diag, jnp.inf)
    lowest = jnp.min(relative_conditional)
    tied = relative_conditional <= lowest + 1e-9 * jnp.abs(lowest)  # e.g. a pair correlated beyond ±1
    pick = jnp.argmin(jnp.where(tied, diag, jnp.inf))  # of those, the smallest variance
    pd_index = jnp.where(jnp.any(diag <= 0.0), jnp.argmin(diag), pick).astype(jnp.int32)
    code = jnp.where(
        ~jnp.all(finite_rows),
        FAULT_NONFINITE * FAULT_BASE + jnp.argmin(finite_rows).astype(jnp.int32),
        jnp.where(
            jnp.max(asym) > rtol,
            FAULT_ASYMMETRIC * FAULT_BASE + (jnp.argmax(jnp.max(asym, axis=1))).astype(jnp.int32),
            jnp.where(not_pd, FAULT_NOT_PD * FAULT_BASE + pd_index, 0),
        ),
    )
    return jnp.asarray(code, jnp.int32)


def describe_covariance_fault(code: int, state_names) -> str:
    """Words for a :func:`covariance_fault` code, naming the error-state component."""
    kind, index = divmod(int(code), FAULT_BASE)
    if kind not in _FAULT_WORDS:
        return f"fault code {code}"
    name = state_names[index] if 0 <= index < len(state_names) else f"component {index}"
    return f"{_FAULT_WORDS[kind]} error state {index} ({name})"


def nees(error, p):
    """Normalised estimation error squared εᵀ P⁻¹ ε (Bar-Shalom, Li & Kirubarajan 2001, §5.4.2)."""
    return error @ linalg.cho_solve(linalg.cholesky(symmetrize(p)), error)
