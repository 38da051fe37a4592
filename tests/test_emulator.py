"""The PCA-PCE emulator: basis, fit, prediction, Jacobian and leave-one-out errors."""

from __future__ import annotations

import dataclasses

import chaospy
import numpy as np
import pytest

from hemolib import DatasetError, parameter_space
from hemolib.datasets import Dataset
from hemolib.emulator import PCAPCE, LeastSquares, fit_emulator_set, fit_emulators, msre, training_mask
from hemolib.identifiability import EmulatedDesign
from hemolib.polynomials import TensorBasis, legendre


@pytest.mark.parametrize("dim, degree", [(3, 4), (7, 5), (9, 5)])
def test_basis_equals_chaospy(dim, degree):
    u = np.random.default_rng(dim).uniform(-1, 1, (40, dim))
    basis = TensorBasis(dim, degree)
    dist = chaospy.J(*[chaospy.Uniform(-1, 1) for _ in range(dim)])
    expansion = chaospy.generate_expansion(degree, dist, normed=True)
    reference = np.asarray(expansion(*u.T)).T
    assert basis.size == len(expansion)
    np.testing.assert_allclose(basis.evaluate(u), reference, rtol=0, atol=1e-10)
    coef = np.random.default_rng(1).normal(size=(basis.size, 3))
    np.testing.assert_allclose(basis.project(u, coef), reference @ coef, rtol=1e-10, atol=1e-10)


def test_held_parts_give_the_expansion_at_every_value_of_the_held_coordinate():
    """sum_e psi_e(v) parts[:, e] equals chaospy's expansion with coordinate 2 set to v."""
    dim, degree = 5, 4
    basis = TensorBasis(dim, degree)
    dist = chaospy.J(*[chaospy.Uniform(-1, 1) for _ in range(dim)])
    expansion = chaospy.generate_expansion(degree, dist, normed=True)
    coef = np.random.default_rng(2).normal(size=(basis.size, 3))
    u = np.random.default_rng(3).uniform(-1, 1, (10, dim))
    parts = basis.point_evaluator(coef).held_parts(u, 2)
    assert parts.shape == (10, degree + 1, 3)
    for v in (-1.0, -0.3, 0.55, 1.0):
        at = u.copy()
        at[:, 2] = v
        psi = legendre(np.array([v]), degree)[0][0]
        np.testing.assert_allclose(np.einsum("e,nem->nm", psi, parts),
                                   np.asarray(expansion(*at.T)).T @ coef, rtol=1e-10, atol=1e-10)


def test_basis_is_orthonormal():
    """E[Psi_a Psi_b] = delta_ab under the uniform distribution (Gauss-Legendre quadrature)."""
    x, w = np.polynomial.legendre.leggauss(6)
    grid = np.stack(np.meshgrid(x, x, x, indexing="ij"), -1).reshape(-1, 3)
    weights = np.prod(np.stack(np.meshgrid(w, w, w, indexing="ij"), -1).reshape(-1, 3), axis=1) / 8
    psi = TensorBasis(3, 5).evaluate(grid)
    np.testing.assert_allclose(psi.T @ (psi * weights[:, None]), np.eye(psi.shape[1]), atol=1e-12)


def test_legendre_derivative_matches_finite_differences():
    u = np.linspace(-0.9, 0.9, 7)
    _, d = legendre(u, 5)
    h = 1e-6
    fd = (legendre(u + h, 5)[0] - legendre(u - h, 5)[0]) / (2 * h)
    np.testing.assert_allclose(d, fd, atol=1e-7)


def test_gradient_matches_finite_differences():
    basis = TensorBasis(4, 3)
    u = np.random.default_rng(3).uniform(-0.9, 0.9, (5, 4))
    values, grad = basis.gradient(u)
    np.testing.assert_allclose(values, basis.evaluate(u), atol=1e-14)
    h = 1e-6
    for p in range(4):
        e = np.zeros(4)
        e[p] = h
        fd = (basis.evaluate(u + e) - basis.evaluate(u - e)) / (2 * h)
        np.testing.assert_allclose(grad[:, :, p], fd, atol=1e-7)


@pytest.fixture(scope="module")
def polynomial_problem():
    """Series that are exact degree-3 polynomials of theta' with rank-2 time structure."""
    space = parameter_space("structured-tree")
    x = space.sample(300, seed=4)
    u = space.to_unit(x)
    t = np.linspace(0, 1, 20)
    a = 1 + u[:, 0] ** 2 * u[:, 3] - 0.5 * u[:, 6]
    b = u[:, 1] * u[:, 2] + 0.3 * u[:, 4] ** 3
    y = np.outer(a, np.sin(2 * t)) + np.outer(b, t**2)
    return space, x, y


