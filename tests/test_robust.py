"""`antspin.robust`'s own distributions, against scipy's."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize("df", [1, 2, 3, 4, 5, 7, 10, 29, 30, 101, 1000])
def test_students_t_of_whole_degrees_of_freedom_is_scipys(df):
    """`antspin.robust`'s own Student t (so a 2-D capture is located without loading
    scipy.special) gives scipy's values: the distribution and its quantiles, both tails."""
    from scipy.special import stdtr, stdtrit

    from antspin.robust import student_t_cdf, student_t_quantile

    for t in (-40.0, -2.5, -0.3, 0.0, 0.7, 1.96, 12.7):
        assert student_t_cdf(t, df) == pytest.approx(float(stdtr(df, t)), abs=1e-12)
    for p in (1e-4, 0.025, 0.3, 0.5, 0.9, 0.975, 0.9995):
        assert student_t_quantile(p, df) == pytest.approx(float(stdtrit(df, p)), rel=1e-11, abs=1e-12)
    with pytest.raises(ValueError):
        student_t_quantile(1.0, df)
    with pytest.raises(ValueError):
        student_t_cdf(0.5, 2.5)
    with pytest.raises(ValueError):
        student_t_quantile(0.975, 0)
    assert student_t_quantile(0.975, float(df)) == student_t_quantile(0.975, df)
