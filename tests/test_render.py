"""The top-down renderer: coverage areas, drawing order, masks, cameras, gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax.scenes import render as rd

CAM = rd.camera([0.0, 0.0], jnp.pi / 2, 6.4)  # 64 px over 6.4 m: 0.1 m per pixel


@pytest.mark.parametrize("radius_m,center", [(1.0, (0.0, 0.0)), (0.55, (0.33, -0.71)),
                                             (2.2, (0.05, 0.12))])
def test_disc_coverage_matches_area(radius_m, center):
    alpha = rd.coverage(rd.discs([center], radius_m, (1, 1, 1)), CAM, 64, 64)
    area = float(alpha.sum()) * 0.1 ** 2
    assert area == pytest.approx(np.pi * radius_m ** 2, rel=0.02)


def test_rotated_box_coverage_matches_area():
    alpha = rd.coverage(rd.boxes([[0.2, -0.1]], [[1.5, 0.4]], 0.6, (1, 1, 1)), CAM, 64, 64)
    assert float(alpha.sum()) * 0.01 == pytest.approx(4 * 1.5 * 0.4, rel=0.01)


def test_render_shapes_range_order_and_mask():
    red, blue = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    shapes = rd.concat(rd.discs([[0.0, 0.0]], 1.0, red), rd.discs([[0.0, 0.0]], 0.5, blue),
                       rd.discs([[2.0, 2.0]], 0.5, blue, mask=[False]))
    img = rd.render(shapes, CAM, height=64, width=64, background=(0.0, 1.0, 0.0))
    assert img.shape == (64, 64, 3) and img.dtype == jnp.float32
    assert float(img.min()) >= 0.0 and float(img.max()) <= 1.0
    np.testing.assert_allclose(img[32, 32], blue, atol=1e-6)  # drawn last: on top
    np.testing.assert_allclose(img[32, 24], red, atol=1e-6)
    r, c = np.asarray(rd.world_to_pixel(CAM, jnp.array([2.0, 2.0]), 64, 64)).round().astype(int)
    np.testing.assert_allclose(img[r, c], (0.0, 1.0, 0.0), atol=1e-6)  # masked: not drawn


def test_world_to_pixel_inverts_pixel_centres():
    cam = rd.camera([1.0, -2.0], 0.7, [8.0, 5.0])
    p = rd.pixel_world_xy(cam, 20, 30)
    rc = rd.world_to_pixel(cam, p, 20, 30)
    rows, cols = np.meshgrid(np.arange(20), np.arange(30), indexing="ij")
    np.testing.assert_allclose(rc, np.stack([rows, cols], -1), atol=1e-3)


def test_egocentric_camera_puts_heading_up():
    # A robot at (3, 1) heading along world -x: a point 2 m ahead of it is above the centre.
    cam = rd.egocentric_camera(jnp.array([3.0, 1.0]), jnp.pi, 10.0)
    row, col = np.asarray(rd.world_to_pixel(cam, jnp.array([1.0, 1.0]), 64, 64))
    assert row == pytest.approx(31.5 - 2.0 * 6.4, abs=1e-3) and col == pytest.approx(31.5)
    # ... and a point on its left (world -y when heading -x) is left of the centre.
    _, col = np.asarray(rd.world_to_pixel(cam, jnp.array([3.0, -1.0]), 64, 64))
    assert col < 31.5


def test_image_is_differentiable_in_pose():
    def brightness_right_half(x):
        img = rd.render(rd.discs(jnp.array([[x, 0.0]]), 0.8, (1, 1, 1)), CAM)
        return img[:, 32:].sum()

    g = jax.grad(brightness_right_half)(0.13)
    assert np.isfinite(float(g)) and float(g) > 0  # moving right brightens the right half



@pytest.mark.parametrize("softness", [0.0, 0.8])
def test_render_gradient_matches_autodiff_of_the_drawing(softness):
    # The hand-written backward pass against autodiff, in every float input: the shapes (discs
    # and rounded boxes, float opacities), the camera (centre, yaw, extent), the softness, the
    # colours and the background.
    k = jax.random.split(jax.random.key(0), 7)
    n = 8
    half = jax.random.uniform(k[1], (n, 2), minval=0.2, maxval=0.6)
    disc = jnp.arange(n) % 2 == 0
    half = jnp.where(disc[:, None], half[:, :1], half)
    rounding = jnp.where(disc, half[:, 0], 0.3 * jnp.min(half, -1))

    def loss(xy, half, yaw, rounding, rgb, opacity, center, cam_yaw, extent, soft, bg, render):
        shapes = rd.Shapes(xy, half, yaw, rounding, rgb, opacity)
        cam = rd.Camera(center, cam_yaw, extent)
        img = render(shapes, cam, height=20, width=24, background=bg,
                     softness=soft if softness else 0.0)
        return jnp.sum(img * jnp.linspace(-1.0, 2.0, img.size).reshape(img.shape))

    args = (jax.random.uniform(k[0], (n, 2), minval=-1.5, maxval=1.5), half,
            jax.random.uniform(k[2], (n,), minval=-3.0, maxval=3.0), rounding,
            jax.random.uniform(k[3], (n, 3)), jax.random.uniform(k[4], (n,)),
            jnp.array([0.2, -0.1]), jnp.float32(0.7), jnp.array([4.0, 3.5]),
            jnp.float32(softness), jnp.array([0.1, 0.3, 0.6]))
    grad = lambda r: jax.jit(jax.value_and_grad(  # noqa: E731
        lambda *a: loss(*a, r), tuple(range(11))))(*args)
    (v, g), (v_ref, g_ref) = grad(rd.render), grad(rd.render_reference)
    np.testing.assert_allclose(v, v_ref, rtol=1e-6)
    for name, a, b in zip(("xy", "half", "yaw", "rounding", "rgb", "opacity", "center",
                           "cam_yaw", "extent", "softness", "background"), g, g_ref):
        if name != "softness" or softness:
            assert float(jnp.max(jnp.abs(b))) > 0, name  # the test would see a wrong one
        np.testing.assert_allclose(a, b, rtol=2e-4, atol=2e-4 * float(jnp.max(jnp.abs(b))),
                                   err_msg=name)


def test_render_of_no_shapes_is_the_background_and_differentiable():
    none = rd.discs(jnp.zeros((0, 2)), 0.5, (1.0, 1.0, 1.0))
    g = jax.grad(lambda c: jnp.sum(rd.render(none, rd.camera(c, 0.0, 4.0), height=4, width=4,
                                              background=(0.2, 0.4, 0.6))))(jnp.zeros(2))
    np.testing.assert_array_equal(g, 0.0)
