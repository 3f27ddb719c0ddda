"""Universality of real attribute edits from same-person pairs (identity_CelebA.txt): one photo with the
attribute minus one without, per person, against two photos without (the mismatch alone); exploratory.
  python same_person_reference.py [CELEBA_SUBSET_DIR]"""
import collections, json, sys
import numpy as np
from cgen_jax.data import celeba as cd
folder = cd.find_celeba_dir(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/celeba_subset")
attrs = cd.read_attributes(folder)
ident = dict(l.split() for l in open(folder / "identity_CelebA.txt"))
d = cd.load_celeba(folder, attribute="Eyeglasses", progress=False)
parts = [attrs.partition == cd.PARTITIONS[p] for p in ("train", "val", "test")]
x = np.concatenate([d.train_x, d.val_x, d.test_x])
files = np.concatenate([np.array(attrs.files)[m] for m in parts])
pid = np.array([ident[f] for f in files])

def pool(a, k):  # k x k mean pooling (blur-like, as an autoencoder's reconstruction)
    n, h, w, c = a.shape
    return a.reshape(n, h // k, k, w // k, k, c).mean((2, 4))

def reference(attr, k):
    lab = (attrs.values[:, attrs.names.index(attr)] > 0)
    lab = np.concatenate([lab[m] for m in parts])
    xs = pool(x, k).reshape(len(x), -1).astype(np.float64)
    by = collections.defaultdict(lambda: ([], []))
    for i, (p, l) in enumerate(zip(pid, lab)):
        by[p][int(l)].append(i)
    rng = np.random.default_rng(0)
    edit, null = [], []
    for p, (neg, pos) in by.items():
        if neg and pos:  # one pair per person: an attribute edit plus a photo mismatch
            edit.append(xs[rng.choice(pos)] - xs[rng.choice(neg)])
        if len(neg) >= 2:  # two photos of one person without it: the mismatch alone
            i, j = rng.choice(neg, 2, replace=False)
            null.append(xs[i] - xs[j])
    e, z = np.array(edit), np.array(null)
    raw = float(np.sum(e.mean(0) ** 2) / np.mean(np.sum(e ** 2, 1)))
    shared = np.sum(e.mean(0) ** 2) - np.mean(np.sum((e - e.mean(0)) ** 2, 1)) / len(e)
    corrected = float(shared / (np.mean(np.sum(e ** 2, 1)) - np.mean(np.sum(z ** 2, 1))))
    return dict(attribute=attr, pool=k, pairs=len(e), null_pairs=len(z), raw=round(raw, 3),
                corrected=round(corrected, 3),
                edit_energy=round(float(np.mean(np.sum(e ** 2, 1))), 2),
                mismatch_energy=round(float(np.mean(np.sum(z ** 2, 1))), 2))

for attr in ("Eyeglasses", "Smiling"):
    for k in (1, 2, 4):
        print(json.dumps(reference(attr, k)), flush=True)
