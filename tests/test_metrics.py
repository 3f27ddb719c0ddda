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


def _faces(n=40, seed=0):
    """Distinct random "inputs" and a blurry reconstruction of them (G₀)."""
    rng = np.random.default_rng(seed)
    x = rng.random((n, 8, 8, 3)).astype(np.float32)
    return x, 0.9 * x + 0.05


def test_one_pattern_on_every_input_is_flagged_collapsed():
    x, x0 = _faces()
    pattern = np.zeros((8, 8, 3), np.float32)
    pattern[2:4, 1:7] = -0.6  # a dark band, the same on every face
    x_cf = np.clip(x0 + pattern, 0, 1)
    u = metrics.residual_universality(x_cf, x0)
    assert u > 0.8  # clipping at 0 makes the pasted band a little uneven
    assert metrics.collapsed(u, metrics.identity_retrieval(x, x_cf), metrics.diversity(x, x_cf))
    # A generator that outputs one image for every input: no identity, no variety.
    same = np.repeat(x[:1], len(x), 0)
    assert metrics.identity_retrieval(x, same) == pytest.approx(1 / len(x))
    assert metrics.diversity(x, same) == 0.0
    assert metrics.collapsed(metrics.residual_universality(same, x0),
                             metrics.identity_retrieval(x, same), 0.0)


def test_per_input_edits_are_not_collapsed():
    x, x0 = _faces()
    rng = np.random.default_rng(1)
    edits = np.zeros_like(x)
    for n in range(len(x)):  # each input gets its own small square, at its own place
        r, c = rng.integers(0, 6, 2)
        edits[n, r:r + 2, c:c + 2] = rng.choice([-0.3, 0.3])
    x_cf = np.clip(x0 + edits, 0, 1)
    u = metrics.residual_universality(x_cf, x0)
    ret = metrics.identity_retrieval(x, x_cf)
    div = metrics.diversity(x, x_cf)
    assert u < 0.2 and ret == 1.0 and 0.8 < div < 1.2
    assert not metrics.collapsed(u, ret, div)
    np.testing.assert_allclose(metrics.mean_residual(x_cf, x0), (x_cf - x0).mean(0), atol=1e-6)


