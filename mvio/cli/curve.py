"""``mvio curve``: a thin command-line layer over :func:`codesign.curves.curve`."""

from __future__ import annotations

from pathlib import Path

from .argtypes import comma_list
from .parsing import add_command
from .train import add_config_args, config_from_args


def _curve(args) -> int:
    from codesign.curves import curve, load_override_sets, plan_curve, plan_text

    sets = load_override_sets(args.overrides) if args.overrides else None
    plan = plan_curve(
        config_from_args(args),
        args.out,
        windows=list(args.windows),
        schedules=[s.strip() for s in args.schedules.split(",")],
        override_sets=sets,
        noise_scales=args.noise_scales,
        equal_steps=args.equal_steps,
    )
    print(plan_text(plan))
    if args.plan:
        return 0
    res = curve(plan, args.out, progress=not args.no_progress)
    print(f"wrote {args.out / 'curves.md'}")
    v = res["verdict"]
    if v is not None:
        print(f"limit: {v['label']}")
    return 0


def register(sub) -> None:
    p = add_command(
        sub,
        "curve",
        help="learning curves: validation RMSE against steps and training windows, and what "
        "limits it (data, signal-to-noise, capacity)",
        description="Train one config at several training-set sizes (the first N windows of "
        "its data set), optionally with other schedules and with the electronics noise scaled "
        "down, each a normal run folder under OUT/runs/; write curves.json, curves.md, "
        "curve_steps.png and curve_windows.png. Rerunning the same command reuses finished "
        "runs and continues interrupted ones (docs/codesign.md).",
    )
    add_config_args(p)
    p.add_argument(
        "--windows",
        required=True,
        type=comma_list(int),
        metavar="LIST",
        help="comma-separated training-set sizes in windows, e.g. 375,750,1500,3000 (each "
        "at most the config's [data] n_train_windows at its scale)",
    )
    p.add_argument(
        "--schedules",
        default="base",
        metavar="LIST",
        help="comma-separated override sets trained at every size; the first is the primary "
        "(the verdict's). Built-in: base (the config's own schedule), fast (10x lr, cosine "
        "decay to 1 %%, 40 %% of the epochs); more from --overrides",
    )
    p.add_argument(
        "--overrides",
        type=Path,
        metavar="TOML",
        help="TOML file of named override sets: [NAME.train] lr = 3e-4 ... (tables train, "
        "tcn, streaming, electronics; key decoder; default: the built-in sets only)",
    )
    p.add_argument(
        "--noise-scales",
        type=comma_list(float),
        default=(),
        metavar="LIST",
        help="comma-separated electronics-noise factors, dimensionless (e.g. 0.1,0), for "
        "signal-to-noise variants of the primary schedule at the largest size",
    )
    p.add_argument(
        "--equal-steps",
        action="store_true",
        help="give every size the largest one's step count (default: the schedule's epochs)",
    )
    p.add_argument(
        "--plan", action="store_true", help="print the runs and their steps; train nothing"
    )
    p.set_defaults(func=_curve)
