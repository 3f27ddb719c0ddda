import numpy as np
import pytest

from cgen_jax import metrics


def test_metric_values_on_known_inputs():
    x = np.zeros((2, 2, 2, 1), np.float32)
    x_cf = x.copy()
    x_cf[0, 0, 0, 0] = 0.5  # one pixel of 4 changes by 0.5 in image 0
    x_cf[1] = 0.05  # every pixel changes by 0.05 in image 1 (under tol)
    assert metrics.proximity_l1(x, x_cf) == pytest.approx((0.5 / 4 + 0.05) / 2)
    assert metrics.proximity_l2(x, x_cf) == pytest.approx((0.5 + np.sqrt(4 * 0.05**2)) / 2)
    assert metrics.sparsity(x, x_cf, tol=0.1) == pytest.approx((1 / 4 + 0) / 2)
    assert metrics.validity(np.array([8, 8, 3, 8]), 8) == 0.75


def test_im1_im2_formulas():
    x_cf = np.ones((1, 2, 2, 1))
    rec_t = np.full_like(x_cf, 0.5)  # ||x - AE_t||² = 4 * 0.25 = 1
    rec_o = np.zeros_like(x_cf)  # ||x - AE_o||² = 4
    rec_a = np.full_like(x_cf, 0.0)  # ||AE_t - AE||² = 1 ; ||x||_1 = 4
    assert metrics.im1(x_cf, rec_t, rec_o) == pytest.approx(0.25)
    assert metrics.im2(x_cf, rec_t, rec_a) == pytest.approx(0.25)


def test_ms_per_item_measures_the_call():
    import time

    def slow(a):
        time.sleep(0.02)
        return a * 2

    ms = metrics.ms_per_item(slow, np.ones((10, 3)), repeats=2)
    assert 2.0 * 0.9 <= ms < 2.0 * 5  # 20 ms for 10 items: about 2 ms each
