"""Shipped models: trained run folders installed with the package, loaded by name.

    from codesign.run import load_run
    run = load_run("paper-tcn")           # a shipped model: its folder under codesign/models/
    shipped_model_names()                 # ('paper-tcn', ...)

A shipped model is a run folder (:mod:`codesign.run_folder`) stripped to what inference
needs, in ``codesign/models/<name>/`` (package data: a non-editable install has it):

======================  ===================================================================
``config.toml``         the run's resolved config
``checkpoint.pt``       the TCN weights and mask parameters (no optimiser state, no RNG
                        states: it decodes, it does not resume training)
``mask_params.toml``    the masks
``split.json``          textures, trajectories and windows of train / val / test
``README.md``           the model card for people
``card.json``           the model card for programs: masks, decoder and its cost, the config
                        and its hash, the command that trained it, the data, validation and
                        test RMSE with a 95 % interval, the machine, the date, and the
                        sha256 of every other file of the folder
======================  ===================================================================

:func:`codesign.run.load_run` takes a model's name wherever it takes a run folder (an
existing path comes first; a name that is neither a folder nor a shipped model is an error
listing the shipped names). Any folder holding a ``card.json`` is checked against it before
it loads (:func:`verify_model_files`): a missing, extra, edited or damaged file is an error
naming it. ``tools/ship_model.py`` builds a model folder from trained runs (docs/models.md).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from .run_folder import RUN_FILES

MODELS_DIR = Path(__file__).resolve().parent / "models"
"""Where the shipped models live (package data of ``codesign``)."""

CARD_FILE = "card.json"
MODEL_README = "README.md"
MODEL_FILES = (*RUN_FILES, MODEL_README)
"""The files of a model folder that ``card.json`` hashes (every file but itself)."""

CARD_FORMAT = 1


class ShippedModelError(ValueError):
    """A shipped model that is unknown, or a model folder that disagrees with its card
    (names the file). :func:`codesign.run.load_run` raises it as ``RunLoadError``."""


def shipped_model_names() -> tuple[str, ...]:
    """The names of the shipped models (folders of :data:`MODELS_DIR` holding a card), sorted."""
    if not MODELS_DIR.is_dir():
        return ()
    return tuple(sorted(p.name for p in MODELS_DIR.iterdir() if (p / CARD_FILE).is_file()))


def names_text() -> str:
    """The shipped names for help texts and errors: ``'paper-tcn'`` or ``'none'``."""
    names = shipped_model_names()
    return ", ".join(names) if names else "none"


def is_shipped_name(name: str | Path) -> bool:
    return str(name) in shipped_model_names()


def shipped_model_dir(name: str) -> Path:
    """The folder of the shipped model ``name``; :class:`ShippedModelError` lists the
    shipped names when there is no such model."""
    if not is_shipped_name(name):
        raise ShippedModelError(
            f"no shipped model named {str(name)!r} (shipped models: {names_text()})"
        )
    return MODELS_DIR / str(name)


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_hashes(model_dir: str | Path) -> dict[str, str]:
    """sha256 (hex) of each of a model folder's :data:`MODEL_FILES`."""
    d = Path(model_dir)
    return {f: sha256_file(d / f) for f in MODEL_FILES}


def read_card(model_dir: str | Path) -> dict:
    """A model folder's ``card.json``; :class:`ShippedModelError` names it when it is
    missing or not a JSON object with a ``files`` table."""
    path = Path(model_dir) / CARD_FILE
    try:
        card = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ShippedModelError(f"cannot read the model card {str(path)!r}: {e}") from e
    if not isinstance(card, dict) or not isinstance(card.get("files"), dict):
        raise ShippedModelError(f"{str(path)!r} is not a model card (no 'files' table)")
    return card


def verify_model_files(model_dir: str | Path) -> dict:
    """Check every file of a model folder against the sha256 its card records, and that
    the folder holds exactly those files and the card. Returns the card.

    Raises:
        ShippedModelError: naming the first file that is missing, unlisted or whose bytes
            differ from the card's hash.
    """
    d = Path(model_dir)
    card = read_card(d)
    want = card["files"]
    if set(want) != set(MODEL_FILES):
        raise ShippedModelError(
            f"{str(d / CARD_FILE)!r} hashes {sorted(want)}, a model folder holds "
            f"{sorted(MODEL_FILES)}"
        )
    extra = sorted(p.name for p in d.iterdir() if p.name not in want and p.name != CARD_FILE)
    if extra:
        raise ShippedModelError(
            f"model folder {str(d)!r} holds files its card does not list: {', '.join(extra)}"
        )
    for name in MODEL_FILES:
        path = d / name
        if not path.is_file():
            raise ShippedModelError(f"model file missing: {str(path)!r}")
        got = sha256_file(path)
        if got != want[name]:
            raise ShippedModelError(
                f"model file {str(path)!r} does not match its card (sha256 {got[:12]}, "
                f"card.json says {str(want[name])[:12]}): damaged or edited; reinstall the "
                "package or rebuild the model with tools/ship_model.py"
            )
    return card