def test_known_polynomial_reproduced_exactly(polynomial_problem):
    space, x, y = polynomial_problem
    model = PCAPCE(space, n_components=2, degree=3).fit(x, y)
    x_new = space.sample(50, seed=9)
    u = space.to_unit(x_new)
    t = np.linspace(0, 1, 20)
    exact = np.outer(1 + u[:, 0] ** 2 * u[:, 3] - 0.5 * u[:, 6], np.sin(2 * t)) \
        + np.outer(u[:, 1] * u[:, 2] + 0.3 * u[:, 4] ** 3, t**2)
    np.testing.assert_allclose(model.predict(x_new), exact, atol=1e-10)
    assert model.explained_variance_ratio_.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(model.loo_error_ < 1e-20)
    assert model.multi_indices_.shape == (120, 7) and model.coefficients_.shape == (2, 120)
    assert model.n_train_ == 300


def test_jacobian_matches_finite_differences(polynomial_problem):
    space, x, y = polynomial_problem
    model = PCAPCE(space, n_components=2, degree=3).fit(x, y)
    point = x[:2]
    jac = model.jacobian(point)
    theta = space.to_theta(point)
    h = 1e-6
    for p in range(space.dim):
        e = np.zeros(space.dim)
        e[p] = h
        fd = (model.predict(space.from_theta(theta + e)) - model.predict(space.from_theta(theta - e))) / (2 * h)
        np.testing.assert_allclose(jac[:, :, p], fd, rtol=1e-5, atol=1e-8)


def test_pca_attributes():
    space = parameter_space("windkessel")
    x = space.sample(400, seed=2)
    rng = np.random.default_rng(0)
    y = rng.normal(size=(400, 12)) * np.linspace(3, 0.1, 12)
    model = PCAPCE(space, n_components=3, degree=1).fit(x, y)
    np.testing.assert_allclose(model.mean_, y.mean(axis=0))
    np.testing.assert_allclose(model.components_ @ model.components_.T, np.eye(3), atol=1e-12)
    scores = (y - y.mean(axis=0)) @ model.components_.T
    np.testing.assert_allclose(model.score_variance_, scores.var(axis=0, ddof=1))
    np.testing.assert_allclose(model.output_variance_, y.var(axis=0, ddof=1))
    big = np.abs(model.components_).argmax(axis=1)
    assert np.all(model.components_[np.arange(3), big] > 0)
    total = np.linalg.svd(y - y.mean(axis=0), compute_uv=False) ** 2
    np.testing.assert_allclose(model.explained_variance_ratio_, total[:3] / total.sum())


def test_loo_error_matches_explicit_refits():
    space = parameter_space("structured-tree")
    x = space.sample(60, seed=5)
    rng = np.random.default_rng(1)
    y = np.outer(np.log(x[:, 0]) + rng.normal(size=60) * 0.3, np.ones(4)) + rng.normal(size=(60, 4))
    model = PCAPCE(space, n_components=2, degree=2).fit(x, y)
    scores = (y - model.mean_) @ model.components_.T
    psi = TensorBasis(7, 2).evaluate(space.to_unit(x))
    loo = np.zeros_like(scores)
    for i in range(60):
        keep = np.arange(60) != i
        coef, *_ = np.linalg.lstsq(psi[keep], scores[keep], rcond=None)
        loo[i] = scores[i] - psi[i] @ coef
    expected = np.sum(loo**2, axis=0) / np.sum((scores - scores.mean(axis=0)) ** 2, axis=0)
    np.testing.assert_allclose(model.loo_error_, expected, rtol=1e-8)


def test_least_squares_matches_numpy():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(80, 30))
    y = rng.normal(size=(80, 2))
    coef, _ = LeastSquares(a).solve(y)
    np.testing.assert_allclose(coef, np.linalg.lstsq(a, y, rcond=None)[0], rtol=1e-10, atol=1e-12)


def test_fit_emulators_and_filter(small_dataset):
    ds = small_dataset
    emulators = fit_emulators(ds, outputs=("P1", "Q3"), degree=2)
    assert set(emulators) == {"P1", "Q3"} and emulators.n_train == int(ds.ok.sum())
    joint = emulators.predict(ds.params[:4])
    for qoi in ("P1", "Q3"):
        np.testing.assert_allclose(joint[qoi], emulators[qoi].predict(ds.params[:4]), rtol=1e-12)
    values, jac = emulators.jacobian(ds.params[:1])
    np.testing.assert_allclose(values["P1"], joint["P1"][:1], rtol=1e-12)
    np.testing.assert_allclose(jac["Q3"], emulators["Q3"].jacobian(ds.params[:1]), rtol=1e-12)
    # and against central differences of the joint prediction in theta'
    space = emulators.space
    theta = space.to_theta(ds.params[0])
    step = 1e-6 * (space.theta_bounds[:, 1] - space.theta_bounds[:, 0])
    for i in range(space.dim):
        up, down = theta.copy(), theta.copy()
        up[i] += step[i]
        down[i] -= step[i]
        plus = emulators.predict(space.from_theta(up)[None])["Q3"][0]
        minus = emulators.predict(space.from_theta(down)[None])["Q3"][0]
        np.testing.assert_allclose(jac["Q3"][0, :, i], (plus - minus) / (2 * step[i]),
                                   rtol=1e-5, atol=1e-6 * np.max(np.abs(values["Q3"])))
    # the structured-tree filter: pulse pressure >= 6 mmHg and maximum <= 100 mmHg
    tree = dataclasses.replace(ds, model="structured-tree")
    mpa = ds.pressure[:, 0]
    expected = ds.ok & (np.ptp(mpa, axis=1) >= 6) & (mpa.max(axis=1) <= 100)
    np.testing.assert_array_equal(training_mask(tree), expected)
    np.testing.assert_array_equal(training_mask(tree, None), ds.ok)


