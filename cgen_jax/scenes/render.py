"""Pure-JAX orthographic top-down renderer: rounded boxes drawn in order, soft anti-aliased edges.

Every shape is a *rounded box* in the ground plane (a disc is a rounded box whose rounding
equals its half size), so one scene is a handful of fixed-size arrays (`Shapes`) and a batch of
scenes vmaps without recompiling. A pixel's coverage of a shape is ``clip(0.5 - sd / px, 0, 1)``
with ``sd`` the shape's signed distance at the pixel centre and ``px`` the pixel size: exact for
straight edges (a box filter), accurate to a fraction of a pixel for curved ones, and
differentiable in the shapes' poses on the edge pixels.

For gradient search through the renderer (``sim.husky_space``) two relaxations are built in:
a shape's ``mask`` may be a float *opacity* in [0, 1] (its coverage is scaled by it), and
``softness`` σ (in pixels) blurs every edge with a logistic of scale σ before the pixel's box
filter, so that positions get gradients from pixels beyond the edge's own. The blurred
coverage has the closed form ``σ·[softplus((½ − d)/σ) − softplus((−½ − d)/σ)]`` with
``d = sd / px``; it tends to the exact ``clip(½ − d, 0, 1)`` as σ → 0 (the error is at most
σ·ln 2), and σ = 0 *is* the exact renderer.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Shapes:
    """Shapes to draw, in drawing order (later ones cover earlier ones). World frame, metres.

    Attributes:
      xy: [N, 2] float32 centres.
      half: [N, 2] float32 half sizes along the shape's own x / y axes.
      yaw: [N] float32 rotation of the shape's x axis from world x, radians.
      rounding: [N] float32 corner radius (0: sharp box; ``half`` both equal to it: disc).
      rgb: [N, 3] float32 colours in [0, 1].
      mask: [N] bool (False shapes are not drawn: padding), or float32 opacity in [0, 1]
        (a shape's coverage is scaled by it: the search's soft presence).
    """

    xy: jax.Array
    half: jax.Array
    yaw: jax.Array
    rounding: jax.Array
    rgb: jax.Array
    mask: jax.Array


def boxes(xy, half, yaw, rgb, mask=None) -> Shapes:
    """Oriented rectangles. ``xy [N,2], half [N,2], yaw [N], rgb [N,3] or [3], mask [N]``."""
    xy = jnp.asarray(xy, jnp.float32).reshape(-1, 2)
    n = xy.shape[0]
    return Shapes(xy=xy,
                  half=jnp.broadcast_to(jnp.asarray(half, jnp.float32), (n, 2)),
                  yaw=jnp.broadcast_to(jnp.asarray(yaw, jnp.float32), (n,)),
                  rounding=jnp.zeros((n,), jnp.float32),
                  rgb=jnp.broadcast_to(jnp.asarray(rgb, jnp.float32), (n, 3)),
                  mask=_mask(mask, n))


def _mask(mask, n: int) -> jax.Array:
    """``mask`` as given (bool, or float opacity), all-True when None."""
    if mask is None:
        return jnp.ones((n,), bool)
    mask = jnp.asarray(mask)
    return mask if jnp.issubdtype(mask.dtype, jnp.floating) else mask.astype(bool)


def discs(xy, radius, rgb, mask=None) -> Shapes:
    """Discs. ``xy [N,2], radius [N] or scalar, rgb [N,3] or [3], mask [N]``."""
    xy = jnp.asarray(xy, jnp.float32).reshape(-1, 2)
    n = xy.shape[0]
    r = jnp.broadcast_to(jnp.asarray(radius, jnp.float32), (n,))
    return Shapes(xy=xy, half=jnp.stack([r, r], -1), yaw=jnp.zeros((n,), jnp.float32),
                  rounding=r, rgb=jnp.broadcast_to(jnp.asarray(rgb, jnp.float32), (n, 3)),
                  mask=_mask(mask, n))


def concat(*parts: Shapes) -> Shapes:
    """Shapes of ``parts`` one after the other (drawing order kept)."""
    return jax.tree.map(lambda *a: jnp.concatenate(a, 0), *parts)


@struct.dataclass
class Camera:
    """An orthographic top-down camera.

    Attributes:
      center: [2] world point at the image centre, metres.
      yaw: scalar world direction that points *up* in the image, radians (pi/2: world +y up).
      extent_m: [2] (width, height) of the ground area seen, metres.
    """

    center: jax.Array
    yaw: jax.Array
    extent_m: jax.Array


def camera(center, yaw, extent_m) -> Camera:
    """A `Camera` from array-likes (``extent_m`` a scalar means a square view)."""
    ext = jnp.broadcast_to(jnp.asarray(extent_m, jnp.float32), (2,))
    return Camera(jnp.asarray(center, jnp.float32), jnp.asarray(yaw, jnp.float32), ext)


def egocentric_camera(xy, heading, extent_m) -> Camera:
    """The robot-centred camera: image centre on the robot, its heading pointing up."""
    return camera(xy, heading, extent_m)


def pixel_world_xy(cam: Camera, height: int, width: int) -> jax.Array:
    """World coordinates of every pixel centre. Returns [H, W, 2] float32, metres."""
    u = ((jnp.arange(width) + 0.5) / width - 0.5) * cam.extent_m[0]  # image right
    v = (0.5 - (jnp.arange(height) + 0.5) / height) * cam.extent_m[1]  # image up
    up = jnp.stack([jnp.cos(cam.yaw), jnp.sin(cam.yaw)])
    right = jnp.stack([jnp.sin(cam.yaw), -jnp.cos(cam.yaw)])
    return cam.center + v[:, None, None] * up + u[None, :, None] * right


def world_to_pixel(cam: Camera, xy, height: int, width: int) -> jax.Array:
    """Inverse of `pixel_world_xy`: world points [..., 2] to (row, col) [..., 2], float pixels."""
    rel = jnp.asarray(xy, jnp.float32) - cam.center
    up = jnp.stack([jnp.cos(cam.yaw), jnp.sin(cam.yaw)])
    right = jnp.stack([jnp.sin(cam.yaw), -jnp.cos(cam.yaw)])
    u, v = rel @ right, rel @ up
    col = (u / cam.extent_m[0] + 0.5) * width - 0.5
    row = (0.5 - v / cam.extent_m[1]) * height - 0.5
    return jnp.stack([row, col], -1)


def signed_distance(p: jax.Array, xy, half, yaw, rounding) -> jax.Array:
    """Signed distance from points ``p [..., 2]`` to rounded boxes (negative inside).

    sd(q) = |max(|q| - h + r, 0)| + min(max_i(|q_i| - h_i + r), 0) - r, with q the point in the
    box frame, h the half sizes and r the rounding. ``xy``, ``half`` ([..., 2]), ``yaw`` and
    ``rounding`` ([...]) broadcast against ``p``'s leading axes, so one call scores many boxes
    against many points; the components are written out (no stacking), which XLA fuses well.
    """
    return _signed_distance(p, xy, half, yaw, rounding)[0]


def _signed_distance(p, xy, half, yaw, rounding, partials: bool = False):
    """``signed_distance`` and, with ``partials``, its partial derivatives in the point's offset
    from the centre (dx, dy), the yaw, the two half sizes and the rounding (ties of the max
    and the |.| go to one side: a set of measure zero)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    dx, dy = p[..., 0] - xy[..., 0], p[..., 1] - xy[..., 1]
    qx, qy = dx * c + dy * s, dy * c - dx * s
    ex = jnp.abs(qx) - half[..., 0] + rounding
    ey = jnp.abs(qy) - half[..., 1] + rounding
    mx, my = jnp.maximum(ex, 0.0), jnp.maximum(ey, 0.0)
    outside = jnp.sqrt(mx ** 2 + my ** 2 + 1e-12)
    inner = jnp.maximum(ex, ey)
    sd = outside + jnp.minimum(inner, 0.0) - rounding
    if not partials:
        return sd, None
    inside = inner < 0
    d_ex = mx / outside + jnp.where(inside & (ex >= ey), 1.0, 0.0)
    d_ey = my / outside + jnp.where(inside & (ey > ex), 1.0, 0.0)
    gx, gy = d_ex * jnp.sign(qx), d_ey * jnp.sign(qy)
    d_dx, d_dy = gx * c - gy * s, gx * s + gy * c
    return sd, (d_dx, d_dy, dy * d_dx - dx * d_dy, -d_ex, -d_ey, d_ex + d_ey - 1.0)


