"""Print an augmentation folder's README tables from its JSON (seeds.json and
seed_<s>/results.json): python table.py [FOLDER] (default: this folder; also
../robustness_augment_a_cpu_seeds)."""
import json
import sys
from pathlib import Path

from cgen_jax.pipelines.common import mean_ci as ci

here = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent
s = json.loads((here / "seeds.json").read_text())
aug = s["augment"]
seeds = s["seeds"]
blocks = [json.loads((here / f"seed_{k}" / "results.json").read_text())["augment"]
          for k in seeds]
c = aug["controller"]  # the controller augmented
head = " | ".join(f"seed {k}" for k in seeds)
print(f"| | {head} |\n|---|{'---|' * len(seeds)}")
rows = [("fresh layouts searched", lambda b: b["pool"]["layouts"]),
        (f"{c} fails them unedited", lambda b: b["not_selected"]["failed_unedited"]),
        ("broken by a verified edit: **decks a set**", lambda b: f"**{b['selected']}**"),
        ("edits of those (0 / 1 / 2 / 3 obstacles)", lambda b: " / ".join(
            str(b["selected_edits"]["counts"].get(str(i), 0)) for i in range(4))),
        ("second draw: fresh layouts", lambda b: b["eval_decks"]["layouts"]),
        (f"{c}'s failure decks of the second draw", lambda b: b["eval_decks"]["broken"])]
for name, f in rows:
    print(f"| {name} | " + " | ".join(str(f(b)) for b in blocks) + " |")


print(f"\n| model | held-out layouts ({blocks[0]['held_out_layouts']} a seed), per seed | mean [95 % t] | "
      f"{c}'s fresh failure decks, per seed | mean [95 % t] |\n|---|---|---|---|---|")
for m, r in aug["models"].items():
    t, fd = r["completion_rate"], r.get("failure_decks", {}).get("completion_rate")
    print(f"| {m} | {' / '.join(f'{v:.3f}' for v in t['per_seed'])} | {ci(t)} | "
          + (f"{' / '.join(f'{v:.2f}' for v in fd['per_seed'])} | {ci(fd, '.2f')} |" if fd
             else "– | – |"))
print("\n| progress difference | where | per seed | over seeds [95 % t] | verdict | pooled over "
      "layouts [95 % bootstrap] |\n|---|---|---|---|---|---|")
for key, where in (("paired_progress", "held-out layouts"),
                   ("paired_progress_failure_decks", f"{c}'s fresh failure decks")):
    for pair, d in aug.get(key, {}).items():
        if "+" not in pair.split(" - ")[1] and key == "paired_progress":
            continue  # against the controller alone: in the tours table
        print(f"| {pair} | {where} | {' / '.join(f'{v:+.3f}' for v in d['per_seed'])} | "
              f"{ci(d, '+.3f')} | {d['verdict']} | {ci(d['pooled_over_layouts'], '+.3f')} |")
