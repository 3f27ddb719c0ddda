"""VAE latent size / beta_KL by measurement on the quick Husky frames (32 px)."""
import sys, json, time, dataclasses
import numpy as np, jax, jax.numpy as jnp
from cgen_jax import nets, verify_husky as vh
from cgen_jax.pipelines import husky
from cgen_jax.sim import datasets as ds, husky as hk
cfg = husky.get_config("quick")
prep_cfg = cfg
data = {r: ds.load_dataset(f"/tmp/h12/quick/data/{ds.regime_filename(r)}")[0] for r in hk.REGIMES}
held = husky._held_out(cfg, jax.random.split(jax.random.key(0), 5)[1], data)
x_tr = np.concatenate([data[r]["images"][~held[r]] for r in hk.REGIMES])
scene = hk.HuskyScene(cfg.scene)
# held-out frames with obstacles in view, for the parse check
rows = []
for r in ("cones", "cones+barriers"):
    a = data[r]; idx = np.nonzero(held[r])[0][::7][:100]
    rows.append((a["images"][idx], ds.stored_layouts(hk.Layout, a, a["demo"][idx]), a["pose"][idx]))
xv = np.concatenate([q[0] for q in rows]); lay = jax.tree.map(lambda *v: np.concatenate(v), *[q[1] for q in rows]); poses = np.concatenate([q[2] for q in rows]).astype(np.float64)
decks = vh.expected_decks(scene, poses)
def parse_stats(imgs):
    tot = {"added": 0, "removed": 0, "moved": 0, "unrealisable": 0}
    for i in range(len(imgs)):
        p = vh.parse_husky(imgs[i], decks[i], scene.cfg)
        l, m, reason = vh.rebuild(scene.cfg, jax.tree.map(lambda v: np.asarray(v[i]), lay), poses[i], p)
        for k in m: tot[k] += m[k]
        tot["unrealisable"] += bool(reason)
    return {k: v / len(imgs) for k, v in tot.items()}
n_obj = float(np.mean([sum(vh._in_view(scene.cfg, poses[i], np.asarray(lay.cone_xy[i]))[np.asarray(lay.cone_mask[i])]) + sum(vh._in_view(scene.cfg, poses[i], np.asarray(lay.barrier_xy[i]))[np.asarray(lay.barrier_mask[i])]) for i in range(len(poses))]))
print(json.dumps({"obstacles_in_view_per_frame": n_obj, "n": len(xv), "originals": parse_stats(xv)}), flush=True)
for spec in sys.argv[1:]:
    L, beta, w, ep, ow = (spec + ",0").split(",")[:5]
    L, beta, w, ep, ow = int(L), float(beta), int(w), int(ep), float(ow)
    arch = nets.rgb_arch(32, w, L)
    c2 = dataclasses.replace(cfg, vae_arch=arch, vae_beta_kl=beta, vae_epochs=ep, vae_obstacle_weight=ow)
    t = time.time()
    params, rep = husky._train_vae(c2, jax.random.key(3), x_tr, xv, progress=False)
    dt = time.time() - t
    vae = nets.VAE(arch)
    mean, _ = vae.apply({"params": params}, jnp.asarray(xv, jnp.float32) / 255, method="encode")
    rec = np.asarray(vae.apply({"params": params}, mean, method="decode"))
    print(json.dumps({"latent": L, "beta_kl": beta, "width": w, "epochs": ep, "obstacle_weight": ow, "train_s": round(dt, 1), "val_recon_mse": rep["val_recon_mse"], "val_kl": rep["val_kl_per_frame"], "recon_parse": parse_stats(rec)}), flush=True)