def edge_coverage(d: jax.Array, softness=0.0) -> jax.Array:
    """A pixel's coverage from its centre's signed distance ``d`` in pixels: the box filter
    ``clip(½ − d, 0, 1)`` (``softness`` 0, a Python number: exact), else that box filter of a
    logistic edge of scale ``softness`` pixels (traced values welcome; see the module doc)."""
    return _edge_coverage(d, softness)[0]


def _exact(softness) -> bool:
    return isinstance(softness, (int, float)) and softness == 0


def _edge_coverage(d, softness, partials: bool = False):
    """``edge_coverage`` and, with ``partials``, its derivatives in ``d`` and in the softness."""
    if _exact(softness):
        cov = jnp.clip(0.5 - d, 0.0, 1.0)
        return cov, (jnp.where(jnp.abs(d) < 0.5, -1.0, 0.0), None) if partials else None
    s = jnp.maximum(jnp.asarray(softness, jnp.float32), 1e-4)
    a, b = (0.5 - d) / s, (-0.5 - d) / s
    spa, spb = jax.nn.softplus(a), jax.nn.softplus(b)
    cov = s * (spa - spb)
    if not partials:
        return cov, None
    sga, sgb = jax.nn.sigmoid(a), jax.nn.sigmoid(b)
    d_s = jnp.where(softness > 1e-4, (spa - spb) - (sga * a - sgb * b), 0.0)
    return cov, (sgb - sga, d_s)