def test_msre_by_hand():
    """MSRE_i = mean_t ((Y_i(t) - M_i(t)) / max_t Y_i(t))^2 over the successful samples only.

    The emulators reproduce M(u) = m + u_1 e exactly (one component, degree 1),
    with m = (2, 3, 3, 2) and e = (2, 0, -2, 0) for P1 and 2 m, 2 e for Q2:

    * at u = 0, M = m; Y = (2, 4, 3, 1) gives errors (0, 1, 0, -1)/4, MSRE 1/32;
    * at u_1 = 0.5, M = (3, 3, 2, 2); Y = (3, 3, 2, 4) gives (0, 0, 0, 2)/4, MSRE 1/16
      (scaled by the maximum of the prediction, 3, it would be 1/9);
    * a failed sample (NaN series) is left out.

    Q2 is twice P1 in both data and emulator, so its errors equal those of P1.
    """
    space = parameter_space("windkessel")
    train = space.sample(30, seed=8)
    m, e = np.array([2.0, 3.0, 3.0, 2.0]), np.array([2.0, 0.0, -2.0, 0.0])
    shape = m + np.outer(space.to_unit(train)[:, 0], e)
    emulators = fit_emulator_set(space, train, {"P1": shape, "Q2": 2 * shape},
                                 n_components=1, degree=1)
    u = np.zeros((3, space.dim))
    u[1, 0] = 0.5
    pressure = np.full((3, 3, 4), np.nan)  # (samples, vessels, instants)
    pressure[0, 0] = [2.0, 4.0, 3.0, 1.0]
    pressure[1, 0] = [3.0, 3.0, 2.0, 4.0]
    flow = np.roll(2 * pressure, 1, axis=1)  # Q2 is vessel 2, the LPA
    data = Dataset("windkessel", space.from_unit(u), space.names, pressure=pressure, flow=flow,
                   area=pressure, t=np.arange(4.0), ok=np.array([True, True, False]),
                   error=np.array(["", "", "StabilityError"]), cycles=np.array([5, 5, -1]),
                   seconds=np.ones(3))
    errors = msre(emulators, data)
    assert set(errors) == {"P1", "Q2"}
    for qoi in ("P1", "Q2"):
        np.testing.assert_allclose(errors[qoi], [1 / 32, 1 / 16], rtol=1e-10)
    assert set(msre(emulators, data, ["Q2"])) == {"Q2"}


def test_too_few_samples_names_degree_and_samples_needed():
    space = parameter_space("structured-tree")  # degree 2 in 7 parameters: 36 coefficients
    x = space.sample(37, seed=0)
    y = space.to_theta(x)[:, :3]
    with pytest.raises(DatasetError, match="^36 training samples cannot determine the 36 PCE "
                                           "coefficients of degree 2 in 7 parameters: degree 2 "
                                           "needs at least 37 samples; "):
        PCAPCE(space, n_components=1, degree=2).fit(x[:36], y[:36])
    assert PCAPCE(space, n_components=1, degree=2).fit(x, y).n_train_ == 37  # as many as it named


def test_unknown_quantity_and_missing_emulator(small_dataset):
    with pytest.raises(DatasetError, match="^'X9' is not a quantity of interest; the quantities "
                                           "are P1, P2, P3, Q1, Q2, Q3, A1, A2, A3 "):
        fit_emulators(small_dataset, outputs=("P1", "X9"), degree=1)
    emulators = fit_emulators(small_dataset, outputs=("P1", "Q3"), degree=1)
    for outputs in (["X9"], ["X9", "Q2"]):  # an unknown name is reported before a missing one
        with pytest.raises(DatasetError, match="not a quantit"):
            EmulatedDesign(emulators, outputs)
    with pytest.raises(DatasetError, match="^no emulator for Q2: the emulators are of P1, Q3; "):
        EmulatedDesign(emulators, ["P1", "Q2"])
    with pytest.raises(DatasetError, match="^no emulator for Q2: "):
        emulators.predict(small_dataset.params[:2], ["Q2"])
    assert list(emulators.predict(small_dataset.params[:2], ["Q3"])) == ["Q3"]
