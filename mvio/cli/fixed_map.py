"""``mvio fixed-map``: a thin command-line layer over :func:`codesign.fixed_map.fixed_gabor_map`."""

from __future__ import annotations

from .argtypes import comma_list, positive_int
from .parsing import add_command
from .train import add_config_args, config_from_args


def _fixed_map(args) -> int:
    from codesign.fixed_map import fixed_gabor_map, map_markdown

    res = fixed_gabor_map(
        config_from_args(args),
        args.out,
        args.xi0,
        args.sigma,
        seeds=args.seeds or (0,),
        jobs=args.jobs,
        progress=not args.no_progress,
    )
    print(map_markdown(res))
    return 0


def register(sub) -> None:
    a = add_command(
        sub,
        "fixed-map",
        help="Fixed Gabor test RMSE over a grid of (xi0, sigma)",
        description="Train the TCN behind fixed Gabor masks at every (xi0, sigma) of a grid, "
        "on the ablation's windows and recipe, and test each on the same held-out windows; "
        "writes fixed_map.json, fixed_map.md and fixed_map.png under --out. Given the folder "
        "of a finished 'mvio ablate' with the same config and seeds, it reuses its Fixed "
        "Gabor cells at the paper's (6, 1) and lists its learned masks.",
    )
    add_config_args(a)
    a.add_argument(
        "--xi0",
        type=comma_list(float),
        required=True,
        metavar="LIST",
        help="comma-separated carrier frequencies in cycles per mask width, dimensionless, "
        "e.g. 3,4.5,6 (required)",
    )
    a.add_argument(
        "--sigma",
        type=comma_list(float),
        required=True,
        metavar="LIST",
        help="comma-separated envelope widths in units of the mask coordinate u, "
        "dimensionless, e.g. 0.7,1,1.5 (required)",
    )
    a.add_argument(
        "--seeds",
        type=comma_list(int),
        metavar="LIST",
        help="comma-separated training seeds, integers, e.g. 0,1,2 (default: 0). Re-running "
        "the same command reuses finished points and resumes a partly trained one",
    )
    a.add_argument(
        "--jobs",
        type=positive_int,
        default=1,
        metavar="N",
        help="worker processes of one torch thread each (default: 1; on 2 cores: 2 processes)",
    )
    a.set_defaults(func=_fixed_map)