def coverage(shapes: Shapes, cam: Camera, height: int, width: int, softness=0.0) -> jax.Array:
    """Per-shape pixel coverage in [0, 1], scaled by each shape's opacity (``mask``; 0 for
    masked shapes). ``softness``: edge blur in pixels (``edge_coverage``). Returns [N, H, W]
    float32."""
    return _coverage(shapes.xy, shapes.half, shapes.yaw, shapes.rounding,
                     shapes.mask.astype(jnp.float32), cam, height, width, softness)[0]


def _coverage(xy, half, yaw, rounding, opacity, cam: Camera, height: int, width: int, softness,
              partials: bool = False):
    """``coverage`` from the shapes' arrays, with the pixels' world points ``p`` [H, W, 2], the
    pixel size ``px``, the signed distances ``sd`` and the coverages before the opacity
    ``cov`` [N, H, W]; with ``partials``, ``_signed_distance``'s and ``_edge_coverage``'s
    derivatives (the backward pass's parts)."""
    p = pixel_world_xy(cam, height, width)
    px = cam.extent_m[0] / width
    e = lambda a: a[:, None, None]  # noqa: E731  (shapes on a leading axis, pixels after)
    # Shapes broadcast against the [H, W] pixels (about 2x faster on the CPU than a vmap).
    sd, d_sd = _signed_distance(p[None], xy[:, None, None], half[:, None, None], e(yaw),
                                e(rounding), partials)
    cov, d_cov = _edge_coverage(sd / px, softness, partials)
    return cov * e(opacity), (p, px, sd, cov, d_sd, d_cov)


def render(shapes: Shapes, cam: Camera, *, height: int = 64, width: int = 64,
           background=(0.0, 0.0, 0.0), softness=0.0) -> jax.Array:
    """Draw ``shapes`` in order over ``background``. Returns [H, W, 3] float32 in [0, 1].
    ``softness`` > 0 blurs the edges (``coverage``); 0 is the exact renderer.

    Differentiable in every float input (the shapes, a float ``mask``, the camera, the
    softness, the background) through a hand-written vector-Jacobian product (``_draw``): the
    derivatives autodiff of the drawing gives, in a few passes over the shapes' pixels instead
    of the tens autodiff's chain over the shapes takes (benchmarks/scene_profile.py). Reverse
    mode only: ``jax.jvp`` / ``jacfwd`` through it raise (``render_reference`` takes them).

    Example:
      >>> img = render(discs([[0., 0.]], 1.0, (1., .5, 0.)), camera([0., 0.], jnp.pi / 2, 4.))
    """
    exact = _exact(softness)
    soft = jnp.float32(0.0) if exact else jnp.asarray(softness, jnp.float32)
    bg = jnp.broadcast_to(jnp.asarray(background, jnp.float32), (3,))
    if shapes.xy.shape[0] == 0:  # nothing to draw
        return jnp.clip(jnp.broadcast_to(bg, (height, width, 3)), 0.0, 1.0)
    img = _draw((exact, height, width), shapes.xy, shapes.half, shapes.yaw, shapes.rounding,
                shapes.rgb, shapes.mask.astype(jnp.float32), cam.center, cam.yaw,
                cam.extent_m, soft, bg)
    return jnp.clip(img, 0.0, 1.0)


def render_reference(shapes: Shapes, cam: Camera, *, height: int = 64, width: int = 64,
                     background=(0.0, 0.0, 0.0), softness=0.0) -> jax.Array:
    """``render`` written plainly (the coverages, then "over" in order) and differentiated by
    autodiff: the reference ``render``'s backward pass is tested and benchmarked against."""
    alpha = coverage(shapes, cam, height, width, softness)
    img = jnp.broadcast_to(jnp.asarray(background, jnp.float32), (height, width, 3))
    for i in range(alpha.shape[0]):
        img = img * (1.0 - alpha[i][..., None]) + alpha[i][..., None] * shapes.rgb[i]
    return jnp.clip(img, 0.0, 1.0)


