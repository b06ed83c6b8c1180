"""Hybrid (continuous-discrete) EKF core: checked against analytic and textbook results."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from mauv.core import quaternion as quat
from mauv.estimation import hybrid_ekf as ekf

# damped oscillator ẍ = −k x − c ẋ + w, w white with PSD q; position measured
K_SPRING, C_DAMP, Q_PSD, R_MEAS = 4.0, 0.3, 0.5, 0.04
F = np.array([[0.0, 1.0], [-K_SPRING, -C_DAMP]])
G = np.array([[0.0], [1.0]])
HMAT = np.array([[1.0, 0.0]])


def _oscillator(x, u, w, t):
    return jnp.asarray(F) @ x + jnp.asarray(G) @ w + jnp.array([0.0, u])


OSC = ekf.HybridModel(f=_oscillator, n_state=2, n_error=2, n_noise=1)


def _h_pos(x, u, m):
    return x[:1] + m


def van_loan(f, g, q, dt):
    """Φ = e^{F dt} and Q_d = ∫₀^dt e^{Fs} G Q Gᵀ e^{Fᵀs} ds (Van Loan 1978) with scipy's expm."""
    n = f.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = -f
    big[:n, n:] = g @ q @ g.T
    big[n:, n:] = f.T
    e = scipy.linalg.expm(big * dt)
    phi = e[n:, n:].T
    return phi, phi @ e[:n, n:]


@pytest.fixture(scope="module")
def propagate_osc():
    return jax.jit(lambda x, p, dt: ekf.propagate(OSC, x, p, 0.0, jnp.array([[Q_PSD]]), 0.0, dt))


def test_jacobians_of_linear_model_are_the_system_matrices():
    a, l = ekf.error_jacobians(OSC, jnp.array([0.3, -0.2]), 0.0, 0.0)
    np.testing.assert_allclose(a, F, atol=1e-14)
    np.testing.assert_allclose(l, G, atol=1e-14)


def test_covariance_propagation_matches_van_loan(propagate_osc):
    p0 = np.array([[0.5, 0.1], [0.1, 0.8]])
    x0 = np.array([1.0, -0.5])
    dt, steps = 0.005, 200  # 1 s
    x, p = jnp.asarray(x0), jnp.asarray(p0)
    for _ in range(steps):
        x, p = propagate_osc(x, p, dt)
    phi, qd = van_loan(F, G, np.array([[Q_PSD]]), dt * steps)
    np.testing.assert_allclose(p, phi @ p0 @ phi.T + qd, rtol=1e-8)
    np.testing.assert_allclose(x, phi @ x0, rtol=1e-8)


def _textbook_kf(x0, p0, ys, phi, qd, r):
    """Discrete KF (Simon 2006, eqs. 5.19), written independently with numpy."""
    x, p, out = x0.copy(), p0.copy(), []
    for y in ys:
        x, p = phi @ x, phi @ p @ phi.T + qd
        s = HMAT @ p @ HMAT.T + r
        k = p @ HMAT.T @ np.linalg.inv(s)
        x = x + k @ (y - HMAT @ x)
        p = (np.eye(2) - k @ HMAT) @ p
        out.append((x.copy(), p.copy()))
    return out