def test_core_universality_sees_one_pattern_under_per_input_change_elsewhere():
    """One band on every input plus each input's own change elsewhere: the whole-image
    universality falls under the 0.6 line, the core one (where the mean edit is) does not;
    per-input edits stay low on both."""
    x, x0 = _faces()
    rng = np.random.default_rng(3)
    band = np.zeros((8, 8, 3))
    band[2:4] = -0.4  # the "glasses": the same on every input, a quarter of the values
    noise = np.zeros_like(x0, np.float64)
    noise[:, 5:] = rng.normal(0, 0.3, (len(x), 3, 8, 3))  # own change, away from the band
    delta = band + noise
    assert metrics.residual_universality(x0 + delta, x0) < 0.6
    assert metrics.core_universality(x0 + delta, x0) > 0.9
    # against a loop: the quarter of values with the largest squared mean edit
    d = delta.reshape(len(x), -1)
    top = np.argsort(-(d.mean(0) ** 2))[: d.shape[1] // 4]
    want = np.sum(d[:, top].mean(0) ** 2) / np.mean(np.sum(d[:, top] ** 2, 1))
    assert metrics.core_universality(x0 + delta, x0) == pytest.approx(want, rel=1e-6)
    assert metrics.core_universality(x0 + delta, x0, share=1.0) == pytest.approx(
        metrics.residual_universality(x0 + delta, x0))
    own = rng.normal(0, 0.3, x0.shape)
    assert metrics.core_universality(x0 + own, x0) < 0.2
    with pytest.raises(ValueError, match=r"share must be in \(0, 1\]"):
        metrics.core_universality(x0, x0, share=0)


def test_transplanted_mean_edit_works_for_one_pattern_not_for_per_input_edits():
    """classification._evaluate's transplant validity, with an oracle that calls any image with
    a pixel above 0.9 the target: one bright pixel at one place for every input transplants;
    one at each input's own place does not, though every edit is valid."""
    from cgen_jax.pipelines import classification as cl

    x = np.random.default_rng(0).random((64, 8, 8, 1)).astype(np.float32) * 0.5

    def labels(z):
        return (np.asarray(z).reshape(len(z), -1).max(1) > 0.9).astype(np.int64)

    same = lambda z: z  # noqa: E731 (the IM autoencoders and the encoder: stand-ins)
    judges = cl.Judges(labels, labels, dict.fromkeys(("target", "original", "all"), same),
                       lambda z: np.asarray(z).reshape(len(z), -1), {}, {})
    x[:, 3, 4] = 0.0  # so that the one pattern is the same edit, +1, on every input
    one = x.copy()
    one[:, 3, 4] = 1.0
    res = cl._evaluate(x, one, x, 1, judges)
    assert res["validity_both"] == 1.0 and res["transplant_validity"] == 1.0 and res["collapsed"]
    own = x.copy()
    own[np.arange(64), np.arange(64) // 8, np.arange(64) % 8] = 1.0  # 64 places of 64
    res = cl._evaluate(x, own, x, 1, judges)
    assert res["validity_both"] == 1.0 and res["transplant_validity"] == 0.0
    assert not res["collapsed"] and res["identity_retrieval_pixel"] == 1.0


def test_identity_retrieval_against_a_loop():
    rng = np.random.default_rng(2)
    x, x_cf = rng.random((12, 5)), rng.random((12, 5))
    loop = np.mean([np.argmin([np.linalg.norm(x_cf[i] - x[j]) for j in range(12)]) == i
                    for i in range(12)])
    assert metrics.identity_retrieval(x, x_cf) == pytest.approx(loop)
    assert metrics.identity_retrieval(x, x + 1e-3) == 1.0


def test_wilson_interval():
    lo, hi = metrics.wilson_interval(0, 64)
    assert lo == 0.0 and hi == pytest.approx(0.0564, abs=1e-3)
    lo, hi = metrics.wilson_interval(32, 64)
    assert lo + hi == pytest.approx(1.0) and hi - lo == pytest.approx(0.24, abs=0.01)
    with pytest.raises(ValueError, match="positive"):
        metrics.wilson_interval(0, 0)


def _ring(cy, cx, r_out, r_in, size=28):
    yy, xx = np.mgrid[:size, :size]
    d = np.hypot(yy - cy, xx - cx)
    return ((d <= r_out) & (d >= r_in)).astype(np.float32)


def test_holes_and_stroke_of_drawn_digits():
    """A ring has one hole, two stacked rings (an 8) two, a filled disc none; a speck of one
    pixel is no hole; the counts ignore what touches the border. stroke_kept: 1 where the
    original's pixels stay drawn (whatever is added), the share kept where some are erased."""
    zero = _ring(14, 14, 9, 6)
    eight = np.maximum(_ring(8, 14, 6, 3), _ring(20, 14, 6, 3))
    disc = _ring(14, 14, 9, 0)
    speck = disc.copy()
    speck[14, 14] = 0.0  # a one-pixel gap inside the blob
    edge = np.zeros((28, 28), np.float32)
    edge[:, 10] = 1.0  # a bar from border to border splits the background, encloses nothing
    x = np.stack([zero, eight, disc, speck, edge])[..., None]
    np.testing.assert_array_equal(metrics.hole_counts(x), [1, 2, 0, 0, 0])
    assert metrics.hole_shares(x) == {"0": 0.6, "1": 0.2, "2": 0.2, "3+": 0.0}
    assert metrics.stroke_kept(zero[None, ..., None], disc[None, ..., None]) == 1.0
    half = zero.copy()
    half[:14] = 0.0
    kept = metrics.stroke_kept(zero[None, ..., None], half[None, ..., None])
    np.testing.assert_allclose(kept, half.sum() / zero.sum())
    with pytest.raises(ValueError, match="grey images"):
        metrics.hole_counts(np.zeros((2, 8, 8, 3)))


def test_outline_kept_forgives_a_one_pixel_move_not_an_erased_half():
    """outline_kept: the original's stroke within 1 px of the counterfactual's. A ring moved
    by one pixel keeps all of it (stroke_kept counts most as erased); half the ring erased
    keeps half (and the row the tolerance reaches); a ring drawn elsewhere keeps none; an
    empty original 0, as stroke_kept."""
    zero = _ring(14, 14, 9, 6)[None, ..., None]
    moved = np.roll(zero, 1, axis=2)
    half = zero.copy()
    half[:, :14] = 0.0
    far = _ring(14, 14, 4, 2)[None, ..., None]  # inside the ring, 2 px clear of it
    x = np.concatenate([zero, zero, zero, zero, np.zeros_like(zero)])
    x_cf = np.concatenate([zero, moved, half, far, far])
    kept = metrics.outline_kept(x, x_cf)
    np.testing.assert_allclose(kept[[0, 1, 3, 4]], [1.0, 1.0, 0.0, 0.0])
    assert half.sum() / zero.sum() <= kept[2] < 0.6
    assert metrics.stroke_kept(zero, moved) < 0.8  # exact pixels: the move reads as erasure
    np.testing.assert_allclose(metrics.outline_kept(x, x_cf, tol_px=0)[:4].mean(),
                               metrics.stroke_kept(x[:4], x_cf[:4]))
    with pytest.raises(ValueError, match="outline_kept takes two grey batches"):
        metrics.outline_kept(x, x_cf[:2])


def test_kendall_tau_matches_scipy_and_refuses_bad_input():
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(0)
    for x, y in [(rng.normal(size=7), rng.normal(size=7)), ([1, 2, 2, 3], [1, 3, 2, 2]),
                 ([3, 2, 1], [1, 2, 3])]:
        assert metrics.kendall_tau(x, y) == pytest.approx(stats.kendalltau(x, y)[0])
    assert metrics.kendall_tau([1, 2, 3], [2, 4, 9]) == 1.0
    assert np.isnan(metrics.kendall_tau([1, 1], [1, 2]))
    with pytest.raises(ValueError, match="equal-length"):
        metrics.kendall_tau([1, 2], [1, 2, 3])


def test_verdict_from_intervals():
    up = np.array([[0.10, 0.20], [0.12, 0.18], [0.09, 0.22], [0.11, 0.19], [0.10, 0.21]])
    assert metrics.verdict(up)["verdict"] == "holds"
    assert metrics.verdict(-up)["verdict"] == "reversed"
    mixed = np.array([[0.1], [-0.1], [0.2], [-0.15], [0.05]])
    assert metrics.verdict(mixed)["verdict"] == "not resolved"
    one_bad = np.c_[up[:, 0], -up[:, 1]]  # the first inequality holds, the second reversed
    assert metrics.verdict(one_bad)["verdict"] == "reversed"
    near = np.array([0.01, -0.02, 0.015, 0.0, -0.01])
    assert metrics.verdict(near, tol=0.1)["verdict"] == "holds"
    assert metrics.verdict(near + 0.5, tol=0.1)["verdict"] == "reversed"
    assert metrics.verdict([[0.3]])["verdict"] == "not resolved"  # one seed: no interval
    assert metrics.verdict(up[:2])["verdict"] == "not resolved"  # two: only their span
    assert metrics.verdict(up[:3])["verdict"] == "holds"
    v = metrics.verdict(up)
    assert v["n"] == 5 and len(v["differences"]) == 2
    assert v["differences"][0]["ci"][0] <= v["differences"][0]["mean"] <= v["differences"][0]["ci"][1]
