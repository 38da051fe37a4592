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


def hand_emulator() -> PCAPCE:
    """A two-component emulator in two variables with chosen coefficients and PCA basis.

    Coefficients z_{q,alpha} (the constant term is ignored by the indices)::

        alpha   (0,0) (0,1) (1,0) (0,2) (1,1) (2,0)
        z_1      0.5    2     1     0     1     1     D_1 = 4 + 1 + 1 + 1 = 7
        z_2     -0.3   -1     2     0     1    -1     D_2 = 1 + 4 + 1 + 1 = 7

    Loadings eta_1 = (1, 2, 2)/3 and eta_2 = (2, 1, -2)/3 (orthonormal) at
    three instants, score variances v = (5, 3) and output variances
    V_Y = (2, 3, 4) (each above sum_q v_q eta_q^2, as for real data).
    """
    model = PCAPCE(box(2), n_components=2, degree=2)
    model.multi_indices_ = TensorBasis(2, 2).indices
    chosen = ({(0, 0): 0.5, (0, 1): 2.0, (1, 0): 1.0, (1, 1): 1.0, (2, 0): 1.0},
              {(0, 0): -0.3, (0, 1): -1.0, (1, 0): 2.0, (1, 1): 1.0, (2, 0): -1.0})
    model.coefficients_ = np.array([[z.get(tuple(alpha), 0.0) for alpha in model.multi_indices_]
                                    for z in chosen])
    model.components_ = np.array([[1.0, 2.0, 2.0], [2.0, 1.0, -2.0]]) / 3
    model.score_variance_ = np.array([5.0, 3.0])
    model.output_variance_ = np.array([2.0, 3.0, 4.0])
    return model


def paper_formula(s_first, cross_first, s_total, cross_total, v, eta, var_y):
    """The paper's point-wise indices of one parameter for two components, written out.

    S_i(t) = [S_i^1 v_1 eta_1^2 + S_i^2 v_2 eta_2^2 + 2 c_A eta_1 eta_2] / V_Y(t) and
    S_Ti(t) = 1 - [(1 - S_Ti^1) v_1 eta_1^2 + (1 - S_Ti^2) v_2 eta_2^2 + 2 c_T eta_1 eta_2] / V_Y(t),
    with c_A, c_T the sums of z_1 z_2 over the pure and the containing terms.
    """
    first = (s_first[0] * v[0] * eta[0] ** 2 + s_first[1] * v[1] * eta[1] ** 2
             + 2 * cross_first * eta[0] * eta[1]) / var_y
    total = 1 - ((1 - s_total[0]) * v[0] * eta[0] ** 2 + (1 - s_total[1]) * v[1] * eta[1] ** 2
                 + 2 * cross_total * eta[0] * eta[1]) / var_y
    return first, total


def test_paper_method_two_components_by_hand():
    """The published formula with its cross terms, from sums done by hand (see :func:`hand_emulator`).

    x1: pure terms (1,0), (2,0): S_1^q = (2/7, 5/7), cross sum 1*2 + 1*(-1) = 1;
    terms containing x1 (1,0), (1,1), (2,0): S_T1^q = (3/7, 6/7), cross sum 2 + 1 - 1 = 2.
    x2: pure (0,1), (0,2): S_2^q = (4/7, 1/7), cross sum -2;
    containing (0,1), (0,2), (1,1): S_T2^q = (5/7, 2/7), cross sum -2 + 1 = -1.

    MODEL.md section 12 asks for the scripts' sign convention: the cross terms
    run over the terms *containing* x_i and enter with a plus sign. The
    conditional variance would need the terms not containing x1, here only
    (0,1) with z_1 z_2 = -2, of the opposite sign to the coded +2.
    """
    model = hand_emulator()
    v, eta, var_y = model.score_variance_, model.components_, model.output_variance_
    result = pointwise_sobol(model, method="paper")
    by_hand = {0: ((2 / 7, 5 / 7), 1.0, (3 / 7, 6 / 7), 2.0),
               1: ((4 / 7, 1 / 7), -2.0, (5 / 7, 2 / 7), -1.0)}
    for i, sums in by_hand.items():
        first, total = paper_formula(*sums, v, eta, var_y)
        np.testing.assert_allclose(result.first[:, i], first, rtol=1e-12)
        np.testing.assert_allclose(result.total[:, i], total, rtol=1e-12)
    # two entries as fractions: (10/63 + 60/63 + 28/63)/2 at the first instant, and at the
    # last 1 - (80/63 + 12/63 - 112/63)/4, above 1 as the study reports for the MPA
    assert result.first[0, 0] == pytest.approx(7 / 9, rel=1e-12)
    assert result.total[2, 0] == pytest.approx(1 + 5 / 63, rel=1e-12)
    # truncating the first-order sums to degree 1 drops (2,0) from S_1^q and from its cross sum
    truncated = pointwise_sobol(model, method="paper", first_order_degree=1)
    first, _ = paper_formula((1 / 7, 4 / 7), 2.0, (3 / 7, 6 / 7), 2.0, v, eta, var_y)
    np.testing.assert_allclose(truncated.first[:, 0], first, rtol=1e-12)
    np.testing.assert_allclose(truncated.total, result.total, rtol=1e-12)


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