def test_hybrid_filter_equals_discrete_kalman_filter(propagate_osc):
    rng = np.random.default_rng(3)
    dt_meas, sub = 0.1, 20
    phi, qd = van_loan(F, G, np.array([[Q_PSD]]), dt_meas)
    truth = np.array([1.0, 0.0])
    ys = []
    for _ in range(60):
        truth = phi @ truth + rng.multivariate_normal(np.zeros(2), qd)
        ys.append(HMAT @ truth + rng.normal(0.0, np.sqrt(R_MEAS), 1))
    x0, p0 = np.array([0.0, 0.0]), np.eye(2)
    reference = _textbook_kf(x0, p0, ys, phi, qd, np.array([[R_MEAS]]))
    upd = jax.jit(lambda x, p, y: ekf.update(OSC, _h_pos, x, p, y, jnp.array([[R_MEAS]]))[:2])
    x, p = jnp.asarray(x0), jnp.asarray(p0)
    for y, (x_ref, p_ref) in zip(ys, reference):
        for _ in range(sub):
            x, p = propagate_osc(x, p, dt_meas / sub)
        x, p = upd(x, p, jnp.asarray(y))
        np.testing.assert_allclose(x, x_ref, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(p, p_ref, rtol=1e-6, atol=1e-12)


def _pendulum(x, u, w, t):
    return jnp.array([x[1], -9.81 * jnp.sin(x[0]) - 0.2 * x[1] * jnp.abs(x[1]) + u + x[2] * w[0], 0.0])


def test_autodiff_jacobian_matches_finite_differences():
    model = ekf.HybridModel(f=_pendulum, n_state=3, n_error=3, n_noise=1)
    x = jnp.array([0.7, -1.3, 0.4])
    a, l = ekf.error_jacobians(model, x, 0.5, 0.0)
    eps = 1e-6
    fd = np.stack(
        [(_pendulum(x + eps * e, 0.5, jnp.zeros(1), 0.0) - _pendulum(x - eps * e, 0.5, jnp.zeros(1), 0.0)) / (2 * eps) for e in np.eye(3)],
        axis=1,
    )
    np.testing.assert_allclose(a, fd, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(l[:, 0], [0.0, 0.4, 0.0], atol=1e-14)


def _attitude_model():
    """Attitude q (4 ambient, 3 error: q = q̂ ⊗ exp(δθ)) driven by a constant body rate."""

    def f(x, u, w, t):
        return quat.derivative(x, u + w)

    def retract(x, dx):
        return quat.multiply(x, quat.exp(dx))

    def local(x, y):
        d = quat.multiply(quat.conjugate(quat.normalize(x)), quat.normalize(y))
        return 2.0 * jnp.sign(d[0]) * d[1:]

    return ekf.HybridModel(f=f, n_state=4, n_error=3, n_noise=3, retract=retract, local=local, project=quat.normalize)


def test_attitude_error_dynamics_are_the_multiplicative_ekf_ones():
    """Right-multiplicative error q = q̂⊗exp(δθ), q̇ = ½q⊗ω: δθ̇ = −[ω]×δθ + w (Markley & Crassidis §6.2)."""
    model = _attitude_model()
    omega = jnp.array([0.3, -0.5, 0.8])
    a, l = ekf.error_jacobians(model, quat.from_euler(0.2, -0.4, 1.0), omega, 0.0)
    np.testing.assert_allclose(a, -np.asarray(quat.skew(omega)), atol=1e-12)
    np.testing.assert_allclose(l, np.eye(3), atol=1e-12)


def test_joseph_update_keeps_covariance_symmetric_positive_definite():
    """A nearly singular prior and a very precise measurement: Joseph form stays SPD."""
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.normal(size=(5, 5)))[0]
    p = basis @ np.diag([1e4, 1.0, 1e-3, 1e-6, 1e-9]) @ basis.T
    model = ekf.HybridModel(f=lambda x, u, w, t: jnp.zeros(5), n_state=5, n_error=5, n_noise=1)
    hrow = jnp.asarray(rng.normal(size=(2, 5)))
    x, pj = jnp.zeros(5), jnp.asarray(p)
    for i in range(50):
        x, pj, _ = ekf.update(model, lambda x, u, m: hrow @ x + m, x, pj, jnp.asarray(rng.normal(size=2)), 1e-10 * jnp.eye(2))
        assert int(ekf.covariance_fault(pj)) == 0, i
    assert np.allclose(pj, pj.T, rtol=0, atol=0)
    assert np.min(np.linalg.eigvalsh(np.asarray(pj))) > 0


def test_skipped_update_leaves_state_untouched():
    x, p = jnp.array([1.0, 2.0]), jnp.eye(2)
    x2, p2, info = ekf.update(OSC, _h_pos, x, p, jnp.array([5.0]), jnp.array([[0.1]]), valid=False)
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_array_equal(p2, p)
    assert float(info["nis"]) == 0.0


@pytest.mark.parametrize(
    "kind, index, make",
    [
        (ekf.FAULT_NOT_PD, 2, lambda p: p.at[2, 2].set(-1e-3)),
        (ekf.FAULT_ASYMMETRIC, 1, lambda p: p.at[1, 3].add(0.5)),
        (ekf.FAULT_NONFINITE, 3, lambda p: p.at[3, 3].set(jnp.inf)),
        # states 0 and 3 correlated beyond ±1 (|ρ| = 2.5): the smaller-variance one is named
        (ekf.FAULT_NOT_PD, 3, lambda p: p.at[3, 0].set(0.5).at[0, 3].set(0.5).at[3, 3].set(0.04)),
    ],
)
def test_covariance_check_names_the_offending_state(kind, index, make):
    names = ("north", "east", "d_quad_u", "kt_quad_fwd")
    p = make(jnp.diag(jnp.array([1.0, 2.0, 0.5, 0.1])))
    code = int(ekf.covariance_fault(p))
    assert divmod(code, ekf.FAULT_BASE) == (kind, index)
    assert names[index] in ekf.describe_covariance_fault(code, names)


def test_healthy_covariance_passes():
    assert int(ekf.covariance_fault(jnp.diag(jnp.array([1e-12, 1.0, 1e6])))) == 0


def test_nees_of_gaussian_errors_is_chi_square():
    rng = np.random.default_rng(1)
    p = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]])
    e = rng.multivariate_normal(np.zeros(3), p, size=4000)
    values = jax.vmap(lambda err: ekf.nees(err, jnp.asarray(p)))(jnp.asarray(e))
    assert abs(float(values.mean()) - 3.0) < 4 * np.sqrt(2 * 3 / 4000)


