"""Regenerate every published number: python experiments/reproduce.py --preset quick|gpu

Runs each experiment of the preset (``quick``: each one's CPU default; ``gpu``: its GPU
preset) over its seeds into docs/results/<experiment>_<cpu|gpu>_seeds/seed_<s>/ (a seed
already finished there with the same settings is read back), writes each folder's seeds.json
(mean and 95 % interval over the seeds, the provenance of every run) and rewrites the headline
tables of README.md and docs/RESULTS.md from those files. ``--tables`` only rewrites the
tables; ``--check`` changes nothing and exits 1 when a table is not what its JSON gives (the
tests run it); ``--dry-run`` prints the commands.
"""

from __future__ import annotations

import argparse
import sys

from cgen_jax.pipelines import reproduce as rp


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", choices=tuple(rp.PRESETS), default="quick")
    p.add_argument("--only", nargs="+", default=None, metavar="EXPERIMENT",
                   help=f"run only these, among {', '.join(rp.EXPERIMENTS)}")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    g.add_argument("--tables", action="store_true", help="only rewrite the tables")
    g.add_argument("--check", action="store_true",
                   help="exit 1 if a table differs from what its JSON gives")
    args = p.parse_args(argv)
    try:
        if args.dry_run:
            for e, cmd in rp.plan(args.preset, args.only):
                print(f"python experiments/{e.script}.py {' '.join(cmd)}")
        elif args.only and (args.tables or args.check):
            p.error("--tables and --check rewrite or check every table; drop --only")
        elif args.tables or args.check:
            for path in (rp.ROOT / "README.md", rp.ROOT / "docs" / "RESULTS.md"):
                old = path.read_text()
                new = rp.render(old)
                if args.check and new != old:
                    print(f"{path.name}'s tables are not what their JSON gives: run "
                          "`python experiments/reproduce.py --tables`", file=sys.stderr)
                    return 1
                if not args.check:
                    path.write_text(new)
        else:
            rp.run(args.preset, only=args.only)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # a command failed: the others ran, the tables are rewritten
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
