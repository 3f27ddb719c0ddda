"""The latent path (the paper's VAE) beside the scene path on the same pairs at the 96-demo CPU
default, both draws: python docs/results/robustness_quick_96_latent/table.py"""
import json
from pathlib import Path

from cgen_jax.metrics import wilson_interval

here = Path(__file__).parent
res = here.parent
latent1 = json.loads((here / "results.json").read_text())["controllers"]
latent2 = json.loads((here / "latent_second_draw.json").read_text())["controllers"]
scene1 = json.loads((res / "robustness_rank_quick" / "results.json").read_text())["controllers"]
scene2 = json.loads((res / "robustness_quick_96_second_draw" / "results.json").read_text())[
    "draws"]["second"]["controllers"]


def rate(rate, n):
    lo, hi = wilson_interval(round(rate * n), n)
    return f"{rate:.3f} [{lo:.2f}, {hi:.2f}]"


print("| controller | draw | pairs | scene, pooled: verified [95 %] | latent: verified [95 %] | "
      "latent: unrealisable | scene, gradient: L_cgen | latent: L_cgen |")
print("|---|---|---|---|---|---|---|---|")
for n in ("a", "b", "c"):
    for draw, sc, la, n_pairs in (("first", scene1[n]["scene"]["pose"], latent1[n], 190),
                                  ("second (held out)", scene2[n], latent2[n], 399)):
        p = sc["pooled"]
        assert p["n"] == n_pairs, (n, draw, p["n"])
        print(f"| {n} | {draw} | {n_pairs} | {rate(p['verified_rate'], n_pairs)} | "
              f"{rate(la['verified_rate'], n_pairs)} | {la['unrealisable_rate']:.2f} | "
              f"{sc['loss']['l_cgen']:.4f} | {la['cf_loss']:.4f} |")
