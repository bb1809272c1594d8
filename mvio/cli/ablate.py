"""``mvio ablate``: a thin command-line layer over :func:`codesign.ablate.ablate`."""

from __future__ import annotations

from codesign.variants import TABLES, VARIANTS

from .argtypes import comma_list, positive_int
from .parsing import add_command
from .train import add_config_args, config_from_args


def _ablate(args) -> int:
    from codesign.ablate import ablate
    from codesign.ablation_tables import ablation_markdown, height_markdown
    from codesign.variants import HEIGHT_RANGES, TABLES

    tables = (
        tuple(t.strip() for t in args.tables.split(",") if t.strip()) if args.tables else TABLES
    )
    variants = tuple(v.strip() for v in args.variants.split(",")) if args.variants else None
    res = ablate(
        config_from_args(args),
        args.out,
        tables=tables,
        variants=variants,
        height_ranges=HEIGHT_RANGES,
        seeds=args.seeds,
        progress=not args.no_progress,
        jobs=args.jobs,
    )
    if res.get("ablation"):
        print(ablation_markdown(res))
    if res.get("height"):
        print(height_markdown(res))
    return 0


def register(sub) -> None:
    a = add_command(
        sub,
        "ablate",
        help="the paper's mask/component ablation and height tables",
        description="Train and test Learned Gabor, Fixed Gabor, Freeform, No sine masks, No "
        "Gaussian envelope and the analytical decoder on one data set, and the train x test "
        "height-range table; writes ablation.md, height.md and results.json under --out.",
    )
    add_config_args(a)
    a.add_argument(
        "--tables",
        metavar="LIST",
        help=f"comma-separated subset of {','.join(TABLES)} (default: all)",
    )
    a.add_argument(
        "--variants",
        metavar="LIST",
        help=f"comma-separated subset of {', '.join(VARIANTS)} (default: all)",
    )
    a.add_argument(
        "--seeds",
        type=comma_list(int),
        metavar="LIST",
        help="comma-separated training seeds, integers, e.g. 0,1,2 (default: the config's "
        "seed); every seed trains on the same data (the data seed is the config's seed or "
        "[data] seed). Re-running the same command reuses finished (variant, seed) cells "
        "and resumes a partly trained one",
    )
    a.add_argument(
        "--jobs",
        type=positive_int,
        default=1,
        metavar="N",
        help="worker processes (default: 1, cells one after another in this process). N > 1: "
        "N processes of one torch thread each compute independent cells (on 2 cores: "
        "--jobs 2); same cells and tables, no progress bars. An interrupted run resumes "
        "with the same command",
    )
    a.set_defaults(func=_ablate)