def _over(static, xy, half, yaw, rounding, rgb, opacity, center, cam_yaw, extent, soft, bg,
          partials: bool = False):
    """The drawing: the image, the coverages [N, H, W] and the image under each shape
    (``below[i]``: before shape i is drawn); with ``partials``, the parts of the signed
    distance's and the coverage's derivatives the backward pass needs."""
    exact, height, width = static
    alpha, parts = _coverage(xy, half, yaw, rounding, opacity, Camera(center, cam_yaw, extent),
                             height, width, 0.0 if exact else soft, partials)
    img = jnp.broadcast_to(bg, (height, width, 3))
    below = []
    # "Over" compositing, unrolled over the (few, static) shapes: XLA fuses the chain into one
    # loop over pixels, several times faster on the CPU than a scan or a cumulative product.
    for i in range(alpha.shape[0]):
        below.append(img)
        a = alpha[i][..., None]
        img = img * (1.0 - a) + a * rgb[i]
    return img, alpha, below, parts


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _draw(static, *args):
    return _over(static, *args)[0]


def _draw_fwd(static, *args):
    return _draw(static, *args), args  # the backward pass draws again (cheaper than storing)


def _draw_bwd(static, args, g):
    xy, rgb, opacity, center, cam_yaw, extent, soft = (args[i] for i in (0, 4, 5, 6, 7, 8, 9))
    exact, width = static[0], static[2]
    _, alpha, below, (p, px, sd, cov, d_sd, (d_d, d_s)) = _over(static, *args, partials=True)
    # out = below_i (1 - a_i) T_i + a_i rgb_i T_i + (the shapes above), T_i = prod_j>i (1 - a_j)
    g_alpha, g_rgb = [None] * len(below), [None] * len(below)
    g_img = g  # dL/d(the image once shape i is drawn) = g T_i
    for i in reversed(range(len(below))):
        a = alpha[i][..., None]
        g_alpha[i] = jnp.sum(g_img * (rgb[i] - below[i]), -1)
        g_rgb[i] = jnp.sum(g_img * a, (0, 1))
        g_img = g_img * (1.0 - a)
    g_alpha = jnp.stack(g_alpha)
    e = lambda a: a[:, None, None]  # noqa: E731
    w = g_alpha * e(opacity) * d_d / px  # dL/d(signed distance)
    d_dx, d_dy, d_yaw, d_hx, d_hy, d_r = (w * t for t in d_sd)
    over_pixels = lambda t: jnp.sum(t, (1, 2))  # noqa: E731
    g_xy = -jnp.stack([over_pixels(d_dx), over_pixels(d_dy)], -1)
    g_yaw = over_pixels(d_yaw)
    # The camera: moving it moves every pixel, the same as moving every shape the other way,
    # so its derivatives follow from the shapes' (no sum over the shapes at every pixel).
    g_center = -jnp.sum(g_xy, 0)
    rel = xy - center
    g_cam_yaw = -jnp.sum(g_yaw) + jnp.sum(rel[:, 1] * g_xy[:, 0] - rel[:, 0] * g_xy[:, 1])
    # The extent scales the pixels' offsets from the centre and the pixel size.
    g_p = jnp.stack([jnp.sum(d_dx, 0), jnp.sum(d_dy, 0)], -1)  # [H, W, 2]
    up = jnp.stack([jnp.cos(cam_yaw), jnp.sin(cam_yaw)])
    right = jnp.stack([jnp.sin(cam_yaw), -jnp.cos(cam_yaw)])
    off = p - center
    g_px = jnp.sum(w * sd) / -px
    g_extent = jnp.stack([jnp.sum((off @ right) * (g_p @ right)) / extent[0] + g_px / width,
                          jnp.sum((off @ up) * (g_p @ up)) / extent[1]])
    g_soft = jnp.zeros_like(soft) if exact else jnp.sum(g_alpha * e(opacity) * d_s)
    return (g_xy, jnp.stack([over_pixels(d_hx), over_pixels(d_hy)], -1), g_yaw,
            over_pixels(d_r), jnp.stack(g_rgb), over_pixels(g_alpha * cov), g_center,
            g_cam_yaw, g_extent, g_soft, jnp.sum(g_img, (0, 1)))


_draw.defvjp(_draw_fwd, _draw_bwd)
