import sys, time, json, numpy as np, jax, jax.numpy as jnp, flax.linen as nn
from cgen_jax import nets, train
from cgen_jax.data import load_celeba
from cgen_jax.nets import act
attr, variant, epochs, lr = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])

class RN(nn.Module):
    image_shape: tuple
    widths: tuple = (16, 32, 64)
    num_outputs: int = 2
    norm: bool = True
    stem_stride: int = 1
    @nn.compact
    def __call__(self, x):
        N = (lambda: nn.GroupNorm(num_groups=8)) if self.norm else (lambda: (lambda h: h))
        h = nn.Conv(self.widths[0], (3, 3), strides=(self.stem_stride,)*2, padding="SAME")(x)
        for i, w in enumerate(self.widths):
            for j in range(2):
                s = 2 if (i > 0 and j == 0) else 1
                y = nn.Conv(w, (3, 3), strides=(s, s), padding="SAME")(act(N()(h)))
                y = nn.Conv(w, (3, 3), padding="SAME")(act(N()(y)))
                if s != 1 or h.shape[-1] != w:
                    h = nn.Conv(w, (1, 1), strides=(s, s))(h)
                h = h + y
        return nn.Dense(self.num_outputs)(jnp.mean(act(N()(h)), axis=(-3, -2)))

d = load_celeba(None, attribute=attr, image_size=64, progress=False)
if variant == "base":
    m = nets.ResNetClassifier((64, 64, 3), (16, 32, 64), 2)
elif variant == "gn":
    m = RN((64, 64, 3))
elif variant == "rn2":
    m = RN((64, 64, 3), (16, 32, 64, 128), stem_stride=2)
elif variant == "rn2nonorm":
    m = RN((64, 64, 3), (16, 32, 64, 128), stem_stride=2, norm=False)
elif variant == "cnn":
    m = nets.Classifier(nets.rgb64_arch(16, 64), num_outputs=2, hidden=128)
k = jax.random.key(0)
st = train.create_state(m, k, d.train_x[:1], lr)
t = time.time()
aug = dict(noise_std=0.05, shift_px=2, flip=True) if variant != "cnn" else {}
st, h = train.train_classifier(st, d.train_x, d.train_y, jax.random.key(1), epochs=epochs, batch_size=64, num_classes=2, progress=False, **aug)
el = time.time() - t
pr = train.make_predict(m)
out = {"attr": attr, "variant": variant, "epochs": epochs, "lr": lr, "train_s": round(el, 1), "hist_acc": [round(x["acc"], 3) for x in h]}
for sp in ("val", "test"):
    x, y = getattr(d, f"{sp}_x"), getattr(d, f"{sp}_y")
    p = np.asarray(train.predict_labels(pr(st.params, x)))
    out[sp] = {"acc": round(float((p == y).mean()), 3), "recall0": round(float((p[y == 0] == 0).mean()), 3), "recall1": round(float((p[y == 1] == 1).mean()), 3)}
print(json.dumps(out), flush=True)
