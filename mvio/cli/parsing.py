"""What every ``mvio`` subcommand's parser shares (not a subcommand itself).

* :class:`CommandParser`: argparse errors are one line, ``PROG: error: MESSAGE (see 'PROG
  --help')``, never the usage block; a value that is not among an option's choices (or a
  misspelled subcommand) names the nearest one (difflib).
* :class:`HelpFormatter`: every option's help ends with its default, ``(default: 0.06)``,
  unless the help already says what the default is (an option whose default is None
  states it in words: ``default: the config's``).
* :func:`add_command`: a subcommand parser with both, and without argparse's prefix
  matching (``--dur`` is not ``--duration-s``: one spelling per flag).
* :func:`renamed`: an old spelling of a flag fails with one line naming the new one.

Flag names carry their physical unit (``--h-nom-m``, ``--duration-s``, ``--speed-m-s``,
``--rate-hz``, ``--pitch-rad``); counts and dimensionless numbers say what they count in
the help. ``--no-progress`` switches progress output off everywhere.
"""

from __future__ import annotations

import argparse
import difflib
import textwrap
from collections.abc import Iterable

SWITCH_ACTIONS = (argparse._StoreTrueAction, argparse._StoreFalseAction)
"""Pure on/off switches: their default is "off" (not given) and their help says what
giving them does, so no default is appended."""


def nearest(value: object, names: Iterable[object]) -> str | None:
    """The name in ``names`` nearest to ``value`` (difflib), or None if none is close."""
    close = difflib.get_close_matches(str(value), [str(n) for n in names], n=1, cutoff=0.6)
    return close[0] if close else None


def did_you_mean(value: object, names: Iterable[object]) -> str:
    """``"; did you mean 'x'?"`` for the nearest of ``names``, or ``""``."""
    n = nearest(value, names)
    return f"; did you mean {n!r}?" if n is not None else ""


class CommandParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line and suggest the nearest choice."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")

    def parse_args(self, args=None, namespace=None):
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            # reported by the subcommand's parser, with the nearest of its flags
            target = self
            for action in self._actions:
                if isinstance(action, argparse._SubParsersAction):
                    target = action.choices.get(getattr(ns, action.dest, None), self)
            msg = f"unrecognized arguments: {' '.join(extras)}"
            flag = next((a.split("=")[0] for a in extras if a.startswith("--")), None)
            if flag is not None:
                flags = [
                    o
                    for a in target._actions
                    if a.help is not argparse.SUPPRESS
                    for o in a.option_strings
                ]
                longer = [o for o in flags if o.startswith(flag)]
                msg += (
                    f"; did you mean {longer[0]!r}?"
                    if len(longer) == 1
                    else did_you_mean(flag, flags)
                )
            target.error(msg)
        return ns

    def _check_value(self, action, value):
        if action.choices is None or value in action.choices:
            return
        hint = did_you_mean(value, action.choices)
        if isinstance(action, argparse._SubParsersAction):
            raise argparse.ArgumentError(None, f"unknown command {value!r}{hint}")
        names = ", ".join(repr(c) for c in action.choices)
        raise argparse.ArgumentError(
            action, f"invalid choice: {value!r} (choose from {names}){hint}"
        )


def _default_text(action: argparse.Action) -> str | None:
    d = action.default
    if isinstance(action, argparse.BooleanOptionalAction):
        name = action.option_strings[0].removeprefix("--")
        return f"--{name}" if d else f"--no-{name}"
    if isinstance(d, tuple | list):
        return ",".join(str(v) for v in d) if d else "none"
    if isinstance(d, float):
        return f"{d:g}"
    return str(d)


class HelpFormatter(argparse.HelpFormatter):
    """Appends ``(default: VALUE)`` to an option's help unless the help names its default,
    the option is required or a pure switch, or its default is None (then the help must say
    in words what happens without it)."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        # never break a flag name at its hyphens ("--no-" / "noise")
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (
            "default" in text.lower()
            or action.default in (None, argparse.SUPPRESS)
            or action.required
            or isinstance(action, SWITCH_ACTIONS)
            or not (action.option_strings or action.nargs == argparse.OPTIONAL)
        ):
            return text
        value = _default_text(action).replace("%", "%%")
        return f"{text} (default: {value})" if text else f"default: {value}"


def add_command(sub, name: str, *, help: str, description: str) -> argparse.ArgumentParser:
    """The parser of subcommand ``name``: :class:`HelpFormatter`, no prefix matching."""
    return sub.add_parser(
        name,
        help=help,
        description=description,
        formatter_class=HelpFormatter,
        allow_abbrev=False,
    )


class _Renamed(argparse.Action):
    def __init__(self, option_strings, dest, new: str = "", why: str = "", **kw):
        super().__init__(
            option_strings, dest, nargs="?", default=argparse.SUPPRESS, help=argparse.SUPPRESS, **kw
        )
        self.new, self.why = new, why

    def __call__(self, parser, namespace, values, option_string=None):
        why = f" ({self.why})" if self.why else ""
        parser.error(f"{option_string} is now {self.new}{why}")


def renamed(p: argparse.ArgumentParser, old: str, new: str, why: str = "") -> None:
    """Make the old spelling ``old`` of flag ``new`` fail with one line naming ``new``
    (hidden from the help; with or without a value)."""
    p.add_argument(old, action=_Renamed, new=new, why=why, dest=f"_renamed_{old[2:]}")


def add_gate_args(p: argparse.ArgumentParser) -> None:
    """The uncertainty gate and median filter of the odometry pipeline
    (:class:`odometry.signal_proc.GateSettings`), one spelling for every subcommand that
    decodes speed (odometry, evaluate, diagnose), with the old spelling refused."""
    from odometry.signal_proc import GateSettings

    from .argtypes import positive_float, positive_int

    p.add_argument(
        "--max-sigma-m-s",
        type=positive_float,
        default=None,
        metavar="V",
        help="drop estimates with a predicted std above this, m/s (default: "
        f"{GateSettings.max_sigma_m_s:g})",
    )
    p.add_argument(
        "--median",
        type=positive_int,
        default=None,
        metavar="N",
        help=f"median filter length, estimates (odd; default: {GateSettings.median_kernel})",
    )
    renamed(p, "--max-sigma", "--max-sigma-m-s")
