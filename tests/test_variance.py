"""The variance split of a table cell (reports/variance.py) on numbers with known components."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from reports.variance import cell_values, components, within_evaluator


def test_components_are_exact_on_additive_effects() -> None:
    """y = a[t] + g[c] (no evaluation-seed or residual term): the training and evaluator components are exactly the
    ddof-1 variances of a and g, the others 0, and the plain stds are those of a and g."""
    a = np.array([1.0, 4.0, 2.0])
    g = np.array([0.5, -0.5, 0.0, 1.0, -1.0])
    y = a[:, None, None] + g[None, None, :] + np.zeros((3, 4, 5))
    c = components(y)
    assert c.var_train == pytest.approx(np.var(a, ddof=1)) and c.var_evaluator == pytest.approx(np.var(g, ddof=1))
    assert c.var_eval == pytest.approx(0.0, abs=1e-12) and c.var_residual == pytest.approx(0.0, abs=1e-12)
    assert c.sd_train == pytest.approx(np.std(a, ddof=1)) and c.sd_evaluator == pytest.approx(np.std(g, ddof=1))
    assert c.mean == pytest.approx(a.mean() + g.mean()) and (c.n_train, c.n_eval, c.n_evaluator) == (3, 4, 5)


def test_components_recover_known_variances() -> None:
    """Random effects drawn with variances 4 (training seed), 1 (evaluation seed within it), 0.25 (classifier seed)
    and 0.09 (residual): the estimates land within sampling error of them."""
    rng = np.random.default_rng(0)
    t, s, c = 400, 10, 40
    y = (rng.normal(0, 2.0, (t, 1, 1)) + rng.normal(0, 1.0, (t, s, 1)) + rng.normal(0, 0.5, (1, 1, c))
         + rng.normal(0, 0.3, (t, s, c)))
    est = components(y)
    assert est.var_train == pytest.approx(4.0, rel=0.15)
    assert est.var_eval == pytest.approx(1.0, rel=0.1)
    assert est.var_evaluator == pytest.approx(0.25, rel=0.5)  # 40 classifier seeds: a wide sampling error
    assert est.var_residual == pytest.approx(0.09, rel=0.05)


def test_one_classifier_and_one_run() -> None:
    """C = 1 (a metric the classifier does not read): no evaluator term, the evaluation-seed term is the within-run
    variance; T = 1: no training estimate."""
    y = np.array([[[1.0], [3.0]], [[5.0], [7.0]]])  # (2, 2, 1)
    c = components(y)
    assert c.var_evaluator == 0.0 and c.var_residual == 0.0 and np.isnan(c.sd_evaluator)
    assert c.var_eval == pytest.approx(2.0)  # C * sum (y_ts - y_t)^2 / (T (S - 1)) = 4 * 1 / 2
    assert c.var_train == pytest.approx((16.0 - 2.0) / 2)  # MS_T = 2 * (4 + 4) / 1 = 16
    assert np.isnan(components(y[:1]).var_train)
    with pytest.raises(ValueError, match="without NaN"):
        components(np.full((2, 2, 2), np.nan))


def test_cell_values_read_the_members_columns() -> None:
    """y[t, s, c] from metrics.<m>_clf<c>_seed<s>, rows in run order; without member columns the per-seed columns."""
    runs = pd.DataFrame({"metrics.acc": [1.0, 2.0], "metrics.acc_seed3": [1.0, 2.0], "metrics.acc_seed5": [1.0, 2.0],
                         **{f"metrics.acc_clf{c}_seed{s}": [10 * c + s, 100 + 10 * c + s]
                                                       for c in (0, 1) for s in (3, 5)},
                         "metrics.div": [0.1, 0.2], "metrics.div_seed3": [0.1, 0.2], "metrics.div_seed5": [0.3, 0.4]})
    y = cell_values(runs, "acc")
    assert y.shape == (2, 2, 2) and y[1, 1, 0] == 105 and y[0, 0, 1] == 13
    assert cell_values(runs, "div").tolist() == [[[0.1], [0.3]], [[0.2], [0.4]]]
    assert cell_values(runs, "fid_tr") is None


def test_within_evaluator_differences() -> None:
    """A difference smaller than its spread over classifier seeds is listed, a larger one is not; the classifier's
    main effect (shared by both rows) cancels."""
    shift = np.array([0.0, 5.0, -5.0])[None, None, :]  # the same classifier effect on both rows
    a = np.zeros((2, 2, 3)) + shift + np.array([0.0, 1.0, -1.0])[None, None, :]  # disagreement +-1
    b = np.zeros((2, 2, 3)) + shift + 0.5
    far = np.zeros((2, 2, 3)) + shift + 10.0
    pairs = within_evaluator(["a", "b", "far"], [a, b, far])
    assert [(x, y) for x, y, _, _ in pairs] == [("a", "b")]
    assert pairs[0][2] == pytest.approx(-0.5) and pairs[0][3] == pytest.approx(1.0)