def test_inert_components_give_the_same_jacobians():
    """``active`` (the error components f depends on) changes only the work, not A or L."""
    model = ekf.HybridModel(f=lambda x, u, w, t: jnp.array([x[1], -jnp.sin(x[0]) + w[0], w[1]]), n_state=3,
                            n_error=3, n_noise=2)
    x = jnp.array([0.4, -0.2, 3.0])
    a_full, l_full = ekf.error_jacobians(model, x, 0.0, 0.0)
    a, l = ekf.error_jacobians(dataclasses.replace(model, active=(0, 1)), x, 0.0, 0.0)
    np.testing.assert_array_equal(a, a_full)
    np.testing.assert_array_equal(l, l_full)
    assert np.all(np.asarray(a)[:, 2] == 0.0)


def test_consider_update_is_the_schmidt_kalman_filter():
    """Schmidt-Kalman ("consider") update against independent facts, for y = H [x; c] + m:

    * the consider state c keeps its value and its variance;
    * the estimated states get the optimal gain, so their posterior covariance equals the full
      Kalman filter's (Zanetti & D'Souza 2013);
    * P⁺ is the true covariance of the errors: Monte-Carlo over draws from the prior.
    """
    rng = np.random.default_rng(2)
    p = np.array([[1.0, 0.2, 0.3], [0.2, 0.5, -0.1], [0.3, -0.1, 0.8]])
    hmat = np.array([[1.0, 0.0, 1.0], [0.3, 1.0, -0.5]])
    r = np.diag([0.2, 0.1])
    model = ekf.HybridModel(f=lambda x, u, w, t: jnp.zeros(3), n_state=3, n_error=3, n_noise=1)
    h = lambda x, u, m: jnp.asarray(hmat) @ x + m  # noqa: E731
    consider = np.array([False, False, True])
    x0 = jnp.array([0.1, -0.3, 0.7])
    y = jnp.array([0.4, 0.2])
    x1, p1, info = ekf.update(model, h, x0, jnp.asarray(p), y, jnp.asarray(r), consider=consider)
    assert float(x1[2]) == 0.7 and float(p1[2, 2]) == pytest.approx(0.8, abs=1e-15)
    _, p_opt, _ = ekf.update(model, h, x0, jnp.asarray(p), y, jnp.asarray(r))
    np.testing.assert_allclose(p1[:2, :2], p_opt[:2, :2], rtol=1e-12)
    assert np.all(np.diag(np.asarray(p1))[:2] >= np.diag(np.asarray(p_opt))[:2] - 1e-15)
    # Monte-Carlo: truths from the prior, measurements, the same (linear) update
    n = 40000
    truth = rng.multivariate_normal(np.zeros(3), p, size=n)
    meas = truth @ hmat.T + rng.multivariate_normal(np.zeros(2), r, size=n)
    k = np.asarray(info["k"])
    est = meas @ k.T  # prior mean 0
    err = truth - est
    cov = err.T @ err / n
    sd = np.sqrt(np.outer(np.diag(p1), np.diag(p1)))
    assert np.max(np.abs(cov - np.asarray(p1)) / sd) < 5.0 * np.sqrt(2.0 / n)
