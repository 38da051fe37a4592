"""Sobol' indices from PCE coefficients, against chaospy, closed forms and Monte Carlo."""

from __future__ import annotations

import chaospy
import numpy as np
import pytest

from hemolib.emulator import PCAPCE, LeastSquares
from hemolib.parameters import ParameterSpace
from hemolib.polynomials import TensorBasis
from hemolib.sensitivity import coefficient_indices, pointwise_sobol, sobol_indices


def box(dim: int, half: float = 1.0) -> ParameterSpace:
    """A parameter space of ``dim`` uniform variables on [-half, half]."""
    names = tuple(f"x{i + 1}" for i in range(dim))
    return ParameterSpace("test", names, ("1",) * dim, (-half,) * dim, (half,) * dim,
                          (False,) * dim, ("",) * dim)


@pytest.fixture(scope="module")
def fitted():
    """An emulator of smooth synthetic series in 4 variables."""
    space = box(4)
    x = space.sample(600, seed=3)
    t = np.linspace(0, 1, 16)
    y = (np.outer(np.sin(2 * x[:, 0]) + x[:, 1] ** 2, np.cos(3 * t))
         + np.outer(x[:, 0] * x[:, 2] + 0.3 * x[:, 3], t) + np.outer(np.exp(0.5 * x[:, 1]), t**2))
    return space, x, y, PCAPCE(space, n_components=3, degree=5).fit(x, y)


def test_component_indices_equal_chaospy(fitted):
    space, _, _, model = fitted
    dist = chaospy.J(*[chaospy.Uniform(-1, 1) for _ in range(space.dim)])
    expansion = chaospy.generate_expansion(model.degree, dist, normed=True)
    result = sobol_indices(model)
    for q in range(model.n_components):
        np.testing.assert_allclose(result.first[q],
                                   chaospy.FirstOrderSobol(expansion, model.coefficients_[q]),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(result.total[q],
                                   chaospy.TotalOrderSobol(expansion, model.coefficients_[q]),
                                   rtol=1e-10, atol=1e-12)


def test_sum_of_known_terms():
    """f = psi_1(u1) + 2 psi_2(u2) + 3 psi_1(u1) psi_1(u3): variance 14."""
    indices = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [1, 0, 1]])
    first, total = coefficient_indices(np.array([[5.0, 1.0, 2.0, 3.0]]), indices)
    np.testing.assert_allclose(first[0], [1 / 14, 4 / 14, 0.0])
    np.testing.assert_allclose(total[0], [10 / 14, 4 / 14, 9 / 14])


def test_ishigami():
    """PCE-based indices of the Ishigami function match its closed-form indices."""
    a, b = 7.0, 0.1
    basis = TensorBasis(3, 12)
    u = box(3).sample(6000, seed=1)
    x = np.pi * u
    f = np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])
    coef, _ = LeastSquares(basis.evaluate(u)).solve(f[:, None])
    first, total = coefficient_indices(coef.T, basis.indices)
    v = a**2 / 8 + b * np.pi**4 / 5 + b**2 * np.pi**8 / 18 + 0.5
    v1 = 0.5 * (1 + b * np.pi**4 / 5) ** 2
    vt3 = 8 * b**2 * np.pi**8 / 225
    np.testing.assert_allclose(first[0], [v1 / v, a**2 / 8 / v, 0.0], atol=2e-3)
    np.testing.assert_allclose(total[0], [(v1 + vt3) / v, a**2 / 8 / v, vt3 / v], atol=2e-3)


def test_pointwise_exact_equals_single_instant_expansion(fitted):
    """With all components kept, the point-wise indices at t are those of a PCE of Y(t)."""
    space, x, y, _ = fitted
    full = PCAPCE(space, n_components=y.shape[1], degree=4).fit(x, y)
    pointwise = pointwise_sobol(full)
    basis = TensorBasis(space.dim, 4)
    for instant in (0, 7, 15):
        coef, _ = LeastSquares(basis.evaluate(space.to_unit(x))).solve(y[:, instant:instant + 1])
        first, total = coefficient_indices(coef.T, basis.indices)
        np.testing.assert_allclose(pointwise.first[instant], first[0], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(pointwise.total[instant], total[0], rtol=1e-8, atol=1e-10)
    assert np.all((pointwise.first >= 0) & (pointwise.total <= 1 + 1e-12))
    assert np.all(pointwise.first <= pointwise.total + 1e-12)


def test_indices_agree_with_monte_carlo(fitted):
    """Saltelli sampling on the emulator (SALib) agrees within 3 standard errors."""
    from SALib.analyze import sobol as analyze
    from SALib.sample import sobol as sample

    space, _, _, model = fitted
    problem = {"num_vars": space.dim, "names": list(space.names), "bounds": space.bounds.tolist()}
    points = sample.sample(problem, 2**13, calc_second_order=False, seed=4)
    pc1 = model.predict_scores(points)[:, 0]
    series = model.predict(points)[:, 5]
    for values, exact in ((pc1, sobol_indices(model)), (series, pointwise_sobol(model))):
        row = 0 if exact.rows == "component" else 5
        mc = analyze.analyze(problem, values, calc_second_order=False, seed=5)
        se1, set_ = mc["S1_conf"] / 1.96, mc["ST_conf"] / 1.96
        assert np.all(np.abs(mc["S1"] - exact.first[row]) <= 3 * se1 + 1e-3)
        assert np.all(np.abs(mc["ST"] - exact.total[row]) <= 3 * set_ + 1e-3)


def test_paper_method_matches_exact_when_scores_uncorrelated(fitted):
    """For one component the paper's formula reduces to S_i^q scaled by the share of variance;
    with its first-order truncation it only drops high-degree pure terms."""
    space, x, y, _ = fitted
    single = PCAPCE(space, n_components=1, degree=5).fit(x, y)
    paper = pointwise_sobol(single, method="paper")
    pc = sobol_indices(single)
    share = single.score_variance_[0] * single.components_[0] ** 2 / single.output_variance_
    np.testing.assert_allclose(paper.first, share[:, None] * pc.first[0], rtol=1e-12)
    np.testing.assert_allclose(paper.total, 1 - share[:, None] * (1 - pc.total[0]), rtol=1e-12)
    truncated = pointwise_sobol(single, method="paper", first_order_degree=3)
    assert np.all(truncated.first <= paper.first + 1e-15)


def test_result_helpers(fitted):
    result = sobol_indices(fitted[3])
    table = result.table()
    assert set(table) == {"S1", "ST"} and len(table["ST"]["x1"]) == 3
    ranking = result.ranking(0)
    assert [v for _, v in ranking] == sorted((v for _, v in ranking), reverse=True)
    # names stay paired with their own indices
    assert ranking == sorted(zip(result.names, result.total[0].tolist()), key=lambda p: -p[1])
    assert result.ranking() == sorted(zip(result.names, result.total.mean(axis=0).tolist()),
                                      key=lambda p: -p[1])
