"""Publish a finished ``mvio ablate`` study into ``docs/results/NAME/`` (codesign.published).

    .venv/bin/python tools/publish_study.py runs/paper-study docs/results/paper-study

Writes ablation.json / height.json (summaries with the command, config hash, machine and
date), cells/*.json (the cells' per-window errors) and the markdown tables beside the
paper's. Refuses a study that has not finished (rerun its ``mvio ablate`` command first).
"""

from __future__ import annotations

import argparse
import sys

from codesign.published import PublishError, publish


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", help="the folder given to `mvio ablate --out`")
    ap.add_argument("dest", help="the docs/results/NAME folder to write")
    args = ap.parse_args()
    try:
        for p in publish(args.study, args.dest, out_name=args.study):
            print(p)
    except PublishError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
